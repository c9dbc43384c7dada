"""The checkpoints of a lerobot-train output directory: the one a stopped run resumes from, and pruning.

lerobot-train writes ``<train dir>/checkpoints/<step>/`` (``pretrained_model/`` and ``training_state/``) every
``save_freq`` steps and after the last one, then moves the ``last`` link to it. A run killed while it saves leaves
a newer, incomplete step folder beside the complete one ``last`` names; only the ``last`` one is trusted.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from lerobot.utils.constants import CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK, PRETRAINED_MODEL_DIR, TRAINING_STATE_DIR


def last_checkpoint(train_dir: Path) -> Path | None:
    """The step folder ``last`` links to, where it holds a resumable checkpoint (its train config and training
    state); None otherwise (no run, or no checkpoint written yet)."""
    link = train_dir / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK
    if not link.is_symlink():
        return None
    target = link.resolve()
    resumable = (target / PRETRAINED_MODEL_DIR / "train_config.json").is_file() and (
        target / TRAINING_STATE_DIR
    ).is_dir()
    return target if resumable else None


def checkpoint_step(checkpoint: Path) -> int:
    """The training step of a step folder (``.../checkpoints/004000`` -> 4000)."""
    return int(checkpoint.name)


def _delete_step_folders(train_dir: Path, newer: bool) -> None:
    """Delete the step folders newer (``newer``) or older than the one ``last`` links to; nothing without it."""
    last = last_checkpoint(train_dir)
    if last is None:
        return
    for folder in (train_dir / CHECKPOINTS_DIR).iterdir():
        if folder.is_dir() and not folder.is_symlink() and folder.name.isdigit():
            step, last_step = checkpoint_step(folder), checkpoint_step(last)
            if (step > last_step) if newer else (step < last_step):
                shutil.rmtree(folder)


def prune_older_checkpoints(train_dir: Path) -> None:
    """Delete the step folders older than the one ``last`` links to. Newer ones stay: one may be being written."""
    _delete_step_folders(train_dir, newer=False)


def drop_unfinished_checkpoints(train_dir: Path) -> None:
    """Delete the step folders newer than the one ``last`` links to: saves a stopped run did not finish."""
    _delete_step_folders(train_dir, newer=True)


class PruneWhenLastMoves:
    """A ``run_stage`` line callback for a running lerobot-train: whenever ``last`` has moved to a new checkpoint
    since the previous output line, the older step folders are deleted, so a run holds one checkpoint at a time
    (two while it writes the next)."""

    def __init__(self, train_dir: Path):
        self.train_dir = train_dir
        self._link = train_dir / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK
        self._seen: str | None = None

    def __call__(self, line: str) -> None:
        target = os.readlink(self._link) if self._link.is_symlink() else None
        if target != self._seen:
            self._seen = target
            prune_older_checkpoints(self.train_dir)
