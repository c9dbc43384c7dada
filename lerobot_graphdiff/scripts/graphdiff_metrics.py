"""``graphdiff-metrics``: the thesis' trajectory metrics of a checkpoint on the held-out episodes of a dataset.

The metrics are :func:`lerobot_graphdiff.evaluation.trajectory_metrics.evaluate_trajectory_metrics`'s; this
command prints them (and writes them as JSON with ``--output``). Exit codes: 0 done, 2 a missing file or a
checkpoint that trained on the episodes it would be scored on.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from lerobot_graphdiff.evaluation import trajectory_metrics


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="graphdiff-metrics", description=trajectory_metrics.__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", required=True, type=Path, help="a pretrained_model directory")
    parser.add_argument("--root", required=True, type=Path, help="the graphdiff-convert dataset")
    parser.add_argument("--repo-id", default=None, help="dataset repo id (default local/<root name>)")
    parser.add_argument("--split", default="valid", help="robomimic mask whose episodes are evaluated")
    parser.add_argument(
        "--num-samples", type=int, default=8, help="action chunks sampled per evaluated frame (default: %(default)s)"
    )
    parser.add_argument("--stride", type=int, default=10, help="evaluate every N-th frame")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampling noise (default: %(default)s)")
    parser.add_argument("--output", type=Path, default=None, help="also write the metrics as JSON")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        metrics = trajectory_metrics.evaluate_trajectory_metrics(
            args.checkpoint, args.root, args.repo_id, args.split, args.num_samples, args.stride, args.seed
        )
    except (FileNotFoundError, ValueError) as err:
        print(f"graphdiff-metrics: error: {err}", file=sys.stderr)
        return 2
    for key, value in asdict(metrics).items():
        print(f"{key:24s} {value:.6g}" if isinstance(value, float) else f"{key:24s} {value}")
    if args.output:
        args.output.write_text(json.dumps(asdict(metrics), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
