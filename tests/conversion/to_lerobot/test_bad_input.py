"""Every kind of bad input gets an error naming file, demo and key, and leaves nothing behind."""

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from conversion.to_lerobot.convert import convert_robomimic_file
from conversion.to_lerobot.robomimic_reader import RobomimicFormatError

CONVERT_CLI = [sys.executable, "-m", "lerobot_graphdiff.scripts.graphdiff_convert"]  # graphdiff-convert


def _set_env_name(f, name):
    args = json.loads(f["data"].attrs["env_args"])
    args["env_name"] = name
    f["data"].attrs["env_args"] = json.dumps(args)


def _rewrite(key, change, demo="demo_1"):
    """An edit replacing ``data/<demo>/<key>`` by ``change(its array)``."""

    def edit(f):
        data = change(f[f"data/{demo}/{key}"][()])
        del f[f"data/{demo}/{key}"]
        f[f"data/{demo}/{key}"] = data

    return edit


def _non_finite_in(key, value=np.nan, demo="demo_1"):
    def change(data):
        data[2, 0] = value
        return data

    return _rewrite(key, change, demo)


def _set_model_file(f, value):
    f["data/demo_1"].attrs["model_file"] = value


def _zero_length(f):
    for key in ("states", "actions"):
        width = f[f"data/demo_1/{key}"].shape[1]
        del f[f"data/demo_1/{key}"]
        f[f"data/demo_1/{key}"] = np.zeros((0, width))


DEMO_LEVEL = {
    "missing states": (lambda f: f.__delitem__("data/demo_1/states"), ["demo_1", "'states'"]),
    "nan in states": (_non_finite_in("states"), ["demo_1", "'states'", "NaN"]),
    "nan in actions": (_non_finite_in("actions"), ["demo_1", "'actions'", "NaN/inf", "step 2"]),
    "inf in actions": (_non_finite_in("actions", np.inf), ["demo_1", "'actions'", "NaN/inf", "step 2"]),
    "nan in observations": (_non_finite_in("obs/robot0_joint_pos"), ["demo_1", "obs/robot0_joint_pos", "NaN"]),
    "zero-length demo": (_zero_length, ["demo_1", "zero-length"]),
    "states shorter than actions": (_rewrite("states", lambda a: a[:-1]), ["demo_1", "'actions'", "states"]),
    "observation of the wrong width": (
        _rewrite("obs/robot0_eef_pos", lambda a: a[:, :2]),
        ["demo_1", "'obs/robot0_eef_pos'", "(2,)", "observes (3,)"],
    ),
    "next_obs of the wrong width": (
        _rewrite("next_obs/robot0_joint_pos", lambda a: a[:, :6]),
        ["demo_1", "'next_obs/robot0_joint_pos'", "(6,)", "observes (7,)"],
    ),
    "observation rows disagree with states": (
        _rewrite("obs/object", lambda a: a[:-1]),
        ["demo_1", "'obs/object'", "one row per state"],
    ),
    "missing model_file": (
        lambda f: f["data/demo_1"].attrs.__delitem__("model_file"),
        ["demo_1", "'attrs/model_file'", "missing model_file"],
    ),
    "empty model_file": (lambda f: _set_model_file(f, ""), ["demo_1", "'attrs/model_file'", "empty model_file"]),
    "model_file not xml": (
        lambda f: _set_model_file(f, "<mujoco"),
        ["demo_1", "'attrs/model_file'", "not MJCF XML"],
    ),
    "model_file with robosuite 1.4's finger joint names": (
        lambda f: _set_model_file(
            f, f["data/demo_1"].attrs["model_file"].replace("gripper0_right_finger_joint", "gripper0_finger_joint")
        ),
        ["demo_1", "'attrs/model_file'", "does not load as robosuite", "gripper0_right_finger_joint1"],
    ),
}
FILE_LEVEL = {
    "missing env_args": (lambda f: f["data"].attrs.__delitem__("env_args"), ["env_args"]),
    "unknown env": (lambda f: _set_env_name(f, "Stack"), ["env_name", "Unknown task 'Stack'"]),
}


def _assert_nothing_written(out):
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.partial")]


@pytest.mark.parametrize("case", sorted(DEMO_LEVEL) + sorted(FILE_LEVEL))
def test_bad_file_is_refused_with_a_precise_error(tmp_path, lift_demo_file, edited_copy, case):
    edit, expected = {**DEMO_LEVEL, **FILE_LEVEL}[case]
    bad = edited_copy(lift_demo_file, tmp_path / "bad.hdf5", edit)
    out = tmp_path / "out"
    with pytest.raises(RobomimicFormatError) as err:
        convert_robomimic_file(bad, out, progress=False)
    assert "bad.hdf5" in str(err.value)
    for fragment in expected:
        assert fragment in str(err.value)
    _assert_nothing_written(out)


@pytest.mark.parametrize("case", sorted(DEMO_LEVEL))
def test_skip_bad_demos_converts_the_rest(tmp_path, lift_demo_file, edited_copy, case):
    bad = edited_copy(lift_demo_file, tmp_path / "bad.hdf5", DEMO_LEVEL[case][0])
    report = convert_robomimic_file(bad, tmp_path / "out", skip_bad_demos=True, progress=False)
    assert list(report.skipped_demos) == ["demo_1"]
    with h5py.File(lift_demo_file) as f:
        assert report.num_episodes == len(f["data"]) - 1


@pytest.mark.parametrize("content", [b"this is not an hdf5 file\n", "truncated"])
def test_unreadable_files(tmp_path, lift_demo_file, content):
    bad = tmp_path / "bad.hdf5"
    data = lift_demo_file.read_bytes()
    bad.write_bytes(data[: len(data) // 2] if content == "truncated" else content)
    out = tmp_path / "out"
    with pytest.raises(RobomimicFormatError, match="bad.hdf5: not a readable hdf5 file"):
        convert_robomimic_file(bad, out, progress=False)
    _assert_nothing_written(out)


def test_unknown_filter_key(tmp_path, lift_demo_file):
    with pytest.raises(RobomimicFormatError, match=r"no filter key 'test' \(available: \['train', 'valid'\]\)"):
        convert_robomimic_file(lift_demo_file, tmp_path / "out", filter_key="test", progress=False)


def test_cli_reports_errors_without_traceback(tmp_path, lift_demo_file, edited_copy):
    bad = edited_copy(lift_demo_file, tmp_path / "bad.hdf5", DEMO_LEVEL["missing states"][0])
    proc = subprocess.run(
        [*CONVERT_CLI, "--input", str(bad), "--output", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2
    assert "graphdiff-convert: error:" in proc.stderr and "demo 'demo_1'" in proc.stderr
    assert "Traceback" not in proc.stderr.split("graphdiff-convert: error:")[-1]


def test_ctrl_c_leaves_no_partial_dataset(tmp_path, lift_demo_file):
    big = tmp_path / "big.hdf5"
    shutil.copy(lift_demo_file, big)
    with h5py.File(big, "r+") as f:  # 240 demos: ~8 s of converting on an idle machine, long enough to interrupt
        names = list(f["data"])
        for i in range(240 - len(names)):
            f.copy(f[f"data/{names[i % len(names)]}"], f["data"], name=f"demo_{len(names) + i}")
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [*CONVERT_CLI, "--input", str(big), "--output", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # A terminal's Ctrl-C: under a background job SIGINT is inherited as ignored, and Python then keeps ignoring it
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 120
    while time.time() < deadline and not list(tmp_path.glob(".out.partial-*")):
        time.sleep(0.05)
    time.sleep(1.0)  # into the conversion loop
    assert proc.poll() is None, "the conversion finished before it could be interrupted: give it more demos"
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    assert "interrupted, nothing written" in stderr
    _assert_nothing_written(out)


def _snapshot(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _assert_is_the_dataset(out, snapshot, num_episodes):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    assert _snapshot(out) == snapshot
    assert LeRobotDataset("local/out", root=out).meta.total_episodes == num_episodes
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.partial")]


def test_failed_overwrite_leaves_the_previous_dataset(tmp_path, lift_demo_file, edited_copy):
    out = tmp_path / "out"
    convert_robomimic_file(lift_demo_file, out, filter_key="valid", progress=False)
    before = _snapshot(out)
    # the bad demo comes after four good ones have been written
    bad = edited_copy(lift_demo_file, tmp_path / "bad.hdf5", _non_finite_in("actions", demo="demo_4"))
    with pytest.raises(RobomimicFormatError, match="demo 'demo_4'"):
        convert_robomimic_file(bad, out, overwrite=True, progress=False)
    _assert_is_the_dataset(out, before, num_episodes=1)


def test_failed_swap_restores_the_previous_dataset(tmp_path, lift_demo_file, monkeypatch):
    """The new dataset replaces the old one by renames; if moving the new one in fails, the old one is back."""
    out = tmp_path / "out"
    convert_robomimic_file(lift_demo_file, out, filter_key="valid", progress=False)
    before = _snapshot(out)
    rename = Path.rename

    def failing_rename(self, target):
        if Path(target) == out and self.name == "dataset":  # the staged dataset moving in
            raise OSError("simulated failure of the final rename")
        return rename(self, target)

    monkeypatch.setattr(Path, "rename", failing_rename)
    with pytest.raises(OSError, match="simulated failure"):
        convert_robomimic_file(lift_demo_file, out, overwrite=True, progress=False)
    monkeypatch.undo()
    _assert_is_the_dataset(out, before, num_episodes=1)


def test_verify_episodes_without_verify_is_refused_before_anything_is_written(tmp_path, lift_demo_file, capsys):
    from lerobot_graphdiff.scripts.graphdiff_convert import main

    with pytest.raises(SystemExit) as exit_info:
        main(["--input", str(lift_demo_file), "--output", str(tmp_path / "ds"), "--verify-episodes", "3"])
    assert exit_info.value.code == 2
    assert "--verify-episodes needs --verify" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("raw", ["not json {", "null", "[1, 2]"])
def test_an_ep_meta_that_is_not_a_json_object_is_ignored_with_a_warning(
    tmp_path, lift_demo_file, edited_copy, raw, caplog
):
    """Only this project's own entries are read from ``ep_meta``: a third-party file's odd one does not stop it."""
    from conversion.to_lerobot.robomimic_reader import RobomimicFile

    def edit(f):
        f["data/demo_1"].attrs["ep_meta"] = raw
        del f["data/demo_0"].attrs["ep_meta"]

    path = edited_copy(lift_demo_file, tmp_path / "odd_ep_meta.hdf5", edit)
    with RobomimicFile(path) as source:
        assert source.read_demo("demo_0").ep_meta == {}
        assert "demo_0" not in caplog.text
        assert source.read_demo("demo_1").ep_meta == {}
        assert "demo 'demo_1': attrs/ep_meta is not a JSON object; ignored" in caplog.text
        assert source.read_demo("demo_2").ep_meta.get("operator"), "a generated demo's ep_meta is read"
