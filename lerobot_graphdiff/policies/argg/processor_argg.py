"""Pre/post-processors of ARGG: the graph policies' shared pipelines
(:func:`~lerobot_graphdiff.policies.graph_processors.make_graph_pre_post_processors`)."""

from __future__ import annotations

from typing import Any

from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from lerobot_graphdiff.policies.argg.configuration_argg import ARGGConfig
from lerobot_graphdiff.policies.graph_processors import make_graph_pre_post_processors


def make_argg_pre_post_processors(
    config: ARGGConfig,
    dataset_stats: dict[str, dict[str, Any]] | None = None,
    dataset_meta=None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """See :func:`~lerobot_graphdiff.policies.graph_processors.make_graph_pre_post_processors`."""
    return make_graph_pre_post_processors(config, dataset_stats, dataset_meta)
