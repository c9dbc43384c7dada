"""The ``graphdiff-compare`` pipeline: a graph policy (GraphDDPM or ARGG) and LeRobot's built-in ``diffusion``
policy side by side.

The ``graphdiff-main`` pipeline, run once for the data and several times for training: the same scripted demos and
LeRobotDataset (train split), the graph policy from ``configs/<policy>_<task>.json`` (the Lift one where the task
has none) and ``diffusion`` with the Diffusion Policy settings used for comparisons (state-only:
``observation.state`` and ``observation.environment_state``; horizon 16, 8 action steps, 2 observation steps,
U-Net 256-512-1024 with a 256-d step embedding, MIN_MAX normalization of the environment state too), with the
same batch size, training seed and cached data loading (``graphdiff-train``). Every trained policy is evaluated
by ``lerobot-eval`` on the same seeded episodes (objects re-randomised at each reset, as in the demos) with the
same sampler (DDIM-10), two evaluations side by side on two cores:

- **equal training wall-clock**: diffusion trained for the steps that fit in the graph policy's training time, as
  a run of its own (its cosine LR schedule ends there, its warm-up is at most a tenth of it), not a checkpoint of
  a longer run. The budget is the time the graph policy's steps take at the per-step costs of the two policies
  timed back to back, in two short timing runs one after the other (:func:`seconds_for`, :func:`steps_within`):
  this machine's speed drifts by 1.5x within hours, so a budget taken from the graph policy's own run (hours or
  days before) would be measured at another speed than diffusion's. The graph run's own training time is reported
  beside it;
- **equal training steps**: diffusion trained for the graph policy's step count, or for ``diffusion_steps`` where
  that many do not fit (the row then says how many it got).

Training time is measured from the train log, identically for every run: lerobot-train logs, every ``log_freq``
steps, the mean update time (``updt_s``) and data time (``data_s``, loading + preprocessing) per step over that
window; the time at step ``s`` is the sum of ``log_freq * (updt_s + data_s)`` over the windows up to ``s``
(:class:`TrainingClock`). It counts the optimisation loop only (first-batch start-up included), not process
start-up, dataset loading or checkpoint writing.

Every training is a resumable ``graphdiff-main`` training stage (``train_stage``, keeping its newest
checkpoint): a rerun of the job reuses the finished ones and resumes a stopped one at its last checkpoint, with
the same clock (the windows the stopped run logged past that checkpoint are not counted), so a comparison longer
than a session can be finished by running its command again. The summary also counts, per evaluated policy, the
episodes that ended with an unstable simulation. The output directory is the job's own, with ``graphdiff-main``'s
rerun semantics (the data stages and the timings are reused, evaluation reruns, ``--force`` starts over;
see :mod:`lerobot_graphdiff.pipelines.job_dirs`).
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass
from pathlib import Path

from lerobot_graphdiff.evaluation.latency import checkpoint_chunk_latency_ms
from lerobot_graphdiff.graph.features import OBS_ENV_STATE, OBS_STATE
from lerobot_graphdiff.pipelines.checkpoints import checkpoint_step
from lerobot_graphdiff.pipelines.data_stages import PreparedData, prepare_data
from lerobot_graphdiff.pipelines.eval_stage import (
    EVAL_DISTRIBUTIONS,
    EVAL_POLICY_OVERRIDES,
    EVAL_SAMPLER,
    EvalJob,
    evaluate_side_by_side,
)
from lerobot_graphdiff.pipelines.job_config import POLICIES, JobSize, config_seed
from lerobot_graphdiff.pipelines.job_dirs import fresh_stage_dir, reuse_or_build
from lerobot_graphdiff.pipelines.training_stage import (
    RESUMED_AT,
    train_policy,
    train_stage,
    training_inputs,
    training_log,
)

COMPARE_TASKS = ("Lift", "NutAssemblySquare")
RANDOMISED_OBJECTS = dict(EVAL_DISTRIBUTIONS)["randomised"]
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
_RESUMED = re.compile(rf"^{re.escape(RESUMED_AT)}(\d+)$")
# The timing runs, (steps, log_freq): several windows after the first, start-up-heavy one (at full size on 2 cores
# ~1-2 min for the graph policies, ~3 min for diffusion).
TIMING = {"graph": (300, 50), "diffusion": (60, 10)}
QUICK_TIMING = (4, 1)


@dataclass
class ComparisonRow:
    """One evaluated checkpoint of the comparison table."""

    policy: str
    comparison: str  # "reference", "equal wall-clock", "equal steps", "<N> steps (as many as fit / more than M)"
    train_steps: int
    train_seconds: float
    success_pc: float
    unstable_episodes: int  # evaluation episodes that ended with an unstable simulation
    chunk_latency_ms: float
    checkpoint: str
    eval_dir: str
    training: str = "trained"  # how train_stage made the checkpoint: "trained", "resumed from step N", "reused"


def diffusion_policy_args(data: PreparedData, quick: bool, seed: int) -> list[str]:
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
        f"--seed={seed}",
    ]


class TrainingClock:
    """Training seconds elapsed at every logged step of a lerobot-train log written with ``log_freq``, fed one
    line at a time (:meth:`feed`), so a hook on a running training never re-reads its log.

    Each metrics line holds the window's mean ``updt_s`` and ``data_s`` per step; lines are counted rather
    than their ``step:`` field read, which lerobot rounds (``step:6K``). A resumed run's log (``train_stage``)
    goes on after a ``RESUMED_AT`` line naming the checkpoint's step: the windows logged after that checkpoint
    by the stopped run, which the resumed run trains again, are dropped, and the count restarts there.
    """

    def __init__(self, log_freq: int):
        self.log_freq = log_freq
        self.seconds: dict[int, float] = {}  # step -> training seconds up to it
        self._step, self._elapsed = 0, 0.0

    def feed(self, line: str) -> None:
        resumed = _RESUMED.match(line.strip())
        if resumed:
            step = int(resumed[1])
            if step not in self.seconds:
                raise ValueError(f"the log resumes at step {step}, where none of its {self.log_freq}-step windows ends")
            self.seconds = {s: t for s, t in self.seconds.items() if s <= step}
            self._step, self._elapsed = step, self.seconds[step]
            return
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


def log_freq_of(pretrained_model: Path) -> int:
    """The ``log_freq`` that the run which saved checkpoint ``pretrained_model`` logged at (its train config's)."""
    return json.loads((pretrained_model / "train_config.json").read_text())["log_freq"]


def _first_window_and_rate(clock: dict[int, float]) -> tuple[int, float]:
    """A timing run's first logged step and its seconds per step after that window (the first one's own mean rate
    where it logged one window only)."""
    steps = sorted(clock)
    first = steps[0]
    if len(steps) == 1:
        return first, clock[first] / first
    return first, (clock[steps[-1]] - clock[first]) / (steps[-1] - first)


def seconds_for(clock: dict[int, float], steps: int) -> float:
    """Training seconds that a run of ``steps`` takes at the speed of ``clock`` (a :class:`TrainingClock` of a
    short run of the same policy): its first logged window as measured (start-up included), every later step at
    the mean rate of its later windows."""
    first, rate = _first_window_and_rate(clock)
    if steps <= first:
        return clock[first] * steps / first
    return clock[first] + (steps - first) * rate


def steps_within(clock: dict[int, float], budget_s: float) -> int:
    """Training steps that a run timed by ``clock`` completes within ``budget_s`` (at least 1): the inverse of
    :func:`seconds_for`."""
    first, rate = _first_window_and_rate(clock)
    if budget_s <= clock[first]:
        return max(1, int(first * budget_s / clock[first]))
    return first + int((budget_s - clock[first]) / rate)


def warmup_within(steps: int, default: int) -> int:
    """A run's LR warm-up: the policy's ``default``, at most a tenth of the run's ``steps``."""
    return min(default, max(1, steps // 10))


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
    policy: str,
    config: Path,
    size: JobSize,
    quick: bool,
    num_demos: int,
    steps: int,
    episodes: int,
    seed: int,
    warmup_steps: int | None = None,
    diffusion_steps: int | None = None,
) -> tuple[list[ComparisonRow], dict]:
    """The seven stages in the job directory ``out``, each printed as it starts: the data, graph policy ``policy``
    (a key of ``POLICIES``) trained with ``config`` for ``steps`` steps, timing runs of both policies back to back,
    diffusion for the steps that fit in the graph policy's training time at the timed speeds, then for
    ``diffusion_steps`` (default ``steps``; 0: no equal-steps run), and every trained policy evaluated on
    ``episodes`` episodes (eval seed ``seed``). ``warmup_steps`` sets every run's LR warm-up (default: the graph
    policy's config's, and for diffusion :func:`warmup_within` its run). Each training is ``train_stage`` run
    ``<name>``: a rerun reuses a finished one and resumes a stopped one, and the timings are reused with their
    inputs, so the equal-wall-clock run keeps its step count. Returns the evaluated rows and the summary written to ``out/compare.json``.
    """
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    logs = out / "logs"
    data = prepare_data(task, num_demos, out, num_stages=7)
    diffusion_args = diffusion_policy_args(data, quick, seed=config_seed(config))
    diffusion_steps = steps if diffusion_steps is None else diffusion_steps
    graph_name = POLICIES[policy]

    def warmup(run_steps: int | None) -> list[str]:
        """The warm-up flag of a diffusion run of ``run_steps`` (None: the graph policy's, its config's own)."""
        if warmup_steps is not None:
            return [f"--policy.scheduler_warmup_steps={warmup_steps}"]
        if run_steps is None:
            return []
        return [f"--policy.scheduler_warmup_steps={warmup_within(run_steps, DiffusionConfig.scheduler_warmup_steps)}"]

    runs = []  # (policy shown, comparison, steps, checkpoint, training seconds, run name, how it was made)

    def timed_training(
        shown: str, comparison: str, name: str, run_steps: int, policy_args: list[str], run_config: Path | None = None
    ) -> float:
        """Training run ``name`` of ``run_steps`` with ``policy_args`` after lerobot-train JSON ``run_config`` (if
        any), added to ``runs`` as policy ``shown``'s ``comparison`` row; returns its :class:`TrainingClock`
        seconds."""

        def clock_reaches(log: Path, checkpoint: Path) -> bool:  # a resumed log must be timed up to its checkpoint
            return log.is_file() and checkpoint_step(checkpoint) in training_clock(
                log.read_text(), log_freq_of(checkpoint / "pretrained_model")
            )

        checkpoint, how = train_stage(
            data,
            out,
            run_config,
            steps=run_steps,
            batch_size=size.batch_size,
            policy_args=policy_args,
            run=name,
            can_resume=clock_reaches,
        )
        seconds = training_clock(training_log(out, name).read_text(), log_freq_of(checkpoint))[run_steps]
        runs.append((shown, comparison, run_steps, checkpoint, seconds, name, how))
        return seconds

    print(f"[3/7] training {graph_name} for {steps} steps (log: {training_log(out, policy)})", flush=True)
    graph_args = [*size.policy_overrides, *warmup(None)]  # the reference training's flags, also its timing run's
    graph_seconds = timed_training(graph_name, "reference", policy, steps, graph_args, run_config=config)

    # kind -> ((steps, log_freq), lerobot-train JSON config or None, flags after it): each as its real training
    timings = {
        "graph": (QUICK_TIMING if quick else TIMING["graph"], config, graph_args),
        "diffusion": (QUICK_TIMING if quick else TIMING["diffusion"], None, diffusion_args),
    }
    timing_logs = {kind: logs / f"train_{kind}_timing.log" for kind in timings}

    def timing_args(kind: str) -> list[str]:
        """The timing run's flags after its config (which ``training_inputs`` records by content, not path)."""
        (timing_steps, _), _, args = timings[kind]
        return [*args, *(warmup(timing_steps) if kind == "diffusion" else [])]

    def time_both(partial: Path) -> dict:
        partial.mkdir()
        clocks = {}
        for kind, ((timing_steps, timing_log_freq), _, _) in timings.items():
            run_config = timings[kind][1]
            train_policy(
                data,
                partial / kind,
                timing_logs[kind],
                steps=timing_steps,
                batch_size=size.batch_size,
                policy_args=[
                    *([] if run_config is None else [f"--config_path={run_config}"]),
                    *timing_args(kind),
                    "--save_checkpoint=false",
                ],
                log_freq=timing_log_freq,
            )
            clocks[kind] = training_clock(timing_logs[kind].read_text(), timing_log_freq)
            if timing_steps not in clocks[kind]:
                raise RuntimeError(
                    f"{timing_logs[kind]} logs no metrics line at step {timing_steps}: the timing run cannot be timed"
                )
        return clocks

    print(
        f"[4/7] timing {graph_name} and diffusion back to back (logs: {timing_logs['graph']}, "
        f"{timing_logs['diffusion']})",
        flush=True,
    )
    clocks, reused = reuse_or_build(
        out,
        "timing",
        out / "train_timing",
        {
            kind: training_inputs(data, run_config, timing_args(kind), timing_steps, size.batch_size)
            for kind, ((timing_steps, _), run_config, _) in timings.items()
        },
        time_both,
        lambda result: {kind: {int(s): float(t) for s, t in result[kind].items()} for kind in timings},
    )
    if reused:
        print("  reused the timings of an earlier run with the same inputs", flush=True)
    budget_s = seconds_for(clocks["graph"], steps)
    same_time_steps = steps_within(clocks["diffusion"], budget_s)
    if same_time_steps >= 20 * 20:  # whole log windows of 5 % (run_frequencies); the budget is kept within 5 %
        same_time_steps -= same_time_steps % 20

    print(
        f"[5/7] training diffusion for {same_time_steps} steps, what fits in {graph_name}'s {steps} steps at the "
        f"speeds timed back to back: {_duration(budget_s)} (its own run: {_duration(graph_seconds)}; log: "
        f"{training_log(out, 'diffusion_equal_time')})",
        flush=True,
    )
    timed_training(
        "Diffusion",
        "equal wall-clock",
        "diffusion_equal_time",
        same_time_steps,
        [*diffusion_args, *warmup(same_time_steps)],
    )

    if diffusion_steps:
        if diffusion_steps == steps:
            label = "equal steps"
        elif diffusion_steps < steps:
            label = f"{diffusion_steps} steps (as many as fit)"
        else:
            label = f"{diffusion_steps} steps (more than {steps})"
        log = training_log(out, "diffusion_equal_steps")
        print(f"[6/7] training diffusion for {diffusion_steps} steps (log: {log})", flush=True)
        timed_training(
            "Diffusion", label, "diffusion_equal_steps", diffusion_steps, [*diffusion_args, *warmup(diffusion_steps)]
        )
    else:
        print("[6/7] no equal-steps diffusion run (--diffusion-steps 0)", flush=True)

    print(f"[7/7] evaluating {episodes} seeded episodes per policy (seed {seed}, randomised objects)", flush=True)
    fresh_stage_dir(out, out / "eval")
    jobs = []
    for shown, comparison, _, checkpoint, _, name, _ in runs:
        print(f"  {shown} ({comparison}): log {logs / f'eval_{name}.log'}", flush=True)
        jobs.append(EvalJob(name, checkpoint, out / "eval" / name, logs / f"eval_{name}.log", RANDOMISED_OBJECTS))
    evaluated = evaluate_side_by_side(jobs, task, size, episodes=episodes, seed=seed)
    rows, latencies = [], {}
    for (shown, comparison, train_steps, checkpoint, seconds, name, how), info in zip(runs, evaluated, strict=True):
        if shown not in latencies:  # the chunk latency depends on the architecture, not the weights
            latencies[shown] = checkpoint_chunk_latency_ms(checkpoint, overrides=EVAL_SAMPLER)
        rows.append(
            ComparisonRow(
                shown,
                comparison,
                train_steps,
                seconds,
                info["pc_success"],
                info["unstable_episodes"],
                latencies[shown],
                str(checkpoint),
                str(out / "eval" / name),
                how,
            )
        )

    summary = {
        "task": task,
        "graph_policy": graph_name,
        "quick": quick,
        "num_demos": data.generation.num_demos,
        "train_episodes": len(data.train_episodes),
        "batch_size": size.batch_size,
        "eval_episodes": episodes,
        "eval_seed": seed,
        "eval_sampler": EVAL_SAMPLER,
        "eval_policy_overrides": list(EVAL_POLICY_OVERRIDES),
        "eval_objects": "randomised",
        "timing": {
            kind: {
                "steps": max(clock),
                "seconds": clock[max(clock)],
                "seconds_per_step": _first_window_and_rate(clock)[1],
            }
            for kind, clock in clocks.items()
        },
        "equal_time_budget_s": budget_s,
        "equal_time_budget": f"{graph_name}'s {steps} steps at the speed of its timing run, next to diffusion's",
        "train_time": "sum over log windows of log_freq * (updt_s + data_s) from the lerobot-train log",
        "dataset": str(data.dataset_root),
        "rows": [asdict(row) for row in rows],
    }
    (out / "compare.json").write_text(json.dumps(summary, indent=2))
    return rows, summary
