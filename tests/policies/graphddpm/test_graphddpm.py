"""GraphDDPM policy, config and processors on a real (small) Lift LeRobotDataset."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

from lerobot_graphdiff.graph.features import (
    ACTION,
    OBS_NODE_FEATURES,
    OBS_NODE_POSITIONS,
    OBS_NODE_POSITIONS_STANDARDIZED,
)
from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig
from lerobot_graphdiff.policies.graphddpm.modeling_graphddpm import GraphDDPMPolicy
from lerobot_graphdiff.policies.graphddpm.processor_graphddpm import make_graphddpm_pre_post_processors


def _processed(pre, raw):
    return pre({k: v.clone() for k, v in raw.items()})


def _chunk(policy, batch, seed=0):
    policy.reset()
    torch.manual_seed(seed)
    return policy.predict_action_chunk(batch)


TINY = {"n_action_steps": 4, "horizon": 8, "n_obs_steps": 2}


@pytest.fixture(scope="module")
def tiny(lift_random_dataset, make_tiny_policy, training_batch):
    policy, pre, post = make_tiny_policy(lift_random_dataset)
    raw = training_batch(lift_random_dataset, policy.config, [0, 1, 15, 29, 30, 50, 89])
    return policy, pre, post, raw


def test_factory_finds_the_plugin_policy(tiny):
    policy, pre, _, _ = tiny
    assert get_policy_class("graphddpm") is GraphDDPMPolicy and isinstance(policy, GraphDDPMPolicy)
    assert policy.config.graph_topology == get_task_spec("Lift").to_dict()
    assert any(type(s).__name__ == "GraphObservationProcessorStep" for s in pre.steps)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"n_action_steps": 20}, "n_action_steps"),
        ({"noise_scheduler_type": "PNDM"}, "noise_scheduler_type"),
        ({"beta_schedule": "cosine"}, "beta_schedule"),
        ({"prediction_type": "v_prediction"}, "prediction_type"),
        ({"num_inference_steps": 500}, "num_inference_steps"),
        ({"inpaint_last_action": True, "n_obs_steps": 1}, "inpaint_last_action"),
        ({"normalization_mapping": {"STATE": "MIN_MAX", "ACTION": "MEAN_STD"}}, "clip_sample"),
        ({"ema_decay": 1.0}, "ema_decay"),
        ({"hidden_dim": 33}, "hidden_dim"),
        ({"graph_topology": {"node_names": []}}, "graph_topology lacks"),
        ({"graph_topology": get_task_spec("TwoArmTransport").to_dict(), "max_node_ids": 10}, "max_node_ids"),
    ],
)
def test_config_validation_errors(overrides, message, tiny_settings):
    with pytest.raises(ValueError, match=message):
        GraphDDPMConfig(**{**tiny_settings, **overrides})


def test_mean_std_actions_build_without_clipping(tiny_settings):
    mapping = {"STATE": "MIN_MAX", "ACTION": "MEAN_STD"}
    assert not GraphDDPMConfig(**tiny_settings, normalization_mapping=mapping, clip_sample=False).clip_sample


def test_validate_features_names_the_missing_key(tiny_settings):
    config = GraphDDPMConfig(**tiny_settings, graph_topology=get_task_spec("Lift").to_dict())
    config.input_features = {OBS_NODE_FEATURES: PolicyFeature(FeatureType.STATE, (10, 7))}
    config.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (8,))}
    with pytest.raises(ValueError, match=OBS_NODE_POSITIONS):
        config.validate_features()
    config.input_features[OBS_NODE_POSITIONS] = PolicyFeature(FeatureType.STATE, (21, 3))
    with pytest.raises(ValueError, match=r"expected \(10, 3\)"):
        config.validate_features()
    config.input_features[OBS_NODE_POSITIONS] = PolicyFeature(FeatureType.STATE, (10, 3))
    config.validate_features()
    with pytest.raises(ValueError, match="graph_topology is empty"):
        GraphDDPMPolicy(GraphDDPMConfig(**tiny_settings))


def test_normalization_is_applied_to_every_normalised_key(tiny, lift_random_dataset):
    policy, pre, post, raw = tiny
    stats = lift_random_dataset.meta.stats
    out = _processed(pre, raw)
    # node features: min-max with the (floored) dataset stats; column 0 varies, so its range is the data's
    low, high = torch.as_tensor(stats[OBS_NODE_FEATURES]["min"]), torch.as_tensor(stats[OBS_NODE_FEATURES]["max"])
    expected = 2 * (raw[OBS_NODE_FEATURES][..., 0] - low[0]) / (high[0] - low[0]) - 1
    torch.testing.assert_close(out[OBS_NODE_FEATURES][..., 0], expected.float(), rtol=1e-5, atol=1e-5)
    a_low, a_high = torch.as_tensor(stats[ACTION]["min"]), torch.as_tensor(stats[ACTION]["max"])
    expected_action = 2 * (raw[ACTION] - a_low) / (a_high - a_low) - 1
    torch.testing.assert_close(out[ACTION], expected_action.float(), rtol=1e-5, atol=1e-5)
    assert out[ACTION].abs().max() <= 1.0 + 1e-5 and out[OBS_NODE_FEATURES].abs().max() <= 1.0 + 1e-5
    # positions: base node at the origin, one isotropic scale (ratios of distances preserved)
    pos, raw_pos = out[OBS_NODE_POSITIONS], raw[OBS_NODE_POSITIONS]
    assert pos[..., 0, :].abs().max() < 1e-6
    raw_rel = raw_pos - raw_pos[..., :1, :]
    ratio = pos.norm(dim=-1)[..., 1:] / raw_rel.norm(dim=-1)[..., 1:]
    torch.testing.assert_close(ratio, torch.full_like(ratio, float(ratio.flatten()[0])), rtol=1e-4, atol=1e-6)
    assert 0.2 < pos.norm(dim=-1).mean() < 5.0
    # every key the policy normalises was changed, and unnormalising inverts the action normalisation
    for key in (OBS_NODE_FEATURES, OBS_NODE_POSITIONS, ACTION):
        assert not torch.allclose(out[key], raw[key]), key
    torch.testing.assert_close(post(out[ACTION]), raw[ACTION], rtol=1e-5, atol=1e-5)


def test_processors_refuse_stats_without_a_normalised_key(tiny, lift_random_dataset):
    stats = {k: v for k, v in lift_random_dataset.meta.stats.items() if k != OBS_NODE_FEATURES}
    with pytest.raises(ValueError, match=OBS_NODE_FEATURES):
        make_graphddpm_pre_post_processors(tiny[0].config, dataset_stats=stats)


def test_forward_loss_ignores_padded_steps_and_object_nodes(tiny):
    """The loss gradient w.r.t. the noise prediction is zero exactly on padded steps and object nodes."""
    policy, pre, _, raw = tiny
    batch = _processed(pre, raw)
    assert batch["action_is_pad"].any(), "the batch should contain padded steps (windows at episode ends)"
    captured = {}

    def keep_output(module, inputs, output):
        output.retain_grad()
        captured["prediction"] = output

    handle = policy.model.noise_predictor.register_forward_hook(keep_output)
    policy.train()
    try:
        torch.manual_seed(0)
        loss, _ = policy.forward(batch)
        loss.backward()
    finally:
        handle.remove()
        policy.eval()
    assert torch.isfinite(loss) and loss > 0
    assert all(torch.isfinite(p.grad).all() for p in policy.model.parameters() if p.grad is not None)
    policy.zero_grad()
    grad = captured["prediction"].grad  # (B, N, H)
    is_pad = batch["action_is_pad"]
    assert (grad[:, -1] == 0).all(), "the cube node carries no action"
    assert (grad[:, :-1].permute(0, 2, 1)[is_pad] == 0).all()
    assert (grad[:, :-1].permute(0, 2, 1)[~is_pad] != 0).all()
    torch.manual_seed(0)
    per_sample, _ = policy.forward(batch, reduction="none")
    assert per_sample.shape == (len(raw[ACTION]),)


def _finger_nodes(policy) -> list[int]:
    """Indices of the nodes that carry the gripper entry (the two fingers)."""
    topology = policy.config.graph_topology
    gripper = max(topology["action_index"])
    return [n for n, entry in enumerate(topology["action_index"]) if entry == gripper]


def test_fingers_share_one_noisy_gripper_entry_and_it_weighs_once(tiny):
    """The two finger nodes carry one gripper command: the chain gives them the same noisy value in training and
    sampling (one random variable), and the loss counts the entry once, like any arm joint."""
    policy, pre, _, raw = tiny
    batch = _processed(pre, raw)
    fingers = _finger_nodes(policy)
    assert len(fingers) == 2
    inputs = []
    handle = policy.model.noise_predictor.register_forward_hook(lambda m, args, out: inputs.append(args[0]))
    ema_handle = policy.ema_model.noise_predictor.register_forward_hook(lambda m, args, out: inputs.append(args[0]))
    try:
        policy.train()
        torch.manual_seed(0)
        loss, _ = policy.forward(batch)
        policy.eval()
        _chunk(policy, batch)
    finally:
        handle.remove()
        ema_handle.remove()
    assert len(inputs) == 1 + policy.num_inference_steps
    for noisy in inputs:  # (B, N, H)
        torch.testing.assert_close(noisy[:, fingers[0]], noisy[:, fingers[1]], rtol=0, atol=0)
    # Weight of each entry in the loss: d loss / d (squared error of entry a) is equal for every entry.
    policy.train()
    captured = {}

    def keep_output(module, args, output):
        output.retain_grad()
        captured["prediction"] = output

    handle = policy.model.noise_predictor.register_forward_hook(keep_output)
    try:
        unpadded = {**batch, "action_is_pad": torch.zeros_like(batch["action_is_pad"])}
        torch.manual_seed(0)
        policy.forward(unpadded)[0].backward()
    finally:
        handle.remove()
        policy.zero_grad()
        policy.eval()
    grad = captured["prediction"].grad.abs().sum(dim=(0, 2))  # per node
    arm = grad[: fingers[0]]
    assert (arm > 0).all()
    finger_total = grad[fingers].sum()
    assert 0.2 * arm.mean() < finger_total < 5 * arm.mean(), (grad, "the gripper entry weighs like one joint")
    # each finger gets half of the entry's gradient (the prediction is their mean)
    torch.testing.assert_close(grad[fingers[0]], grad[fingers[1]], rtol=0.5, atol=0)


def test_deterministic_with_fixed_seed(tiny):
    policy, pre, _, raw = tiny
    batch = _processed(pre, raw)
    a, b, c = _chunk(policy, batch, 0), _chunk(policy, batch, 0), _chunk(policy, batch, 1)
    assert a.shape == (len(raw[ACTION]), TINY["n_action_steps"], 8)
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_actions_invariant_to_scene_translation(tiny):
    policy, pre, _, raw = tiny
    batch = _processed(pre, raw)
    moved_raw = {k: v.clone() for k, v in raw.items()}
    moved_raw[OBS_NODE_POSITIONS] += torch.tensor([0.7, -1.3, 0.4])
    moved = _processed(pre, moved_raw)
    torch.testing.assert_close(_chunk(policy, moved), _chunk(policy, batch), rtol=1e-4, atol=1e-4)
    # control: the actions do depend on the geometry (invariance is not blindness)
    stretched = dict(batch)
    stretched[OBS_NODE_POSITIONS] = batch[OBS_NODE_POSITIONS] * 2.0
    assert (_chunk(policy, stretched) - _chunk(policy, batch)).abs().max() > 1e-3


def test_save_pretrained_round_trip_is_bit_identical(tiny, tmp_path):
    policy, pre, post, raw = tiny
    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["type"] == "graphddpm" and saved["graph_topology"] == policy.config.graph_topology
    loaded = GraphDDPMPolicy.from_pretrained(tmp_path)  # no dataset: the checkpoint is self-contained
    pre2, post2 = make_pre_post_processors(loaded.config, pretrained_path=str(tmp_path))
    a = post(_chunk(policy, _processed(pre, raw)))
    b = post2(_chunk(loaded, _processed(pre2, raw)))
    assert torch.equal(a, b)


def test_select_action_executes_chunks_and_inpaints_consistently(lift_random_dataset, make_tiny_policy, training_batch):
    policy, pre, _ = make_tiny_policy(lift_random_dataset, inpaint_last_action=True)
    policy.eval()
    raw = training_batch(lift_random_dataset, policy.config, [0, 10])
    # training: window of frame 0 has its past step padded (nothing known), frame 10's past step is known
    known_train = policy.known_steps(raw["action_is_pad"])
    assert known_train[:, 0].tolist() == [False, True] and not known_train[:, 1:].any()
    frame = {k: v[:1, -1] for k, v in raw.items() if k in (OBS_NODE_FEATURES, OBS_NODE_POSITIONS)}
    policy.reset()
    assert policy._executed_window(torch.zeros(1, 2, 10, 7)) == (None, None), "first chunk: nothing executed yet"
    torch.manual_seed(0)
    actions = [policy.select_action(_processed(pre, frame)) for _ in range(TINY["n_action_steps"] + 1)]
    assert all(a.shape == (1, 8) for a in actions)
    # inference: the second chunk's window has its past step (index n_obs_steps - 2) fixed to the last action
    _, known = policy._executed_window(torch.zeros(1, 2, 10, 7))
    assert known[0].tolist() == known_train[1].tolist()
    obs = {k: torch.stack(list(policy._queues[k]), dim=1) for k in (OBS_NODE_FEATURES, OBS_NODE_POSITIONS)}
    values, known = policy._executed_window(obs[OBS_NODE_FEATURES])
    window = policy.sample(obs, known_actions=values, known=known)
    torch.testing.assert_close(window[:, 0], actions[-1], rtol=1e-5, atol=1e-5)


def test_a_checkpoint_without_ema_weights_loads_its_weights_as_the_ema(tiny, tmp_path):
    """use_ema=False training, loaded with use_ema=True: eval mode samples the trained weights, not random ones."""
    policy, pre, _, raw = tiny
    plain = GraphDDPMPolicy(dataclasses.replace(policy.config, use_ema=False))
    plain.model.load_state_dict(policy.model.state_dict())
    plain.save_pretrained(tmp_path)
    plain.eval()
    loaded = GraphDDPMPolicy.from_pretrained(tmp_path, config=dataclasses.replace(plain.config, use_ema=True))
    assert loaded.ema_model is not None and not loaded.training
    batch = _processed(pre, raw)
    torch.testing.assert_close(_chunk(loaded, batch), _chunk(plain, batch))


def test_predict_action_chunk_inpaints_a_window_without_its_padding_mask(
    lift_random_dataset, make_tiny_policy, training_batch
):
    """An ``action`` window without ``action_is_pad`` counts as unpadded: its past step is clamped."""
    policy, pre, _ = make_tiny_policy(lift_random_dataset, inpaint_last_action=True)
    policy.eval()
    batch = _processed(pre, training_batch(lift_random_dataset, policy.config, [10, 20]))
    assert not batch["action_is_pad"][:, 0].any()
    with_mask = _chunk(policy, batch)
    without_mask = _chunk(policy, {k: v for k, v in batch.items() if k != "action_is_pad"})
    torch.testing.assert_close(without_mask, with_mask)
    assert not torch.allclose(_chunk(policy, {k: v for k, v in batch.items() if k != ACTION}), with_mask)


def test_standardized_positions_are_encoder_inputs(lift_random_dataset, make_tiny_policy, training_batch, tmp_path):
    with pytest.raises(ValueError, match="per-node"):  # this fixture's stats are LeRobot's pooled ones
        make_tiny_policy(lift_random_dataset, standardized_positions=True)
    policy, _, _ = make_tiny_policy(lift_random_dataset)  # the network only; processors from per-node stats:
    policy = GraphDDPMPolicy(dataclasses.replace(policy.config, standardized_positions=True)).eval()
    positions = torch.stack(list(lift_random_dataset.hf_dataset.with_format("torch")[OBS_NODE_POSITIONS]))
    stats = dict(lift_random_dataset.meta.stats)
    stats[OBS_NODE_POSITIONS] = {"mean": positions.mean(0).numpy(), "std": positions.std(0).numpy()}
    pre, post = make_pre_post_processors(policy.config, dataset_stats=stats)
    raw = training_batch(lift_random_dataset, policy.config, [0, 15, 29, 50])
    batch = _processed(pre, raw)
    standardized = batch[OBS_NODE_POSITIONS_STANDARDIZED]
    assert standardized.shape == batch[OBS_NODE_POSITIONS].shape
    robot = torch.as_tensor(policy.config.graph_topology["action_index"]) >= 0
    assert 0.05 < standardized[:, :, robot].abs().mean() < 3.0  # per-node scale: order one, not ~0.06 units
    # the network reads them: moving only the standardised cube changes the actions
    nudged = dict(batch)
    nudged[OBS_NODE_POSITIONS_STANDARDIZED] = standardized.clone()
    nudged[OBS_NODE_POSITIONS_STANDARDIZED][..., -1, 0] += 1.0
    assert (_chunk(policy, nudged) - _chunk(policy, batch)).abs().max() > 1e-4
    with pytest.raises(KeyError, match="preprocessor"):
        _chunk(policy, {k: v for k, v in batch.items() if k != OBS_NODE_POSITIONS_STANDARDIZED})
    # online: the queues carry them; a saved checkpoint's preprocessor makes the same inputs again
    frame = {k: v[:1, -1] for k, v in raw.items() if k in (OBS_NODE_FEATURES, OBS_NODE_POSITIONS)}
    policy.reset()
    torch.manual_seed(0)
    online = policy.select_action(_processed(pre, frame))
    assert len(policy._queues[OBS_NODE_POSITIONS_STANDARDIZED]) == policy.config.n_obs_steps
    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    loaded = GraphDDPMPolicy.from_pretrained(tmp_path).eval()
    pre2, _ = make_pre_post_processors(loaded.config, pretrained_path=str(tmp_path))
    torch.testing.assert_close(_processed(pre2, raw)[OBS_NODE_POSITIONS_STANDARDIZED], standardized)
    loaded.reset()
    torch.manual_seed(0)
    assert torch.equal(loaded.select_action(_processed(pre2, frame)), online)


def test_ema_tracks_the_trained_weights(lift_random_dataset, make_tiny_policy):
    policy, _, _ = make_tiny_policy(lift_random_dataset)
    with torch.no_grad():
        for p in policy.model.parameters():
            p.add_(1.0)
    before = [e.clone() for e in policy.ema_model.parameters()]
    policy.update()
    assert int(policy.ema_steps) == 1
    for b, e, p in zip(before, policy.ema_model.parameters(), policy.model.parameters(), strict=True):
        assert (e - b).abs().max() > 0 and ((e - p).abs() <= (b - p).abs() + 1e-6).all()
    assert all(not p.requires_grad for p in policy.ema_model.parameters())
    assert {id(p) for p in policy.get_optim_params()}.isdisjoint({id(p) for p in policy.ema_model.parameters()})


def test_a_validation_loss_scores_the_ema_weights(
    lift_random_dataset, make_tiny_policy, training_batch, check_validation_loss_uses_ema
):
    policy, pre, _ = make_tiny_policy(lift_random_dataset)
    batch = _processed(pre, training_batch(lift_random_dataset, policy.config, [0, 15, 30]))
    check_validation_loss_uses_ema(policy, batch)


def test_transport_graph_and_action_write_back(tiny_settings):
    """21-node two-robot graph: per-node trajectories map to the 16-dim action, fingers averaged."""
    spec = get_task_spec("TwoArmTransport")
    n = spec.num_nodes
    config = GraphDDPMConfig(**tiny_settings, graph_topology=spec.to_dict())
    config.input_features = {
        OBS_NODE_FEATURES: PolicyFeature(FeatureType.STATE, (n, 7)),
        OBS_NODE_POSITIONS: PolicyFeature(FeatureType.STATE, (n, 3)),
    }
    config.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (spec.action_dim,))}
    policy = GraphDDPMPolicy(config).eval()
    net = policy.model
    actions = torch.randn(3, config.horizon, spec.action_dim)
    nodes = net.topology.actions_to_nodes(actions)
    assert nodes.shape == (3, n, config.horizon) and (nodes[:, 18:] == 0).all()  # 3 object nodes
    torch.testing.assert_close(net.topology.nodes_to_actions(nodes), actions)
    nodes[:, 7] += 1.0  # robot0 finger1 only: the gripper entry moves by the fingers' mean
    torch.testing.assert_close(net.topology.nodes_to_actions(nodes)[..., 7], actions[..., 7] + 0.5)
    obs = {OBS_NODE_FEATURES: torch.randn(2, 2, n, 7), OBS_NODE_POSITIONS: torch.randn(2, 2, n, 3)}
    torch.manual_seed(0)
    chunk = policy.predict_action_chunk(obs)
    assert chunk.shape == (2, config.n_action_steps, spec.action_dim) and torch.isfinite(chunk).all()
    batch = {**obs, ACTION: actions[:2], "action_is_pad": torch.zeros(2, config.horizon, dtype=torch.bool)}
    policy.train()
    loss, _ = policy.forward(batch)
    assert torch.isfinite(loss)
