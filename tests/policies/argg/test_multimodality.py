"""The two-mode toy (thesis Fig. 4.5) for ARGG: the diffusion head samples both modes, with the gripper and every
joint following the mode of the joints generated before them; the deterministic head (the thesis' ARGG, an MSE
regressor) collapses onto the modes' average."""

from __future__ import annotations

import torch

from lerobot_graphdiff.policies.argg.configuration_argg import ARGGConfig
from lerobot_graphdiff.policies.argg.modeling_argg import ARGGPolicy


def _trained(toy, head: str, steps: int) -> ARGGPolicy:
    torch.manual_seed(0)
    config = ARGGConfig(
        head=head,
        n_obs_steps=1,
        horizon=toy.horizon,
        n_action_steps=toy.horizon,
        hidden_dim=64,
        encoder_layers=1,
        generator_layers=2,
        head_hidden_dim=64,
        head_layers=2,
        num_train_timesteps=50,
        num_inference_steps=10,
        ema_decay=0.99,
        device="cpu",
        push_to_hub=False,
    )
    policy = ARGGPolicy(toy.configure(config))
    toy.train(policy, steps=steps, lr=1e-3)
    return policy


def test_diffusion_head_samples_both_modes_coherently(two_mode_toy):
    toy = two_mode_toy
    samples = toy.sample(_trained(toy, "diffusion", steps=400))
    first_joint = samples[..., 0].mean(1)
    near_plus, near_minus, near_zero = toy.fractions(first_joint)
    report = f"joint 1: near + {near_plus:.2f}, near - {near_minus:.2f}, near 0 {near_zero:.2f}"
    assert near_plus > 0.25 and near_minus > 0.25 and near_zero < 0.2, report
    # the later nodes (and the gripper, generated last) follow the first joint's mode
    entry_means = samples.mean(dim=1)  # (samples, A)
    agree = (torch.sign(entry_means) == torch.sign(entry_means[:, :1])).all(1).float().mean()
    assert agree > 0.8, f"only {agree:.2f} of the samples have every entry on the first joint's mode"
    gripper_plus, gripper_minus, gripper_zero = toy.fractions(entry_means[:, 7])
    assert gripper_plus + gripper_minus > 0.8 and gripper_zero < 0.1, (gripper_plus, gripper_minus, gripper_zero)


def test_deterministic_head_collapses_onto_the_average(two_mode_toy):
    """What the thesis reports for its ARGG (multimodality metrics trivially zero): one trajectory, the mean."""
    toy = two_mode_toy
    samples = toy.sample(_trained(toy, "deterministic", steps=250))  # at 100 steps still 0.22 from the mean
    per_sample = samples.mean(dim=1)  # (samples, A)
    assert torch.allclose(per_sample, per_sample[:1].expand_as(per_sample))  # no sample differs from another
    assert per_sample.abs().max() < 0.2, per_sample[0]
