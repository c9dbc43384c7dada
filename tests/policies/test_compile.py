"""``compile_model=true`` compiles the trained network's parts in place: the same losses and gradients as eager, the
same state-dict keys (checkpoints load either way), and the EMA weights that evaluation uses stay eager."""

from __future__ import annotations

import copy

import pytest
import torch
from torch._dynamo.utils import counters

from lerobot_graphdiff.policies.argg.configuration_argg import ARGGConfig
from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig

TINY = dict(hidden_dim=32, encoder_layers=1, horizon=8, n_action_steps=4, n_obs_steps=2, num_train_timesteps=10,
            num_inference_steps=4, standardized_positions=False, device="cpu", push_to_hub=False)  # fmt: skip


def _loss_and_grads(policy, batch):
    torch.manual_seed(0)
    loss, _ = policy.forward(batch)
    policy.model.zero_grad()
    loss.backward()
    return loss.detach(), {name: p.grad.clone() for name, p in policy.model.named_parameters() if p.grad is not None}


@pytest.mark.parametrize(
    "config",
    [GraphDDPMConfig(**TINY, denoiser_layers=1), ARGGConfig(**TINY, loss_steps=2)],
    ids=["graphddpm", "argg"],
)
def test_a_compiled_network_trains_as_the_eager_one(
    config, lift_random_dataset, build_policy, training_batch, tmp_path
):
    torch.manual_seed(0)
    eager, pre, _ = build_policy(copy.deepcopy(config), lift_random_dataset)
    compiled_config = copy.deepcopy(config)
    compiled_config.compile_model = True
    compiled, _, _ = build_policy(compiled_config, lift_random_dataset)
    assert compiled.state_dict().keys() == eager.state_dict().keys()
    compiled.load_state_dict(eager.state_dict())
    eager.train()
    compiled.train()
    batch = pre(training_batch(lift_random_dataset, eager.config, [0, 13, 40, 61]))

    counters.clear()
    compiled_loss, compiled_grads = _loss_and_grads(compiled, batch)
    assert counters["stats"]["unique_graphs"] > 0, "nothing was compiled"
    eager_loss, eager_grads = _loss_and_grads(eager, batch)

    torch.testing.assert_close(compiled_loss, eager_loss, rtol=1e-4, atol=1e-6)
    assert compiled_grads.keys() == eager_grads.keys()
    for name, grad in eager_grads.items():
        torch.testing.assert_close(compiled_grads[name], grad, rtol=1e-3, atol=1e-5, msg=name)
    assert all(part._compiled_call_impl is not None for part in compiled.model.children())
    assert all(part._compiled_call_impl is None for part in compiled.ema_model.modules())

    compiled.save_pretrained(tmp_path)  # a compiled run's checkpoint loads into an eager policy, weight for weight
    reloaded = type(eager).from_pretrained(tmp_path, config=eager.config)
    for key, value in compiled.state_dict().items():
        torch.testing.assert_close(reloaded.state_dict()[key], value, rtol=0, atol=0, msg=key)
