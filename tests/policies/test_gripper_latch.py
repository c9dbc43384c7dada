"""The gripper latch: why it exists (robosuite's gripper follows the command's sign), what it does to a command
sequence, and that a policy configured with ``gripper_hysteresis`` sends latched actions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.policies.argg.configuration_argg import ARGGConfig
from lerobot_graphdiff.policies.gripper_latch import GripperLatch, gripper_entries
from lerobot_graphdiff.sim.make import make_task_env


def test_robosuite_gripper_moves_by_the_commands_sign_only():
    """The premise: a small negative command opens the Panda gripper as fast as a full one."""
    env = make_task_env("Lift")
    try:
        env.reset()
        spec = get_task_spec("Lift")
        grip = gripper_entries(1)[0]
        gripper = env.robots[0].gripper["right"]
        targets = {}
        for command in (-0.15, -1.0):
            action = np.zeros(spec.action_dim)
            action[grip] = 1.0
            for _ in range(10):
                env.step(action)
            closed = gripper.current_action.copy()
            action[grip] = command
            env.step(action)
            targets[command] = (closed, gripper.current_action.copy())
    finally:
        env.close()
    for closed, _ in targets.values():
        np.testing.assert_allclose(closed, [-1.0, 1.0])
    np.testing.assert_allclose(targets[-0.15][1], targets[-1.0][1])
    assert not np.allclose(targets[-0.15][1], targets[-0.15][0])


def _actions(commands: list[list[float]], action_dim: int, entries: list[int]) -> list[torch.Tensor]:
    """One (1, action_dim) action per step: 0.3 on every joint entry, the step's gripper commands on ``entries``."""
    actions = []
    for step in commands:
        action = torch.full((1, action_dim), 0.3)
        action[0, entries] = torch.tensor(step)
        actions.append(action)
    return actions


def test_latch_holds_a_side_until_the_command_crosses_the_threshold():
    entries = gripper_entries(2)
    assert entries == [7, 15]
    latch = GripperLatch(entries, threshold=0.5)
    # robot0 closes, wavers at -0.15 and -0.4, then opens at -0.6; robot1 starts open and closes at 0.51
    commands = [[0.9, -1.0], [-0.15, 0.3], [-0.4, 0.51], [-0.6, 0.2], [0.4, -0.2]]
    sent = [latch(a) for a in _actions(commands, 16, entries)]
    gripper = torch.stack([a[0, entries] for a in sent]).tolist()
    assert gripper == [[1, -1], [1, -1], [1, 1], [-1, 1], [-1, 1]]
    assert all(torch.all(torch.cat([a[:, :7], a[:, 8:15]], 1) == 0.3) for a in sent)  # joint entries untouched
    latch.reset()
    assert latch(_actions([[-0.1, 0.1]], 16, entries)[0])[0, entries].tolist() == [-1, 1]  # first sign after reset


def test_latch_keeps_one_side_per_batch_element():
    latch = GripperLatch([7], threshold=0.5)
    first = torch.zeros(2, 8)
    first[:, 7] = torch.tensor([1.0, -1.0])
    latch(first)
    second = torch.zeros(2, 8)
    second[:, 7] = torch.tensor([-0.3, 0.3])
    assert latch(second)[:, 7].tolist() == [1.0, -1.0]


@pytest.mark.parametrize("threshold", [-0.1, 1.0])
def test_latch_and_config_reject_a_threshold_outside_0_1(threshold):
    with pytest.raises(ValueError, match="threshold"):
        GripperLatch([7], threshold)
    with pytest.raises(ValueError, match="gripper_hysteresis"):
        ARGGConfig(device="cpu", gripper_hysteresis=threshold)


SMALL_ARGG = dict(hidden_dim=32, encoder_layers=1, generator_hidden_dim=32, horizon=8, n_action_steps=4, device="cpu")


def test_policy_with_hysteresis_sends_the_latched_commands(lift_random_dataset, build_policy, training_batch):
    """Same weights with and without ``gripper_hysteresis``: the latched policy sends exactly the latch applied to
    the plain policy's actions, across a chunk boundary, and starts over on reset."""
    latched, pre, _ = build_policy(ARGGConfig(**SMALL_ARGG, gripper_hysteresis=0.5), lift_random_dataset)
    plain, _, _ = build_policy(ARGGConfig(**SMALL_ARGG), lift_random_dataset)
    plain.load_state_dict(latched.state_dict())
    latched.eval(), plain.eval()
    raw = training_batch(lift_random_dataset, latched.config, [0, 10])
    batch = pre({k: v.clone() for k, v in raw.items()})
    frame = {k: v[:, -1] for k, v in batch.items() if k.startswith("observation.graph")}
    reference = GripperLatch(gripper_entries(1), 0.5)
    changed = False
    for _ in range(2):
        latched.reset(), plain.reset(), reference.reset()
        assert latched.gripper_latch._side is None
        for _ in range(2 * latched.config.n_action_steps):
            sent, generated = latched.select_action(frame), plain.select_action(frame)
            torch.testing.assert_close(sent, reference(generated))
            assert set(sent[:, 7].tolist()) <= {-1.0, 1.0}
            changed |= not torch.equal(sent[:, 7], generated[:, 7])
    assert changed and plain.gripper_latch is None
