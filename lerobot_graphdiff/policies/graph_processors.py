"""Processor steps and pipelines for graph observations, shared by the project's graph policies.

Node positions are EGNN coordinates: they must stay geometric. :class:`GraphObservationProcessorStep`
removes the translation (per frame, the mean position of a set of origin nodes, by default the robots'
base joints) and divides by ONE isotropic scale from the dataset statistics; per-axis min-max scaling
would break rotation equivariance.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    NormalizerProcessorStep,
    ObservationProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    RenameObservationsProcessorStep,
    UnnormalizerProcessorStep,
)
from lerobot.processor.factory import make_policy_processor_pipelines
from lerobot.utils.constants import ACTION

from lerobot_graphdiff.graph.features import (
    OBS_NODE_FEATURES,
    OBS_NODE_POSITIONS,
    OBS_NODE_POSITIONS_STANDARDIZED,
    read_topology,
)

# Nodes that hardly move (a robot base) would be divided by ~0 when standardised: floor their std (metres).
POSITION_STD_FLOOR = 0.01


def base_node_indices(topology: dict) -> list[int]:
    """The first arm joint of every robot (the nodes closest to the fixed robot bases)."""
    indices = [
        i for i, name in enumerate(topology["node_names"]) if name.startswith("robot") and name.endswith("_joint1")
    ]
    if not indices:
        raise ValueError(f"the topology of {topology.get('task')!r} has no robot*_joint1 node to anchor positions on")
    return indices


def _position_mean_std(position_stats: dict) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) mean and std of the node positions: K = 1 for LeRobot's pooled stats, N for per-node stats."""
    try:
        mean = np.asarray(position_stats["mean"], dtype=np.float64).reshape(-1, 3)
        std = np.asarray(position_stats["std"], dtype=np.float64).reshape(-1, 3)
    except KeyError as err:
        raise ValueError(f"{OBS_NODE_POSITIONS} statistics lack {err}: recompute the dataset stats") from None
    return mean, std


def isotropic_position_scale(position_stats: dict, origin_nodes: list[int]) -> float:
    """One length scale for node positions from the dataset statistics.

    LeRobot pools the statistics of an (N, 3) feature over its nodes (shape (3,)): the scale is then the RMS
    distance of a node from the dataset's mean node position, sqrt(trace(var)). Per-node (N, 3) statistics
    give the RMS distance from the origin nodes, ||mean_n - mean_o||^2 + trace(var_n) averaged over nodes.
    """
    mean, std = _position_mean_std(position_stats)
    if len(mean) == 1:
        squared = (std**2).sum(axis=1)
    else:
        origin = mean[origin_nodes].mean(axis=0)
        squared = ((mean - origin) ** 2).sum(axis=1) + (std**2).sum(axis=1)
    scale = float(np.sqrt(squared.mean()))
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError(f"degenerate {OBS_NODE_POSITIONS} statistics (scale {scale})")
    return scale


def per_node_position_standardization(
    position_stats: dict, origin_nodes: list[int], scale: float, std_floor: float = POSITION_STD_FLOOR
) -> tuple[list, list]:
    """Per-node (N, 3) mean and std of the *processed* positions ``(p - origin) / scale``, from per-node stats.

    The origin is the mean of the origin nodes' mean positions (the robot bases do not move), so standardised
    positions stay invariant to a translation of the whole scene.
    """
    mean, std = _position_mean_std(position_stats)
    if len(mean) <= 1 or mean.shape != std.shape:
        raise ValueError(
            f"standardized node positions need per-node (N, 3) mean and std of {OBS_NODE_POSITIONS}, got shape "
            f"{mean.shape}: use a dataset written by graphdiff-convert (it stores per-node statistics)"
        )
    origin = mean[origin_nodes].mean(axis=0)
    return ((mean - origin) / scale).tolist(), (np.maximum(std, std_floor) / scale).tolist()


@dataclass
class GraphObservationProcessorStep(ObservationProcessorStep):
    """Batch unbatched node tensors (N, ·) and map node positions to ``(p - origin) / scale``.

    ``origin_nodes``: indices whose mean position is the per-frame origin. ``scale``: one float (metres per
    unit); None means the processor was built without dataset statistics and positions cannot be used.
    ``node_mean`` / ``node_std`` ((N, 3), processed units, see :func:`per_node_position_standardization`): when
    set, the step also writes ``OBS_NODE_POSITIONS_STANDARDIZED`` = (processed positions - node_mean) / node_std.
    """

    origin_nodes: list[int] = field(default_factory=list)
    scale: float | None = None
    node_mean: list | None = None
    node_std: list | None = None

    def __post_init__(self):
        # Tensors once, not from the JSON-friendly lists on every call (this runs on every env step and batch).
        self._standardization = None
        if self.node_mean is not None:
            self._standardization = tuple(
                torch.as_tensor(values, dtype=torch.float32) for values in (self.node_mean, self.node_std)
            )

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        for key in (OBS_NODE_FEATURES, OBS_NODE_POSITIONS):
            value = observation.get(key)
            if isinstance(value, torch.Tensor) and value.ndim == 2:
                observation[key] = value.unsqueeze(0)
        if OBS_NODE_POSITIONS not in observation:
            return observation
        if self.scale is None:
            raise ValueError(
                f"no scale for {OBS_NODE_POSITIONS}: build the processors with the dataset statistics "
                "(make_pre_post_processors(..., dataset_stats=dataset.meta.stats))"
            )
        positions = torch.as_tensor(observation[OBS_NODE_POSITIONS])
        origin = positions[..., self.origin_nodes, :].mean(dim=-2, keepdim=True)
        processed = (positions - origin) / self.scale
        observation[OBS_NODE_POSITIONS] = processed
        if self._standardization is not None:
            mean, std = (t.to(processed) for t in self._standardization)
            observation[OBS_NODE_POSITIONS_STANDARDIZED] = (processed - mean) / std
        return observation

    def get_config(self) -> dict[str, Any]:
        return {
            "origin_nodes": list(self.origin_nodes),
            "scale": self.scale,
            "node_mean": self.node_mean,
            "node_std": self.node_std,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


# The (low, high) pairs of LeRobot's range normalisations: MIN_MAX, QUANTILES, QUANTILE10.
RANGE_STATS = (("min", "max"), ("q01", "q99"), ("q10", "q90"))


def floor_stats_range(stats: dict, min_range: float) -> dict:
    """Copy of one key's stats with each range (:data:`RANGE_STATS`: max - min, q99 - q01, q90 - q10) widened to
    at least ``min_range`` about its centre (and std floored at min_range / 2), so that near-constant entries are not
    blown up by whichever normalisation mode the config picks."""
    out = dict(stats)
    for low_key, high_key in RANGE_STATS:
        if low_key in stats and high_key in stats:
            low, high = np.asarray(stats[low_key], dtype=np.float64), np.asarray(stats[high_key], dtype=np.float64)
            centre, half = (low + high) / 2, np.maximum((high - low) / 2, min_range / 2)
            out[low_key], out[high_key] = (centre - half).astype(np.float32), (centre + half).astype(np.float32)
    if "std" in stats:
        out["std"] = np.maximum(np.asarray(stats["std"], dtype=np.float64), min_range / 2).astype(np.float32)
    return out


# The keys LeRobot's normaliser handles for the graph policies; node positions are handled geometrically instead.
NORMALIZED_KEYS = (OBS_NODE_FEATURES, ACTION)


def make_graph_pre_post_processors(
    config,
    dataset_stats: dict[str, dict[str, Any]] | None = None,
    dataset_meta=None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """A graph policy's pipelines: rename -> batch -> graph positions -> device -> normalise (node features,
    action); unnormalise (action) -> cpu.

    ``config`` is a :class:`~lerobot_graphdiff.policies.graph_config.GraphPolicyConfig`; without its topology it is
    read from ``dataset_meta``. Without ``dataset_stats`` the pipelines can be built (e.g. to load saved state) but
    normalisation and position scaling are missing; with stats, every normalised key must have them (no silent
    skipping).
    """
    if config.graph_topology is None:
        if dataset_meta is None:
            raise ValueError(
                f"{config.type} processors need config.graph_topology (build the policy first) or dataset_meta"
            )
        config.graph_topology = read_topology(dataset_meta.root)
    origin_nodes = base_node_indices(config.graph_topology)
    stats, scale, node_mean, node_std = None, None, None, None
    if dataset_stats is not None:
        missing = [k for k in (*NORMALIZED_KEYS, OBS_NODE_POSITIONS) if k not in dataset_stats]
        if missing:
            raise ValueError(f"the dataset statistics lack {missing}: {config.type} cannot normalise them")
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
