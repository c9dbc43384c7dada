"""``graphdiff-compare``: a graph policy (GraphDDPM or ARGG) and LeRobot's built-in ``diffusion`` side by side.

What is compared and how is described in :mod:`lerobot_graphdiff.pipelines.compare`
(:func:`~lerobot_graphdiff.pipelines.compare.run_comparison`); this command picks the job's size and the graph
policy's config from its options, opens the output directory and prints the table.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from lerobot_graphdiff.pipelines.compare import COMPARE_TASKS, format_table, run_comparison
from lerobot_graphdiff.pipelines.job_config import DEFAULT_POLICY, FULL, POLICIES, QUICK
from lerobot_graphdiff.scripts.graphdiff_main import open_output_dir, resolve_config


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="graphdiff-compare", description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="Lift", choices=COMPARE_TASKS, help="robosuite task (default: %(default)s)")
    parser.add_argument(
        "--policy", choices=tuple(POLICIES), default=DEFAULT_POLICY, help="the graph policy diffusion is compared with"
    )
    parser.add_argument("--output-dir", type=Path, default=None, help="default: outputs/compare/<task>_<policy>")
    parser.add_argument("--quick", action="store_true", help="tiny smoke-test sizes; the numbers mean nothing")
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        help="the graph policy's train config (default: configs/<policy>_<task lower-case>.json)",
    )
    parser.add_argument(
        "--train-steps",
        type=int,
        default=None,
        help="the graph policy's (and the equal-steps diffusion run's); default: the config's steps",
    )
    parser.add_argument("--num-demos", type=int, default=None, help=FULL.demos_help())
    parser.add_argument(
        "--eval-episodes",
        type=int,
        default=None,
        help=f"episodes per evaluation (default: {FULL.eval_episodes}; --quick: {QUICK.eval_episodes})",
    )
    parser.add_argument("--seed", type=int, default=1000, help="eval seed (demos use seed 0)")
    parser.add_argument(
        "--warmup-steps",
        type=int,
        default=None,
        help="LR warm-up of every run (default: the graph policy's config's; diffusion's 500, at most a tenth of its run)",
    )
    parser.add_argument(
        "--diffusion-steps",
        type=int,
        default=None,
        help="steps of the equal-steps diffusion run (default: --train-steps; pass fewer where that many do not "
        "fit in your time, 0 for none); the equal-wall-clock run gets the steps that fit in the graph policy's "
        "steps' time, both timed back to back",
    )
    parser.add_argument(
        "--force", action="store_true", help="start over: empty the job's own --output-dir (made by this job) first"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    size = QUICK if args.quick else FULL
    num_demos = args.num_demos or size.demos_for(args.task)
    episodes = args.eval_episodes or size.eval_episodes
    config = resolve_config(parser, args.config, args.policy, args.task)
    steps = args.train_steps or size.steps_for(config)
    # one default directory per task and policy: the equal-wall-clock run is sized by the graph policy's timing
    out_arg = args.output_dir or Path("outputs/compare") / f"{args.task.lower()}_{args.policy}"
    out = open_output_dir(parser, out_arg, "graphdiff-compare", args.force)
    start = time.perf_counter()

    rows, summary = run_comparison(
        out,
        task=args.task,
        policy=args.policy,
        config=config,
        size=size,
        quick=args.quick,
        num_demos=num_demos,
        steps=steps,
        episodes=episodes,
        seed=args.seed,
        warmup_steps=args.warmup_steps,
        diffusion_steps=args.diffusion_steps,
    )

    print(f"\n== graphdiff-compare summary: {args.task} ({'quick smoke test' if args.quick else 'full run'}) ==")
    print(f"{episodes} eval episodes (seed {args.seed}), DDIM-10, {summary['train_episodes']} training episodes")
    print(format_table(rows))
    timing = summary["timing"]
    print(
        f"equal wall-clock: {summary['graph_policy']}'s {steps} steps at the speeds timed back to back "
        f"({timing['graph']['seconds_per_step']:.3f} s vs {timing['diffusion']['seconds_per_step']:.3f} s per step): "
        f"{summary['equal_time_budget_s'] / 60:.1f} min"
    )
    print("unstable: evaluation episodes that ended with an unstable simulation (counted as failures)")
    print(f"json                 {out / 'compare.json'}")
    print(f"total                {(time.perf_counter() - start) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
