"""Running a job's stages: the commands (as modules of this interpreter), their logs and console lines."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

# The cores this process may use: the data stages' worker processes and the evaluations side by side.
CORES = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1

# The commands a job runs, as modules of this interpreter: found wherever the packages are installed, also where
# the console scripts are not beside the interpreter (a user or --prefix install, a venv reusing another's packages).
COMMAND_MODULES = {
    "graphdiff-train": "lerobot_graphdiff.scripts.graphdiff_train",
    "lerobot-eval": "lerobot.scripts.lerobot_eval",
}


def _command_name(cmd: Sequence[str]) -> str:
    """What a person calls ``cmd``: the command of a module run (``-m``), else the program's file name."""
    if len(cmd) > 2 and cmd[1] == "-m":
        return next((name for name, module in COMMAND_MODULES.items() if module == cmd[2]), cmd[2])
    return Path(cmd[0]).name


def cli(name: str) -> list[str]:
    """The command line that runs command ``name`` (a key of :data:`COMMAND_MODULES`) with this interpreter."""
    return [sys.executable, "-m", COMMAND_MODULES[name]]


def cli_value(value) -> str:
    """A config value as a draccus command-line value (booleans lower case)."""
    return str(value).lower() if isinstance(value, bool) else str(value)


def largest_divisor_at_most(n: int, limit: int) -> int:
    """The largest divisor of ``n`` that is at most ``limit`` (1 if ``limit`` < 1)."""
    return max(d for d in range(1, max(1, min(n, limit)) + 1) if n % d == 0)


def run_stage(
    cmd: list[str],
    log: Path,
    on_line: Callable[[str], None] | None = None,
    *,
    label: str = "",
    env: dict[str, str] | None = None,
    append: bool = False,
) -> None:
    """Run a stage, teeing its output to a log file; a failure stops the job with the log's tail.

    The exact command (shell-quoted) is the log's first line (with ``append``, the first line after the earlier
    content); the console shows only the output lines worth reading, each after ``label`` (which tells apart
    stages running side by side). ``on_line`` is called with every output line after it has been written (and
    flushed) to ``log``. ``env`` adds to the inherited environment.
    """
    with open(log, "a" if append else "w") as out:
        out.write(f"$ {shlex.join(cmd)}\n\n")
        out.flush()
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, **(env or {})}
        )
        assert proc.stdout is not None
        for line in proc.stdout:
            out.write(line)
            if _worth_showing(line):
                print(f"  {label}{line.rstrip()[:200]}", flush=True)
            if on_line is not None:
                out.flush()
                on_line(line)
        proc.wait()
    if proc.returncode != 0:
        tail = log.read_text().splitlines()[-30:]
        raise SystemExit(f"stage failed ({proc.returncode}): {_command_name(cmd)}; log {log}\n" + "\n".join(tail))


def _worth_showing(line: str) -> bool:
    # lerobot's train log lines ("step:", "loss:"), eval progress and our own summaries; not library noise
    keys = ("step:", "loss:", "Stepping through eval", "pc_success", "Wrote", "verify:", "throughput:", "End of")
    return any(k in line for k in keys)
