"""Thesis Fig. 4.5: trained from scratch on one observation with two action modes, GraphDDPM samples both
modes and does not collapse onto their average (what an MSE regressor would predict)."""

from __future__ import annotations

import pytest
import torch

from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig
from lerobot_graphdiff.policies.graphddpm.modeling_graphddpm import GraphDDPMPolicy


@pytest.mark.parametrize("edge_directions", [False, True])
def test_two_action_modes_are_both_sampled(two_mode_toy, edge_directions):
    torch.manual_seed(0)
    toy = two_mode_toy
    config = GraphDDPMConfig(
        n_obs_steps=1,
        horizon=toy.horizon,
        n_action_steps=toy.horizon,
        hidden_dim=64,
        encoder_layers=1,
        denoiser_layers=2,
        num_train_timesteps=50,
        ema_decay=0.99,
        device="cpu",
        push_to_hub=False,
        optimizer_lr=1e-3,
        edge_directions=edge_directions,
    )
    policy = GraphDDPMPolicy(toy.configure(config))
    # direction-aware messages need ~1000 steps more (at 1000: 17 % of the samples between the modes)
    toy.train(policy, steps=1500 if edge_directions else 500, lr=config.optimizer_lr)
    samples = toy.sample(policy)
    per_sample = samples[..., :7].mean(dim=(1, 2))  # mean arm-joint velocity of each sampled chunk
    near_plus, near_minus, near_zero = toy.fractions(per_sample)
    report = f"near +: {near_plus:.2f}, near -: {near_minus:.2f}, per-sample means {per_sample.tolist()}"
    assert near_plus > 0.25 and near_minus > 0.25, report
    assert near_plus + near_minus > 0.6, "most samples must lie on a mode: " + report
    assert near_zero < 0.2, "samples collapsed onto the average of the modes: " + report
    # every joint of a sample follows the same mode (the global context in the noise predictor)
    joint_means = samples[..., :7].mean(dim=1)
    assert ((joint_means > 0).all(1) | (joint_means < 0).all(1)).float().mean() > 0.9
    # the gripper (one entry, carried by both fingers) lies on a mode too, the arm's: never half-closed
    gripper = samples[..., 7].mean(dim=1)
    assert toy.fractions(gripper)[2] < 0.1, f"half-closed gripper commands: {gripper.tolist()}"
    assert ((gripper > 0) == (per_sample > 0)).float().mean() > 0.9, "the gripper follows the arm's mode"
