"""The ``graphdiff-*`` commands, one module each: argument parsing, console output and exit codes around the
library functions they call (as LeRobot keeps its commands in ``lerobot.scripts``)."""

import argparse


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (e.g. ``--workers``), refused with a usage error otherwise."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value
