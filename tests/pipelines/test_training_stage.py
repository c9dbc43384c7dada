"""The job's training stage: a stopped run resumed at its last checkpoint, a finished one reused, the log windows."""

import json
import re
import shutil
from pathlib import Path

import pytest

from lerobot_graphdiff.pipelines import training_stage
from lerobot_graphdiff.pipelines.compare import training_clock
from lerobot_graphdiff.pipelines.data_stages import PreparedData
from lerobot_graphdiff.pipelines.job_config import default_config
from lerobot_graphdiff.pipelines.job_dirs import open_job_dir, record_path, recorded_progress
from lerobot_graphdiff.pipelines.training_stage import RESUMED_AT, run_frequencies, train_stage


def _mtime(path: Path) -> int:
    return path.stat().st_mtime_ns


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
    monkeypatch.setattr(training_stage, "CHECKPOINTS_PER_RUN", 2)  # 6 steps: a checkpoint at steps 3 and 6

    with monkeypatch.context() as keep_all:
        keep_all.setattr(training_stage, "PruneWhenLastMoves", lambda train_dir: lambda line: None)
        keep_all.setattr(training_stage, "prune_older_checkpoints", lambda train_dir: None)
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


def _write_checkpoint(checkpoints: Path, step: int) -> None:
    """The folders lerobot-train leaves for a finished step-``step`` checkpoint, ``last`` pointing at it."""
    folder = checkpoints / f"{step:06d}"
    (folder / "pretrained_model").mkdir(parents=True)
    (folder / "pretrained_model" / "train_config.json").write_text("{}")
    (folder / "training_state").mkdir()
    (checkpoints / "last").unlink(missing_ok=True)
    (checkpoints / "last").symlink_to(folder.name)


@pytest.fixture
def stopped_at_step_3(tmp_path):
    """A job whose 6-step training stopped after its step-3 checkpoint: (job dir, data, config)."""
    from lerobot_graphdiff.pipelines.job_dirs import start_record

    out = open_job_dir(tmp_path / "job", "graphdiff-main")
    demo_file = tmp_path / "demos.hdf5"
    demo_file.write_bytes(b"demos")
    data = PreparedData("Lift", demo_file, tmp_path / "dataset", "local/lift", [0, 1], None, None)
    config = default_config("graphddpm", "Lift")
    _write_checkpoint(out / "train" / "checkpoints", 3)
    start_record(out, "train", training_stage.training_inputs(data, config, [], 6, 4))
    return out, data, config


@pytest.mark.parametrize("log_goes_on", [True, False])
def test_a_stopped_training_whose_log_cannot_go_on_trains_from_scratch(stopped_at_step_3, monkeypatch, log_goes_on):
    """``can_resume`` sees the log and the checkpoint it would resume from; where it says no, the run starts over
    instead of resuming (graphdiff-compare: a log cut short before the checkpoint cannot be timed). A resume writes
    to this job's directories, not to those the checkpoint's config recorded (a job directory copied elsewhere)."""
    out, data, config = stopped_at_step_3
    checkpoints = out / "train" / "checkpoints"
    calls, seen = [], []

    def run(kind: str, record):
        calls.append((kind, record))
        _write_checkpoint(checkpoints, 6)

    monkeypatch.setattr(training_stage, "run_stage", lambda cmd, log, **kwargs: run("resume", cmd))
    monkeypatch.setattr(training_stage, "train_policy", lambda *args, **kwargs: run("fresh", kwargs))

    def can_resume(log, checkpoint):
        seen.append((log, checkpoint.name))
        return log_goes_on

    _, how = train_stage(data, out, config, steps=6, batch_size=4, can_resume=can_resume)
    assert seen == [(out / "logs" / "train.log", "000003")]
    if log_goes_on:
        assert how == "resumed from step 3" and calls[0][0] == "resume" and "--resume=true" in calls[0][1]
        assert {f"--output_dir={out / 'train'}", f"--dataset.root={data.dataset_root}"} <= set(calls[0][1])
    else:
        assert how == "trained" and [kind for kind, _ in calls] == ["fresh"]
        assert not (checkpoints / "000003").exists()  # the stale run is gone


def test_a_training_that_ends_short_of_its_steps_is_not_recorded_finished(stopped_at_step_3, monkeypatch):
    """A resumed run that left no step-6 checkpoint here (it wrote elsewhere, or stopped early) is an error, and the
    stage stays "started": a rerun resumes instead of reusing an undertrained checkpoint."""
    out, data, config = stopped_at_step_3
    monkeypatch.setattr(training_stage, "run_stage", lambda cmd, log, **kwargs: None)
    with pytest.raises(RuntimeError, match=r"a 6-step training ended with its last checkpoint at step 3"):
        train_stage(data, out, config, steps=6, batch_size=4)
    inputs = training_stage.training_inputs(data, config, [], 6, 4)
    assert recorded_progress(out, "train", inputs) == "started"
