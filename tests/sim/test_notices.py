import subprocess
import sys

from lerobot_graphdiff.sim.notices import OPTIONAL_PART_NOTICES


def _stderr_of(code: str) -> str:
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stderr


def test_robosuite_imported_after_the_package_prints_no_optional_part_notices_but_other_warnings():
    stderr = _stderr_of(
        "import lerobot_graphdiff, robosuite, logging; logging.getLogger('robosuite_logs').warning('joint limit hit')"
    )
    assert not any(notice in stderr for notice in OPTIONAL_PART_NOTICES), stderr
    assert "joint limit hit" in stderr


def test_without_the_package_robosuite_prints_them():
    """The control: the notices the filter drops are what robosuite prints on this install."""
    stderr = _stderr_of("import robosuite")
    assert "No private macro file found" in stderr and "mink" in stderr
