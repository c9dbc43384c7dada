"""The job's training stage: ``graphdiff-train`` on a dataset's train split, resumable from its last checkpoint."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

from lerobot_graphdiff.pipelines.checkpoints import (
    PruneWhenLastMoves,
    checkpoint_step,
    drop_unfinished_checkpoints,
    last_checkpoint,
    prune_older_checkpoints,
)
from lerobot_graphdiff.pipelines.data_stages import DATASET_CODE, PreparedData, data_code, file_sha256
from lerobot_graphdiff.pipelines.job_dirs import (
    code_fingerprint,
    finish_record,
    fresh_stage_dir,
    recorded_progress,
    start_record,
)
from lerobot_graphdiff.pipelines.stage_runner import cli, largest_divisor_at_most, run_stage
from lerobot_graphdiff.resources import SOURCE_ROOT

# The code (and libraries) a training run depends on: a change makes a rerun train again instead of resuming.
TRAIN_CODE = (
    "lerobot_graphdiff/graph",
    "lerobot_graphdiff/nn",
    "lerobot_graphdiff/policies",
    "lerobot_graphdiff/training",
)
TRAIN_LIBRARIES = ("lerobot", "torch", "diffusers")
# The job's training saves this many checkpoints, keeping only the newest: a stopped job loses at most a tenth.
CHECKPOINTS_PER_RUN = 10
# The line a resumed training's log gets before the resumed run's output, followed by the step it resumes at.
RESUMED_AT = "graphdiff: resumed at step "


def train_policy(
    data: PreparedData,
    train_dir: Path,
    log: Path,
    *,
    steps: int,
    batch_size: int,
    policy_args: Sequence[str],
    save_freq: int | None = None,
    log_freq: int | None = None,
    on_line: Callable[[str], None] | None = None,
) -> Path:
    """``graphdiff-train`` (= ``lerobot-train`` with cached items) on the train split of ``data``; returns the last
    checkpoint's ``pretrained_model``.

    ``policy_args`` choose the policy (``--config_path=...`` or ``--policy.type=...`` and its flags).
    ``save_freq`` defaults to ``steps`` (one checkpoint), ``log_freq`` to ``steps // 20``. Items come from
    memory, so no loader workers are needed (``--num_workers=0``, unless ``policy_args`` say otherwise).
    """
    run_stage(
        [
            *cli("graphdiff-train"),
            "--num_workers=0",
            *policy_args,
            f"--dataset.repo_id={data.repo_id}",
            f"--dataset.root={data.dataset_root}",
            f"--dataset.episodes={json.dumps(data.train_episodes)}",
            f"--output_dir={train_dir}",
            f"--steps={steps}",
            f"--batch_size={batch_size}",
            f"--save_freq={save_freq or steps}",
            f"--log_freq={log_freq or max(1, steps // 20)}",
        ],
        log,
        on_line=on_line,
    )
    return train_dir / "checkpoints" / "last" / "pretrained_model"


def run_frequencies(steps: int) -> tuple[int, int]:
    """``(save_freq, log_freq)`` of a resumable run of ``steps``: :data:`CHECKPOINTS_PER_RUN` checkpoints and about
    20 log windows, where every checkpoint and the last step end a window (a resumed run's
    :class:`~lerobot_graphdiff.pipelines.compare.TrainingClock` restarts at its checkpoint's window). Step counts
    with few divisors get more windows; multiples of 20 get exactly 20."""
    save_freq = max(1, steps // CHECKPOINTS_PER_RUN)
    return save_freq, largest_divisor_at_most(math.gcd(steps, save_freq), max(1, steps // 20))


def training_inputs(
    data: PreparedData, config: Path | None, policy_args: Sequence[str], steps: int, batch_size: int
) -> dict:
    """What a training run of ``data``'s train split depends on (a rerun with other inputs trains again): the demos,
    the dataset code, the train episodes, the lerobot-train JSON ``config``'s content, the flags, steps, batch
    size, and the training code and libraries."""
    return {
        "demos_sha256": file_sha256(data.demo_file),
        "dataset_code": data_code(DATASET_CODE),
        "train_episodes": data.train_episodes,
        "config": None if config is None else json.loads(config.read_text()),
        "policy_args": list(policy_args),
        "steps": steps,
        "batch_size": batch_size,
        "code": code_fingerprint([SOURCE_ROOT / path for path in TRAIN_CODE], TRAIN_LIBRARIES),
    }


def training_paths(out: Path, run: str | None = None) -> tuple[str, Path, Path]:
    """``(stage name, train dir, log)`` of training run ``run`` of the job in ``out``: ``train``, ``out/train`` and
    ``out/logs/train.log`` for the job's one run (None), else ``train_<run>``, ``out/train_<run>`` and
    ``out/logs/train_<run>.log``."""
    stage = "train" if run is None else f"train_{run}"
    return stage, out / stage, out / "logs" / f"{stage}.log"


def training_log(out: Path, run: str | None = None) -> Path:
    """The log of training run ``run`` of the job in ``out`` (:func:`training_paths`)."""
    return training_paths(out, run)[2]


def train_stage(
    data: PreparedData,
    out: Path,
    config: Path | None,
    *,
    steps: int,
    batch_size: int,
    policy_args: Sequence[str] = (),
    run: str | None = None,
    can_resume: Callable[[Path, Path], bool] | None = None,
) -> tuple[Path, str]:
    """Training run ``run`` of the job in ``out`` (directory and log: :func:`training_paths`): :func:`train_policy`
    with lerobot-train JSON ``config`` (None: the policy from ``policy_args`` alone) and ``policy_args`` (flags
    after it), saving :data:`CHECKPOINTS_PER_RUN` checkpoints of which only the newest is kept, logging at
    :func:`run_frequencies`. Returns the final checkpoint's ``pretrained_model`` and how it was made:

    - ``"reused"``: an earlier run of the job with the same inputs (:func:`training_inputs`) finished it;
    - ``"resumed from step N"``: such a run stopped after its step-N checkpoint, and ``graphdiff-train --resume``
      went on from there (exactly as if it had not stopped, see :mod:`lerobot_graphdiff.training.train`),
      appending to the log after a :data:`RESUMED_AT` line, unless ``can_resume(log, checkpoint)`` (the step-N
      checkpoint's folder) says that the log cannot go on from there (e.g. it ends before step N): then it trains
      from scratch;
    - ``"trained"``: from scratch, in an emptied train dir.

    The checkpoints are those of :func:`run_frequencies` (10, or 11 where ``steps`` is not a multiple of 10).
    """
    stage, train_dir, log = training_paths(out, run)
    inputs = training_inputs(data, config, policy_args, steps, batch_size)
    progress, last = recorded_progress(out, stage, inputs), last_checkpoint(train_dir)
    final = train_dir / "checkpoints" / "last" / "pretrained_model"
    if progress == "finished" and last is not None and checkpoint_step(last) == steps:
        print(f"  reused {final} (an earlier run of the job trained it with the same inputs)", flush=True)
        return final, "reused"

    resumable = progress == "started" and last is not None
    if resumable and can_resume is not None and not can_resume(log, last):
        print(f"  training from scratch: {log} does not go on from the step-{checkpoint_step(last)} checkpoint")
        resumable = False
    if resumable:
        drop_unfinished_checkpoints(train_dir)
        step = checkpoint_step(last)
        print(f"  resuming at step {step}: an earlier run with the same inputs stopped there", flush=True)
        with open(log, "a") as log_file:
            log_file.write(f"\n{RESUMED_AT}{step}\n")
        # The paths of this job, not those the checkpoint's config recorded (a job directory copied or moved).
        resume = [
            f"--config_path={last / 'pretrained_model' / 'train_config.json'}",
            "--resume=true",
            f"--output_dir={train_dir}",
            f"--dataset.root={data.dataset_root}",
        ]
        run_stage([*cli("graphdiff-train"), *resume], log, on_line=PruneWhenLastMoves(train_dir), append=True)
        how = f"resumed from step {step}"
    else:
        fresh_stage_dir(out, train_dir)
        start_record(out, stage, inputs)
        save_freq, log_freq = run_frequencies(steps)
        train_policy(
            data,
            train_dir,
            log,
            steps=steps,
            batch_size=batch_size,
            policy_args=[*([] if config is None else [f"--config_path={config}"]), *policy_args],
            save_freq=save_freq,
            log_freq=log_freq,
            on_line=PruneWhenLastMoves(train_dir),
        )
        how = "trained"
    prune_older_checkpoints(train_dir)
    last = last_checkpoint(train_dir)
    if last is None or checkpoint_step(last) != steps:
        found = "no checkpoint" if last is None else f"its last checkpoint at step {checkpoint_step(last)}"
        raise RuntimeError(f"{train_dir}: a {steps}-step training ended with {found}; log {log}")
    finish_record(out, stage, inputs, {"checkpoint": str(final), "how": how})
    return final, how
