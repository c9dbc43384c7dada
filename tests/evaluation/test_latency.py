"""The one chunk-latency measurement: what it times, how it summarises, and the zero observation it can use."""

from types import SimpleNamespace

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_graphdiff.evaluation import latency


class _ClockedPolicy:
    """A policy whose every chunk takes the next of ``durations`` seconds on a fake clock."""

    def __init__(self, clock: list[float], durations: list[float]):
        self.clock, self.durations = clock, list(durations)
        self.resets, self.observations = 0, []

    def reset(self):
        self.resets += 1

    def predict_action_chunk(self, batch):
        assert not torch.is_grad_enabled()
        self.observations.append(batch)
        self.clock[0] += self.durations.pop(0)


def test_chunk_latency_is_the_median_after_a_warm_up_call(monkeypatch):
    clock = [0.0]
    monkeypatch.setattr(latency.time, "perf_counter", lambda: clock[0])
    policy = _ClockedPolicy(clock, [9.0, 0.004, 0.001, 0.050, 0.003, 0.002])  # the warm-up call is the slow one
    observation = {"observation.state": torch.zeros(1, 2, 3)}
    assert latency.chunk_latency_ms(policy, observation, repeats=5) == pytest.approx(3.0)
    assert policy.resets == 6 and all(batch is observation for batch in policy.observations)


def test_zero_observation_has_the_inputs_shapes_and_goes_through_the_preprocessor():
    config = SimpleNamespace(
        n_obs_steps=2,
        input_features={
            "observation.state": PolicyFeature(FeatureType.STATE, (9,)),
            "observation.graph.node_positions": PolicyFeature(FeatureType.STATE, (12, 3)),
        },
    )
    raw = latency.zero_observation(config)
    assert {k: tuple(v.shape) for k, v in raw.items()} == {
        "observation.state": (1, 2, 9),
        "observation.graph.node_positions": (1, 2, 12, 3),
    }
    assert all(not v.any() for v in raw.values())
    shifted = latency.zero_observation(config, lambda batch: {k: v + 1 for k, v in batch.items()})
    assert all(bool((v == 1).all()) for v in shifted.values())
