"""``graphdiff-demos``: scripted-expert demonstrations written in robomimic's v1.5 low-dim hdf5 layout.

The demos come from :func:`conversion.demos.generate_demos.generate_demos`, or with ``--takeover CKPT`` from
:func:`conversion.demos.takeover.generate_takeover_demos` (the checkpoint drives, the expert takes over mid-episode;
``--base`` copies an expert demo file in first); this command prints its report.
Exit codes: 0 done, 1 the expert succeeded in too few attempts (or a bad ``--num-demos`` / ``--noise`` /
``--push-rate`` / ``--takeover`` / ``--base``), 130 interrupted (Ctrl-C or SIGTERM: nothing written).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from conversion.demos.experts import STYLES
from conversion.demos.generate_demos import generate_demos
from conversion.demos.takeover import DEFAULT_WINDOW, generate_takeover_demos
from lerobot_graphdiff.graph.spec import TASKS
from lerobot_graphdiff.scripts import positive_int


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="graphdiff-demos", description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, choices=TASKS, help="robosuite task")
    parser.add_argument("--num-demos", type=int, required=True, help="successful demos to write")
    parser.add_argument("--output", type=Path, required=True, help="hdf5 file to write (replaced if it exists)")
    parser.add_argument("--seed", type=int, default=0, help="base seed: the same seed gives the same file")
    parser.add_argument("--noise", type=float, default=0.0, help="std of Gaussian noise on the arm action dims")
    parser.add_argument("--style", choices=STYLES, default="ph", help="ph: one proficient operator, mh: several")
    parser.add_argument(
        "--push-rate",
        type=float,
        default=None,
        help="share of attempts recorded from a push off the expert's path on (default: the operators' own)",
    )
    parser.add_argument(
        "--takeover", type=Path, default=None, help="a checkpoint that drives each episode until the expert takes over"
    )
    parser.add_argument("--base", type=Path, default=None, help="with --takeover: expert demos copied in first")
    parser.add_argument(
        "--takeover-window",
        type=positive_int,
        nargs=2,
        default=DEFAULT_WINDOW,
        metavar=("FIRST", "LAST"),
        help=f"with --takeover: the policy's steps the takeover is drawn in (default: {DEFAULT_WINDOW[0]} {DEFAULT_WINDOW[1]})",
    )
    parser.add_argument("--max-attempts", type=int, default=None, help="give up after this many episodes")
    parser.add_argument(
        "--workers", type=positive_int, default=1, help="processes running episodes side by side (the file is the same)"
    )
    return parser


def _takeover_conflict(args) -> str | None:
    """What is wrong with the takeover flags' combination, or None."""
    if args.takeover is None:
        if args.base is not None or tuple(args.takeover_window) != DEFAULT_WINDOW:
            return "--base and --takeover-window need --takeover"
        return None
    if args.noise or args.push_rate is not None or args.style != "ph":
        return "--takeover demos are the proficient operator's, without --noise, --push-rate or --style"
    if args.base is not None and not args.base.is_file():
        return f"--base {args.base} is not a file"
    return None


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _interrupt)  # a killed run cleans up like Ctrl-C: no half-written file
    parser_error = _takeover_conflict(args)
    if parser_error:
        print(f"graphdiff-demos: error: {parser_error}", file=sys.stderr)
        return 1
    try:
        if args.takeover is not None:
            report = generate_takeover_demos(
                args.task,
                args.takeover,
                args.num_demos,
                args.output,
                base=args.base,
                seed=args.seed,
                window=tuple(args.takeover_window),
                max_attempts=args.max_attempts,
                workers=args.workers,
            )
        else:
            report = generate_demos(
                args.task,
                args.num_demos,
                args.output,
                args.seed,
                args.noise,
                args.style,
                args.max_attempts,
                workers=args.workers,
                push_rate=args.push_rate,
            )
    except (RuntimeError, ValueError, FileNotFoundError) as err:
        print(f"graphdiff-demos: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"graphdiff-demos: interrupted, {args.output} not written", file=sys.stderr)
        return 130
    print(report.summary())
    return 0


if __name__ == "__main__":
    sys.exit(main())
