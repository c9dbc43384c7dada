"""Takeover demos: the Transport expert resumes from mid-episode states, and ``graphdiff-demos --takeover`` writes
a checkpoint's episodes taken over by the expert after the base demos, in a file the converter reads."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from conversion.demos.experts import expert_class, operators_for
from conversion.demos.experts.base import CannotResume
from conversion.demos.generate_demos import attempt_seed, generate_demos, observe, record_expert
from conversion.demos.robomimic_writer import DemoRecord
from lerobot_graphdiff.sim.grippers import gripper_commands, set_gripper_commands
from lerobot_graphdiff.sim.make import OSC_POSE, make_task_env

TASK = "TwoArmTransport"
ATTEMPT = 2  # an attempt of seed 0 the expert succeeds in: robot0 holds the hammer by step 225, robot1 by 425
GRAPHDIFF_DEMOS = str(Path(sys.executable).parent / "graphdiff-demos")


def _expert_until(env, steps: int, stop=lambda expert: False):
    """The proficient expert run from ATTEMPT's reset for ``steps`` steps, or until ``stop(expert)``: (model xml,
    first state, state, grippers)."""
    np.random.seed(attempt_seed(0, ATTEMPT))
    env.reset()
    obs = observe(env)
    first = env.sim.get_state().flatten()
    expert = expert_class(TASK)(env, operators_for(TASK, "ph")[0])
    expert.reset(obs)
    for _ in range(steps):
        if stop(expert):
            break
        env.step(expert.policy(obs))
        obs = observe(env)
    return env.sim.model.get_xml(), first, env.sim.get_state().flatten(), gripper_commands(env)


def _resumed_expert(env, snapshot):
    """A new expert in ``env`` planned on the snapshot's first state and resumed on its later one."""
    model_xml, first, state, grippers = snapshot
    env.reset_from_xml_string(env.edit_model_xml(model_xml))
    expert = expert_class(TASK)(env, operators_for(TASK, "ph")[0])
    env.sim.set_state_from_flattened(first)
    expert.reset(observe(env))
    env.sim.set_state_from_flattened(state)
    set_gripper_commands(env, grippers)
    obs = observe(env)
    expert.resume(obs)
    return expert, obs


@pytest.fixture(scope="module")
def osc_envs():
    envs = make_task_env(TASK, controller=OSC_POSE), make_task_env(TASK, controller=OSC_POSE)
    yield envs
    for env in envs:
        env.close()


def test_the_transport_expert_resumes_where_the_state_stands_and_succeeds(osc_envs):
    """Moved into another env mid-way (robot0 holding the hammer, the trash binned), the expert skips the phases whose
    goal the state holds and finishes the task from there."""
    source, target = osc_envs
    snapshot = _expert_until(source, 250)
    assert target.transport.trash_in_trash_bin is False  # nothing of the source env leaks into the target
    expert, obs = _resumed_expert(target, snapshot)
    assert target.transport.trash_in_trash_bin, "the state moved: the trash is binned at step 250"
    assert expert.phase_name == "lift_hammer/ready", expert.phase_name
    assert expert._holds(0, target.transport.payload)  # so the handover grips are measured, not the defaults
    centre, toward_head = expert._hammer()
    grip0, grip1 = expert._handover_grips(centre, toward_head, toward_head[1] > 0, held=True)
    assert abs(grip0 - (-0.06 if toward_head[1] > 0 else 0.04)) < 0.015, grip0  # measured where the expert gripped
    assert 0.10 <= abs(grip1 - grip0) <= 0.13 and -0.09 <= grip1 <= 0.07, (grip0, grip1)
    demo, success = record_expert(target, expert, obs, DemoRecord(), np.random.default_rng(0), 0.0, 700)
    assert success and 0 < len(demo) < 700


def test_a_resumed_expert_finishes_closing_before_it_lifts(osc_envs):
    """Taken over while robot0's fingers already touch the hammer but its gripper is still closing, the expert
    closes where the arm is before the lift (resuming at the lift would raise a half-closed grip)."""
    source, target = osc_envs

    def closing_on_the_hammer(expert) -> bool:
        return expert._holds(0, source.transport.payload) and expert._closing(0)

    checker = expert_class(TASK)(source, operators_for(TASK, "ph")[0])  # reads the source env's state only
    snapshot = _expert_until(source, 400, closing_on_the_hammer)
    assert closing_on_the_hammer(checker), "no step of the expert's with the fingers on the hammer, not fully closed"
    expert, obs = _resumed_expert(target, snapshot)
    assert expert.phase_name.startswith("close_hammer_in_place/"), expert.phase_name
    demo, success = record_expert(target, expert, obs, DemoRecord(), np.random.default_rng(0), 0.0, 700)
    assert success


def test_resume_refuses_a_state_past_the_handover_and_needs_the_first_plan(osc_envs):
    source, target = osc_envs
    expert = expert_class(TASK)(source, operators_for(TASK, "ph")[0])
    source.reset()
    with pytest.raises(AttributeError):  # no reset on the episode's first state: no rest yaws to go back to
        expert.resume(observe(source))
    snapshot = _expert_until(source, 450)
    with pytest.raises(CannotResume, match="robot1 already holds the hammer"):
        _resumed_expert(target, snapshot)
    lift = expert_class("Lift")(make_task_env("Lift", controller=OSC_POSE), operators_for("Lift", "ph")[0])
    with pytest.raises(NotImplementedError, match="cannot take over"):
        lift.resume({})


@pytest.fixture(scope="module")
def transport_checkpoint(tmp_path_factory, tiny_policy_flags, fast_demo_seed) -> tuple[Path, Path]:
    """(base demo file of 2 expert demos, an ARGG checkpoint trained 2 steps on them by graphdiff-train)."""
    from conversion.to_lerobot.convert import convert_robomimic_file

    root = tmp_path_factory.mktemp("takeover")
    base = root / "transport_ph.hdf5"
    generate_demos(TASK, 2, base, seed=fast_demo_seed(TASK), progress=False)
    report = convert_robomimic_file(base, root / "dataset", repo_id="local/transport_test", progress=False)
    cmd = [
        str(Path(sys.executable).with_name("graphdiff-train")),
        "--policy.type=argg",
        f"--dataset.repo_id={report.repo_id}",
        f"--dataset.root={report.output}",
        "--dataset.episodes=[0]",
        *tiny_policy_flags["argg"],
        "--steps=2",
        "--batch_size=2",
        "--num_workers=0",
        "--save_freq=2",
        f"--output_dir={root / 'run'}",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    return base, root / "run" / "checkpoints" / "000002" / "pretrained_model"


def test_graphdiff_demos_takeover_appends_the_checkpoints_episodes_taken_over(transport_checkpoint, tmp_path):
    from conversion.to_lerobot.convert import convert_robomimic_file

    base, checkpoint = transport_checkpoint
    output = tmp_path / "with_takeovers.hdf5"
    cmd = [GRAPHDIFF_DEMOS, "--task", TASK, "--num-demos", "1", "--output", str(output), "--takeover", str(checkpoint)]
    proc = subprocess.run([*cmd, "--base", str(base), "--takeover-window", "3", "5"], capture_output=True, text=True)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    assert "copied first: 2 demos of the base file" in proc.stdout
    attempts = int(re.search(r"takeovers kept: 1/(\d+)", proc.stdout).group(1))
    not_kept = re.search(r"not kept: (.*)", proc.stdout)
    dropped = [int(entry.split(" ", 1)[0]) for entry in not_kept.group(1).split(", ")] if not_kept else []
    assert attempts == 1 + sum(dropped), proc.stdout  # every attempt not kept is counted under a reason
    with h5py.File(base) as source, h5py.File(output) as h5:
        assert sorted(h5["data"]) == ["demo_0", "demo_1", "demo_2"]
        masks = {name: sorted(k.decode() for k in h5["mask"][name][()]) for name in ("train", "valid")}
        assert masks == {"train": ["demo_0", "demo_2"], "valid": ["demo_1"]}  # the base's split, then the takeover's
        for key in ("demo_0", "demo_1"):  # copied as they are
            np.testing.assert_array_equal(h5["data"][key]["actions"][()], source["data"][key]["actions"][()])
        meta = json.loads(h5["data"]["demo_2"].attrs["ep_meta"])
        assert 3 <= meta["taken_over_at"] <= 5 and len(meta["gripper_commands"]) == 2
        assert h5["data"].attrs["total"] == sum(h5["data"][k].attrs["num_samples"] for k in h5["data"])
    report = convert_robomimic_file(output, tmp_path / "dataset", repo_id="local/takeover_test", progress=False)
    assert report.num_episodes == 3

    # Bad input is named and leaves nothing behind.
    fresh = tmp_path / "not_written.hdf5"
    bad_cmd = [GRAPHDIFF_DEMOS, "--task", TASK, "--num-demos", "1", "--output", str(fresh)]
    bad = subprocess.run([*bad_cmd, "--takeover", str(tmp_path / "missing")], capture_output=True, text=True)
    assert bad.returncode == 1 and "is not a directory" in bad.stderr and not fresh.exists()
    not_h5 = tmp_path / "not_h5.hdf5"
    not_h5.write_text("not hdf5")
    bad = subprocess.run(
        [*bad_cmd, "--takeover", str(checkpoint), "--base", str(not_h5)], capture_output=True, text=True
    )
    assert bad.returncode == 1 and "not a robomimic file" in bad.stderr and not fresh.exists()
    window = subprocess.run([*bad_cmd, "--takeover-window", "3", "5"], capture_output=True, text=True)
    assert window.returncode == 1 and "need --takeover" in window.stderr
    lift = subprocess.run(
        [
            GRAPHDIFF_DEMOS,
            "--task",
            "Lift",
            "--num-demos",
            "1",
            "--output",
            str(tmp_path / "l.hdf5"),
            "--takeover",
            str(checkpoint),
        ],
        capture_output=True,
        text=True,
    )
    assert lift.returncode == 1 and "Lift's cannot" in lift.stderr and not (tmp_path / "l.hdf5").exists()
