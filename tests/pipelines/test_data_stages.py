"""The job's data stages: how many worker processes they use, and a rerun reusing what the same inputs made."""

from pathlib import Path

import pytest

from lerobot_graphdiff.pipelines import data_stages
from lerobot_graphdiff.pipelines.data_stages import DATA_WORKERS, MIN_ITEMS_PER_WORKER, data_workers, prepare_data
from lerobot_graphdiff.pipelines.job_dirs import open_job_dir, record_path


def test_small_data_stages_run_in_this_process():
    assert data_workers(2) == data_workers(MIN_ITEMS_PER_WORKER - 1) == 1
    assert data_workers(2 * MIN_ITEMS_PER_WORKER) == min(2, DATA_WORKERS)
    assert data_workers(800) == DATA_WORKERS


@pytest.fixture
def fixed_data_code(monkeypatch):
    """The data code's fingerprint pinned: others may edit conversion/ while the test runs."""
    monkeypatch.setattr(data_stages, "data_code", lambda paths: "pinned")


def _mtime(path: Path) -> int:
    return path.stat().st_mtime_ns


@pytest.mark.slow
def test_a_rerun_reuses_demos_and_dataset_made_from_the_same_inputs(tmp_path, capsys, fixed_data_code):
    out = open_job_dir(tmp_path / "job", "graphdiff-main")
    first = prepare_data("Lift", 3, out)
    console = capsys.readouterr().out
    assert "reused" not in console
    info = first.dataset_root / "meta" / "info.json"
    demos_mtime, dataset_mtime = _mtime(first.demo_file), _mtime(info)

    again = prepare_data("Lift", 3, out)
    console = capsys.readouterr().out
    assert f"reused {first.demo_file}" in console and f"reused {first.dataset_root}" in console
    assert (_mtime(again.demo_file), _mtime(info)) == (demos_mtime, dataset_mtime)
    assert again.generation == first.generation and again.conversion == first.conversion
    assert again.train_episodes == first.train_episodes

    # A dataset without its completion record (an interrupted conversion) is converted again; the demos stay.
    record_path(out, "dataset").unlink()
    prepare_data("Lift", 3, out)
    console = capsys.readouterr().out
    assert f"reused {first.demo_file}" in console and f"reused {first.dataset_root}" not in console
    assert _mtime(first.demo_file) == demos_mtime and _mtime(info) != dataset_mtime

    # Another number of demos: both stages are made again.
    more = prepare_data("Lift", 4, out)
    assert "reused" not in capsys.readouterr().out
    assert more.generation.num_demos == 4 and more.conversion.num_episodes == 4
    assert not list(out.glob("**/.partial-*"))
