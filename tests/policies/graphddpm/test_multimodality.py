"""Thesis Fig. 4.5: trained from scratch on one observation with two action modes, GraphDDPM samples both
modes and does not collapse onto their average (what an MSE regressor would predict)."""

from __future__ import annotations

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_graphdiff.graph.features import ACTION, OBS_NODE_FEATURES, OBS_NODE_POSITIONS
from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig
from lerobot_graphdiff.policies.graphddpm.modeling_graphddpm import GraphDDPMPolicy

MODE = 0.6  # normalised joint velocity of mode "+" (mode "-" is its negative)


@pytest.fixture
def one_thread():
    """Tiny matmuls gain nothing from a second thread, and lose a lot when the cores are shared."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.mark.parametrize("edge_directions", [False, True])
def test_two_action_modes_are_both_sampled(one_thread, edge_directions):
    torch.manual_seed(0)
    spec = get_task_spec("Lift")
    n, horizon = spec.num_nodes, 8
    config = GraphDDPMConfig(
        n_obs_steps=1,
        horizon=horizon,
        n_action_steps=horizon,
        hidden_dim=64,
        encoder_layers=1,
        denoiser_layers=2,
        num_train_timesteps=50,
        ema_decay=0.99,
        device="cpu",
        push_to_hub=False,
        graph_topology=spec.to_dict(),
        optimizer_lr=1e-3,
        edge_directions=edge_directions,
    )
    config.input_features = {
        OBS_NODE_FEATURES: PolicyFeature(FeatureType.STATE, (n, 7)),
        OBS_NODE_POSITIONS: PolicyFeature(FeatureType.STATE, (n, 3)),
    }
    config.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (spec.action_dim,))}
    policy = GraphDDPMPolicy(config)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=config.optimizer_lr)

    batch_size = 64
    observation = {
        OBS_NODE_FEATURES: torch.randn(1, 1, n, 7).expand(batch_size, -1, -1, -1),
        OBS_NODE_POSITIONS: torch.randn(1, 1, n, 3).expand(batch_size, -1, -1, -1),
    }
    policy.train()
    for _ in range(1500):  # direction-aware messages need ~1000 steps more than distances on this toy
        sign = torch.randint(0, 2, (batch_size, 1, 1)) * 2.0 - 1.0
        actions = (sign * MODE).expand(batch_size, horizon, spec.action_dim)
        batch = {**observation, ACTION: actions, "action_is_pad": torch.zeros(batch_size, horizon, dtype=torch.bool)}
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        policy.update()
    policy.eval()

    samples = policy.predict_action_chunk({k: v[:1].expand(200, -1, -1, -1) for k, v in observation.items()})
    per_sample = samples[..., :7].mean(dim=(1, 2))  # mean arm-joint velocity of each sampled chunk
    near_plus = ((per_sample - MODE).abs() < 0.2).float().mean()
    near_minus = ((per_sample + MODE).abs() < 0.2).float().mean()
    report = f"near +: {near_plus:.2f}, near -: {near_minus:.2f}, per-sample means {per_sample.tolist()}"
    assert near_plus > 0.25 and near_minus > 0.25, report
    assert near_plus + near_minus > 0.6, "most samples must lie on a mode: " + report
    assert (per_sample.abs() < 0.2).float().mean() < 0.2, "samples collapsed onto the average of the modes: " + report
    # every joint of a sample follows the same mode (the global context in the noise predictor)
    joint_means = samples[..., :7].mean(dim=1)
    assert ((joint_means > 0).all(1) | (joint_means < 0).all(1)).float().mean() > 0.9
