"""Geometric treatment of node positions and stats flooring (shared graph processor steps)."""

import numpy as np
import pytest
import torch

from lerobot_graphdiff.graph.features import OBS_NODE_FEATURES, OBS_NODE_POSITIONS, OBS_NODE_POSITIONS_STANDARDIZED
from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.policies.graph_processors import (
    GraphObservationProcessorStep,
    base_node_indices,
    floor_stats_range,
    isotropic_position_scale,
    per_node_position_standardization,
)


def test_base_nodes_of_each_task():
    assert base_node_indices(get_task_spec("Lift").to_dict()) == [0]
    assert base_node_indices(get_task_spec("TwoArmTransport").to_dict()) == [0, 9]


def test_isotropic_scale_from_pooled_and_per_node_stats():
    pooled = {"mean": np.array([5.0, 1.0, 0.0]), "std": np.array([0.3, 0.4, 0.0])}
    assert isotropic_position_scale(pooled, [0]) == pytest.approx(0.5)  # translation does not matter
    per_node = {"mean": np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]]), "std": np.zeros((2, 3))}
    assert isotropic_position_scale(per_node, [0]) == pytest.approx(np.sqrt((0 + 25) / 2))
    with pytest.raises(ValueError, match="degenerate"):
        isotropic_position_scale({"mean": np.zeros(3), "std": np.zeros(3)}, [0])


def test_positions_lose_translation_and_keep_shape():
    step = GraphObservationProcessorStep(origin_nodes=[0, 9], scale=2.0)
    positions = torch.randn(4, 2, 21, 3)  # (B, T, N, 3), Transport
    shift = torch.tensor([1.0, -2.0, 3.0])
    out = step.observation({OBS_NODE_POSITIONS: positions.clone()})[OBS_NODE_POSITIONS]
    moved = step.observation({OBS_NODE_POSITIONS: positions + shift})[OBS_NODE_POSITIONS]
    torch.testing.assert_close(out, moved, rtol=1e-5, atol=1e-5)
    origin = positions[..., [0, 9], :].mean(dim=-2, keepdim=True)
    torch.testing.assert_close(out, (positions - origin) / 2.0)
    # an unbatched single frame gets a batch dimension, features included
    single = step.observation({OBS_NODE_POSITIONS: positions[0, 0], OBS_NODE_FEATURES: torch.zeros(21, 7)})
    assert single[OBS_NODE_POSITIONS].shape == (1, 21, 3) and single[OBS_NODE_FEATURES].shape == (1, 21, 7)
    with pytest.raises(ValueError, match="no scale"):
        GraphObservationProcessorStep(origin_nodes=[0]).observation({OBS_NODE_POSITIONS: positions})


def test_stats_floor_widens_only_near_constant_entries():
    stats = {"min": np.array([-1.0, 0.0]), "max": np.array([1.0, 1e-6]), "std": np.array([0.5, 1e-7])}
    out = floor_stats_range(stats, 0.1)
    np.testing.assert_allclose(out["min"], [-1.0, 0.5e-6 - 0.05], rtol=1e-6)
    np.testing.assert_allclose(out["max"], [1.0, 0.5e-6 + 0.05], rtol=1e-6)
    np.testing.assert_allclose(out["std"], [0.5, 0.05])


@pytest.mark.parametrize("low, high", [("q01", "q99"), ("q10", "q90")])
def test_stats_floor_widens_the_quantile_ranges_too(low, high):
    """QUANTILES / QUANTILE10 normalisation divides by these ranges, as MIN_MAX divides by max - min."""
    out = floor_stats_range({low: np.array([-1.0, 2.0]), high: np.array([1.0, 2.0])}, 0.1)
    np.testing.assert_allclose(out[low], [-1.0, 1.95], rtol=1e-6)
    np.testing.assert_allclose(out[high], [1.0, 2.05], rtol=1e-6)


def test_standardized_positions_use_each_nodes_own_statistics():
    stats = {
        "mean": np.array([[1.0, 1.0, 0.0], [1.5, 1.0, 0.2], [1.2, 0.8, 0.0]]),  # (N, 3): base, joint, cube
        "std": np.array([[0.0, 0.0, 0.0], [0.1, 0.2, 0.05], [0.03, 0.03, 0.001]]),
    }
    mean, std = per_node_position_standardization(stats, [0], scale=0.5, std_floor=0.01)
    np.testing.assert_allclose(mean, [[0, 0, 0], [1.0, 0, 0.4], [0.4, -0.4, 0]])
    np.testing.assert_allclose(std, [[0.02, 0.02, 0.02], [0.2, 0.4, 0.1], [0.06, 0.06, 0.02]])  # floored at 1 cm
    step = GraphObservationProcessorStep(origin_nodes=[0], scale=0.5, node_mean=mean, node_std=std)
    positions = torch.as_tensor(stats["mean"], dtype=torch.float32).expand(4, 2, 3, 3).clone()
    positions[0, 1, 2] += torch.tensor([0.03, -0.06, 0.0])  # cube one std forward, two to the right
    out = step.observation({OBS_NODE_POSITIONS: positions.clone()})
    standardized = out[OBS_NODE_POSITIONS_STANDARDIZED]
    expected = torch.zeros(4, 2, 3, 3)
    expected[0, 1, 2] = torch.tensor([1.0, -2.0, 0.0])
    torch.testing.assert_close(standardized, expected, rtol=1e-5, atol=1e-5)
    moved = step.observation({OBS_NODE_POSITIONS: positions + torch.tensor([3.0, -1.0, 2.0])})
    torch.testing.assert_close(moved[OBS_NODE_POSITIONS_STANDARDIZED], standardized, rtol=1e-4, atol=1e-4)
    # without per-node statistics there is nothing to standardise by
    with pytest.raises(ValueError, match="per-node"):
        per_node_position_standardization({"mean": np.zeros(3), "std": np.ones(3)}, [0], scale=1.0)
    assert OBS_NODE_POSITIONS_STANDARDIZED not in GraphObservationProcessorStep([0], 0.5).observation(
        {OBS_NODE_POSITIONS: positions.clone()}
    )
