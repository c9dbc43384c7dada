"""`graphdiff-train` is lerobot-train with cached items: same checkpoints, same loss for the same seed."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

REPO_ROOT = Path(__file__).resolve().parents[2]
ARGS = [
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


def _run(
    script: str, dataset, output_dir: Path, flags: list[str], steps: int = 4, policy: str = "graphddpm"
) -> tuple[str, list[float]]:
    log = _train(
        script,
        [f"--policy.type={policy}", *ARGS, *flags, f"--dataset.repo_id={dataset.repo_id}", f"--dataset.root={dataset.root}",
         f"--output_dir={output_dir}"],
    )  # fmt: skip
    checkpoint = output_dir / "checkpoints" / f"{steps:06d}" / "pretrained_model"
    assert (checkpoint / "model.safetensors").is_file() and (checkpoint / "policy_preprocessor.json").is_file()
    return log, _losses(log)


def _losses(log: str) -> list[float]:
    return [float(x) for x in re.findall(r"step:\d+ .*?loss:([0-9.]+)", log)]


def _assert_same_tensors(a: Path, b: Path) -> int:
    """Every tensor of safetensors file ``a`` equals ``b``'s (same keys); the number of tensors."""
    return _assert_same_tensors_in(load_file(a), load_file(b), a.name)


def _assert_same_tensors_in(left: dict, right: dict, name: str = "") -> int:
    assert sorted(left) == sorted(right)
    for key in left:
        torch.testing.assert_close(left[key], right[key], rtol=0, atol=0, msg=f"{name}: {key}")
    return len(left)


def test_same_checkpoint_as_lerobot_train(lift_dataset, tmp_path, tiny_graphddpm_flags):
    """With ``--dataset.episodes`` as graphdiff-main passes it: same losses and bit-identical checkpoint tensors."""
    episodes = ["--dataset.episodes=[0,2]"]
    cached_log, cached = _run("graphdiff-train", lift_dataset, tmp_path / "cached", [*tiny_graphddpm_flags, *episodes])
    _, plain = _run("lerobot-train", lift_dataset, tmp_path / "plain", [*tiny_graphddpm_flags, *episodes])
    assert "Cached" in cached_log and "dataset items in memory" in cached_log
    assert len(cached) == len(plain) == 4
    assert cached == plain  # same seed, same items in the same order: identical training
    checkpoint = Path("checkpoints") / "000004"
    for name in ("pretrained_model/model.safetensors", "training_state/optimizer_state.safetensors"):
        _assert_same_tensors(tmp_path / "cached" / checkpoint / name, tmp_path / "plain" / checkpoint / name)


# ARGG as the Square and Transport configs train it: bfloat16 autocast, and random scored generation steps per batch.
RESUMED_POLICIES = {"graphddpm": [], "argg": ["--policy.use_amp=true", "--policy.loss_steps=2"]}


@pytest.mark.parametrize("policy", sorted(RESUMED_POLICIES))
def test_a_resumed_run_equals_an_uninterrupted_one(lift_dataset, tmp_path, tiny_policy_flags, policy):
    """A 6-step run stopped after its step-3 checkpoint and resumed (--resume, the fused optimizer reloaded) ends
    with the uninterrupted run's weights, EMA weights, optimizer state and losses."""
    flags = [*tiny_policy_flags[policy], *RESUMED_POLICIES[policy], "--steps=6", "--save_freq=3"]
    out = tmp_path / "run"
    log, losses = _run("graphdiff-train", lift_dataset, out, flags, 6, policy)
    checkpoints = out / "checkpoints"
    uninterrupted = tmp_path / "uninterrupted"
    (checkpoints / "000006").rename(uninterrupted)  # as if the run had stopped after step 3
    (checkpoints / "last").unlink()
    (checkpoints / "last").symlink_to("000003")
    train_config = checkpoints / "000003" / "pretrained_model" / "train_config.json"
    assert '"type": "adamw_fused"' in train_config.read_text()
    resumed_log = _train("graphdiff-train", [f"--config_path={train_config}", "--resume=true"])
    steps = [int(x) for x in re.findall(r"step:(\d+) .*?loss:", resumed_log)]
    assert steps == [4, 5, 6], resumed_log[-2000:]
    assert _losses(resumed_log) == losses[3:]
    tensors = _assert_same_tensors(
        uninterrupted / "pretrained_model/model.safetensors", checkpoints / "000006/pretrained_model/model.safetensors"
    )
    assert tensors > 0
    _assert_same_tensors(
        uninterrupted / "training_state/optimizer_state.safetensors",
        checkpoints / "000006/training_state/optimizer_state.safetensors",
    )
    weights = load_file(checkpoints / "000006/pretrained_model/model.safetensors")
    assert any(key.startswith("ema_model.") for key in weights), "the EMA weights are part of the checkpoint"


def _processor_state(checkpoint: Path) -> dict[str, torch.Tensor]:
    """The statistics of a checkpoint's normaliser and unnormaliser, by file and key."""
    state = {}
    for pattern in (
        "policy_preprocessor_step_*_normalizer_processor",
        "policy_postprocessor_step_*_unnormalizer_processor",
    ):
        (path,) = checkpoint.glob(f"{pattern}.safetensors")
        state.update({f"{pattern}/{key}": value for key, value in load_file(path).items()})
    return state


def test_a_fine_tuned_graph_policy_keeps_its_checkpoints_statistics(lift_dataset, tiny_checkpoint, tmp_path):
    """Fine-tuning from ``--policy.path`` on other episodes, lerobot-train rebuilds the processors with those
    episodes' raw statistics; graphdiff-train keeps the checkpoint's (floored, and consistent with its position
    scaling), as a resumed run does."""
    config = json.loads((tiny_checkpoint / "train_config.json").read_text())
    args = [
        f"--policy.path={tiny_checkpoint}",
        "--policy.push_to_hub=false",
        f"--dataset.repo_id={lift_dataset.repo_id}",
        f"--dataset.root={lift_dataset.root}",
        f"--dataset.episodes={json.dumps(config['dataset']['episodes'][:2])}",  # a subset: other statistics
        "--steps=1",
        "--save_freq=1",
        "--batch_size=4",
        "--num_workers=0",
        "--wandb.enable=false",
    ]
    fine_tuned = {}
    for script in ("graphdiff-train", "lerobot-train"):
        _train(script, [*args, f"--output_dir={tmp_path / script}"])
        fine_tuned[script] = _processor_state(tmp_path / script / "checkpoints" / "000001" / "pretrained_model")
    original = _processor_state(tiny_checkpoint)
    assert _assert_same_tensors_in(original, fine_tuned["graphdiff-train"]) > 0
    raw = fine_tuned["lerobot-train"]
    assert any(not torch.equal(raw[key], original[key]) for key in original)  # the premise: other statistics
    # ... among them ranges narrower than the floor (the robot nodes' rot6d columns are constant zeros).
    key, floor = "policy_preprocessor_step_*_normalizer_processor/observation.graph.node_features", 0.1
    assert config["policy"]["min_normalization_range"] == floor
    assert bool(((raw[f"{key}.max"] - raw[f"{key}.min"]) < floor - 1e-6).any())
    assert bool(((original[f"{key}.max"] - original[f"{key}.min"]) >= floor - 1e-6).all())
