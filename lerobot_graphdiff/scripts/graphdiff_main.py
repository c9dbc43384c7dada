"""``graphdiff-main``: the whole pipeline in one command, from nothing to a measured success rate.

The stages are :mod:`lerobot_graphdiff.pipelines.main_job`'s
(:func:`~lerobot_graphdiff.pipelines.main_job.run_main_job`); this command picks the job's size and config from
its options, opens the output directory and prints the summary. A config that does not train ``--policy`` or an
output directory the job does not own exits with status 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from lerobot_graphdiff.graph.spec import TASKS
from lerobot_graphdiff.pipelines import main_job
from lerobot_graphdiff.pipelines.data_stages import DEMO_SEED
from lerobot_graphdiff.pipelines.eval_stage import EVAL_WORKERS
from lerobot_graphdiff.pipelines.job_config import DEFAULT_POLICY, FULL, POLICIES, QUICK, choose_config, config_seed
from lerobot_graphdiff.pipelines.job_dirs import JobDirError, open_job_dir


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="graphdiff-main", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--output-dir",
        type=Path,
        default=Path("outputs/main"),
        help="the job's directory; a rerun reuses its finished stages (default: %(default)s)",
    )
    parser.add_argument(
        "--policy",
        choices=tuple(POLICIES),
        default=DEFAULT_POLICY,
        help="policy to train (default: %(default)s)",
    )
    parser.add_argument("--task", choices=TASKS, default="Lift", help="robosuite task (default: %(default)s)")
    parser.add_argument("--quick", action="store_true", help="tiny smoke-test sizes (seconds, not minutes)")
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        help="lerobot-train JSON config (default: configs/<policy>_<task lower-case>.json)",
    )
    parser.add_argument("--train-steps", type=int, default=None, help="default: the config's steps")
    parser.add_argument("--num-demos", type=int, default=None, help=FULL.demos_help())
    parser.add_argument(
        "--eval-episodes",
        type=int,
        default=None,
        help=f"episodes per evaluation (default: {FULL.eval_episodes}; --quick: {QUICK.eval_episodes})",
    )
    parser.add_argument(
        "--seed", type=int, default=1000, help="seed of the first evaluation episode (default: %(default)s)"
    )
    parser.add_argument("--train-seed", type=int, default=None, help="training seed (default: the config's seed)")
    parser.add_argument(
        "--demo-seed", type=int, default=DEMO_SEED, help="seed of the scripted demos (default: %(default)s)"
    )
    parser.add_argument(
        "--force", action="store_true", help="start over: empty the job's own --output-dir (made by this job) first"
    )
    return parser


def resolve_config(parser: argparse.ArgumentParser, config: Path | None, policy: str, task: str) -> Path:
    """:func:`~lerobot_graphdiff.pipelines.job_config.choose_config`, a bad config exiting via ``parser``."""
    try:
        return choose_config(config, policy, task)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))


def open_output_dir(parser: argparse.ArgumentParser, path: Path, tool: str, force: bool) -> Path:
    """:func:`~lerobot_graphdiff.pipelines.job_dirs.open_job_dir`, a refused directory exiting via ``parser``."""
    try:
        return open_job_dir(path, tool, force=force)
    except JobDirError as err:
        parser.error(str(err))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    size = QUICK if args.quick else FULL
    num_demos = args.num_demos or size.demos_for(args.task)
    episodes = args.eval_episodes or size.eval_episodes
    config = resolve_config(parser, args.config, args.policy, args.task)
    steps = args.train_steps or size.steps_for(config)
    out = open_output_dir(parser, args.output_dir, "graphdiff-main", args.force)
    start = time.perf_counter()

    job = main_job.run_main_job(
        out,
        task=args.task,
        policy=args.policy,
        config=config,
        size=size,
        num_demos=num_demos,
        steps=steps,
        episodes=episodes,
        seed=args.seed,
        train_seed=args.train_seed,
        demo_seed=args.demo_seed,
    )

    data, results = job.data, job.results
    print("\n== graphdiff-main summary ==")
    print(f"task                 {args.task} ({'quick smoke test' if args.quick else 'full run'})")
    print(f"policy               {POLICIES[args.policy]} ({config})")
    train_seed = args.train_seed if args.train_seed is not None else config_seed(config)
    how = "" if job.training == "trained" else f" ({job.training})"
    print(f"training             {steps} steps, seed {train_seed}{how}")
    gen = data.generation
    print(
        f"demos                {data.demo_file} ({gen.num_demos} demos, expert success {100 * gen.success_rate:.0f} %)"
    )
    print(f"dataset              {data.dataset_root}")
    print(f"checkpoint           {job.checkpoint}")
    for name, info in results.items():
        print(
            f"success rate         {info['pc_success']:.1f} % over {episodes} episodes, {name} objects (seed {args.seed})"
        )
    print(
        "unstable simulations "
        + ", ".join(f"{info['unstable_episodes']} of {episodes} ({name})" for name, info in results.items())
        + " episodes ended with an unstable simulation (counted as failures)"
    )
    for name, info in results.items():
        reached = ", ".join(f"{milestone} {100 * rate:.0f} %" for milestone, rate in info["milestones"].items())
        print(f"milestones reached   {reached or 'none logged'} ({name} objects)")
    print(f"inference latency    {job.latency_ms:.1f} ms per action chunk (CPU, DDIM-10)")
    eval_s, together = job.eval_seconds, ", side by side" if EVAL_WORKERS > 1 else ""
    print(
        f"eval time            {eval_s:.0f} s for {episodes * len(results)} episodes{together} "
        f"({60 * episodes * len(results) / max(eval_s, 1e-9):.1f} episodes/min)"
    )
    print(f"videos               {out / 'eval'}/<objects>/videos")
    print(f"logs                 {out / 'logs'} (each starts with the exact command)")
    print(f"total                {(time.perf_counter() - start) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
