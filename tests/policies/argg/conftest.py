"""Fixtures for ARGG tests: tiny policies built as lerobot-train builds them."""

from __future__ import annotations

import pytest

from lerobot_graphdiff.policies.argg.configuration_argg import ARGGConfig

TINY = dict(
    hidden_dim=32,
    encoder_layers=1,
    generator_layers=2,
    node_id_embed_dim=8,
    edge_type_embed_dim=8,
    head_hidden_dim=32,
    head_layers=2,
    horizon=8,
    n_action_steps=4,
    n_obs_steps=2,
    num_train_timesteps=20,
    num_inference_steps=4,
    device="cpu",
    push_to_hub=False,
)


@pytest.fixture(scope="session")
def tiny_argg_settings() -> dict:
    """ARGGConfig overrides for a fast tiny model."""
    return dict(TINY)


@pytest.fixture(scope="session")
def make_tiny_argg(build_policy):
    """factory(dataset, **overrides) -> (policy, preprocessor, postprocessor) of a tiny ARGG."""
    return lambda dataset, **overrides: build_policy(ARGGConfig(**{**TINY, **overrides}), dataset)
