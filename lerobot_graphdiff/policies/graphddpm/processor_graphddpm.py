"""Pre/post-processors of GraphDDPM: LeRobot's (un)normaliser for node features and actions, and the
geometric treatment of node positions (:class:`GraphObservationProcessorStep`)."""

from __future__ import annotations

from typing import Any

from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    RenameObservationsProcessorStep,
    UnnormalizerProcessorStep,
)
from lerobot.processor.factory import make_policy_processor_pipelines

from lerobot_graphdiff.graph.features import ACTION, OBS_NODE_FEATURES, OBS_NODE_POSITIONS, read_topology
from lerobot_graphdiff.policies.graph_processors import (
    GraphObservationProcessorStep,
    base_node_indices,
    floor_stats_range,
    isotropic_position_scale,
    per_node_position_standardization,
)
from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig

# The keys LeRobot's normaliser handles for this policy; node positions are handled geometrically instead.
NORMALIZED_KEYS = (OBS_NODE_FEATURES, ACTION)


def make_graphddpm_pre_post_processors(
    config: GraphDDPMConfig,
    dataset_stats: dict[str, dict[str, Any]] | None = None,
    dataset_meta=None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """rename -> batch -> graph positions -> device -> normalise (node features, action);
    unnormalise (action) -> cpu.

    Without ``dataset_stats`` the pipelines can be built (e.g. to load saved state) but normalisation and
    position scaling are missing; with stats, every normalised key must have them (no silent skipping).
    """
    if config.graph_topology is None:
        if dataset_meta is None:
            raise ValueError("GraphDDPM processors need config.graph_topology (build the policy first) or dataset_meta")
        config.graph_topology = read_topology(dataset_meta.root)
    origin_nodes = base_node_indices(config.graph_topology)
    stats, scale, node_mean, node_std = None, None, None, None
    if dataset_stats is not None:
        missing = [k for k in (*NORMALIZED_KEYS, OBS_NODE_POSITIONS) if k not in dataset_stats]
        if missing:
            raise ValueError(f"the dataset statistics lack {missing}: GraphDDPM cannot normalise them")
        stats = {k: floor_stats_range(dataset_stats[k], config.min_normalization_range) for k in NORMALIZED_KEYS}
        scale = isotropic_position_scale(dataset_stats[OBS_NODE_POSITIONS], origin_nodes)
        if config.standardized_positions:
            node_mean, node_std = per_node_position_standardization(
                dataset_stats[OBS_NODE_POSITIONS], origin_nodes, scale
            )

    features = {**config.input_features, **config.output_features}
    normalized = {k: features[k] for k in NORMALIZED_KEYS if k in features}
    return make_policy_processor_pipelines(
        input_steps=[
            RenameObservationsProcessorStep(rename_map={}),
            AddBatchDimensionProcessorStep(),
            GraphObservationProcessorStep(
                origin_nodes=origin_nodes, scale=scale, node_mean=node_mean, node_std=node_std
            ),
            DeviceProcessorStep(device=config.device),
            NormalizerProcessorStep(
                features=normalized,
                norm_map=config.normalization_mapping,
                stats=stats,
                normalize_observation_keys={OBS_NODE_FEATURES},
            ),
        ],
        output_steps=[
            UnnormalizerProcessorStep(
                features={ACTION: config.output_features[ACTION]}, norm_map=config.normalization_mapping, stats=stats
            ),
            DeviceProcessorStep(device="cpu"),
        ],
    )
