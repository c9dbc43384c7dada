"""robosuite's import-time notices about optional parts this project never uses (a private macro file, the
robosuite_models robots, the mink whole-body IK of GR1): eight lines at every command otherwise. Every other
robosuite message still reaches the console."""

from __future__ import annotations

import logging

ROBOSUITE_LOGGER = "robosuite_logs"
OPTIONAL_PART_NOTICES = (
    "No private macro file found",
    "It is recommended to use a private macro file",
    "To setup, run:",
    "Could not import robosuite_models",
    "Could not load the mink-based whole-body IK",
)


class OptionalPartNotices(logging.Filter):
    """Drops the records whose message starts with one of :data:`OPTIONAL_PART_NOTICES`."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith(OPTIONAL_PART_NOTICES)


def quiet_robosuite_import_notices() -> None:
    """Install :class:`OptionalPartNotices` on robosuite's logger; call before robosuite is imported (its logger
    keeps filters added before it configures itself)."""
    logger = logging.getLogger(ROBOSUITE_LOGGER)
    if not any(isinstance(f, OptionalPartNotices) for f in logger.filters):
        logger.addFilter(OptionalPartNotices())
