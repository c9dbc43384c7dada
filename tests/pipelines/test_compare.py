"""graphdiff-compare: GraphDDPM vs LeRobot diffusion at equal steps and equal wall-clock, at smoke-test size."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_graphdiff.pipelines.compare import (
    CheckpointPruner,
    ComparisonRow,
    checkpoint_schedule,
    checkpoint_steps,
    equal_time_step,
    format_table,
    training_clock,
)

# Two metrics lines in lerobot-train 0.6.1's format (log_freq 500); the step field is rounded ("1K").
LOG = (
    "INFO 2026-12-12 07:50:23 ot_train.py:641 step:500 smpl:32K ep:700 epch:3.1 loss:0.071 grdn:0.137 "
    "lr:9.9e-05 updt_s:0.140 data_s:0.460 smp/s:107\n"
    "INFO 2026-12-12 07:50:23 ot_train.py:687 Checkpoint policy after step 500\n"
    "Training:  10%|█ | 1000/10000 [20:00<3:00:00]INFO 2026-12-12 08:00:23 ot_train.py:641 step:1K smpl:64K "
    "ep:1K epch:6.2 loss:0.051 grdn:0.101 lr:9.8e-05 updt_s:0.150 data_s:0.450 smp/s:106\n"
)


def test_training_clock_sums_update_and_data_time_per_window():
    clock = training_clock(LOG, log_freq=500)
    assert clock == pytest.approx({500: 300.0, 1000: 600.0})


def test_equal_time_step_is_the_last_checkpoint_within_the_budget():
    clock = {100: 50.0, 200: 100.0, 300: 150.0}
    assert equal_time_step(clock, [100, 200, 300], budget_s=120.0) == 200
    assert equal_time_step(clock, [100, 200, 300], budget_s=100.0) == 200
    assert equal_time_step(clock, [100, 200, 300], budget_s=1000.0) == 300
    assert equal_time_step(clock, [100, 200, 300], budget_s=10.0) == 100  # none fits: the first one


@pytest.mark.parametrize(
    "steps, checkpoints, expected",
    [
        (20000, 120, (160, 160)),
        (20000, 150, (125, 125)),
        (20000, 10, (2000, 1000)),
        (5000, 120, (40, 40)),
        (4, 120, (1, 1)),
    ],
)
def test_checkpoint_schedule_times_every_checkpoint_without_logging_every_step(steps, checkpoints, expected):
    """gcd(save_freq, steps) gave log_freq 2 for 20000 steps and 120 checkpoints (1 for 150): a log line a step."""
    save_freq, log_freq = checkpoint_schedule(steps, checkpoints)
    assert (save_freq, log_freq) == expected
    assert steps % log_freq == 0 and save_freq % log_freq == 0  # every checkpoint (and the last step) is logged


def _metrics_line(update_s: float) -> str:
    return f"INFO 2026-12-12 07:50:23 ot_train.py:641 step:1 loss:0.07 updt_s:{update_s:.3f} data_s:0.000"


def _finish_checkpoint(train_dir: Path, step: int) -> None:
    """What lerobot-train does after logging "Checkpoint policy after step N": write it, then point `last` at it."""
    root = train_dir / "checkpoints"
    (root / f"{step:06d}" / "pretrained_model").mkdir(parents=True)
    last = root / "last"
    if last.is_symlink():
        last.unlink()
    last.symlink_to(f"{step:06d}")


def test_the_pruner_keeps_what_last_points_at_and_never_rereads_the_log(tmp_path, monkeypatch):
    pruner = CheckpointPruner(tmp_path, log_freq=1, budget_s=1.5)  # each step takes 1 s: step 1 is the candidate
    with monkeypatch.context() as patch:
        patch.setattr(Path, "read_text", lambda *a, **k: pytest.fail("the pruner re-read a file"))
        for step in (1, 2, 3, 4):
            pruner(_metrics_line(1.0))
            pruner(f"INFO 2026-12-12 07:50:23 ot_train.py:687 Checkpoint policy after step {step}")
            last = tmp_path / "checkpoints" / "last"
            assert step == 1 or last.resolve().is_dir(), f"`last` points at a deleted checkpoint at step {step}"
            _finish_checkpoint(tmp_path, step)
        assert checkpoint_steps(tmp_path) == [1, 3, 4]  # the candidate, the one before the newest, the newest
        pruner.prune(4)
    assert checkpoint_steps(tmp_path) == [1, 4]
    assert pruner.clock.seconds == pytest.approx({1: 1.0, 2: 2.0, 3: 3.0, 4: 4.0})


def test_the_table_counts_unstable_episodes():
    row = ComparisonRow("GraphDDPM", "reference", 100, 12.0, 50.0, 3, 20.0, "ckpt", "eval")
    header, line = format_table([row]).splitlines()
    assert re.search(r"success %\s+unstable\s+chunk latency", header)
    assert re.search(r"^GraphDDPM\s+100\s+12.0 s\s+50.0\s+3\s+20.0 ms$", line)


@pytest.mark.slow
def test_quick_compare_prints_both_policies_at_equal_steps_and_wall_clock(tmp_path):
    out = tmp_path / "compare"
    proc = subprocess.run(
        [
            str(Path(sys.executable).parent / "graphdiff-compare"),
            "--quick",
            "--warmup-steps",
            "2",
            "--output-dir",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    table = proc.stdout.split("== graphdiff-compare summary")[-1]
    for name in ("GraphDDPM", r"Diffusion \(equal steps\)", r"Diffusion \(equal wall-clock\)"):
        assert re.search(rf"^{name}\s+\d+\s+[\d.]+ (s|min)\s+[\d.]+\s+[0-2]\s+[\d.]+ ms$", table, re.M), table

    summary = json.loads((out / "compare.json").read_text())
    rows = {row["comparison"]: row for row in summary["rows"]}
    graph, same_steps, same_time = rows["reference"], rows["equal steps"], rows["equal wall-clock"]
    assert graph["policy"] == "GraphDDPM" and same_steps["policy"] == same_time["policy"] == "Diffusion"
    assert graph["train_steps"] == same_steps["train_steps"] == 4
    assert summary["eval_episodes"] == 2 and summary["eval_sampler"]["num_inference_steps"] == 10
    for row in summary["rows"]:
        assert json.loads((Path(row["eval_dir"]) / "eval_info.json").read_text())["overall"]["n_episodes"] == 2
        assert 0.0 <= row["success_pc"] <= 100.0 and row["chunk_latency_ms"] > 0
        assert 0 <= row["unstable_episodes"] <= 2

    # The times are the train logs' own (log_freq 1 here), and the wall-clock pick respects GraphDDPM's time.
    graph_clock = training_clock((out / "logs" / "train_graphddpm.log").read_text(), log_freq=1)
    diffusion_clock = training_clock((out / "logs" / "train_diffusion.log").read_text(), log_freq=1)
    assert graph["train_seconds"] == pytest.approx(graph_clock[4])
    assert same_steps["train_seconds"] == pytest.approx(diffusion_clock[4])
    assert same_time["train_seconds"] == pytest.approx(diffusion_clock[same_time["train_steps"]])
    later = [s for s in diffusion_clock if s > same_time["train_steps"]]
    assert same_time["train_seconds"] <= graph["train_seconds"] or same_time["train_steps"] == 1
    assert all(diffusion_clock[s] > graph["train_seconds"] for s in later)

    # Only the equal-wall-clock candidate and the newest diffusion checkpoint are kept on disk.
    assert set(checkpoint_steps(out / "train" / "diffusion")) == {same_time["train_steps"], 4}

    # diffusion saw the two state vectors only (not the graph columns), with the environment state normalized.
    config = json.loads(Path(same_steps["checkpoint"], "config.json").read_text())
    assert config["type"] == "diffusion"
    assert set(config["input_features"]) == {"observation.state", "observation.environment_state"}
    assert config["normalization_mapping"]["ENV"] == "MIN_MAX"
    assert (config["horizon"], config["n_action_steps"], config["n_obs_steps"]) == (16, 8, 2)
    # --warmup-steps reached both policies' LR schedules
    for row in (graph, same_steps):
        train_config = json.loads(Path(row["checkpoint"], "train_config.json").read_text())
        assert train_config["policy"]["scheduler_warmup_steps"] == 2, row["policy"]
