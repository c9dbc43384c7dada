"""`graphdiff-train` is lerobot-train with cached items: same checkpoints, same loss for the same seed."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
ARGS = [
    "--policy.type=graphddpm",
    "--num_workers=0",
    "--batch_size=8",
    "--steps=4",
    "--save_freq=4",
    "--log_freq=1",
    "--seed=7",
    "--wandb.enable=false",
]

pytestmark = pytest.mark.slow


def _train(script: str, args: list[str]) -> str:
    """Run a train CLI of the venv offline; its log (the run must succeed)."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    result = subprocess.run(
        [str(Path(sys.executable).with_name(script)), *args],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    log = result.stdout + result.stderr
    assert result.returncode == 0, log[-4000:]
    return log


def _run(script: str, dataset, output_dir: Path, flags: list[str]) -> tuple[str, list[float]]:
    log = _train(
        script,
        [*ARGS, *flags, f"--dataset.repo_id={dataset.repo_id}", f"--dataset.root={dataset.root}",
         f"--output_dir={output_dir}"],
    )  # fmt: skip
    checkpoint = output_dir / "checkpoints" / "000004" / "pretrained_model"
    assert (checkpoint / "model.safetensors").is_file() and (checkpoint / "policy_preprocessor.json").is_file()
    return log, [float(x) for x in re.findall(r"step:\d+ .*?loss:([0-9.]+)", log)]


def test_same_losses_as_lerobot_train(lift_dataset, tmp_path, tiny_graphddpm_flags):
    cached_log, cached = _run("graphdiff-train", lift_dataset, tmp_path / "cached", tiny_graphddpm_flags)
    _, plain = _run("lerobot-train", lift_dataset, tmp_path / "plain", tiny_graphddpm_flags)
    assert "Cached" in cached_log and "dataset items in memory" in cached_log
    assert len(cached) == len(plain) == 4
    assert cached == plain  # same seed, same items in the same order: identical training


def test_resume_restores_the_fused_optimizer(lift_dataset, tmp_path, tiny_graphddpm_flags):
    """A checkpoint's train config names the plugin's ``adamw_fused`` optimizer; --resume parses it, reloads the
    optimizer state and carries on from step 4."""
    out = tmp_path / "run"
    _run("graphdiff-train", lift_dataset, out, tiny_graphddpm_flags)
    train_config = out / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    assert '"type": "adamw_fused"' in train_config.read_text()
    log = _train("graphdiff-train", [f"--config_path={train_config}", "--resume=true", "--steps=6", "--save_freq=6"])
    steps = [int(x) for x in re.findall(r"step:(\d+) .*?loss:", log)]
    assert steps == [5, 6], log[-2000:]
    assert (out / "checkpoints" / "000006" / "pretrained_model" / "model.safetensors").is_file()
