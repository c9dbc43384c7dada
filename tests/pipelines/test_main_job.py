"""The main job's pipeline: its config choice, stage console and logs, reusable data stages, resumed trainings. The
whole pipeline at smoke-test size per task is tests/pipelines/test_main_job_quick.py (a file of its own, so that
pytest-xdist runs it beside this one); the command's options and output directory checks are tested in
tests/scripts/test_graphdiff_main.py."""

import json
import re
import shlex
import shutil
import sys
from pathlib import Path

import pytest

from lerobot_graphdiff.pipelines import main_job
from lerobot_graphdiff.pipelines.compare import training_clock
from lerobot_graphdiff.pipelines.job_dirs import open_job_dir, record_path
from lerobot_graphdiff.pipelines.main_job import (
    DATA_WORKERS,
    FULL,
    MIN_ITEMS_PER_WORKER,
    QUICK,
    RESUMED_AT,
    PreparedData,
    choose_config,
    count_unstable_episodes,
    data_workers,
    default_config,
    evaluate_policy,
    prepare_data,
    run_frequencies,
    run_stage,
    train_policy,
    train_stage,
)

GRAPHDIFF_MAIN = str(Path(sys.executable).parent / "graphdiff-main")


def test_default_config_is_found_from_any_current_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = default_config("graphddpm", "Lift")
    assert config == Path(main_job.__file__).resolve().parents[2] / "configs" / "graphddpm_lift.json"
    assert config.is_file() and json.loads(config.read_text())["policy"]["type"] == "graphddpm"


def _write_config(directory: Path, name: str, policy_type: str) -> Path:
    path = directory / name
    path.write_text(json.dumps({"policy": {"type": policy_type}}))
    return path


def test_a_task_without_its_own_config_falls_back_to_the_lift_config_and_says_so(tmp_path, capsys):
    lift = _write_config(tmp_path, "graphddpm_lift.json", "graphddpm")
    transport = _write_config(tmp_path, "graphddpm_twoarmtransport.json", "graphddpm")
    assert default_config("graphddpm", "TwoArmTransport", tmp_path) == transport
    assert "note" not in capsys.readouterr().out
    assert default_config("graphddpm", "NutAssemblySquare", tmp_path) == lift
    assert f"NutAssemblySquare trains with the Lift config {lift}" in capsys.readouterr().out
    with pytest.raises(FileNotFoundError, match="pass --config"):
        default_config("argg", "Lift", tmp_path)


@pytest.mark.parametrize("config", sorted((Path(main_job.CONFIG_DIR)).glob("*.json")), ids=lambda p: p.name)
def test_a_full_job_trains_for_the_steps_its_config_holds(config):
    steps = json.loads(config.read_text())["steps"]
    assert FULL.steps_for(config) == steps and QUICK.steps_for(config) == QUICK.train_steps != steps


def test_square_jobs_generate_their_measured_demo_count():
    assert FULL.demos_for("NutAssemblySquare") == 800 and FULL.demos_for("Lift") == FULL.num_demos == 200
    assert QUICK.demos_for("NutAssemblySquare") == QUICK.num_demos == 2


@pytest.mark.parametrize("steps", [None, 0, "8000", 1.5])
def test_a_config_without_a_positive_step_count_is_refused_naming_the_file(tmp_path, steps):
    config = tmp_path / "bad.json"
    body = {"policy": {"type": "argg"}} | ({} if steps is None else {"steps": steps})
    config.write_text(json.dumps(body))
    with pytest.raises(ValueError, match=f"--config {re.escape(str(config))}: .*steps"):
        choose_config(config, "argg", "Lift")


def test_run_stage_shows_the_output_and_logs_the_exact_command(tmp_path, capsys):
    episodes = json.dumps(list(range(180)))
    cmd = [sys.executable, "-c", "print('step:1 loss:0.5'); print('library noise')", f"--dataset.episodes={episodes}"]
    log = tmp_path / "stage.log"
    run_stage(cmd, log)
    console = capsys.readouterr().out
    assert "--dataset.episodes" not in console and "179" not in console
    assert "step:1 loss:0.5" in console and "library noise" not in console
    lines = log.read_text().splitlines()
    assert lines[0].startswith("$ ") and shlex.split(lines[0][2:]) == cmd
    assert "library noise" in lines

    with pytest.raises(SystemExit, match=f"stage failed \\(3\\): .*; log {re.escape(str(log))}"):
        run_stage([sys.executable, "-c", "raise SystemExit(3)"], log)


def test_run_stage_labels_its_console_lines_and_adds_to_the_environment(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("GRAPHDIFF_TEST_KEPT", "kept")
    code = "import os; print('step:1', os.environ['GRAPHDIFF_TEST_KEPT'], os.environ['OMP_NUM_THREADS'])"
    run_stage([sys.executable, "-c", code], tmp_path / "stage.log", label="[fixed] ", env={"OMP_NUM_THREADS": "1"})
    assert "  [fixed] step:1 kept 1" in capsys.readouterr().out.splitlines()


# What RobosuiteGraphEnv logs through lerobot-eval's logging set-up when an episode goes unstable.
UNSTABLE_LOG = (
    "INFO 2026-12-12 07:50:23 ot_eval.py:760 Making policy.\n"
    "WARNING 2026-12-12 07:50:30 suite_env.py:238 Lift: simulation unstable at step 3 (non-finite action "
    "[nan, nan]): episode ends as a failure\n"
    "Stepping through eval batches: 50%|█████     | 1/2\n"
    "WARNING 2026-12-12 07:50:31 suite_env.py:238 Lift: simulation unstable at step 17 (MuJoCo reported a "
    "non-finite or huge qpos/qvel/qacc/ctrl): episode ends as a failure\n"
)


def test_small_data_stages_run_in_this_process():
    assert data_workers(2) == data_workers(MIN_ITEMS_PER_WORKER - 1) == 1
    assert data_workers(2 * MIN_ITEMS_PER_WORKER) == min(2, DATA_WORKERS)
    assert data_workers(800) == DATA_WORKERS


def test_count_unstable_episodes_counts_the_envs_warnings():
    assert count_unstable_episodes(UNSTABLE_LOG) == 2
    assert count_unstable_episodes("INFO ... pc_success: 50.0\n") == 0


@pytest.fixture
def fixed_data_code(monkeypatch):
    """The data code's fingerprint pinned: others may edit conversion/ while the test runs."""
    monkeypatch.setattr(main_job, "data_code", lambda paths: "pinned")


def _mtime(path: Path) -> int:
    return path.stat().st_mtime_ns


@pytest.mark.slow
def test_a_rerun_reuses_demos_and_dataset_made_from_the_same_inputs(tmp_path, capsys, fixed_data_code):
    out = open_job_dir(tmp_path / "job", "graphdiff-main")
    first = prepare_data("Lift", 3, out)
    console = capsys.readouterr().out
    assert "reused" not in console
    info = first.dataset_root / "meta" / "info.json"
    demos_mtime, dataset_mtime = _mtime(first.demo_file), _mtime(info)

    again = prepare_data("Lift", 3, out)
    console = capsys.readouterr().out
    assert f"reused {first.demo_file}" in console and f"reused {first.dataset_root}" in console
    assert (_mtime(again.demo_file), _mtime(info)) == (demos_mtime, dataset_mtime)
    assert again.generation == first.generation and again.conversion == first.conversion
    assert again.train_episodes == first.train_episodes

    # A dataset without its completion record (an interrupted conversion) is converted again; the demos stay.
    record_path(out, "dataset").unlink()
    prepare_data("Lift", 3, out)
    console = capsys.readouterr().out
    assert f"reused {first.demo_file}" in console and f"reused {first.dataset_root}" not in console
    assert _mtime(first.demo_file) == demos_mtime and _mtime(info) != dataset_mtime

    # Another number of demos: both stages are made again.
    more = prepare_data("Lift", 4, out)
    assert "reused" not in capsys.readouterr().out
    assert more.generation.num_demos == 4 and more.conversion.num_episodes == 4
    assert not list(out.glob("**/.partial-*"))


def _one_step_checkpoint(tmp_path: Path, lift_dataset, flags: list[str]) -> Path:
    """A GraphDDPM checkpoint with ``flags``: one step of the job's ``train_policy`` on Lift's train split."""
    from lerobot_graphdiff.evaluation.trajectory_metrics import episodes_in_mask

    train = episodes_in_mask(lift_dataset.root, "train")
    data = PreparedData("Lift", lift_dataset.source, lift_dataset.root, lift_dataset.repo_id, train, None, None)
    policy_args = ["--policy.type=graphddpm", *flags]
    return train_policy(
        data, tmp_path / "train", tmp_path / "train.log", steps=1, batch_size=4, policy_args=policy_args
    )


@pytest.mark.slow
def test_a_real_lerobot_eval_counts_the_episodes_that_ended_unstable(tmp_path, lift_dataset, tiny_graphddpm_flags):
    """A checkpoint with NaN weights acts NaN, which the env flags as unstable at the first step of each episode.
    3 episodes with batch 2: the eval batch becomes 1, so lerobot-eval runs (and logs) exactly 3 episodes."""
    from safetensors.torch import load_file, save_file

    checkpoint = _one_step_checkpoint(tmp_path, lift_dataset, tiny_graphddpm_flags)
    weights = checkpoint / "model.safetensors"
    save_file({k: v.float().fill_(float("nan")).to(v.dtype) for k, v in load_file(weights).items()}, weights)

    log = tmp_path / "eval.log"
    info = evaluate_policy(
        checkpoint, "Lift", tmp_path / "eval", log, episodes=3, batch_size=2, seed=0, episode_length=5
    )
    assert info["unstable_episodes"] == 3, log.read_text()[-3000:]
    assert info["n_episodes"] == 3 and info["pc_success"] == 0.0
    assert "--eval.batch_size=1" in log.read_text().splitlines()[0]


@pytest.mark.slow
def test_a_policy_trained_under_autocast_is_evaluated_in_float32(tmp_path, lift_dataset, tiny_graphddpm_flags):
    """lerobot-eval autocasts inference when the checkpoint says ``use_amp``; the job's evaluation overrides it."""
    checkpoint = _one_step_checkpoint(tmp_path, lift_dataset, ["--policy.use_amp=true", *tiny_graphddpm_flags])
    assert json.loads((checkpoint / "config.json").read_text())["use_amp"] is True

    log = tmp_path / "eval.log"
    evaluate_policy(checkpoint, "Lift", tmp_path / "eval", log, episodes=1, batch_size=1, seed=0, episode_length=2)
    # lerobot-eval logs the config it runs with; the policy's is the only one with a use_amp field
    assert re.findall(r"'use_amp': (\w+)", log.read_text()) == ["False"], log.read_text()[-3000:]


def _step_losses(log: str) -> dict[int, float]:
    return {int(step): float(loss) for step, loss in re.findall(r"step:(\d+) .*?loss:([0-9.]+)", log)}


@pytest.mark.slow
def test_a_stopped_training_resumes_at_its_last_checkpoint_and_a_finished_one_is_reused(
    tmp_path, lift_dataset, tiny_graphddpm_flags, monkeypatch, capsys
):
    """The state a job killed while saving its step-6 checkpoint leaves (record "started", ``last`` at step 3, an
    incomplete step-6 folder) resumes at step 3 with the uninterrupted run's losses; a finished run is reused; other
    inputs train from scratch. Every run keeps only its newest checkpoint."""
    from lerobot_graphdiff.evaluation.trajectory_metrics import episodes_in_mask
    from lerobot_graphdiff.pipelines.job_dirs import start_record

    out = open_job_dir(tmp_path / "job", "graphdiff-main")
    train = episodes_in_mask(lift_dataset.root, "train")
    data = PreparedData("Lift", lift_dataset.source, lift_dataset.root, lift_dataset.repo_id, train, None, None)
    config, log = default_config("graphddpm", "Lift"), out / "logs" / "train.log"
    stage = dict(batch_size=4, policy_args=[*tiny_graphddpm_flags, "--policy.scheduler_warmup_steps=1"])
    checkpoints = out / "train" / "checkpoints"
    monkeypatch.setattr(main_job, "CHECKPOINTS_PER_RUN", 2)  # 6 steps: a checkpoint at steps 3 and 6

    with monkeypatch.context() as keep_all:
        keep_all.setattr(main_job, "PruneWhenLastMoves", lambda train_dir: lambda line: None)
        keep_all.setattr(main_job, "prune_older_checkpoints", lambda train_dir: None)
        final, how = train_stage(data, out, config, steps=6, **stage)
    assert how == "trained" and final == checkpoints / "last" / "pretrained_model"
    uninterrupted = _step_losses(log.read_text())
    assert sorted(uninterrupted) == [1, 2, 3, 4, 5, 6]

    (checkpoints / "last").unlink()
    (checkpoints / "last").symlink_to("000003")
    shutil.rmtree(checkpoints / "000006" / "training_state")
    start_record(out, "train", json.loads(record_path(out, "train").read_text())["inputs"])
    final, how = train_stage(data, out, config, steps=6, **stage)
    assert how == "resumed from step 3" and "resuming at step 3" in capsys.readouterr().out
    resumed_log = log.read_text()
    assert resumed_log.startswith("$ ") and resumed_log.count("\n$ ") == 1  # appended after the first run's log
    assert "--resume=true" in resumed_log.split("\n$ ")[1].splitlines()[0]
    resumed = _step_losses(resumed_log.split("\n$ ")[1])
    assert resumed == {step: loss for step, loss in uninterrupted.items() if step > 3}
    # the line graphdiff-compare's clock restarts at: every step timed once
    assert f"{RESUMED_AT}3" in resumed_log.splitlines()
    assert sorted(training_clock(resumed_log, log_freq=1)) == [1, 2, 3, 4, 5, 6]
    assert sorted(p.name for p in checkpoints.iterdir()) == ["000006", "last"]
    assert (checkpoints / "last").resolve().name == "000006" and (final / "model.safetensors").is_file()

    weights = _mtime(final / "model.safetensors")
    final, how = train_stage(data, out, config, steps=6, **stage)
    assert how == "reused" and _mtime(final / "model.safetensors") == weights and log.read_text() == resumed_log

    final, how = train_stage(data, out, config, steps=8, **stage)
    assert how == "trained" and sorted(_step_losses(log.read_text())) == list(range(1, 9))
    assert sorted(p.name for p in checkpoints.iterdir()) == ["000008", "last"]


@pytest.mark.parametrize(
    "steps, expected",
    [(40000, (4000, 2000)), (8000, (800, 400)), (3500, (350, 175)), (4, (1, 1)), (4139, (413, 1)), (4137, (413, 7))],
)
def test_every_checkpoint_and_the_last_step_end_a_log_window(steps, expected):
    save_freq, log_freq = run_frequencies(steps)
    assert (save_freq, log_freq) == expected
    assert save_freq % log_freq == 0 and steps % log_freq == 0


@pytest.mark.parametrize("log_goes_on", [True, False])
def test_a_stopped_training_whose_log_cannot_go_on_trains_from_scratch(tmp_path, monkeypatch, log_goes_on):
    """``can_resume`` sees the log and the checkpoint it would resume from; where it says no, the run starts over
    instead of resuming (graphdiff-compare: a log cut short before the checkpoint cannot be timed)."""
    from lerobot_graphdiff.pipelines.job_dirs import start_record

    out = open_job_dir(tmp_path / "job", "graphdiff-main")
    demo_file = tmp_path / "demos.hdf5"
    demo_file.write_bytes(b"demos")
    data = PreparedData("Lift", demo_file, tmp_path / "dataset", "local/lift", [0, 1], None, None)
    config = default_config("graphddpm", "Lift")
    inputs = main_job.training_inputs(data, config, [], 6, 4)
    checkpoints = out / "train" / "checkpoints"
    (checkpoints / "000003" / "pretrained_model").mkdir(parents=True)
    (checkpoints / "000003" / "pretrained_model" / "train_config.json").write_text("{}")
    (checkpoints / "000003" / "training_state").mkdir()
    (checkpoints / "last").symlink_to("000003")
    start_record(out, "train", inputs)
    calls, seen = [], []
    monkeypatch.setattr(main_job, "run_stage", lambda cmd, log, **kwargs: calls.append(("resume", cmd)))
    monkeypatch.setattr(main_job, "train_policy", lambda *args, **kwargs: calls.append(("fresh", kwargs)))

    def can_resume(log, checkpoint):
        seen.append((log, checkpoint.name))
        return log_goes_on

    _, how = train_stage(data, out, config, steps=6, batch_size=4, can_resume=can_resume)
    assert seen == [(out / "logs" / "train.log", "000003")]
    if log_goes_on:
        assert how == "resumed from step 3" and calls[0][0] == "resume" and "--resume=true" in calls[0][1]
    else:
        assert how == "trained" and [kind for kind, _ in calls] == ["fresh"]
        assert not (checkpoints / "000003").exists()  # the stale run is gone
