"""LeRobot's CLIs discover the plugin from the installed distribution alone (no extra flags)."""

import importlib.metadata
import re
import subprocess
import sys
from pathlib import Path


def test_distribution_name_is_discoverable():
    dist = importlib.metadata.distribution("lerobot_policy_graphdiff")
    name = dist.metadata["Name"]
    # LeRobot imports distributions whose metadata Name starts with lerobot_policy_ by that very name
    assert name.startswith("lerobot_policy_") and "-" not in name
    __import__(name)


def _choices(help_text: str, flag: str) -> set[str]:
    match = re.search(rf"--{re.escape(flag)} \{{([^}}]*)\}}", help_text)
    assert match, f"--{flag} choices not found in help"
    return set(match.group(1).split(","))


def test_lerobot_cli_help_lists_project_types(tmp_path):
    bin_dir = Path(sys.executable).parent
    for cli in ("lerobot-train", "lerobot-eval"):
        proc = subprocess.run([str(bin_dir / cli), "--help"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert {"graphddpm", "argg"} <= _choices(proc.stdout, "policy.type"), cli
        assert "robosuite" in _choices(proc.stdout, "env.type"), cli
