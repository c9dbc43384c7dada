"""Scripted demos in robomimic's v1.5 low-dim layout: file layout, state replay, operators, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from conversion.demos.experts import expert_class, operators_for
from conversion.demos.generate_demos import episode_budget, generate_demos
from conversion.demos.robomimic_writer import DemoRecord, RobomimicWriter, make_env_args, split_train_valid
from conversion.robomimic_layout import ROBOT_OBS_SUFFIXES, low_dim_obs_keys
from lerobot_graphdiff.envs.robosuite_env import DEFAULT_EPISODE_LENGTHS
from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.sim.make import OSC_POSE, base_env_kwargs, make_env_from_env_args

ROBOT_OBS_DIMS = {
    "joint_pos": 7,
    "joint_pos_cos": 7,
    "joint_pos_sin": 7,
    "joint_vel": 7,
    "eef_pos": 3,
    "eef_quat": 4,
    "gripper_qpos": 2,
    "gripper_qvel": 2,
}
OBJECT_OBS_DIMS = {"Lift": 10, "NutAssemblySquare": 14, "TwoArmTransport": 41}
# (task, num_demos, seed, style, push_rate) of the files generated once per session.
GENERATED = {
    "lift_ph": ("Lift", 2, 0, "ph", None),
    "lift_mh": ("Lift", 3, 1, "mh", None),
    "square_mh": ("NutAssemblySquare", 2, 0, "mh", None),
    "square_pushed": ("NutAssemblySquare", 2, 0, "ph", 1.0),  # every demo recorded from a push on
    # ~550 steps: one demo only, of seed 1 (seed 0's first two attempts fail: FAST_DEMO_SEEDS in conftest.py)
    "transport_ph": ("TwoArmTransport", 1, 1, "ph", None),
}


@pytest.fixture(scope="session")
def demo_files(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("demos")
    files = {}
    for name, (task, num_demos, seed, style, push_rate) in GENERATED.items():
        files[name] = root / f"{name}.hdf5"
        report = generate_demos(
            task, num_demos, files[name], seed=seed, style=style, progress=False, push_rate=push_rate
        )
        assert report.num_demos == num_demos and report.attempts >= num_demos
        assert report.pushed == (num_demos if push_rate == 1.0 else 0)
        assert ("pushed:" in report.summary()) == bool(report.pushed)
    return files


def demo_keys(h5: h5py.File) -> list[str]:
    return sorted(h5["data"].keys(), key=lambda k: int(k.split("_")[1]))


@pytest.mark.parametrize("name", list(GENERATED))
def test_file_has_robomimic_layout(demo_files, name):
    import robosuite

    task, num_demos, *_ = GENERATED[name]
    with h5py.File(demo_files[name], "r") as h5:
        data = h5["data"]
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == task
        assert env_args["env_version"] == robosuite.__version__
        assert env_args["type"] == 1
        assert env_args["env_kwargs"] == json.loads(json.dumps(base_env_kwargs(task, OSC_POSE)))
        keys = demo_keys(h5)
        assert keys == [f"demo_{i}" for i in range(num_demos)]
        assert data.attrs["total"] == sum(data[k].attrs["num_samples"] for k in keys)

        env = make_env_from_env_args(env_args, controller=OSC_POSE)
        state_dim = 1 + env.sim.model.nq + env.sim.model.nv
        env.close()
        robots = get_task_spec(task).num_robots
        expected_obs = {"object": OBJECT_OBS_DIMS[task]} | {
            f"robot{r}_{s}": ROBOT_OBS_DIMS[s] for r in range(robots) for s in ROBOT_OBS_SUFFIXES
        }
        assert set(expected_obs) == set(low_dim_obs_keys(robots))
        for key in keys:
            demo = data[key]
            steps = demo.attrs["num_samples"]
            assert steps > 10
            assert demo.attrs["model_file"].startswith("<mujoco")
            assert "operator" in json.loads(demo.attrs["ep_meta"])
            assert demo["states"].shape == (steps, state_dim) and demo["states"].dtype == np.float64
            assert demo["actions"].shape == (steps, 7 * robots) and demo["actions"].dtype == np.float64
            assert np.abs(demo["actions"][()]).max() <= 1.0
            assert demo["rewards"].shape == (steps,)
            dones = demo["dones"][()]
            assert dones.shape == (steps,) and dones[-1] == 1 and dones[:-1].sum() == 0
            for prefix in ("obs", "next_obs"):
                assert set(demo[prefix].keys()) == set(expected_obs), f"{key}/{prefix}"
                for obs_key, dim in expected_obs.items():
                    assert demo[prefix][obs_key].shape == (steps, dim), f"{key}/{prefix}/{obs_key}"
                    assert demo[prefix][obs_key].dtype == np.float64
            for obs_key in expected_obs:
                np.testing.assert_array_equal(demo["next_obs"][obs_key][:-1], demo["obs"][obs_key][1:])
            quat = demo["obs"]["robot0_eef_quat"][()]
            np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-6)

        train = [k.decode() for k in h5["mask/train"][()]]
        valid = [k.decode() for k in h5["mask/valid"][()]]
        assert h5["mask/train"].dtype.kind == "S"
        assert (len(valid) >= 1) == (num_demos >= 2) and not set(train) & set(valid)
        assert sorted(train + valid, key=lambda k: int(k.split("_")[1])) == keys


@pytest.mark.parametrize("name", list(GENERATED))
def test_states_replay_to_recorded_obs_and_end_in_success(demo_files, name):
    robots = get_task_spec(GENERATED[name][0]).num_robots
    with h5py.File(demo_files[name], "r") as h5:
        env = make_env_from_env_args(json.loads(h5["data"].attrs["env_args"]), controller=OSC_POSE)
        for key in demo_keys(h5):
            demo = h5["data"][key]
            env.reset()
            env.reset_from_xml_string(env.edit_model_xml(demo.attrs["model_file"]))
            states = demo["states"][()]
            for t in sorted({0, len(states) // 2, len(states) - 1}):
                env.sim.set_state_from_flattened(states[t])
                env.sim.forward()
                env._get_observations(force_update=True)  # refresh the cache the object-to-eef values read
                obs = env._get_observations(force_update=True)
                for obs_key in low_dim_obs_keys(robots):
                    replayed = obs["object-state" if obs_key == "object" else obs_key]
                    np.testing.assert_allclose(
                        replayed, demo["obs"][obs_key][t], atol=1e-6, err_msg=f"{key} {obs_key} t={t}"
                    )
            assert env._check_success(), f"{name} {key}: last state is not a success"
        env.close()


def test_styles_record_their_operators(demo_files):
    def operators(name):
        with h5py.File(demo_files[name], "r") as h5:
            return [json.loads(h5["data"][k].attrs["ep_meta"])["operator"] for k in demo_keys(h5)]

    assert set(operators("lift_ph")) == {operators_for("Lift", "ph")[0].name}
    mh_names = {op.name for op in operators_for("Lift", "mh")}
    assert len(set(operators("lift_mh"))) > 1 and set(operators("lift_mh")) <= mh_names
    assert len(set(operators("square_mh"))) > 1


def test_cli_with_two_workers_writes_the_same_file_as_the_library_in_one_process(demo_files, tmp_path):
    script = Path(sys.executable).with_name("graphdiff-demos")
    assert script.exists(), f"console script missing: {script} (pip install -e .)"
    output = tmp_path / "cli.hdf5"
    command = [str(script), "--task", "Lift", "--num-demos", "2", "--output", str(output), "--seed", "0"]
    result = subprocess.run(
        [*command, "--workers", "2"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "expert success rate: 2/" in result.stdout and "demos/s" in result.stdout
    with h5py.File(output, "r") as cli, h5py.File(demo_files["lift_ph"], "r") as lib:
        for key in demo_keys(lib):
            np.testing.assert_array_equal(cli["data"][key]["states"][()], lib["data"][key]["states"][()])
            np.testing.assert_array_equal(cli["data"][key]["actions"][()], lib["data"][key]["actions"][()])
            assert cli["data"][key].attrs["ep_meta"] == lib["data"][key].attrs["ep_meta"]


def test_noise_changes_the_arm_actions_only(tmp_path):
    report = generate_demos("Lift", 1, tmp_path / "noisy.hdf5", seed=0, noise=0.1, progress=False)
    with h5py.File(tmp_path / "noisy.hdf5", "r") as h5:
        actions = h5["data/demo_0/actions"][()]
    assert report.num_demos == 1
    assert np.all(np.isin(actions[:, 6], [-1.0, 1.0])), "gripper commands must stay noise-free"
    # A P-controller's actions are smooth (median |second difference| ~0.001); white noise of std 0.1 gives ~0.16.
    roughness = np.median(np.abs(np.diff(actions[:, :6], n=2, axis=0)))
    assert roughness > 0.05, f"arm actions look noise-free (median |2nd diff| {roughness:.4f})"


def test_an_attempt_never_outlasts_the_evaluation_episode():
    for task, length in DEFAULT_EPISODE_LENGTHS.items():
        assert episode_budget(task) == min(expert_class(task).max_steps, length)
    assert expert_class("TwoArmTransport").max_steps > DEFAULT_EPISODE_LENGTHS["TwoArmTransport"] == 700
    assert episode_budget("TwoArmTransport") == 700


def test_failing_expert_raises_and_leaves_no_file(tmp_path):
    output = tmp_path / "never.hdf5"
    with pytest.raises(RuntimeError, match="succeeded in only 0 of 1 attempts"):
        generate_demos("Lift", 1, output, noise=50.0, max_attempts=1, progress=False)
    assert list(tmp_path.iterdir()) == []


def _tiny_demo(steps: int = 3) -> DemoRecord:
    demo = DemoRecord(model_file="<mujoco/>", ep_meta={"operator": "test"})
    for t in range(steps):
        obs = {"object": np.full(2, float(t))}
        demo.add_step(np.zeros(4), obs, np.zeros(7), 0.0, {"object": np.full(2, t + 1.0)})
    return demo


def test_interrupted_writer_keeps_the_old_file_and_no_temporary(tmp_path):
    output = tmp_path / "demos.hdf5"
    output.write_bytes(b"previous")
    with pytest.raises(KeyboardInterrupt):
        with RobomimicWriter(output, make_env_args("Lift", "1.5.1", {})) as writer:
            writer.add_demo(_tiny_demo())
            raise KeyboardInterrupt
    assert output.read_bytes() == b"previous"
    assert list(tmp_path.iterdir()) == [output]


@pytest.mark.parametrize("count", [1, 2, 5, 10, 25])
def test_train_valid_split_is_90_10_with_a_valid_demo(count):
    keys = [f"demo_{i}" for i in range(count)]
    train, valid = split_train_valid(keys)
    assert train + valid == keys
    assert len(valid) == (0 if count == 1 else max(1, round(count / 10)))


def test_no_workers_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        generate_demos("Lift", 1, tmp_path / "demos.hdf5", workers=0, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_pushed_square_demos_are_marked_and_convert_with_their_joint_tracking(demo_files, tmp_path):
    """``push_rate=1``: each demo starts from its push (``ep_meta["pushed_at"]``, counted in the report; the file
    also goes through the layout and state-replay tests above) and converts like any robomimic file, its
    open-loop replay tracking the recorded joints and succeeding."""
    from conversion.to_lerobot.convert import convert_robomimic_file

    output = demo_files["square_pushed"]
    with h5py.File(output, "r") as h5:
        metas = [json.loads(h5["data"][key].attrs["ep_meta"]) for key in ("demo_0", "demo_1")]
        lengths = [h5["data"][key]["actions"].shape[0] for key in ("demo_0", "demo_1")]
    assert all(meta["pushed_at"] >= 10 and len(meta["gripper_commands"]) == 1 for meta in metas)
    converted = convert_robomimic_file(output, tmp_path / "dataset", verify=True, progress=False)
    assert converted.num_frames == sum(lengths)
    assert converted.verify["mean_tracking_error"] < 0.01
    assert converted.verify["num_success"] == 2, converted.verify


def test_push_rate_outside_0_1_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match=r"push_rate must be in \[0, 1\], got 1.5"):
        generate_demos("Lift", 1, tmp_path / "x.hdf5", push_rate=1.5, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_copied_demos_keep_their_masks_and_a_file_of_another_env_is_refused(demo_files, tmp_path):
    """copy_demos_from renumbers the demos after those written, each in the mask it had; the added demos are split
    among themselves; a file recorded in another env is named and nothing is written."""
    import robosuite

    lift = demo_files["lift_mh"]  # 3 demos: 2 train, 1 valid
    env_args = make_env_args("Lift", robosuite.__version__, base_env_kwargs("Lift", OSC_POSE))
    output = tmp_path / "merged.hdf5"
    with h5py.File(lift) as source, RobomimicWriter(output, env_args) as writer:
        assert writer.copy_demos_from(lift) == 3 and writer.num_demos == 0
        writer.add_demo(_demo_from(source["data"]["demo_0"]))
        writer.add_demo(_demo_from(source["data"]["demo_1"]))
    with h5py.File(lift) as source, h5py.File(output) as h5:
        masks = {name: sorted(k.decode() for k in h5["mask"][name][()]) for name in ("train", "valid")}
        assert masks == {"train": ["demo_0", "demo_1", "demo_3"], "valid": ["demo_2", "demo_4"]}
        for key in ("demo_0", "demo_1", "demo_2"):
            np.testing.assert_array_equal(h5["data"][key]["states"][()], source["data"][key]["states"][()])
        assert h5["data"].attrs["total"] == sum(h5["data"][k].attrs["num_samples"] for k in h5["data"])
    refused = tmp_path / "refused.hdf5"
    with pytest.raises(ValueError, match="square_mh.hdf5: recorded with other env_args"):
        with RobomimicWriter(refused, env_args) as writer:
            writer.copy_demos_from(demo_files["square_mh"])
    assert not refused.exists()


def _demo_from(group: h5py.Group) -> DemoRecord:
    """A DemoRecord holding a written demo's arrays again."""
    demo = DemoRecord(model_file=group.attrs["model_file"], ep_meta=json.loads(group.attrs["ep_meta"]))
    keys = list(group["obs"])
    for t in range(group.attrs["num_samples"]):
        demo.add_step(
            group["states"][t],
            {k: group["obs"][k][t] for k in keys},
            group["actions"][t],
            group["rewards"][t],
            {k: group["next_obs"][k][t] for k in keys},
        )
    return demo
