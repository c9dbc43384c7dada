"""``graphdiff-viz``: one episode's scene graph in 3D over time, in rerun.

What is logged is described in :mod:`lerobot_graphdiff.viz.scene_graph`. With ``--save FILE.rrd`` the recording
goes to a file (open it with ``rerun FILE.rrd``); otherwise a viewer is spawned, or with ``--serve`` a web viewer
is served for a remote browser.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from lerobot_graphdiff.viz.scene_graph import visualize_episode


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="graphdiff-viz", description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, required=True, help="converted dataset directory")
    parser.add_argument("--episode", type=int, required=True, help="episode index")
    parser.add_argument("--repo-id", default=None, help="dataset repo id (default local/<root name>)")
    parser.add_argument("--save", type=Path, default=None, help="write this .rrd file instead of opening a viewer")
    parser.add_argument(
        "--serve", action="store_true", help="serve a web viewer (for a remote machine) instead of spawning one"
    )
    parser.add_argument(
        "--web-port", type=int, default=9090, help="web viewer port, with --serve (default: %(default)s)"
    )
    parser.add_argument(
        "--grpc-port",
        type=int,
        default=9876,
        help="port the web viewer streams from, with --serve (default: %(default)s)",
    )
    return parser


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    path = visualize_episode(
        args.root, args.episode, args.repo_id, args.save, args.serve, args.web_port, args.grpc_port
    )
    if path is not None:
        print(f"Wrote {path} (open it with `rerun {path}`)")


if __name__ == "__main__":
    main()
