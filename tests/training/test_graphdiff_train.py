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


def _stop_and_resume(out: Path, tmp_path: Path, step: int, final: int = 6) -> tuple[str, Path]:
    """Run ``out`` as if it had stopped after its step-``step`` checkpoint (its step-``final`` checkpoint moved aside),
    then resumed with ``--resume``: (the resumed run's log, the moved checkpoint)."""
    checkpoints = out / "checkpoints"
    uninterrupted = tmp_path / "uninterrupted"
    (checkpoints / f"{final:06d}").rename(uninterrupted)
    (checkpoints / "last").unlink()
    (checkpoints / "last").symlink_to(f"{step:06d}")
    train_config = checkpoints / f"{step:06d}" / "pretrained_model" / "train_config.json"
    return _train("graphdiff-train", [f"--config_path={train_config}", "--resume=true"]), uninterrupted


def _assert_resumed_as_uninterrupted(resumed_log: str, losses: list[float], step: int, uninterrupted: Path, out: Path):
    """The resumed run logged the uninterrupted run's later steps and losses and ended with its weights and optimizer
    state."""
    steps = [int(x) for x in re.findall(r"step:(\d+) .*?loss:", resumed_log)]
    assert steps == list(range(step + 1, len(losses) + 1)), resumed_log[-2000:]
    assert _losses(resumed_log) == losses[step:]
    final = out / "checkpoints" / f"{len(losses):06d}"
    assert _assert_same_tensors(
        uninterrupted / "pretrained_model/model.safetensors", final / "pretrained_model/model.safetensors"
    )
    _assert_same_tensors(
        uninterrupted / "training_state/optimizer_state.safetensors",
        final / "training_state/optimizer_state.safetensors",
    )


@pytest.mark.parametrize("policy", sorted(RESUMED_POLICIES))
def test_a_resumed_run_equals_an_uninterrupted_one(lift_dataset, tmp_path, tiny_policy_flags, policy):
    """A 6-step run stopped after its step-3 checkpoint and resumed (--resume, the fused optimizer reloaded) ends
    with the uninterrupted run's weights, EMA weights, optimizer state and losses."""
    flags = [*tiny_policy_flags[policy], *RESUMED_POLICIES[policy], "--steps=6", "--save_freq=3"]
    out = tmp_path / "run"
    _, losses = _run("graphdiff-train", lift_dataset, out, flags, 6, policy)
    assert '"type": "adamw_fused"' in (out / "checkpoints/000003/pretrained_model/train_config.json").read_text()
    resumed_log, uninterrupted = _stop_and_resume(out, tmp_path, 3)
    _assert_resumed_as_uninterrupted(resumed_log, losses, 3, uninterrupted, out)
    weights = load_file(out / "checkpoints/000006/pretrained_model/model.safetensors")
    assert any(key.startswith("ema_model.") for key in weights), "the EMA weights are part of the checkpoint"


@pytest.mark.parametrize("step, position", [(3, "sample {half}"), (4, "sample 0")], ids=["mid_epoch", "epoch_start"])
def test_a_run_resumed_past_its_first_epoch_equals_an_uninterrupted_one(
    lift_dataset, tmp_path, tiny_graphddpm_flags, step, position
):
    """Epochs of two batches (one episode, half of its frames per batch): resumed mid-way through epoch 1 or at the
    start of epoch 2, the run goes on with the uninterrupted run's shuffles and random stream."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(lift_dataset.repo_id, root=lift_dataset.root)
    frames = int(meta.episodes[0]["length"])
    half = -(-frames // 2)
    flags = [*tiny_graphddpm_flags, "--dataset.episodes=[0]", "--policy.drop_n_last_frames=0", f"--batch_size={half}"]
    out = tmp_path / "run"
    _, losses = _run("graphdiff-train", lift_dataset, out, [*flags, "--steps=6", f"--save_freq={step}"], 6)
    resumed_log, uninterrupted = _stop_and_resume(out, tmp_path, step)
    assert f"Resuming data order at epoch {step // 2}, {position.format(half=half)}" in resumed_log
    _assert_resumed_as_uninterrupted(resumed_log, losses, step, uninterrupted, out)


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
