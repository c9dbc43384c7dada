"""``graphdiff-plot-actions``: a PNG of one episode's per-joint actions over time.

The figure is :func:`lerobot_graphdiff.viz.action_plot.plot_actions`'s; this command writes it and prints where.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from lerobot_graphdiff.viz.action_plot import DPI, save_action_plot


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="graphdiff-plot-actions", description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, required=True, help="converted dataset directory")
    parser.add_argument("--episode", type=int, required=True, help="episode index")
    parser.add_argument("--output", type=Path, required=True, help="PNG file to write")
    parser.add_argument("--repo-id", default=None, help="dataset repo id (default local/<root name>)")
    parser.add_argument("--dpi", type=int, default=DPI, help="resolution of the PNG (default: %(default)s)")
    return parser


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    path = save_action_plot(args.root, args.episode, args.output, args.repo_id, args.dpi)
    print(f"Wrote {path}")


if __name__ == "__main__":
    main()
