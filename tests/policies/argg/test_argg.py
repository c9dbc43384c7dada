"""ARGG policy, config and generation order on a real (small) Lift LeRobotDataset and the Transport graph."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

from lerobot_graphdiff.graph.features import ACTION, OBS_NODE_FEATURES, OBS_NODE_POSITIONS
from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.policies.argg.configuration_argg import ARGGConfig
from lerobot_graphdiff.policies.argg.modeling_argg import ARGGPolicy

HEADS = ("deterministic", "diffusion")


def _processed(pre, raw):
    return pre({k: v.clone() for k, v in raw.items()})


def _chunk(policy, batch, seed=0):
    torch.manual_seed(seed)
    return policy.predict_action_chunk(batch)


@pytest.fixture(scope="module", params=HEADS)
def tiny(request, lift_random_dataset, make_tiny_argg, training_batch):
    torch.manual_seed(0)
    policy, pre, post = make_tiny_argg(lift_random_dataset, head=request.param)
    raw = training_batch(lift_random_dataset, policy.config, [0, 1, 15, 29, 30, 50, 89])
    return policy, pre, post, raw


def _observation(batch):
    return {k: v for k, v in batch.items() if k.startswith("observation.graph")}


def test_factory_finds_the_plugin_policy(tiny):
    policy, pre, _, _ = tiny
    assert get_policy_class("argg") is ARGGPolicy and isinstance(policy, ARGGPolicy)
    assert policy.config.graph_topology == get_task_spec("Lift").to_dict()
    assert any(type(s).__name__ == "GraphObservationProcessorStep" for s in pre.steps)
    names = policy.config.graph_topology["node_names"]
    # the thesis order: base to end-effector, then the fingers; the cube is never generated
    assert [names[i] for i in policy.model.order.tolist()] == names[:9]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"head": "gmm"}, "head must be one of"),
        ({"generator_layers": 0}, "generator_layers"),
        ({"head": "diffusion", "head_hidden_dim": 33}, "head_hidden_dim must be even"),
        ({"node_order": ["robot0_joint1", "robot0_joint9"]}, "node_order names nodes the graph lacks"),
        ({"node_order": ["robot0_joint1", "robot0_joint2"]}, "every action-carrying node exactly once"),
        ({"node_order": [*get_task_spec("Lift").node_names[:8], "cube"]}, "every action-carrying node exactly once"),
        ({"n_action_steps": 20}, "n_action_steps"),
        ({"noise_scheduler_type": "PNDM"}, "noise_scheduler_type"),
        ({"loss_steps": 0}, "loss_steps"),
        ({"loss_steps": 10}, "loss_steps is 10, but this graph has 9 generation steps"),
    ],
)
def test_config_validation_errors(overrides, message, tiny_argg_settings):
    spec = get_task_spec("Lift")
    with pytest.raises(ValueError, match=message):
        ARGGConfig(**{**tiny_argg_settings, **overrides, "graph_topology": spec.to_dict()})


@pytest.mark.parametrize("head", ["deterministic", "diffusion"])
def test_odd_encoder_and_generator_widths_train_and_sample(head, lift_random_dataset, make_tiny_argg, training_batch):
    """Only the diffusion head's step embedding needs an even width: the encoder and generator take any."""
    policy, pre, _ = make_tiny_argg(lift_random_dataset, head=head, hidden_dim=31, generator_hidden_dim=17)
    batch = _processed(pre, training_batch(lift_random_dataset, policy.config, [0, 1, 15]))
    loss, _ = policy.train().forward(batch)
    loss.backward()
    chunk = _chunk(policy.eval(), _observation(batch))
    assert math.isfinite(loss.item()) and chunk.shape == (3, policy.config.n_action_steps, 8)


@pytest.mark.parametrize("head", ["deterministic", "diffusion"])
def test_a_validation_loss_scores_the_ema_weights(
    head, lift_random_dataset, make_tiny_argg, training_batch, check_validation_loss_uses_ema
):
    policy, pre, _ = make_tiny_argg(lift_random_dataset, head=head)
    batch = _processed(pre, training_batch(lift_random_dataset, policy.config, [0, 15, 30]))
    check_validation_loss_uses_ema(policy, batch)


def test_custom_node_order_is_followed(lift_random_dataset, make_tiny_argg):
    names = list(get_task_spec("Lift").node_names)
    order = names[:9][::-1]  # end-effector first
    policy, _, _ = make_tiny_argg(lift_random_dataset, node_order=order)
    assert [names[i] for i in policy.model.order.tolist()] == order


def test_loss_trains_and_weighs_each_action_entry_once(tiny):
    policy, pre, _, raw = tiny
    policy = copy.deepcopy(policy)
    batch = _processed(pre, raw)
    weights = policy.model.topology.node_weight
    torch.testing.assert_close(weights, torch.tensor([1.0] * 7 + [0.5, 0.5, 0.0]))
    policy.train()
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)
    torch.manual_seed(0)
    losses = []
    for _ in range(40):
        loss, _ = policy.forward(batch)
        losses.append(loss.item())
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    first, last = sum(losses[:5]) / 5, sum(losses[-5:]) / 5
    assert all(map(math.isfinite, losses)) and last < 0.8 * first, losses


def test_a_loss_of_some_steps_is_their_part_of_the_loss_of_every_step(
    lift_random_dataset, make_tiny_argg, training_batch
):
    """The loss of all K steps is the node-weighted mean of the one-step losses, and so is the loss of any subset
    of them: scoring ``loss_steps`` random steps estimates the same loss. The drawn steps differ between batches."""
    torch.manual_seed(0)
    policy, pre, _ = make_tiny_argg(lift_random_dataset, loss_steps=4)
    batch = _processed(pre, training_batch(lift_random_dataset, policy.config, [0, 15, 30, 50]))
    policy.eval()
    model = policy.model
    weights = model.topology.node_weight[model.order]

    def loss_of(steps):
        policy.scored_steps = lambda device: torch.tensor(steps)
        with torch.no_grad():
            return policy.forward(batch)[0]

    one_step = torch.stack([loss_of([k]) for k in range(model.num_steps)])
    torch.testing.assert_close(loss_of(list(range(model.num_steps))), (weights * one_step).sum() / weights.sum())
    subset = [1, 4, 8]
    torch.testing.assert_close(loss_of(subset), (weights * one_step)[subset].sum() / weights[subset].sum())
    assert one_step.std() > 0  # distinct per-step losses: scoring the wrong steps would show

    del policy.scored_steps
    draws = {tuple(policy.scored_steps(torch.device("cpu")).tolist()) for _ in range(20)}
    assert all(len(d) == 4 and list(d) == sorted(set(d)) for d in draws) and len(draws) > 1


def test_teacher_forcing_is_causal(tiny):
    """The readout of step k does not move when the ground truth of node k or any later node changes, and does
    move when an earlier node's changes."""
    policy, pre, _, raw = tiny
    batch = _processed(pre, raw)
    model = policy.model.eval()
    graph, encoding, film, clean = _readout_inputs(model, batch)
    steps = torch.arange(model.num_steps)
    with torch.no_grad():
        base = model.readouts(clean, None, steps, encoding, film, graph)
        for k in (0, 4, 8):
            changed = clean.clone()
            later = model.order[k:]
            changed[:, later] += torch.randn_like(changed[:, later])
            moved = model.readouts(changed, None, steps, encoding, film, graph)
            torch.testing.assert_close(moved[:, : k + 1], base[:, : k + 1], rtol=0, atol=0)
            if k:
                earlier = clean.clone()
                earlier[:, model.order[k - 1]] += 1.0
                assert (
                    model.readouts(earlier, None, steps, encoding, film, graph)[:, k] - base[:, k]
                ).abs().max() > 1e-4


def test_generation_fed_the_ground_truth_reproduces_teacher_forcing(
    lift_random_dataset, make_tiny_argg, training_batch
):
    (
        policy,
        pre,
        _,
    ) = make_tiny_argg(lift_random_dataset, head="deterministic")
    policy.eval()
    batch = _processed(pre, training_batch(lift_random_dataset, policy.config, [0, 15, 50]))
    forced = policy.teacher_forced(batch)  # (B, K, H)
    model = policy.model
    teacher = model.topology.actions_to_nodes(batch[ACTION])
    with torch.no_grad():
        generated = policy.sample(_observation(batch), teacher=teacher)
    nodes = model.order[:7]  # one node per arm entry; the fingers are averaged into the gripper entry
    torch.testing.assert_close(generated[..., :7].transpose(1, 2), forced[:, :7], rtol=1e-5, atol=1e-5)
    fingers = forced[:, 7:9].mean(1)
    torch.testing.assert_close(generated[..., 7], fingers, rtol=1e-5, atol=1e-5)
    assert nodes.tolist() == list(range(7))
    # without the teacher the later steps see the generated nodes: same first node, other later ones
    with torch.no_grad():
        free = policy.sample(_observation(batch))
    torch.testing.assert_close(free[..., 0], generated[..., 0])


def _count_generator_calls(policy, batch) -> int:
    calls = []
    handle = policy.inference_model.generator.register_forward_hook(lambda *args: calls.append(1))
    try:
        _chunk(policy, batch)
    finally:
        handle.remove()
    return len(calls)


def _readout_inputs(model, batch):
    """What ``model.readouts`` takes besides the steps: the graph, the observation encoding, its FiLM and the
    batch's node trajectories."""
    graph = model.topology.graph()
    encoding = model.encoder(batch, model.topology, graph)
    return graph, encoding, model.film(encoding.graph), model.topology.actions_to_nodes(batch[ACTION])


def _transport_policy(settings: dict, **overrides) -> tuple[ARGGPolicy, dict, dict]:
    """A tiny TwoArmTransport ARGG (eval mode) with a random observation and a random training batch."""
    spec = get_task_spec("TwoArmTransport")
    n = spec.num_nodes
    config = ARGGConfig(**{**settings, **overrides}, graph_topology=spec.to_dict())
    config.input_features = {
        OBS_NODE_FEATURES: PolicyFeature(FeatureType.STATE, (n, 7)),
        OBS_NODE_POSITIONS: PolicyFeature(FeatureType.STATE, (n, 3)),
    }
    config.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (spec.action_dim,))}
    policy = ARGGPolicy(config).eval()
    obs = {OBS_NODE_FEATURES: torch.randn(2, 2, n, 7), OBS_NODE_POSITIONS: torch.randn(2, 2, n, 3)}
    batch = {**obs, ACTION: torch.randn(2, config.horizon, spec.action_dim)}
    batch["action_is_pad"] = torch.zeros(2, config.horizon, dtype=torch.bool)
    return policy, obs, batch


@pytest.mark.parametrize("parallel_robots", [False, True])
@pytest.mark.parametrize("head", HEADS)
def test_transport_generates_one_step_per_robot_node(head, parallel_robots, tiny_argg_settings):
    """21 nodes: 18 robot nodes are generated (the 3 object slots are not steps), actions for both arms; with
    ``parallel_robots`` in 9 steps of one node per robot."""
    torch.manual_seed(0)
    policy, obs, batch = _transport_policy(tiny_argg_settings, head=head, parallel_robots=parallel_robots)
    assert _count_generator_calls(policy, obs) == (9 if parallel_robots else 18)
    chunk = _chunk(policy, obs)
    assert chunk.shape == (2, policy.config.n_action_steps, 16) and torch.isfinite(chunk).all()
    policy.train()
    loss, _ = policy.forward(batch)
    assert torch.isfinite(loss)


def test_parallel_robots_readouts_are_their_query_nodes_embeddings(tiny_argg_settings):
    """Readout 2k + r is robot r's node of step k (a swap of the two arms' readouts would pass the other tests)."""
    torch.manual_seed(0)
    policy, _, batch = _transport_policy(tiny_argg_settings, parallel_robots=True)
    model = policy.model
    graph, encoding, film, clean = _readout_inputs(model, batch)
    captured = []
    handle = model.generator.register_forward_hook(lambda module, args, out: captured.append(out))
    steps = torch.arange(model.num_steps)
    with torch.no_grad():
        readout = model.readouts(clean, None, steps, encoding, film, graph)
    handle.remove()
    embeddings = captured[0].view(2, model.num_steps, model.topology.num_nodes, -1)  # (B, K, N, width)
    width = embeddings.shape[-1]
    for k in range(model.num_steps):
        for robot in (0, 1):
            node = model.step_nodes[k, robot]
            torch.testing.assert_close(readout[:, 2 * k + robot, :width], embeddings[:, k, node], rtol=0, atol=0)


def test_parallel_robots_need_as_many_action_nodes_per_robot(tiny_argg_settings):
    topology = get_task_spec("TwoArmTransport").to_dict()
    names = topology["node_names"]
    order = [name for name in names[:18] if name != "robot1_finger2"] + ["robot1_finger2"]
    config = ARGGConfig(**tiny_argg_settings, node_order=order, graph_topology=topology)
    assert len(config.generation_steps()) == 18
    topology["action_index"][names.index("robot1_finger2")] = 15  # still a carrier, still robot 1
    topology["action_index"][names.index("robot0_finger2")] = 8  # now counted as robot 1's
    with pytest.raises(ValueError, match="same number of action nodes per robot"):
        ARGGConfig(**tiny_argg_settings, parallel_robots=True, graph_topology=topology)


def test_parallel_robots_pair_the_arms_node_by_node(tiny_argg_settings):
    policy, _, _ = _transport_policy(tiny_argg_settings, parallel_robots=True)
    names = policy.config.graph_topology["node_names"]
    steps = [[names[i] for i in step] for step in policy.model.step_nodes.tolist()]
    suffixes = [f"joint{k}" for k in range(1, 8)] + ["finger1", "finger2"]
    assert steps == [[f"robot0_{s}", f"robot1_{s}"] for s in suffixes]
    # node_order's per-robot order is kept: end-effector first on both arms
    reverse = [f"robot{r}_{s}" for r in (1, 0) for s in suffixes[::-1]]
    policy, _, _ = _transport_policy(tiny_argg_settings, parallel_robots=True, node_order=reverse)
    steps = [[names[i] for i in step] for step in policy.model.step_nodes.tolist()]
    assert steps == [[f"robot0_{s}", f"robot1_{s}"] for s in suffixes[::-1]]
    lift = get_task_spec("Lift").to_dict()
    assert ARGGConfig(**tiny_argg_settings, parallel_robots=True, graph_topology=lift).generation_steps() == [
        [k] for k in range(9)
    ]


def test_parallel_robots_teacher_forcing_is_causal_and_reproduced_by_generation(tiny_argg_settings):
    """With both arms generated side by side, step k sees both arms' earlier nodes, not the other arm's node of
    its own step; generation fed the ground truth reproduces the teacher-forced predictions."""
    torch.manual_seed(0)
    policy, _, batch = _transport_policy(tiny_argg_settings, parallel_robots=True)
    model = policy.model
    graph, encoding, film, clean = _readout_inputs(model, batch)
    steps = torch.arange(model.num_steps)
    with torch.no_grad():
        base = model.readouts(clean, None, steps, encoding, film, graph)  # (B, 18, R): step k's nodes at 2k, 2k+1
        for k in (0, 3, 8):
            for robot in (0, 1):
                changed = clean.clone()
                changed[:, model.step_nodes[k, robot]] += 1.0  # one robot's node of step k
                moved = model.readouts(changed, None, steps, encoding, film, graph)
                torch.testing.assert_close(moved[:, : 2 * k + 2], base[:, : 2 * k + 2], rtol=0, atol=0)
                if k < 8:
                    assert (moved[:, 2 * k + 2 :] - base[:, 2 * k + 2 :]).abs().amax(-1).min() > 1e-6
        forced = policy.teacher_forced(batch)  # (B, 18, H), in model.order
        generated = policy.sample({k: v for k, v in batch.items() if k.startswith("observation")}, teacher=clean)
    nodes = model.topology.actions_to_nodes(generated)
    names = policy.config.graph_topology["node_names"]
    arms = [i for i, node in enumerate(model.order.tolist()) if "finger" not in names[node]]  # fingers are averaged
    torch.testing.assert_close(nodes[:, model.order[arms]], forced[:, arms], rtol=1e-5, atol=1e-5)


def test_lift_generates_one_step_per_robot_node(tiny):
    policy, pre, _, raw = tiny
    policy.eval()
    assert _count_generator_calls(policy, _observation(_processed(pre, raw))) == 9


def test_pending_nodes_sit_at_their_observed_positions(tiny):
    """Step 0 generates joint 1 only, yet the geometry of the nodes not generated yet reaches it."""
    policy, pre, _, raw = tiny
    policy.eval()
    batch = _observation(_processed(pre, raw))
    moved = {k: v.clone() for k, v in batch.items()}
    moved[OBS_NODE_POSITIONS][:, :, 6] += 0.3  # joint 7, generated at step 6
    first, second = _chunk(policy, batch)[..., 0], _chunk(policy, moved)[..., 0]
    assert (first - second).abs().max() > 1e-5


def test_actions_are_translation_invariant_and_deterministic(tiny):
    policy, pre, post, raw = tiny
    policy.eval()
    shifted = {k: v.clone() for k, v in raw.items()}
    shifted[OBS_NODE_POSITIONS] += torch.tensor([0.4, -0.3, 0.2])
    a = post(_chunk(policy, _observation(_processed(pre, raw))))
    b = post(_chunk(policy, _observation(_processed(pre, shifted))))
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(a, post(_chunk(policy, _observation(_processed(pre, raw)))), rtol=0, atol=0)


def test_save_and_load_give_bit_identical_actions(tiny, tmp_path):
    policy, pre, post, raw = tiny
    policy.eval()
    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    loaded = ARGGPolicy.from_pretrained(tmp_path).eval()
    pre2, _ = make_pre_post_processors(loaded.config, pretrained_path=str(tmp_path))
    assert loaded.config.graph_topology == policy.config.graph_topology
    a = _chunk(policy, _observation(_processed(pre, raw)))
    b = _chunk(loaded, _observation(_processed(pre2, raw)))
    assert torch.equal(a, b)


def test_inpainted_generation_fed_the_ground_truth_reproduces_teacher_forcing(
    lift_random_dataset, make_tiny_argg, training_batch
):
    """With inpainting, the query node sees its executed step at inference as in training (not zeros)."""
    torch.manual_seed(0)
    policy, pre, _ = make_tiny_argg(lift_random_dataset, head="deterministic", inpaint_last_action=True)
    policy.eval()
    batch = _processed(pre, training_batch(lift_random_dataset, policy.config, [10, 20, 50]))
    known = policy.known_steps(batch["action_is_pad"])
    assert known[:, 0].all()
    forced = policy.teacher_forced(batch)  # (B, K, H)
    teacher = policy.model.topology.actions_to_nodes(batch[ACTION])
    with torch.no_grad():
        generated = policy.sample(_observation(batch), known_actions=batch[ACTION], known=known, teacher=teacher)
    torch.testing.assert_close(generated[:, 1:, :7].transpose(1, 2), forced[:, :7, 1:], rtol=1e-5, atol=1e-5)


def test_sample_refuses_noise_of_the_wrong_shape(tiny_argg_settings):
    policy, obs, _ = _transport_policy(tiny_argg_settings, head="diffusion", parallel_robots=True)
    with pytest.raises(ValueError, match=r"noise must have shape \(2, 18, 8\)"):
        policy.sample(obs, noise=torch.randn(2, 9, 8))


@pytest.mark.parametrize("head", HEADS)
def test_select_action_inpaints_the_executed_action(head, lift_random_dataset, make_tiny_argg, training_batch):
    """With inpainting, every new chunk's window starts from the action executed last (clamped, not predicted)."""
    policy, pre, _ = make_tiny_argg(lift_random_dataset, head=head, inpaint_last_action=True)
    policy.eval()
    raw = training_batch(lift_random_dataset, policy.config, [0, 10])
    batch = _processed(pre, raw)
    executed, seen = [], []
    original = policy.sample

    def recording_sample(observation, noise=None, known_actions=None, known=None):
        window = original(observation, noise=noise, known_actions=known_actions, known=known)
        seen.append((known_actions, known, window))
        return window

    policy.sample = recording_sample
    policy.reset()
    frame = {k: v[:, -1] for k, v in _observation(batch).items()}
    for _ in range(2 * policy.config.n_action_steps):
        executed.append(policy.select_action(frame))
    assert len(seen) == 2 and seen[0][1] is None
    known_actions, known, window = seen[1]
    assert known[:, 0].all() and not known[:, 1:].any()
    torch.testing.assert_close(window[:, 0], executed[policy.config.n_action_steps - 1])
    # offline, the batch's own executed step is clamped the same way
    known = policy.known_steps(batch["action_is_pad"])
    assert known[:, 0].tolist() == [False, True]  # frame 0 has no executed step before it (padded)
    window = policy.sample(_observation(batch), known_actions=batch[ACTION], known=known)
    torch.testing.assert_close(window[1, 0], batch[ACTION][1, 0])
    assert (window[0, 0] - batch[ACTION][0, 0]).abs().max() > 1e-3


def test_predict_action_chunk_ignores_the_online_queues(tiny):
    """An offline chunk depends on its batch only, whatever select_action queued before."""
    policy, pre, _, raw = tiny
    policy.eval()
    batch = _observation(_processed(pre, raw))
    reference = _chunk(policy, batch)
    other = {k: v[:, -1] + 0.5 for k, v in batch.items()}
    policy.reset()
    for _ in range(3):
        policy.select_action(other)
    torch.testing.assert_close(_chunk(policy, batch), reference, rtol=0, atol=0)
    with pytest.raises(ValueError, match="n_obs_steps=2"):
        policy.predict_action_chunk({k: v[:, -1:] for k, v in batch.items()})
