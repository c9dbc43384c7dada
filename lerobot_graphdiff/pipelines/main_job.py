"""The ``graphdiff-main`` pipeline: from nothing to a measured success rate.

scripted demos (robomimic layout) -> ``graphdiff-convert --verify --verify-episodes 50`` -> ``graphdiff-train``
(LeRobot's train loop with the dataset items cached in memory) -> ``lerobot-eval --env.type=robosuite`` twice, with
the object sizes re-sampled every episode as in the demos (the headline) and with the env's one fixed model (side by
side, one core each), then a summary: success rates, episodes that ended with an unstable simulation, inference latency per action
chunk, where the dataset, checkpoint and videos are. ``--quick`` shrinks every stage to a smoke test (what the test
suite runs); its success rate means nothing.

The output directory is the job's own (see :mod:`lerobot_graphdiff.pipelines.job_dirs`): a rerun reuses the demos,
the dataset and a finished training when their inputs did not change, resumes a stopped training from its last
checkpoint (it keeps one, saved every tenth of the run) and always re-evaluates; ``--force`` starts over.
The console shows each stage, its log and the summary; the exact commands are at the top of the stage logs.

The stages are functions (:func:`prepare_data`, :func:`train_policy`, :func:`evaluate_policy`, and
:func:`~lerobot_graphdiff.evaluation.latency.checkpoint_chunk_latency_ms` with :data:`EVAL_SAMPLER`) that
``graphdiff-compare`` reuses for other policies; :func:`run_main_job` runs them in order. The command
(:mod:`lerobot_graphdiff.scripts.graphdiff_main`) parses the options and prints the summary.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING

from lerobot_graphdiff.evaluation.latency import checkpoint_chunk_latency_ms
from lerobot_graphdiff.pipelines.checkpoints import (
    PruneWhenLastMoves,
    checkpoint_step,
    drop_unfinished_checkpoints,
    last_checkpoint,
    prune_older_checkpoints,
)
from lerobot_graphdiff.pipelines.job_dirs import (
    code_fingerprint,
    finish_record,
    fresh_stage_dir,
    recorded_progress,
    reuse_or_build,
    start_record,
)
from lerobot_graphdiff.resources import SOURCE_ROOT, config_dir
from lerobot_graphdiff.sim.make import OBJECT_DISTRIBUTIONS
from lerobot_graphdiff.sim.progress import logged_episodes, milestone_rates

if TYPE_CHECKING:
    from conversion.demos.generate_demos import GenerationReport
    from conversion.to_lerobot.convert import ConversionReport

# Found from this file, not the current directory: the repository's configs/, or the installed copy.
CONFIG_DIR = config_dir()
POLICIES = {"graphddpm": "GraphDDPM", "argg": "ARGG"}  # --policy -> the name the job prints
DEFAULT_POLICY = "argg"  # the policy with a tuned config for every task (docs/results.md)
FALLBACK_TASK = "Lift"  # every policy has a Lift config; other tasks use it until they have their own
DEMO_SEED = 0
DEMO_STYLE = "ph"
# Demo episodes and their open-loop verification run in one process per core (at most 4); the files and reports
# are the same for any number of workers.
_CORES = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
DATA_WORKERS = max(1, min(4, _CORES))
# A worker process costs ~10 s to start (it imports LeRobot and builds a sim), more than one demo takes, and the
# attempts still in flight when a generation has its demos are waited for: small stages run in this process.
MIN_ITEMS_PER_WORKER = 10


def data_workers(items: int) -> int:
    """Worker processes for a data stage of ``items`` demos or episodes: :data:`DATA_WORKERS`, fewer when there
    are less than :data:`MIN_ITEMS_PER_WORKER` items for each."""
    return max(1, min(DATA_WORKERS, items // MIN_ITEMS_PER_WORKER))


# The code each data stage runs: a change in it (or a new version of these libraries) makes a rerun rebuild the
# stage. The demos come from conversion/demos/ (the scripted experts, with the rotation helpers they import, and
# the robomimic writer) and the layout's key names; the dataset from all of conversion/.
DEMO_CODE = (
    "conversion/demos",
    "conversion/robomimic_layout.py",
    "lerobot_graphdiff/graph/rotation.py",
    "lerobot_graphdiff/sim",
)
# The job's open-loop check of a conversion replays this many episodes, spread evenly over the dataset: a 200-demo
# Transport dataset takes 20 min to replay in full on two cores, a sixth of the job's budget.
VERIFY_EPISODES = 50
DATASET_CODE = ("conversion", "lerobot_graphdiff/graph", "lerobot_graphdiff/sim")
DATA_LIBRARIES = ("lerobot", "robosuite", "mujoco")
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

# What RobosuiteGraphEnv logs (once: the episode then ends and its env is frozen) when a simulation goes unstable.
UNSTABLE_LINE = re.compile(r"simulation unstable at step \d+")

# The sampler every evaluation and latency figure uses (policies train with DDPM-100): same for every policy.
EVAL_SAMPLER = {"noise_scheduler_type": "DDIM", "num_inference_steps": 10}
# Evaluations run in float32, also for a policy trained under autocast (`use_amp`), which lerobot-eval would otherwise
# apply to inference too (bfloat16 on a CPU): docs/results.md (Square) has what that costs.
EVAL_POLICY_FIELDS = {**EVAL_SAMPLER, "use_amp": False}


def cli_value(value) -> str:
    """A config value as a draccus command-line value (booleans lower case)."""
    return str(value).lower() if isinstance(value, bool) else str(value)


EVAL_POLICY_OVERRIDES = tuple(f"--policy.{key}={cli_value(value)}" for key, value in EVAL_POLICY_FIELDS.items())


@dataclass(frozen=True)
class JobSize:
    """How big each stage is."""

    num_demos: int
    train_steps: int | None  # None: the config's own ``steps`` (each shipped config holds its measured length)
    batch_size: int
    eval_episodes: int
    eval_batch_size: int
    episode_length: int | None  # None: the env's default (robomimic's rollout horizon)
    policy_overrides: tuple[str, ...] = ()
    task_demos: tuple[tuple[str, int], ...] = ()  # (task, demos) where a task's count is not ``num_demos``

    def steps_for(self, config: Path) -> int:
        """Training steps at this size with lerobot-train JSON ``config``."""
        return self.train_steps or config_train_steps(config)

    def demos_for(self, task: str) -> int:
        """Demos a job of this size generates for ``task``."""
        return dict(self.task_demos).get(task, self.num_demos)

    def demos_help(self) -> str:
        """The ``--num-demos`` help line of the commands that run jobs of this size."""
        per_task = "".join(f"; {task}: {count}" for task, count in self.task_demos)
        return f"scripted demos to generate (default: {self.num_demos}{per_task})"


# Training lengths live in the configs' ``steps``; docs/results.md has the measurements behind each.
FULL = JobSize(
    num_demos=200,
    train_steps=None,
    batch_size=64,
    eval_episodes=50,
    eval_batch_size=10,
    episode_length=None,
    policy_overrides=(),
    # Square: 52 % with 200 demos and 64 % with 400 (40000 steps), 84 % with 800 (50000 steps): docs/results.md.
    task_demos=(("NutAssemblySquare", 800),),
)
QUICK = JobSize(
    num_demos=2,  # the fewest with a held-out demo (robomimic's 90/10 split keeps one)
    train_steps=4,
    batch_size=8,
    eval_episodes=2,
    eval_batch_size=2,
    episode_length=20,
    policy_overrides=("--policy.hidden_dim=32", "--policy.num_inference_steps=4"),
)


@dataclass(frozen=True)
class PreparedData:
    """A converted dataset ready for lerobot-train, and the reports of the stages that made it."""

    task: str
    demo_file: Path
    dataset_root: Path
    repo_id: str
    train_episodes: list[int]  # robomimic's mask/train; the mask/valid episodes stay held out
    generation: GenerationReport
    conversion: ConversionReport


# The commands a job runs, as modules of this interpreter: found wherever the packages are installed, also where
# the console scripts are not beside the interpreter (a user or --prefix install, a venv reusing another's packages).
COMMAND_MODULES = {
    "graphdiff-train": "lerobot_graphdiff.scripts.graphdiff_train",
    "lerobot-eval": "lerobot.scripts.lerobot_eval",
}


def _command_name(cmd: Sequence[str]) -> str:
    """What a person calls ``cmd``: the command of a module run (``-m``), else the program's file name."""
    if len(cmd) > 2 and cmd[1] == "-m":
        return next((name for name, module in COMMAND_MODULES.items() if module == cmd[2]), cmd[2])
    return Path(cmd[0]).name


def cli(name: str) -> list[str]:
    """The command line that runs command ``name`` (a key of :data:`COMMAND_MODULES`) with this interpreter."""
    return [sys.executable, "-m", COMMAND_MODULES[name]]


def default_config(policy: str, task: str, config_dir: Path | None = None) -> Path:
    """``<config_dir>/<policy>_<task lower-case>.json`` (default :data:`CONFIG_DIR`), or the policy's Lift config
    (saying so) where the task has no config of its own; FileNotFoundError naming both paths where neither exists."""
    config_dir = config_dir or CONFIG_DIR
    own = config_dir / f"{policy}_{task.lower()}.json"
    if own.is_file():
        return own
    fallback = config_dir / f"{policy}_{FALLBACK_TASK.lower()}.json"
    if not fallback.is_file():
        raise FileNotFoundError(
            f"no lerobot-train config for --policy {policy}: neither {own} nor {fallback} exists; pass --config"
        )
    print(f"note: {own} does not exist: {task} trains with the {FALLBACK_TASK} config {fallback}", flush=True)
    return fallback


def _config_value(config: Path, *keys: str, what: str):
    """The value at ``keys`` of lerobot-train JSON ``config``; ValueError naming the file and ``what`` is missing."""
    try:
        value = json.loads(config.read_text())
        for key in keys:
            value = value[key]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"--config {config}: not a readable lerobot-train JSON config with {what} ({err})") from err
    return value


def config_train_steps(config: Path) -> int:
    """The ``steps`` of lerobot-train JSON ``config``; ValueError naming the file where it has none."""
    steps = _config_value(config, "steps", what="steps")
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"--config {config}: steps must be a positive integer, got {steps!r}")
    return steps


def config_seed(config: Path) -> int | None:
    """The training seed of lerobot-train JSON ``config``: its ``seed``, else lerobot-train's default."""
    from lerobot.configs.train import TrainPipelineConfig

    default = next(f.default for f in fields(TrainPipelineConfig) if f.name == "seed")
    return json.loads(config.read_text()).get("seed", default)


def check_config_policy(config: Path, policy: str) -> None:
    """ValueError unless ``config`` is a readable lerobot-train JSON config of policy type ``policy``."""
    kind = _config_value(config, "policy", "type", what="a policy.type")
    if kind != policy:
        raise ValueError(f"--config {config} trains policy type {kind!r}, not --policy {policy}: pass --policy {kind}")


def run_stage(
    cmd: list[str],
    log: Path,
    on_line: Callable[[str], None] | None = None,
    *,
    label: str = "",
    env: dict[str, str] | None = None,
    append: bool = False,
) -> None:
    """Run a stage, teeing its output to a log file; a failure stops the job with the log's tail.

    The exact command (shell-quoted) is the log's first line (with ``append``, the first line after the earlier
    content); the console shows only the output lines worth reading, each after ``label`` (which tells apart
    stages running side by side). ``on_line`` is called with every output line after it has been written (and
    flushed) to ``log``. ``env`` adds to the inherited environment.
    """
    with open(log, "a" if append else "w") as out:
        out.write(f"$ {shlex.join(cmd)}\n\n")
        out.flush()
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, **(env or {})}
        )
        assert proc.stdout is not None
        for line in proc.stdout:
            out.write(line)
            if _worth_showing(line):
                print(f"  {label}{line.rstrip()[:200]}", flush=True)
            if on_line is not None:
                out.flush()
                on_line(line)
        proc.wait()
    if proc.returncode != 0:
        tail = log.read_text().splitlines()[-30:]
        raise SystemExit(f"stage failed ({proc.returncode}): {_command_name(cmd)}; log {log}\n" + "\n".join(tail))


def _worth_showing(line: str) -> bool:
    # lerobot's train log lines ("step:", "loss:"), eval progress and our own summaries; not library noise
    keys = ("step:", "loss:", "Stepping through eval", "pc_success", "Wrote", "verify:", "throughput:", "End of")
    return any(k in line for k in keys)


def generate_demo_file(task: str, num_demos: int, out: Path, seed: int = DEMO_SEED) -> tuple[GenerationReport, bool]:
    """``num_demos`` scripted demos (generation seed ``seed``) in robomimic's layout at ``out/demos/<task>_ph.hdf5``,
    reused from an earlier run of the job in ``out`` with the same task, number of demos and seed; returns
    ``(report, reused)``."""
    from conversion.demos.generate_demos import GenerationReport, generate_demos

    target = out / "demos" / f"{task.lower()}_{DEMO_STYLE}.hdf5"

    def build(partial: Path) -> dict:
        report = generate_demos(task, num_demos, partial, seed=seed, style=DEMO_STYLE, workers=data_workers(num_demos))
        return {**asdict(report), "output": str(target)}

    def decode(result: dict) -> GenerationReport:
        return GenerationReport(**{**result, "output": Path(result["output"])})

    inputs = {"task": task, "num_demos": num_demos, "seed": seed, "style": DEMO_STYLE}
    inputs["code"] = data_code(DEMO_CODE)
    return reuse_or_build(out, "demos", target, inputs, build, decode)


def convert_demos(generation: GenerationReport, out: Path) -> tuple[PreparedData, bool]:
    """Convert the demo file (with the open-loop verification of :data:`VERIFY_EPISODES` of its episodes) into a
    LeRobotDataset at ``out/dataset``, reused from an earlier run of the job in ``out`` that converted the same demo
    file (by content); returns ``(data, reused)``."""
    from conversion.to_lerobot.convert import ConversionReport, convert_robomimic_file
    from lerobot_graphdiff.evaluation.trajectory_metrics import episodes_in_mask

    dataset_root = out / "dataset"
    repo_id = f"local/{generation.task.lower()}"

    def build(partial: Path) -> dict:
        report = convert_robomimic_file(
            generation.output,
            partial,
            repo_id=repo_id,
            verify=True,
            workers=data_workers(min(VERIFY_EPISODES, generation.num_demos)),
            verify_episodes=VERIFY_EPISODES,
        )
        return {**asdict(report), "output": str(dataset_root)}

    demo_file = Path(generation.output)
    inputs = {
        "demos": str(demo_file),
        "demos_sha256": file_sha256(demo_file),
        "repo_id": repo_id,
        "verify_episodes": VERIFY_EPISODES,
        "code": data_code(DATASET_CODE),
    }
    conversion, reused = reuse_or_build(out, "dataset", dataset_root, inputs, build, lambda r: ConversionReport(**r))
    data = PreparedData(
        task=generation.task,
        demo_file=demo_file,
        dataset_root=dataset_root,
        repo_id=repo_id,
        train_episodes=episodes_in_mask(dataset_root, "train"),
        generation=generation,
        conversion=conversion,
    )
    return data, reused


def data_code(paths: Sequence[str]) -> str:
    """:func:`~lerobot_graphdiff.pipelines.job_dirs.code_fingerprint` of ``paths`` (relative to the directory
    holding the packages: the repository, or site-packages) and :data:`DATA_LIBRARIES`."""
    return code_fingerprint([SOURCE_ROOT / path for path in paths], DATA_LIBRARIES)


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's content."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def prepare_data(task: str, num_demos: int, out: Path, num_stages: int = 4, demo_seed: int = DEMO_SEED) -> PreparedData:
    """Both data stages in the job directory ``out`` (each reused where its inputs did not change), printing what
    each produced as stages 1 and 2 of ``num_stages``; the demos are generated with seed ``demo_seed``."""
    print(f"[1/{num_stages}] {num_demos} scripted {task} demos (seed {demo_seed})", flush=True)
    generation, reused = generate_demo_file(task, num_demos, out, seed=demo_seed)
    if reused:
        print(f"  reused {generation.output} (an earlier run made it with the same task, demos and seed)", flush=True)
    else:
        print("  " + generation.summary().replace("\n", "\n  "), flush=True)
    print(f"[2/{num_stages}] converting to a LeRobotDataset (with an open-loop check)", flush=True)
    data, reused = convert_demos(generation, out)
    conv = data.conversion
    if reused:
        print(f"  reused {data.dataset_root} (an earlier run converted the same demo file)", flush=True)
    print(
        f"  {conv.num_episodes} episodes, {conv.num_frames} frames at {data.dataset_root}; open-loop replay of "
        f"{conv.verify['num_episodes']} of them: {100 * conv.verify['success_rate']:.0f} % success",
        flush=True,
    )
    return data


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
        resume = [f"--config_path={last / 'pretrained_model' / 'train_config.json'}", "--resume=true"]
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
    finish_record(out, stage, inputs, {"checkpoint": str(final), "how": how})
    return final, how


# The object distributions the job evaluates on (OBJECT_DISTRIBUTIONS, headline first) as lerobot-eval flags.
EVAL_DISTRIBUTIONS = tuple(
    (name, tuple(f"--env.{key}={cli_value(value)}" for key, value in env_fields.items()))
    for name, env_fields in OBJECT_DISTRIBUTIONS.items()
)
# They run side by side, one core and one policy thread each (a lerobot-eval process steps its simulations on one
# core): on two cores both take the time of one.
EVAL_WORKERS = max(1, min(len(EVAL_DISTRIBUTIONS), _CORES))


def evaluate_policy(
    checkpoint: Path,
    task: str,
    eval_dir: Path,
    log: Path,
    *,
    episodes: int,
    batch_size: int,
    seed: int,
    episode_length: int | None = None,
    env_args: Sequence[str] = (),
    label: str = "",
    threads: int | None = None,
) -> dict:
    """``lerobot-eval`` of ``checkpoint`` in the robosuite env with :data:`EVAL_SAMPLER`; returns
    ``eval_info.json``'s ``overall`` entry (``pc_success``, ``eval_s``, ...) plus ``unstable_episodes``, the
    episodes that ended with an unstable simulation (:func:`count_unstable_episodes`), and ``milestones``, the
    fraction of episodes that reached each of the task's milestones (:func:`~lerobot_graphdiff.sim.progress.
    milestone_rates` of the env's log lines; RuntimeError if the log does not hold one per episode). Videos go to
    ``eval_dir/videos``. ``label`` prefixes its console lines; ``threads`` caps the policy's CPU threads
    (``OMP_NUM_THREADS``) for evaluations run side by side.

    The eval batch is the largest divisor of ``episodes`` up to ``batch_size``: lerobot-eval then runs exactly
    ``episodes`` episodes (no padded last batch whose extra episodes it drops), so every unstable line in the
    log belongs to a counted episode.
    """
    cmd = [
        *cli("lerobot-eval"),
        f"--policy.path={checkpoint}",
        "--env.type=robosuite",
        f"--env.task={task}",
        f"--eval.n_episodes={episodes}",
        f"--eval.batch_size={largest_divisor_at_most(episodes, batch_size)}",
        "--eval.use_async_envs=false",
        f"--seed={seed}",
        "--policy.device=cpu",
        f"--output_dir={eval_dir}",
        *EVAL_POLICY_OVERRIDES,
    ]
    if episode_length:
        cmd.append(f"--env.episode_length={episode_length}")
    cmd.extend(env_args)
    run_stage(cmd, log, label=label, env=None if threads is None else {"OMP_NUM_THREADS": str(threads)})
    overall = json.loads((eval_dir / "eval_info.json").read_text())["overall"]
    text = log.read_text()
    logged = logged_episodes(text.splitlines())
    if len(logged) != overall["n_episodes"]:
        raise RuntimeError(
            f"{log}: the env logged the milestones of {len(logged)} episodes, lerobot-eval reports "
            f"{overall['n_episodes']} (an env not built by this project's robosuite env type?)"
        )
    return {**overall, "unstable_episodes": count_unstable_episodes(text), "milestones": milestone_rates(logged)}


@dataclass(frozen=True)
class EvalJob:
    """One evaluation of :func:`evaluate_side_by_side`: ``checkpoint`` into ``eval_dir`` (log ``log``) with the env
    flags ``env_args``; ``name`` labels its console lines."""

    name: str
    checkpoint: Path
    eval_dir: Path
    log: Path
    env_args: Sequence[str] = ()


def evaluate_side_by_side(jobs: Sequence[EvalJob], task: str, size: JobSize, *, episodes: int, seed: int) -> list[dict]:
    """:func:`evaluate_policy` of every job (``episodes`` episodes of ``task`` at ``size``, eval seed ``seed``),
    :data:`EVAL_WORKERS` at a time with one policy thread each (a lerobot-eval process steps its simulations on
    one core); the results in the order of ``jobs``."""
    side_by_side = EVAL_WORKERS > 1
    with ThreadPoolExecutor(max_workers=EVAL_WORKERS) as pool:
        futures = [
            pool.submit(
                evaluate_policy,
                job.checkpoint,
                task,
                job.eval_dir,
                job.log,
                episodes=episodes,
                batch_size=size.eval_batch_size,
                seed=seed,
                episode_length=size.episode_length,
                env_args=job.env_args,
                label=f"[{job.name}] " if side_by_side else "",
                threads=1 if side_by_side else None,
            )
            for job in jobs
        ]
    return [future.result() for future in futures]


def count_unstable_episodes(eval_log: str) -> int:
    """Episodes of a lerobot-eval log that ended with an unstable simulation.

    The env logs :data:`UNSTABLE_LINE` once per such episode (the episode ends and LeRobot freezes its env), and
    lerobot-eval's ``eval_info.json`` does not carry the env's ``info["sim_unstable"]``: the log is the record.
    Exact when lerobot-eval ran no more episodes than it reports (see :func:`evaluate_policy`).
    """
    return sum(1 for line in eval_log.splitlines() if UNSTABLE_LINE.search(line))


def largest_divisor_at_most(n: int, limit: int) -> int:
    """The largest divisor of ``n`` that is at most ``limit`` (1 if ``limit`` < 1)."""
    return max(d for d in range(1, max(1, min(n, limit)) + 1) if n % d == 0)


def choose_config(config: Path | None, policy: str, task: str) -> Path:
    """``config`` (default :func:`default_config`) checked to train ``policy`` (:func:`check_config_policy`) for
    a number of steps (:func:`config_train_steps`); FileNotFoundError or ValueError saying what is wrong."""
    config = config or default_config(policy, task)
    check_config_policy(config, policy)
    config_train_steps(config)
    return config


@dataclass(frozen=True)
class MainJobResult:
    """What :func:`run_main_job` made and measured."""

    data: PreparedData
    checkpoint: Path
    training: str  # how train_stage made the checkpoint: "trained", "resumed from step N" or "reused"
    results: dict[str, dict]  # EVAL_DISTRIBUTIONS name -> evaluate_policy's result
    eval_seconds: float  # wall-clock of the evaluation stage (its evaluations run side by side)
    latency_ms: float  # inference latency per action chunk (CPU, EVAL_SAMPLER)


def run_main_job(
    out: Path,
    *,
    task: str,
    policy: str,
    config: Path,
    size: JobSize,
    num_demos: int,
    steps: int,
    episodes: int,
    seed: int,
    train_seed: int | None = None,
    demo_seed: int = DEMO_SEED,
) -> MainJobResult:
    """The four stages in the job directory ``out`` (opened by
    :func:`~lerobot_graphdiff.pipelines.job_dirs.open_job_dir`), each printed as it starts: the data
    (:func:`prepare_data`), ``policy`` trained with ``config`` for ``steps`` steps (:func:`train_stage`, with
    training seed ``train_seed``, default the config's), evaluated on ``episodes`` episodes of each of
    :data:`EVAL_DISTRIBUTIONS` (eval seed ``seed``), and its chunk latency. The demos are generated with seed
    ``demo_seed``."""
    data = prepare_data(task, num_demos, out, demo_seed=demo_seed)

    print(f"[3/4] training {POLICIES[policy]} for {steps} steps (log: {training_log(out)})", flush=True)
    checkpoint, training = train_stage(
        data,
        out,
        config,
        steps=steps,
        batch_size=size.batch_size,
        policy_args=[*size.policy_overrides, *([] if train_seed is None else [f"--seed={train_seed}"])],
    )

    eval_start = time.perf_counter()
    jobs = []
    for name, env_args in EVAL_DISTRIBUTIONS:
        log = out / "logs" / f"eval_{name}.log"
        print(f"[4/4] evaluating {episodes} episodes, {name} objects (log: {log})", flush=True)
        jobs.append(EvalJob(name, checkpoint, fresh_stage_dir(out, out / "eval" / name), log, env_args))
    evaluated = evaluate_side_by_side(jobs, task, size, episodes=episodes, seed=seed)
    results = {job.name: result for job, result in zip(jobs, evaluated, strict=True)}
    eval_seconds = time.perf_counter() - eval_start
    latency = checkpoint_chunk_latency_ms(checkpoint, overrides=EVAL_SAMPLER)
    return MainJobResult(data, checkpoint, training, results, eval_seconds, latency)
