"""A graph padded with masked nodes (the path multi-task training takes) gives the policies' actions and losses
of the unpadded graph, for both policies, on real Lift windows."""

from __future__ import annotations

import copy

import pytest
import torch
from lerobot.configs import PolicyFeature

from lerobot_graphdiff.graph.features import (
    OBS_NODE_FEATURES,
    OBS_NODE_POSITIONS,
    OBS_NODE_POSITIONS_STANDARDIZED,
    pad_topology,
)
from lerobot_graphdiff.policies.argg.configuration_argg import ARGGConfig
from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig

NODE_KEYS = (OBS_NODE_FEATURES, OBS_NODE_POSITIONS, OBS_NODE_POSITIONS_STANDARDIZED)
PADDED_NODES = 12
TINY = dict(hidden_dim=32, encoder_layers=2, horizon=8, n_action_steps=4, n_obs_steps=2, num_train_timesteps=10,
            num_inference_steps=4, standardized_positions=False, device="cpu", push_to_hub=False)  # fmt: skip


def _padded_policy(policy):
    config = copy.deepcopy(policy.config)
    config.graph_topology = pad_topology(config.graph_topology, PADDED_NODES)
    config.input_features = {
        key: PolicyFeature(feature.type, (PADDED_NODES, *feature.shape[1:]))
        for key, feature in config.input_features.items()
    }
    padded = type(policy)(config)
    padded.load_state_dict(policy.state_dict())
    return padded.eval()


def _pad(batch: dict) -> dict:
    out = dict(batch)
    for key in NODE_KEYS:
        if key in batch:
            value = batch[key]  # (B, T, N, D)
            zeros = value.new_zeros(*value.shape[:2], PADDED_NODES - value.shape[2], value.shape[3])
            out[key] = torch.cat([value, zeros], dim=2)
    return out


@pytest.mark.parametrize(
    "config",
    [GraphDDPMConfig(**TINY, denoiser_layers=2), ARGGConfig(**TINY), ARGGConfig(**TINY, head="diffusion")],
    ids=["graphddpm", "argg", "argg-diffusion"],
)
def test_padded_graph_gives_the_unpadded_actions_and_loss(config, lift_random_dataset, build_policy, training_batch):
    policy, pre, _ = build_policy(copy.deepcopy(config), lift_random_dataset)
    policy.eval()
    batch = pre(training_batch(lift_random_dataset, policy.config, [0, 13, 29, 45]))
    padded_policy, padded_batch = _padded_policy(policy), _pad(batch)
    assert padded_batch[OBS_NODE_FEATURES].shape[2] == PADDED_NODES

    torch.manual_seed(0)
    actions = policy.predict_action_chunk(batch)
    torch.manual_seed(0)
    padded_actions = padded_policy.predict_action_chunk(padded_batch)
    torch.testing.assert_close(padded_actions, actions, rtol=1e-4, atol=1e-5)

    policy.train(), padded_policy.train()
    torch.manual_seed(1)
    loss, _ = policy.forward(batch)
    torch.manual_seed(1)
    padded_loss, _ = padded_policy.forward(padded_batch)
    torch.testing.assert_close(padded_loss, loss, rtol=1e-4, atol=1e-6)
    # control: without the mask the padding nodes leak into the pooled graph embedding
    unmasked = copy.deepcopy(padded_policy.config)
    unmasked.graph_topology = {k: v for k, v in unmasked.graph_topology.items() if k != "node_mask"}
    leaky = type(policy)(unmasked)
    leaky.load_state_dict(policy.state_dict())
    leaky.eval()
    torch.manual_seed(0)
    assert not torch.allclose(leaky.predict_action_chunk(padded_batch), actions, rtol=1e-4, atol=1e-5)


def test_pad_topology_checks():
    from lerobot_graphdiff.graph.spec import get_task_spec

    topology = get_task_spec("Lift").to_dict()
    with pytest.raises(ValueError, match="cannot pad"):
        pad_topology(topology, 5)
    padded = pad_topology(topology, PADDED_NODES)
    assert padded["node_mask"] == [True] * 10 + [False] * 2 and padded["action_index"][-2:] == [-1, -1]
    broken = dict(padded, action_index=[*padded["action_index"][:-1], 0])
    with pytest.raises(ValueError, match="padding node"):
        GraphDDPMConfig(graph_topology=broken)
