"""The ``graphdiff-compare`` pipeline: GraphDDPM and LeRobot's built-in ``diffusion`` policy side by side.

The ``graphdiff-main`` pipeline, run once for the data and twice for training: the same scripted demos and
LeRobotDataset (train split), GraphDDPM from ``configs/graphddpm_<task>.json`` (the Lift one where the task has
none) and ``diffusion`` with the Diffusion Policy settings used for comparisons (state-only: ``observation.state``
and ``observation.environment_state``; horizon 16, 8 action steps, 2 observation steps, U-Net 256-512-1024 with a
256-d step embedding, MIN_MAX normalization of the environment state too), both for the same number of steps
with the same batch size, training seed and cached data loading (``graphdiff-train``). Every checkpoint is
evaluated by ``lerobot-eval`` on the same seeded episodes with the same sampler (DDIM-10), and the success rates
are printed next to each other (and written to ``compare.json``) at

- **equal training steps**: both final checkpoints;
- **equal training wall-clock**: GraphDDPM's final checkpoint against the last diffusion checkpoint whose
  training time had not yet exceeded GraphDDPM's (diffusion is the slower one per step).

Training time is measured from the train log, identically for both policies: lerobot-train logs, every
``log_freq`` steps, the mean update time (``updt_s``) and data time (``data_s``, loading + preprocessing) per
step over that window; the time at step ``s`` is the sum of ``log_freq * (updt_s + data_s)`` over the windows
up to ``s``. It counts the optimisation loop only (first-batch worker start-up included), not process
start-up, dataset loading or checkpoint writing, so diffusion's frequent checkpoints cost it nothing.
``log_freq`` divides the checkpoint interval and the step count (:func:`checkpoint_schedule`), so every
checkpoint's time is known exactly. To bound disk use (a diffusion checkpoint is ~0.8 GB with its optimizer
state) at most three diffusion checkpoints are on disk while it trains: the one being written, the newest
finished one (what ``checkpoints/last`` points at) and the equal-wall-clock candidate; two when it is done.

The summary also counts, per evaluated checkpoint, the episodes that ended with an unstable simulation. The
output directory is the job's own, with ``graphdiff-main``'s rerun semantics (the data stages are reused,
training and evaluation rerun, ``--force`` starts over; see :mod:`lerobot_graphdiff.pipelines.job_dirs`).

Caveat: the equal-wall-clock diffusion checkpoint is an intermediate one of a run scheduled for the full step
count (its cosine learning rate has not decayed yet), which is what a user stopping that run early gets.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

from lerobot_graphdiff.evaluation.latency import checkpoint_chunk_latency_ms
from lerobot_graphdiff.graph.features import OBS_ENV_STATE, OBS_STATE
from lerobot_graphdiff.pipelines.job_dirs import fresh_stage_dir
from lerobot_graphdiff.pipelines.main_job import (
    EVAL_SAMPLER,
    JobSize,
    PreparedData,
    evaluate_policy,
    largest_divisor_at_most,
    prepare_data,
    train_policy,
)

COMPARE_TASKS = ("Lift", "NutAssemblySquare")
DIFFUSION_ARGS = (
    "--policy.type=diffusion",
    "--policy.horizon=16",
    "--policy.n_action_steps=8",
    "--policy.n_obs_steps=2",
    # LeRobot's default mapping has no ENV entry: the environment state would go in unnormalized.
    '--policy.normalization_mapping={"VISUAL": "MEAN_STD", "STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": "MIN_MAX"}',
    "--policy.push_to_hub=false",
)
FULL_DIFFUSION_NET = ("--policy.down_dims=[256,512,1024]", "--policy.diffusion_step_embed_dim=256")
QUICK_DIFFUSION_NET = ("--policy.down_dims=[16,32,64]", "--policy.diffusion_step_embed_dim=16")

_UPDATE_S = re.compile(r"updt_s:([\d.]+)")
_DATA_S = re.compile(r"data_s:([\d.]+)")
_CHECKPOINT = re.compile(r"Checkpoint policy after step (\d+)")


@dataclass
class ComparisonRow:
    """One evaluated checkpoint of the comparison table."""

    policy: str
    comparison: str  # "reference", "equal steps" or "equal wall-clock"
    train_steps: int
    train_seconds: float
    success_pc: float
    unstable_episodes: int  # evaluation episodes that ended with an unstable simulation
    chunk_latency_ms: float
    checkpoint: str
    eval_dir: str


def diffusion_policy_args(data: PreparedData, quick: bool, num_workers: int, seed: int) -> list[str]:
    """lerobot-train flags for state-only ``diffusion`` on ``data`` (``--quick``: a tiny U-Net).

    ``diffusion`` conditions on ``observation.state`` + the ENV feature only, but every other
    ``observation.*`` column (our ``observation.graph.*``) would still enter its config and normalizer:
    ``--policy.input_features`` restricts the inputs to the two state vectors, with the dataset's shapes.
    """
    info = json.loads((data.dataset_root / "meta" / "info.json").read_text())["features"]
    inputs = {
        OBS_STATE: {"type": "STATE", "shape": list(info[OBS_STATE]["shape"])},
        OBS_ENV_STATE: {"type": "ENV", "shape": list(info[OBS_ENV_STATE]["shape"])},
    }
    return [
        *DIFFUSION_ARGS,
        *(QUICK_DIFFUSION_NET if quick else FULL_DIFFUSION_NET),
        f"--policy.input_features={json.dumps(inputs)}",
        f"--num_workers={num_workers}",
        f"--seed={seed}",
    ]


class TrainingClock:
    """Training seconds elapsed at every logged step of a lerobot-train log written with ``log_freq``, fed one
    line at a time (:meth:`feed`), so a hook on a running training never re-reads its log.

    Each metrics line holds the window's mean ``updt_s`` and ``data_s`` per step; lines are counted rather
    than their ``step:`` field read, which lerobot rounds (``step:6K``).
    """

    def __init__(self, log_freq: int):
        self.log_freq = log_freq
        self.seconds: dict[int, float] = {}  # step -> training seconds up to it
        self._step, self._elapsed = 0, 0.0

    def feed(self, line: str) -> None:
        update, data = _UPDATE_S.search(line), _DATA_S.search(line)
        if update and data:
            self._step += self.log_freq
            self._elapsed += self.log_freq * (float(update[1]) + float(data[1]))
            self.seconds[self._step] = self._elapsed


def training_clock(log_text: str, log_freq: int) -> dict[int, float]:
    """:class:`TrainingClock`'s ``seconds`` for a whole log."""
    clock = TrainingClock(log_freq)
    for line in log_text.splitlines():
        clock.feed(line)
    return clock.seconds


def checkpoint_schedule(steps: int, checkpoints: int) -> tuple[int, int]:
    """``(save_freq, log_freq)`` for about ``checkpoints`` checkpoints over ``steps`` training steps.

    ``log_freq`` divides ``steps`` and ``save_freq`` (every checkpoint's time is then a logged one) and is the
    largest such divisor up to the checkpoint interval and ``steps // 20`` (the default log interval); it is
    small only when ``steps`` has no divisor near the interval (a prime step count, say).
    """
    interval = max(1, steps // max(1, checkpoints))
    log_freq = largest_divisor_at_most(steps, min(interval, max(1, steps // 20)))
    return max(1, round(interval / log_freq)) * log_freq, log_freq


def equal_time_step(clock: dict[int, float], checkpoint_steps: list[int], budget_s: float) -> int:
    """The last checkpoint step whose training time is within ``budget_s`` (the first one if none is)."""
    within = [s for s in checkpoint_steps if clock[s] <= budget_s]
    return max(within) if within else min(checkpoint_steps)


def checkpoint_steps(train_dir: Path) -> list[int]:
    """Steps of the checkpoints saved under ``train_dir/checkpoints`` (``last`` is a link to one of them)."""
    root = train_dir / "checkpoints"
    return sorted(int(p.name) for p in root.iterdir() if p.name.isdigit()) if root.is_dir() else []


class CheckpointPruner:
    """``on_line`` hook of a training run logging every ``log_freq`` steps: when a checkpoint starts, delete the
    finished ones that are neither the equal-wall-clock candidate for ``budget_s`` nor the one
    ``checkpoints/last`` points at (the newest finished one: what a resume needs while the new one is being
    written). Call :meth:`prune` with the final step once training has ended, to drop the one before it.
    """

    def __init__(self, train_dir: Path, log_freq: int, budget_s: float):
        self.train_dir, self.budget_s = train_dir, budget_s
        self.clock = TrainingClock(log_freq)

    def __call__(self, line: str) -> None:
        self.clock.feed(line)
        match = _CHECKPOINT.search(line)
        if match:
            self.prune(int(match[1]))

    def prune(self, newest: int) -> None:
        """Delete the checkpoints before step ``newest`` that are neither the candidate nor ``last``'s."""
        clock = self.clock.seconds
        finished = [s for s in checkpoint_steps(self.train_dir) if s < newest]
        timed = [s for s in [*finished, newest] if s in clock]
        keep = {newest, *self._last()}
        if timed:
            keep.add(equal_time_step(clock, timed, self.budget_s))
        for step in finished:
            if step not in keep:
                shutil.rmtree(checkpoint_dir(self.train_dir, step), ignore_errors=True)

    def _last(self) -> set[int]:
        last = self.train_dir / "checkpoints" / "last"
        target = last.resolve() if last.exists() else None
        return {int(target.name)} if target is not None and target.name.isdigit() else set()


def checkpoint_dir(train_dir: Path, step: int) -> Path:
    """The folder of the checkpoint saved after ``step`` (lerobot zero-pads the step to >= 6 digits)."""
    matches = [p for p in (train_dir / "checkpoints").iterdir() if p.name.isdigit() and int(p.name) == step]
    if not matches:
        raise FileNotFoundError(f"no checkpoint for step {step} under {train_dir / 'checkpoints'}")
    return matches[0]


def _duration(seconds: float) -> str:
    return f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.1f} s"


def format_table(rows: list[ComparisonRow]) -> str:
    """The comparison as a fixed-width text table."""
    lines = [
        f"{'policy':<32}{'train steps':>12}{'train time':>13}{'success %':>11}{'unstable':>10}{'chunk latency':>16}"
    ]
    for row in rows:
        name = row.policy if row.comparison == "reference" else f"{row.policy} ({row.comparison})"
        lines.append(
            f"{name:<32}{row.train_steps:>12}{_duration(row.train_seconds):>13}{row.success_pc:>11.1f}"
            f"{row.unstable_episodes:>10}{row.chunk_latency_ms:>13.1f} ms"
        )
    return "\n".join(lines)


def run_comparison(
    out: Path,
    *,
    task: str,
    config: Path,
    size: JobSize,
    quick: bool,
    num_demos: int,
    steps: int,
    episodes: int,
    seed: int,
    warmup_steps: int | None = None,
    diffusion_checkpoints: int = 120,
) -> tuple[list[ComparisonRow], dict]:
    """The five stages in the job directory ``out``, each printed as it starts: the data, GraphDDPM trained with
    ``config`` and diffusion (``diffusion_checkpoints`` checkpoints over its run), both for ``steps`` steps, and
    every compared checkpoint evaluated on ``episodes`` episodes (eval seed ``seed``). ``warmup_steps`` sets both
    policies' LR warm-up (default: each policy's own). Returns the evaluated rows and the summary written to
    ``out/compare.json``.
    """
    logs = out / "logs"
    train_config = json.loads(config.read_text())
    # Both policies train through graphdiff-train (items cached in memory: no loader workers) with GraphDDPM's
    # training seed.
    num_workers = 0
    warmup = [] if warmup_steps is None else [f"--policy.scheduler_warmup_steps={warmup_steps}"]

    data = prepare_data(task, num_demos, out, num_stages=5)

    print(f"[3/5] training GraphDDPM for {steps} steps (log: {logs / 'train_graphddpm.log'})", flush=True)
    graph_log_freq = largest_divisor_at_most(steps, steps // 20)
    fresh_stage_dir(out, out / "train")
    graph_checkpoint = train_policy(
        data,
        out / "train" / "graphddpm",
        logs / "train_graphddpm.log",
        steps=steps,
        batch_size=size.batch_size,
        policy_args=[f"--config_path={config}", *size.policy_overrides, f"--num_workers={num_workers}", *warmup],
        log_freq=graph_log_freq,
    )
    graph_seconds = training_clock((logs / "train_graphddpm.log").read_text(), graph_log_freq)[steps]

    save_freq, diffusion_log_freq = checkpoint_schedule(steps, diffusion_checkpoints)
    diffusion_dir, diffusion_log = out / "train" / "diffusion", logs / "train_diffusion.log"
    print(
        f"[4/5] training diffusion for {steps} steps, a checkpoint every {save_freq}, logged every "
        f"{diffusion_log_freq} (log: {diffusion_log})",
        flush=True,
    )
    if 10 * diffusion_log_freq < save_freq:
        print(f"  note: {steps} steps have no divisor near {save_freq}: a rounder --train-steps logs less often")
    pruner = CheckpointPruner(diffusion_dir, diffusion_log_freq, graph_seconds)
    diffusion_final = train_policy(
        data,
        diffusion_dir,
        diffusion_log,
        steps=steps,
        batch_size=size.batch_size,
        policy_args=[*diffusion_policy_args(data, quick, num_workers, train_config["seed"]), *warmup],
        save_freq=save_freq,
        log_freq=diffusion_log_freq,
        on_line=pruner,
    )
    pruner.prune(steps)  # `last` points at the final checkpoint now: the one before it can go
    diffusion_clock = pruner.clock.seconds
    same_time_step = equal_time_step(diffusion_clock, checkpoint_steps(diffusion_dir), graph_seconds)
    if diffusion_clock[same_time_step] > graph_seconds:
        print(f"  note: diffusion's first checkpoint already took longer than GraphDDPM's {graph_seconds:.0f} s")

    print(f"[5/5] evaluating {episodes} seeded episodes per checkpoint (seed {seed})", flush=True)
    fresh_stage_dir(out, out / "eval")
    candidates = [
        ("GraphDDPM", "reference", steps, graph_seconds, graph_checkpoint, "graphddpm"),
        ("Diffusion", "equal steps", steps, diffusion_clock[steps], diffusion_final, "diffusion_equal_steps"),
    ]
    if same_time_step != steps:
        candidates.append(
            (
                "Diffusion",
                "equal wall-clock",
                same_time_step,
                diffusion_clock[same_time_step],
                checkpoint_dir(diffusion_dir, same_time_step) / "pretrained_model",
                "diffusion_equal_time",
            )
        )
    rows, latencies = [], {}
    for policy, comparison, train_steps, seconds, checkpoint, name in candidates:
        print(f"  {policy} ({comparison}): log {logs / f'eval_{name}.log'}", flush=True)
        info = evaluate_policy(
            checkpoint,
            task,
            out / "eval" / name,
            logs / f"eval_{name}.log",
            episodes=episodes,
            batch_size=size.eval_batch_size,
            seed=seed,
            episode_length=size.episode_length,
        )
        if policy not in latencies:  # the chunk latency depends on the architecture, not the weights
            latencies[policy] = checkpoint_chunk_latency_ms(checkpoint, overrides=EVAL_SAMPLER)
        rows.append(
            ComparisonRow(
                policy,
                comparison,
                train_steps,
                seconds,
                info["pc_success"],
                info["unstable_episodes"],
                latencies[policy],
                str(checkpoint),
                str(out / "eval" / name),
            )
        )
    if same_time_step == steps:  # diffusion finished within GraphDDPM's time: its final checkpoint is both
        rows.append(ComparisonRow(**{**asdict(rows[1]), "comparison": "equal wall-clock"}))

    summary = {
        "task": task,
        "quick": quick,
        "num_demos": data.generation.num_demos,
        "train_episodes": len(data.train_episodes),
        "batch_size": size.batch_size,
        "eval_episodes": episodes,
        "eval_seed": seed,
        "eval_sampler": EVAL_SAMPLER,
        "train_time": "sum over log windows of log_freq * (updt_s + data_s) from the lerobot-train log",
        "dataset": str(data.dataset_root),
        "rows": [asdict(row) for row in rows],
    }
    (out / "compare.json").write_text(json.dumps(summary, indent=2))
    return rows, summary
