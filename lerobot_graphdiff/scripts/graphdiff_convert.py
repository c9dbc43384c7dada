"""``graphdiff-convert``: robomimic hdf5 -> LeRobotDataset v3 with joint-velocity actions and graph columns.

The conversion itself is :func:`conversion.to_lerobot.convert.convert_robomimic_file`; this command prints its
report. Exit codes: 0 done, 2 bad input or an existing output without ``--overwrite``, 130 interrupted.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from conversion.to_lerobot.convert import convert_robomimic_file
from conversion.to_lerobot.robomimic_reader import RobomimicFormatError
from lerobot_graphdiff.graph.features import CONVERSION_INFO_FILE
from lerobot_graphdiff.scripts import positive_int
from lerobot_graphdiff.sim.joint_velocity import JOINT_VELOCITY_LIMIT


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="graphdiff-convert", description=__doc__.split("\n\n")[0])
    parser.add_argument("--input", required=True, type=Path, help="robomimic hdf5 file (low_dim layout)")
    parser.add_argument("--output", required=True, type=Path, help="directory of the new LeRobotDataset")
    parser.add_argument("--repo-id", default=None, help="dataset repo id (default: local/<output dir name>)")
    parser.add_argument("--filter-key", default=None, help="convert only the demos of mask/<key> (e.g. train)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output dataset")
    parser.add_argument(
        "--skip-bad-demos", action="store_true", help="warn and skip demos with missing/NaN/empty arrays"
    )
    parser.add_argument(
        "--verify", action="store_true", help="replay the converted actions open-loop and report success"
    )
    parser.add_argument(
        "--verify-episodes",
        type=positive_int,
        default=None,
        metavar="N",
        help="with --verify: replay N episodes spread evenly over the dataset (default: all)",
    )
    parser.add_argument(
        "--workers", type=positive_int, default=1, help="processes replaying --verify episodes side by side"
    )
    return parser


def _sampled(verify: dict) -> str:
    """' (of N, evenly spaced)' where the verify report replayed a sample of the dataset's N episodes."""
    total = verify.get("dataset_episodes")
    return "" if total in (None, verify["num_episodes"]) else f" (of {total}, evenly spaced)"


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verify_episodes is not None and not args.verify:
        parser.error("--verify-episodes needs --verify")
    try:
        report = convert_robomimic_file(
            args.input,
            args.output,
            repo_id=args.repo_id,
            filter_key=args.filter_key,
            overwrite=args.overwrite,
            skip_bad_demos=args.skip_bad_demos,
            verify=args.verify,
            workers=args.workers,
            verify_episodes=args.verify_episodes,
        )
    except (RobomimicFormatError, FileExistsError) as err:
        print(f"graphdiff-convert: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("graphdiff-convert: interrupted, nothing written", file=sys.stderr)
        return 130
    print(f"Wrote {report.num_episodes} episodes ({report.num_frames} frames) of {report.task} to {report.output}")
    print(f"  repo_id: {report.repo_id}")
    print(
        f"  normalisation stats from {len(report.stats_episodes)} of {report.num_episodes} episodes: "
        f"{report.stats_from} (listed in {CONVERSION_INFO_FILE})"
    )
    if report.skipped_demos:
        print(f"  skipped {len(report.skipped_demos)} demos: {', '.join(report.skipped_demos)}")
    print(f"  joint-velocity labels clipped to +-{JOINT_VELOCITY_LIMIT} rad/s: {100 * report.clipped_fraction:.2f} %")
    if report.verify:
        v = report.verify
        print(
            f"  verify: {v['num_success']}/{v['num_episodes']} episodes{_sampled(v)} succeed open-loop "
            f"({100 * v['success_rate']:.1f} %), joint tracking error mean {v['mean_tracking_error']:.4f} rad, "
            f"max {v['max_tracking_error']:.4f} rad"
        )
    print(
        f"  throughput: {report.frames_per_second:.0f} frames/s (state replay + writing; "
        f"{report.seconds:.1f} s in all, with sim start-up)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
