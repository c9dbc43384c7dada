"""The output directory of a ``graphdiff-main`` / ``graphdiff-compare`` job, and its reusable stages.

A job owns its ``--output-dir`` only if the directory carries the job's marker file (:data:`MARKER`), written
when the job created the directory (or adopted an empty one). Any other existing directory is refused and left
untouched: the job never deletes what it did not make, and never anything above its directory.

Rerun semantics:

- a stage run through :func:`reuse_or_build` (the data stages) is reused when its completion record, written
  only after the stage finished, names the same inputs; otherwise it is built again;
- a stage builds into a hidden temporary name and is renamed into place when it finished; its record is written
  last, so an interrupted stage leaves no record and the next run builds it again;
- a resumable stage (training) records its inputs when it starts and again when it finished
  (:func:`start_record`, :func:`finish_record`); a rerun with the same inputs reuses it if it finished and resumes
  it if it did not (:func:`recorded_progress`);
- ``--force`` empties the job's own directory (the marker is checked first) and starts over;
- stages without a record (evaluation) start from an empty folder on every run (:func:`fresh_stage_dir`).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable, Iterable
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Literal

MARKER = ".graphdiff-job.json"
RECORDS = "stages"  # completion records: <job dir>/stages/<stage>.json


class JobDirError(RuntimeError):
    """An output directory the job must not use (or delete)."""


def open_job_dir(path: Path, tool: str, force: bool = False) -> Path:
    """``path`` resolved, as ``tool``'s job directory with a ``logs`` folder; its earlier stages are kept.

    Missing or empty: created (adopted) and the marker written. Carrying ``tool``'s marker: kept as it is, or
    with ``force`` emptied first. Anything else (a file, a non-empty directory without the marker, another
    tool's job directory) raises :class:`JobDirError` and nothing is touched.
    """
    out = path.expanduser().resolve()
    if out.exists() and not out.is_dir():
        raise JobDirError(f"--output-dir {out} is a file, not a directory: choose another --output-dir")
    owner = job_owner(out) if out.is_dir() else None
    if out.is_dir() and any(out.iterdir()):
        if owner is None:
            raise JobDirError(
                f"--output-dir {out} exists and was not made by {tool} (it has no {MARKER}): refusing to use or "
                f"delete it. Choose a new or empty --output-dir (--force only empties a directory the job made), or "
                f"delete this one yourself if nothing in it is needed (e.g. the output of an older version)"
            )
        if owner != tool:
            raise JobDirError(f"--output-dir {out} is a {owner} job directory: choose another one for {tool}")
        if force:
            _empty(out)
    out.mkdir(parents=True, exist_ok=True)
    if owner is None or force:
        _write_json(out / MARKER, {"tool": tool, "created": _now()})
    (out / "logs").mkdir(exist_ok=True)
    return out


def job_owner(out: Path) -> str | None:
    """The tool named by ``out``'s marker, or None where there is no readable marker."""
    try:
        return str(json.loads((out / MARKER).read_text())["tool"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _empty(out: Path) -> None:
    """Delete everything inside ``out`` (links are unlinked, never followed) but its marker, so that an interrupted
    ``--force`` leaves a directory the job still owns. ``out`` itself stays (it may be the current directory)."""
    for child in out.iterdir():
        if child.name != MARKER:
            _remove(child)


def _remove(path: Path) -> None:
    if path.is_symlink() or not path.is_dir():
        path.unlink(missing_ok=True)
    else:
        shutil.rmtree(path)


def fresh_stage_dir(out: Path, stage_dir: Path) -> Path:
    """``stage_dir`` (inside the job directory ``out``) deleted if present, for a stage that always reruns."""
    _check_inside(out, stage_dir)
    if stage_dir.exists() or stage_dir.is_symlink():
        _remove(stage_dir)
    return stage_dir


def reuse_or_build[T](
    out: Path,
    name: str,
    target: Path,
    inputs: dict,
    build: Callable[[Path], dict],
    decode: Callable[[dict], T],
) -> tuple[T, bool]:
    """Stage ``name`` of the job in ``out``: ``(decode(result), reused)``.

    Reused (``build`` not called) when the stage's record names the same ``inputs`` (JSON-equal), ``target``
    exists and ``decode`` accepts the recorded result. Otherwise the record and ``target`` are deleted and
    ``build(partial)`` writes the stage's output at ``partial`` (a hidden sibling of ``target``) and returns its
    JSON-serialisable result; ``partial`` is then renamed ``target`` and only then is the record written.
    """
    _check_inside(out, target)
    record = record_path(out, name)
    reused = _reusable(record, target, inputs, decode)
    if reused is not None:
        return reused, True
    record.unlink(missing_ok=True)
    partial = target.with_name(f".partial-{target.name}")
    for stale in (target, partial):
        if stale.exists() or stale.is_symlink():
            _remove(stale)
    target.parent.mkdir(parents=True, exist_ok=True)
    result = build(partial)
    partial.rename(target)
    _write_json(record, {"stage": name, "inputs": inputs, "result": result, "finished": _now()})
    return decode(result), False


def record_path(out: Path, name: str) -> Path:
    """Where stage ``name``'s completion record lives."""
    return out / RECORDS / f"{name}.json"


def start_record(out: Path, name: str, inputs: dict) -> None:
    """Record that resumable stage ``name`` started with ``inputs`` (replacing any earlier record)."""
    _write_json(record_path(out, name), {"stage": name, "inputs": inputs, "started": _now()})


def finish_record(out: Path, name: str, inputs: dict, result: dict) -> None:
    """Record that resumable stage ``name`` finished with ``inputs``, and its JSON-serialisable ``result``."""
    _write_json(record_path(out, name), {"stage": name, "inputs": inputs, "result": result, "finished": _now()})


def recorded_progress(out: Path, name: str, inputs: dict) -> Literal["finished", "started"] | None:
    """How far the recorded run of resumable stage ``name`` with the same ``inputs`` (JSON-equal) got; None where
    there is no readable record or it names other inputs."""
    try:
        saved = json.loads(record_path(out, name).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(saved, dict) or saved.get("inputs") != _as_json(inputs):
        return None
    return "finished" if "finished" in saved else "started"


def _reusable[T](record: Path, target: Path, inputs: dict, decode: Callable[[dict], T]) -> T | None:
    try:
        saved = json.loads(record.read_text())
    except (OSError, ValueError):
        return None
    if not target.exists() or saved.get("inputs") != _as_json(inputs):
        return None
    try:
        return decode(saved["result"])
    except (KeyError, TypeError, ValueError):  # a record from an older layout: build again
        return None


def code_fingerprint(roots: Iterable[Path], distributions: Iterable[str] = ()) -> str:
    """Hex SHA-256 of the ``*.py`` files at or under ``roots`` (names and contents) and of the installed versions
    of ``distributions``: a stage input that changes when the code making the stage does."""
    digest = hashlib.sha256()
    for root in map(Path, roots):
        for path in [root] if root.is_file() else sorted(root.rglob("*.py")):
            digest.update(f"{root.name}/{path.relative_to(root)}\0".encode())
            digest.update(path.read_bytes())
    for name in distributions:
        digest.update(f"{name}=={metadata.version(name)}\0".encode())
    return digest.hexdigest()


def _check_inside(out: Path, path: Path) -> None:
    if out.resolve() not in path.resolve().parents:
        raise JobDirError(f"{path} is not inside the job directory {out}: refusing to delete or replace it")


def _as_json(value):
    return json.loads(json.dumps(value, default=str))


def _write_json(path: Path, value: dict) -> None:
    """Write ``value`` to ``path`` atomically (a temporary file renamed over it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".partial-{path.name}")
    tmp.write_text(json.dumps(value, indent=2, default=str))
    tmp.replace(path)


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")
