"""The whole ``graphdiff-main`` pipeline at smoke-test size on every task (demos -> dataset -> lerobot-train ->
lerobot-eval -> summary), ARGG; GraphDDPM's quick job runs from a wheel install (tests/test_install.py)."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_graphdiff.graph.spec import TASKS

GRAPHDIFF_MAIN = str(Path(sys.executable).parent / "graphdiff-main")


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_quick_main_job_prints_a_measured_success_rate(tmp_path, check_quick_job, fast_demo_seed, task):
    """ARGG on every task; GraphDDPM's quick job runs from a wheel install (tests/test_install.py) with the same
    checks. The training seed given reaches lerobot-train's config, the demo seed the demo stage."""
    out = tmp_path / "main"
    proc = subprocess.run(
        [GRAPHDIFF_MAIN, "--quick", "--policy", "argg", "--task", task, "--train-seed", "7", "--output-dir", str(out)]
        + ["--demo-seed", str(fast_demo_seed(task))],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    check_quick_job(proc.stdout, out, "argg", Path(sys.executable).parent, task=task)
    assert re.search(r"training\s+4 steps, seed 7", proc.stdout)
    train_config = out / "train" / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    assert json.loads(train_config.read_text())["seed"] == 7
    assert json.loads((out / "stages" / "demos.json").read_text())["inputs"]["seed"] == fast_demo_seed(task)
