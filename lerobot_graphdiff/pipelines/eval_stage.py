"""The job's evaluation stage: ``lerobot-eval`` in the robosuite env on each object distribution, side by side."""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from lerobot_graphdiff.pipelines.job_config import JobSize
from lerobot_graphdiff.pipelines.stage_runner import CORES, cli, cli_value, largest_divisor_at_most, run_stage
from lerobot_graphdiff.sim.make import OBJECT_DISTRIBUTIONS
from lerobot_graphdiff.sim.progress import logged_episodes, milestone_rates

# What RobosuiteGraphEnv logs (once: the episode then ends and its env is frozen) when a simulation goes unstable.
UNSTABLE_LINE = re.compile(r"simulation unstable at step \d+")

# The sampler every evaluation and latency figure uses (policies train with DDPM-100): same for every policy.
EVAL_SAMPLER = {"noise_scheduler_type": "DDIM", "num_inference_steps": 10}
# Evaluations run in float32, also for a policy trained under autocast (`use_amp`), which lerobot-eval would otherwise
# apply to inference too (bfloat16 on a CPU): docs/results.md (Square) has what that costs.
EVAL_POLICY_FIELDS = {**EVAL_SAMPLER, "use_amp": False}
EVAL_POLICY_OVERRIDES = tuple(f"--policy.{key}={cli_value(value)}" for key, value in EVAL_POLICY_FIELDS.items())

# The object distributions the job evaluates on (OBJECT_DISTRIBUTIONS, headline first) as lerobot-eval flags.
EVAL_DISTRIBUTIONS = tuple(
    (name, tuple(f"--env.{key}={cli_value(value)}" for key, value in env_fields.items()))
    for name, env_fields in OBJECT_DISTRIBUTIONS.items()
)
# They run side by side, one core and one policy thread each (a lerobot-eval process steps its simulations on one
# core): on two cores both take the time of one.
EVAL_WORKERS = max(1, min(len(EVAL_DISTRIBUTIONS), CORES))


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
