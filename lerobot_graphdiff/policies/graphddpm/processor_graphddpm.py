"""Pre/post-processors of GraphDDPM: the graph policies' shared pipelines
(:func:`~lerobot_graphdiff.policies.graph_processors.make_graph_pre_post_processors`)."""

from __future__ import annotations

from typing import Any

from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from lerobot_graphdiff.policies.graph_processors import make_graph_pre_post_processors
from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig


def make_graphddpm_pre_post_processors(
    config: GraphDDPMConfig,
    dataset_stats: dict[str, dict[str, Any]] | None = None,
    dataset_meta=None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """See :func:`~lerobot_graphdiff.policies.graph_processors.make_graph_pre_post_processors`."""
    return make_graph_pre_post_processors(config, dataset_stats, dataset_meta)
