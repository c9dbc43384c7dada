"""Running a stage: its console lines, its log with the exact command, its environment, its failure."""

import json
import re
import shlex
import sys

import pytest

from lerobot_graphdiff.pipelines.stage_runner import run_stage


def test_run_stage_shows_the_output_and_logs_the_exact_command(tmp_path, capsys):
    episodes = json.dumps(list(range(180)))
    cmd = [sys.executable, "-c", "print('step:1 loss:0.5'); print('library noise')", f"--dataset.episodes={episodes}"]
    log = tmp_path / "stage.log"
    run_stage(cmd, log)
    console = capsys.readouterr().out
    assert "--dataset.episodes" not in console and "179" not in console
    assert "step:1 loss:0.5" in console and "library noise" not in console
    lines = log.read_text().splitlines()
    assert lines[0].startswith("$ ") and shlex.split(lines[0][2:]) == cmd
    assert "library noise" in lines

    with pytest.raises(SystemExit, match=f"stage failed \\(3\\): .*; log {re.escape(str(log))}"):
        run_stage([sys.executable, "-c", "raise SystemExit(3)"], log)


def test_run_stage_labels_its_console_lines_and_adds_to_the_environment(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("GRAPHDIFF_TEST_KEPT", "kept")
    code = "import os; print('step:1', os.environ['GRAPHDIFF_TEST_KEPT'], os.environ['OMP_NUM_THREADS'])"
    run_stage([sys.executable, "-c", code], tmp_path / "stage.log", label="[fixed] ", env={"OMP_NUM_THREADS": "1"})
    assert "  [fixed] step:1 kept 1" in capsys.readouterr().out.splitlines()
