"""Fixtures for GraphDDPM tests: tiny policies built as lerobot-train builds them."""

from __future__ import annotations

import pytest

from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig

TINY = dict(
    hidden_dim=32,
    encoder_layers=2,
    denoiser_layers=2,
    node_id_embed_dim=8,
    edge_type_embed_dim=8,
    horizon=8,
    n_action_steps=4,
    n_obs_steps=2,
    num_train_timesteps=20,
    device="cpu",
    push_to_hub=False,
)


@pytest.fixture(scope="session")
def tiny_settings() -> dict:
    """GraphDDPMConfig overrides for a fast tiny model."""
    return dict(TINY)


@pytest.fixture(scope="session")
def make_tiny_policy(build_policy):
    """factory(dataset, **overrides) -> (policy, preprocessor, postprocessor) of a tiny GraphDDPM."""
    return lambda dataset, **overrides: build_policy(GraphDDPMConfig(**{**TINY, **overrides}), dataset)
