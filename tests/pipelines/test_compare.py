"""graphdiff-compare: a graph policy vs LeRobot diffusion at equal steps and equal wall-clock, at smoke-test size."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_graphdiff.pipelines.compare import (
    ComparisonRow,
    TrainingClock,
    format_table,
    seconds_for,
    steps_within,
    training_clock,
    warmup_within,
)
from lerobot_graphdiff.pipelines.training_stage import RESUMED_AT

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


def test_a_resumed_log_is_timed_as_if_the_run_had_not_stopped():
    """The stopped run logged windows 1-3 and saved at step 2; the resumed run trains step 3 again (and 4)."""
    window = "updt_s:{:.3f} data_s:0.000"
    stopped = [window.format(1.0), window.format(2.0), window.format(100.0)]
    resumed = [window.format(3.0), window.format(4.0)]
    log = "\n".join([*stopped, "", f"{RESUMED_AT}2", "$ graphdiff-train --resume=true", *resumed])
    assert training_clock(log, log_freq=1) == pytest.approx({1: 1.0, 2: 3.0, 3: 6.0, 4: 10.0})
    # stopped right after its checkpoint, then again at the same one: each step counted once
    nothing_past = "\n".join([*stopped[:2], f"{RESUMED_AT}2", *resumed[:1], f"{RESUMED_AT}2", *resumed])
    assert training_clock(nothing_past, log_freq=1) == pytest.approx({1: 1.0, 2: 3.0, 3: 6.0, 4: 10.0})
    with pytest.raises(ValueError, match="resumes at step 5"):
        training_clock("\n".join([*stopped, f"{RESUMED_AT}5"]), log_freq=1)


def test_steps_within_extrapolates_the_steady_rate_after_the_first_window():
    clock = {10: 30.0, 20: 40.0, 30: 50.0}  # start-up in the first window, then 1 s per step
    assert steps_within(clock, budget_s=50.0) == 30
    assert steps_within(clock, budget_s=1030.0) == 1010
    assert steps_within(clock, budget_s=15.0) == 5  # within the first window: its own mean rate
    assert steps_within(clock, budget_s=0.1) == 1
    assert steps_within({4: 8.0}, budget_s=20.0) == 10  # one window only: its mean rate


def test_seconds_for_is_the_time_that_steps_within_inverts():
    clock = {10: 30.0, 20: 40.0, 30: 50.0}
    assert seconds_for(clock, 30) == pytest.approx(50.0)
    assert seconds_for(clock, 1010) == pytest.approx(1030.0)
    assert seconds_for(clock, 5) == pytest.approx(15.0)
    for steps in (3, 10, 57, 4000):
        assert steps_within(clock, seconds_for(clock, steps) + 1e-9) == steps


def test_a_timed_run_of_the_predicted_steps_fits_the_budget():
    """The timing run's rate predicts a longer run of the same policy: fed the same per-step times, the run of
    ``steps_within`` steps ends within the budget."""

    def clock_of(steps: int, log_freq: int) -> dict[int, float]:
        clock = TrainingClock(log_freq)
        for window in range(steps // log_freq):
            clock.feed(f"step:{window} updt_s:{3.0 if window == 0 else 2.0:.3f} data_s:0.100")
        return clock.seconds

    budget = 1000.0
    steps = steps_within(clock_of(60, 10), budget)
    assert steps == 10 + int((budget - 31.0) / 2.1)
    long_run = clock_of(steps, 1)
    assert budget - 21.0 < long_run[steps] <= budget  # within one timing window of the budget


@pytest.mark.parametrize("steps, default, expected", [(20000, 500, 500), (940, 500, 94), (4, 500, 1)])
def test_warmup_is_at_most_a_tenth_of_the_run(steps, default, expected):
    assert warmup_within(steps, default) == expected


def test_the_table_counts_unstable_episodes():
    row = ComparisonRow("GraphDDPM", "reference", 100, 12.0, 50.0, 3, 20.0, "ckpt", "eval")
    header, line = format_table([row]).splitlines()
    assert re.search(r"success %\s+unstable\s+chunk latency", header)
    assert re.search(r"^GraphDDPM\s+100\s+12.0 s\s+50.0\s+3\s+20.0 ms$", line)


@pytest.mark.slow
def test_quick_compare_prints_both_policies_at_equal_steps_and_wall_clock_and_a_rerun_reuses_the_trainings(
    tmp_path,
):
    out = tmp_path / "compare"
    cmd = [
        str(Path(sys.executable).parent / "graphdiff-compare"),
        "--quick",
        "--policy",
        "argg",
        "--warmup-steps",
        "2",
        "--output-dir",
        str(out),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    table = proc.stdout.split("== graphdiff-compare summary")[-1]
    for name in ("ARGG", r"Diffusion \(equal steps\)", r"Diffusion \(equal wall-clock\)"):
        assert re.search(rf"^{name}\s+\d+\s+[\d.]+ (s|min)\s+[\d.]+\s+[0-2]\s+[\d.]+ ms$", table, re.M), table

    summary = json.loads((out / "compare.json").read_text())
    rows = {row["comparison"]: row for row in summary["rows"]}
    graph, same_steps, same_time = rows["reference"], rows["equal steps"], rows["equal wall-clock"]
    assert graph["policy"] == "ARGG" and same_steps["policy"] == same_time["policy"] == "Diffusion"
    assert graph["train_steps"] == same_steps["train_steps"] == 4
    assert summary["eval_episodes"] == 2 and summary["eval_sampler"]["num_inference_steps"] == 10
    assert "--policy.use_amp=false" in summary["eval_policy_overrides"]
    for row in summary["rows"]:
        assert json.loads((Path(row["eval_dir"]) / "eval_info.json").read_text())["overall"]["n_episodes"] == 2
        assert 0.0 <= row["success_pc"] <= 100.0 and row["chunk_latency_ms"] > 0
        assert 0 <= row["unstable_episodes"] <= 2

    # The times are the train logs' own, and the equal-wall-clock run is sized by the two policies' timing runs:
    # diffusion gets the steps that fit in the time the graph policy's 4 steps take at the graph's timed speed.
    def seconds(name: str, steps: int) -> float:
        log = (out / "logs" / f"train_{name}.log").read_text()
        return training_clock(log, log_freq=1)[steps]

    assert graph["train_seconds"] == pytest.approx(seconds("argg", 4))
    assert same_steps["train_seconds"] == pytest.approx(seconds("diffusion_equal_steps", 4))
    timing = {
        kind: training_clock((out / "logs" / f"train_{kind}_timing.log").read_text(), log_freq=1)
        for kind in ("graph", "diffusion")
    }
    for kind, clock in timing.items():
        assert summary["timing"][kind]["steps"] == 4
        assert summary["timing"][kind]["seconds"] == pytest.approx(clock[4])
    assert summary["equal_time_budget_s"] == pytest.approx(seconds_for(timing["graph"], 4))
    assert same_time["train_steps"] == steps_within(timing["diffusion"], summary["equal_time_budget_s"])
    assert same_time["train_seconds"] == pytest.approx(seconds("diffusion_equal_time", same_time["train_steps"]))
    # Its own run, its own schedule: one checkpoint at its last step, the LR decayed to the end there.
    equal_time_config = json.loads(Path(same_time["checkpoint"], "train_config.json").read_text())
    assert equal_time_config["steps"] == same_time["train_steps"]
    assert Path(same_time["checkpoint"]).parents[2].name == "train_diffusion_equal_time"
    assert Path(same_steps["checkpoint"]).parents[2].name == "train_diffusion_equal_steps"

    # diffusion saw the two state vectors only (not the graph columns), with the environment state normalized.
    config = json.loads(Path(same_steps["checkpoint"], "config.json").read_text())
    assert config["type"] == "diffusion"
    assert set(config["input_features"]) == {"observation.state", "observation.environment_state"}
    assert config["normalization_mapping"]["ENV"] == "MIN_MAX"
    assert (config["horizon"], config["n_action_steps"], config["n_obs_steps"]) == (16, 8, 2)
    # --warmup-steps reached both policies' LR schedules
    for row in (graph, same_steps, same_time):
        train_config = json.loads(Path(row["checkpoint"], "train_config.json").read_text())
        assert train_config["policy"]["scheduler_warmup_steps"] == 2, row["policy"]

    # A rerun trains nothing and times nothing again: the finished trainings and the timing are reused, so the
    # equal-wall-clock run keeps its step count; only the evaluations run again.
    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stdout[-3000:] + rerun.stderr[-3000:]
    assert rerun.stdout.count("an earlier run of the job trained it with the same inputs") == 3, rerun.stdout
    assert "reused the timings of an earlier run" in rerun.stdout
    again = {row["comparison"]: row for row in json.loads((out / "compare.json").read_text())["rows"]}
    for comparison, row in rows.items():
        assert (again[comparison]["train_steps"], again[comparison]["train_seconds"]) == (
            row["train_steps"],
            row["train_seconds"],
        )


def test_diffusion_trains_with_the_graph_runs_seed_also_from_a_config_without_one(tmp_path, monkeypatch):
    """lerobot-train's default seed for both runs when ``--config`` names none (the graph run gets it from
    lerobot-train itself)."""
    from lerobot.configs.train import TrainPipelineConfig

    from lerobot_graphdiff.pipelines import compare
    from lerobot_graphdiff.pipelines.job_config import QUICK

    config = tmp_path / "mine.json"
    config.write_text(json.dumps({"policy": {"type": "argg"}, "steps": 4}))
    seeds = []

    class Stop(Exception):
        pass

    def diffusion_args(data, quick, seed):
        seeds.append(seed)
        raise Stop

    monkeypatch.setattr(compare, "prepare_data", lambda *args, **kwargs: None)
    monkeypatch.setattr(compare, "diffusion_policy_args", diffusion_args)
    with pytest.raises(Stop):
        compare.run_comparison(
            tmp_path / "job", task="Lift", policy="argg", config=config, size=QUICK, quick=True, num_demos=2,
            steps=4, episodes=2, seed=0,
        )  # fmt: skip
    assert seeds == [TrainPipelineConfig.seed]
