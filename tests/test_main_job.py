"""The README's main job, at smoke-test size: demos -> dataset -> lerobot-train -> lerobot-eval -> summary."""

import re
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.slow
def test_quick_main_job_prints_a_measured_success_rate(tmp_path):
    out = tmp_path / "main"
    proc = subprocess.run(
        [str(Path(sys.executable).parent / "graphdiff-main"), "--quick", "--output-dir", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = proc.stdout.split("== graphdiff-main summary ==")[-1]
    rate = re.search(r"success rate\s+([\d.]+) % over 2 episodes", summary)
    assert rate and 0.0 <= float(rate.group(1)) <= 100.0
    assert re.search(r"inference latency\s+[\d.]+ ms per action chunk", summary)
    assert (out / "eval" / "eval_info.json").is_file()
    assert list((out / "eval" / "videos").rglob("*.mp4"))
    assert (out / "train" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
