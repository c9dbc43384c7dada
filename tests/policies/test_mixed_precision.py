"""Under ``--policy.use_amp=true`` (bfloat16 autocast) only the networks run in bfloat16: the reverse chains'
samples, noise and scheduler steps stay float32, for GraphDDPM and ARGG's diffusion head."""

from __future__ import annotations

import copy

import pytest
import torch

from lerobot_graphdiff.policies.argg.configuration_argg import ARGGConfig
from lerobot_graphdiff.policies.graph_policy import weighted_mse
from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig

TINY = dict(hidden_dim=32, encoder_layers=1, horizon=8, n_action_steps=4, n_obs_steps=2, num_train_timesteps=10,
            num_inference_steps=4, standardized_positions=False, device="cpu", push_to_hub=False)  # fmt: skip


@pytest.mark.parametrize(
    "config",
    [GraphDDPMConfig(**TINY, denoiser_layers=1), ARGGConfig(**TINY, head="diffusion")],
    ids=["graphddpm", "argg-diffusion"],
)
def test_the_reverse_chain_stays_float32_under_bfloat16_autocast(
    config, lift_random_dataset, build_policy, training_batch, monkeypatch
):
    policy, pre, _ = build_policy(copy.deepcopy(config), lift_random_dataset)
    policy.eval()
    batch = pre(training_batch(lift_random_dataset, policy.config, [0, 13]))
    scheduler = policy.noise_scheduler
    seen: list[tuple[torch.dtype, torch.dtype]] = []
    step = scheduler.step

    def recording_step(model_output, timestep, sample, *args, **kwargs):
        seen.append((model_output.dtype, sample.dtype))
        return step(model_output, timestep, sample, *args, **kwargs)

    monkeypatch.setattr(scheduler, "step", recording_step)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert torch.nn.functional.linear(torch.ones(2, 2), torch.ones(2, 2)).dtype == torch.bfloat16  # control
        actions = policy.predict_action_chunk(batch)
    assert seen and all(dtypes == (torch.float32, torch.float32) for dtypes in seen), seen
    assert actions.dtype == torch.float32


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_the_loss_of_a_large_half_precision_batch_is_finite_and_exact(dtype):
    """What autocast hands the loss on a GPU: half-precision predictions and weights, more entries than float16
    can count (65504)."""
    prediction = torch.full((1024, 9, 16), 0.5, dtype=dtype)
    target = torch.zeros(1024, 9, 16)
    weight = torch.ones(1024, 9, 16, dtype=dtype)
    weight[:, :, -1] = 0
    assert weight.sum().isinf() or dtype == torch.bfloat16  # the overflow the loss must not inherit
    assert weighted_mse(prediction, target, weight).item() == pytest.approx(0.25)
    assert weighted_mse(prediction, target, weight, reduction="none").tolist() == pytest.approx([0.25] * 1024)
