"""The installed package as a newcomer meets it: LeRobot's commands start without torchcodec's traceback, and
LeRobot's eval videos are still written."""

import json
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parent.parent


def test_graphdiff_train_help_prints_no_traceback():
    proc = subprocess.run(
        [str(BIN / "graphdiff-train"), "--help"], capture_output=True, text=True, timeout=300, check=False
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert out.startswith("usage: graphdiff-train"), out[:3000]
    assert "Traceback" not in out
    assert "libtorchcodec" not in out and "Could not load" not in out
    assert "Falling back to 'pyav'" not in out and "falling back to 'pyav'" not in out


def test_lerobot_eval_videos_are_written_and_decoded(tmp_path):
    """lerobot-eval writes its videos with ``lerobot.utils.io_utils.write_video`` (PyAV); LeRobot's default
    decoder (torchcodec once FFmpeg's libraries are there, PyAV otherwise) reads them back."""
    from lerobot.datasets.video_utils import decode_video_frames
    from lerobot.utils.import_utils import get_safe_default_video_backend
    from lerobot.utils.io_utils import write_video

    frames = [np.full((48, 64, 3), 25 * i, np.uint8) for i in range(8)]
    path = tmp_path / "eval_episode_0.mp4"
    write_video(path, frames, fps=8)
    assert path.stat().st_size > 0
    decoded = decode_video_frames(path, [0.0, 0.5], tolerance_s=0.05, backend=get_safe_default_video_backend())
    assert tuple(decoded.shape) == (2, 3, 48, 64)
    assert abs(float(decoded[1].mean()) * 255 - 100) < 5  # frame 4 of a ramp in steps of 25


@pytest.mark.slow
def test_a_wheel_installed_elsewhere_runs_the_quick_job_and_the_converter(tmp_path, check_quick_job):
    """Built from the repository and installed non-editable into a fresh virtual environment (which reuses
    ``.venv``'s dependencies through a path entry, not its editable install), ``graphdiff-main --quick`` and
    ``graphdiff-convert`` run from another directory and use the configs the wheel installed. The quick job gets
    every check of the in-repository one (which runs ARGG's)."""
    wheel_dir, fresh, elsewhere = tmp_path / "wheel", tmp_path / "fresh", tmp_path / "elsewhere"
    elsewhere.mkdir()
    # Built from a copy of the tracked files: an in-tree build leaves build/ in the checkout, whose stale modules a
    # later wheel would pack.
    source = tmp_path / "source"
    for name in _run(["git", "ls-files"], cwd=REPO).splitlines():
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, source / name)
    _run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w", wheel_dir, source]
    )
    (wheel,) = wheel_dir.glob("lerobot_policy_graphdiff-*.whl")
    _run([sys.executable, "-m", "venv", "--without-pip", fresh])
    python = fresh / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", python, "install", "--quiet", "--no-deps", "--no-index", wheel])
    site_packages = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"]).strip())
    (site_packages / "reuse_dev_venv.pth").write_text(sysconfig.get_path("purelib") + "\n")

    imports = "import lerobot_graphdiff, conversion; print(lerobot_graphdiff.__file__, conversion.__file__)"
    where = _run([python, "-c", imports], cwd=elsewhere)  # not the checkout: python -c imports from the cwd
    assert all(Path(path).is_relative_to(site_packages) for path in where.split()), where

    job = elsewhere / "job"
    out = _run(
        [fresh / "bin" / "graphdiff-main", "--quick", "--policy", "graphddpm", "--output-dir", job], cwd=elsewhere
    )
    check_quick_job(out, job, "graphddpm", fresh / "bin")
    train_command = (job / "logs" / "train.log").read_text().splitlines()[0]
    installed_config = fresh / "share" / "lerobot_graphdiff" / "configs" / "graphddpm_lift.json"
    assert f"--config_path={installed_config}" in train_command, train_command
    assert str(REPO) not in train_command

    (demos,) = job.glob("demos/*.hdf5")
    _run([fresh / "bin" / "graphdiff-convert", "--input", demos, "--output", elsewhere / "converted"], cwd=elsewhere)
    info = json.loads((elsewhere / "converted" / "meta" / "info.json").read_text())
    assert info["total_episodes"] > 0


def _run(cmd: list, cwd: Path | None = None) -> str:
    proc = subprocess.run(
        [str(part) for part in cmd], capture_output=True, text=True, timeout=900, cwd=cwd, check=False
    )
    assert proc.returncode == 0, f"{cmd}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout
