"""``graphdiff-trace``: replay a checkpoint's evaluation episodes one by one and say where each left its demos.

The episodes are :func:`lerobot_graphdiff.evaluation.trace.trace_episodes`'s. Per seed it prints the outcome, the
milestones and the first step whose command lies far outside the demonstrations' action range; with
``--output-dir`` it also writes each trace as ``<objects>_seed<seed>.npz`` (``EpisodeTrace.load`` reads it back).
Exit codes: 0 done, 2 a bad checkpoint, task or seed list.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lerobot_graphdiff.evaluation.trace import EpisodeTrace, trace_episodes
from lerobot_graphdiff.sim.make import OBJECT_DISTRIBUTIONS
from lerobot_graphdiff.sim.progress import format_milestones


def parse_seeds(text: str) -> list[int]:
    """``"1000-1004"``, ``"1000,1007"`` or a mix (``"1000-1002,1010"``) -> the seeds, in that order."""
    seeds: list[int] = []
    for part in text.split(","):
        first, _, last = part.strip().partition("-")
        try:
            lo, hi = int(first), int(last or first)
        except ValueError:
            raise ValueError(f"--seeds: {part.strip()!r} is not a seed or a range a-b") from None
        if hi < lo:
            raise ValueError(f"--seeds: the range {part.strip()!r} is empty")
        seeds.extend(range(lo, hi + 1))
    repeated = sorted({seed for seed in seeds if seeds.count(seed) > 1})
    if repeated:
        raise ValueError(f"--seeds: {repeated} listed more than once")
    return seeds


def describe(trace: EpisodeTrace, margin: float) -> str:
    """One line: outcome, milestones, and where the commands first leave the demos' range."""
    outcome = "success" if trace.success else "failure"
    reached = format_milestones(trace.milestones)
    outside = trace.first_step_outside(margin)
    low, high = trace.action_low, trace.action_high
    if outside is None:
        where = "actions stay within the demos' range"
    else:
        step, index = outside
        where = (
            f"actions leave the demos' range at step {step}: {trace.action_names[index]} = "
            f"{trace.actions[step, index]:.3g} (demos {low[index]:.3g} .. {high[index]:.3g})"
        )
    return f"seed {trace.seed} ({trace.objects}): {outcome} after {trace.num_steps} steps | {reached} | {where}"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="graphdiff-trace", description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", required=True, type=Path, help="a pretrained_model directory")
    parser.add_argument("--seeds", required=True, help="e.g. 1000-1009 (the job's evaluation seeds start at its seed)")
    parser.add_argument(
        "--objects",
        choices=tuple(OBJECT_DISTRIBUTIONS),
        default=next(iter(OBJECT_DISTRIBUTIONS)),
        help="object distribution of the episodes (default: %(default)s)",
    )
    parser.add_argument("--task", default=None, help="default: the task the checkpoint was trained on")
    parser.add_argument("--episode-length", type=int, default=None, help="default: the task's evaluation horizon")
    parser.add_argument(
        "--margin", type=float, default=0.5, help="how far outside the demos' range counts, in units of its width"
    )
    parser.add_argument("--output-dir", type=Path, default=None, help="also write each trace as an .npz file")
    return parser


def main(argv: list[str] | None = None) -> int:
    import torch

    args = build_parser().parse_args(argv)
    torch.set_num_threads(1)  # as the job's evaluations: the same floating-point results
    printed = 0
    try:
        seeds = parse_seeds(args.seeds)
        if not (args.checkpoint / "config.json").is_file():
            raise FileNotFoundError(f"--checkpoint {args.checkpoint}: no config.json (not a pretrained_model dir)")
        for trace in trace_episodes(args.checkpoint, seeds, args.task, args.objects, args.episode_length):
            print(describe(trace, args.margin), flush=True)
            if args.output_dir is not None:
                trace.save(args.output_dir / f"{trace.objects}_seed{trace.seed}.npz")
            printed += 1
    except (FileNotFoundError, ValueError) as err:
        if printed:  # the inputs were fine: a failure mid-run is a bug, with its traceback
            raise
        print(f"graphdiff-trace: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
