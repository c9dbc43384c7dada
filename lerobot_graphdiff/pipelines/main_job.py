"""The ``graphdiff-main`` pipeline: from nothing to a measured success rate.

scripted demos (robomimic layout) -> ``graphdiff-convert --verify --verify-episodes 50`` -> ``graphdiff-train``
(LeRobot's train loop with the dataset items cached in memory) -> ``lerobot-eval --env.type=robosuite`` twice, with
the object sizes re-sampled every episode as in the demos (the headline) and with the env's one fixed model (side by
side, one core each), then a summary: success rates, episodes that ended with an unstable simulation, inference
latency per action chunk, where the dataset, checkpoint and videos are. ``--quick`` shrinks every stage to a smoke test (what the test
suite runs); its success rate means nothing.

The output directory is the job's own (see :mod:`lerobot_graphdiff.pipelines.job_dirs`): a rerun reuses the demos,
the dataset and a finished training when their inputs did not change, resumes a stopped training from its last
checkpoint (it keeps one, saved every tenth of the run) and always re-evaluates; ``--force`` starts over.
The console shows each stage, its log and the summary; the exact commands are at the top of the stage logs.

The stages live in modules of their own, which ``graphdiff-compare`` reuses for other policies:
:mod:`~lerobot_graphdiff.pipelines.data_stages` (demos, dataset), :mod:`~lerobot_graphdiff.pipelines.training_stage`,
:mod:`~lerobot_graphdiff.pipelines.eval_stage` (and
:func:`~lerobot_graphdiff.evaluation.latency.checkpoint_chunk_latency_ms` with its :data:`EVAL_SAMPLER`); what a job
trains and how big it is are :mod:`~lerobot_graphdiff.pipelines.job_config`'s, how a stage's command runs
:mod:`~lerobot_graphdiff.pipelines.stage_runner`'s. :func:`run_main_job` runs the stages in order; the command
(:mod:`lerobot_graphdiff.scripts.graphdiff_main`) parses the options and prints the summary.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from lerobot_graphdiff.evaluation.latency import checkpoint_chunk_latency_ms
from lerobot_graphdiff.pipelines.data_stages import DEMO_SEED, PreparedData, prepare_data
from lerobot_graphdiff.pipelines.eval_stage import EVAL_DISTRIBUTIONS, EVAL_SAMPLER, EvalJob, evaluate_side_by_side
from lerobot_graphdiff.pipelines.job_config import POLICIES, JobSize
from lerobot_graphdiff.pipelines.job_dirs import fresh_stage_dir
from lerobot_graphdiff.pipelines.training_stage import train_stage, training_log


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
