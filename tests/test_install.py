"""The installed package as a newcomer meets it: LeRobot's commands start without torchcodec's traceback, and
LeRobot's eval videos are still written."""

import subprocess
import sys
from pathlib import Path

import numpy as np

BIN = Path(sys.executable).parent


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
