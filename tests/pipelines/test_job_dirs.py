"""The job directory of graphdiff-main / graphdiff-compare: ownership, --force, reusable and interrupted stages."""

import json
import os
from pathlib import Path

import pytest

from lerobot_graphdiff.pipelines.job_dirs import (
    MARKER,
    JobDirError,
    code_fingerprint,
    finish_record,
    fresh_stage_dir,
    open_job_dir,
    record_path,
    recorded_progress,
    reuse_or_build,
    start_record,
)

TOOL = "graphdiff-main"


def _snapshot(root):
    """Every path under ``root`` with its content (files) or None (directories)."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


@pytest.mark.parametrize("force", [False, True])
def test_a_non_empty_foreign_dir_is_refused_and_left_untouched(tmp_path, force):
    foreign = tmp_path / "home"
    (foreign / "photos").mkdir(parents=True)
    (foreign / "photos" / "cat.jpg").write_bytes(b"meow")
    (foreign / "notes.txt").write_text("keep me")
    before = _snapshot(tmp_path)
    with pytest.raises(JobDirError, match="refusing to use or delete it"):
        open_job_dir(foreign, TOOL, force=force)
    assert _snapshot(tmp_path) == before


def test_a_file_or_another_tools_job_dir_is_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(JobDirError, match="is a file"):
        open_job_dir(tmp_path / "file", TOOL)
    other = open_job_dir(tmp_path / "compare", "graphdiff-compare")
    with pytest.raises(JobDirError, match="is a graphdiff-compare job directory"):
        open_job_dir(other, TOOL, force=True)
    assert (other / "logs").is_dir()


def test_a_missing_or_empty_dir_becomes_the_jobs_own(tmp_path):
    (tmp_path / "empty").mkdir()
    for path in (tmp_path / "new" / "deeper", tmp_path / "empty"):
        out = open_job_dir(path, TOOL)
        assert out == path.resolve() and (out / "logs").is_dir()
        assert json.loads((out / MARKER).read_text())["tool"] == TOOL


def test_a_rerun_keeps_the_jobs_files_and_force_empties_only_the_job_dir(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious.txt").write_text("not the job's")
    (tmp_path / "sibling.txt").write_text("beside the job")
    out = open_job_dir(tmp_path / "job", TOOL)
    (out / "dataset").mkdir()
    (out / "dataset" / "data.parquet").write_text("rows")
    (out / "link_out").symlink_to(outside, target_is_directory=True)

    assert open_job_dir(out, TOOL) == out
    assert (out / "dataset" / "data.parquet").read_text() == "rows"

    assert open_job_dir(out, TOOL, force=True) == out
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "logs"])
    assert (outside / "precious.txt").read_text() == "not the job's"  # the link was unlinked, not followed
    assert (tmp_path / "sibling.txt").is_file()


def test_force_in_the_current_directory_keeps_the_directory_itself(tmp_path, monkeypatch):
    out = open_job_dir(tmp_path / "job", TOOL)
    (out / "train").mkdir()
    monkeypatch.chdir(out)
    assert open_job_dir(Path("."), TOOL, force=True) == out
    assert os.getcwd() == str(out) and not (out / "train").exists()


class _Stage:
    """A stage whose build writes ``value`` into a directory and counts its calls."""

    def __init__(self, out, fail=False):
        self.out, self.target, self.calls, self.fail = out, out / "dataset", 0, fail

    def build(self, partial):
        self.calls += 1
        partial.mkdir()
        (partial / "part-0").write_text("half")
        if self.fail:
            raise KeyboardInterrupt  # an interrupted stage
        (partial / "part-1").write_text("done")
        return {"frames": 7}

    def run(self, inputs):
        return reuse_or_build(self.out, "dataset", self.target, inputs, self.build, lambda r: r["frames"])


def test_a_stage_is_reused_only_with_the_same_inputs(tmp_path):
    stage = _Stage(open_job_dir(tmp_path / "job", TOOL))
    assert stage.run({"demos": 4}) == (7, False) and stage.calls == 1
    mtime = (stage.target / "part-1").stat().st_mtime_ns
    assert stage.run({"demos": 4}) == (7, True) and stage.calls == 1
    assert (stage.target / "part-1").stat().st_mtime_ns == mtime
    assert stage.run({"demos": 5}) == (7, False) and stage.calls == 2
    assert json.loads(record_path(stage.out, "dataset").read_text())["inputs"] == {"demos": 5}


def test_an_interrupted_stage_leaves_no_record_and_is_built_again(tmp_path):
    out = open_job_dir(tmp_path / "job", TOOL)
    with pytest.raises(KeyboardInterrupt):
        _Stage(out, fail=True).run({"demos": 4})
    assert not record_path(out, "dataset").exists() and not (out / "dataset").exists()

    stage = _Stage(out)
    assert stage.run({"demos": 4}) == (7, False)
    assert sorted(p.name for p in stage.target.iterdir()) == ["part-0", "part-1"]


def test_a_stage_dir_without_its_completion_record_is_built_again(tmp_path):
    stage = _Stage(open_job_dir(tmp_path / "job", TOOL))
    stage.run({"demos": 4})
    record_path(stage.out, "dataset").unlink()  # e.g. killed between the rename and the record
    (stage.target / "stale").write_text("from the interrupted run")
    assert stage.run({"demos": 4}) == (7, False) and stage.calls == 2
    assert not (stage.target / "stale").exists()


def test_a_record_that_no_longer_decodes_is_built_again(tmp_path):
    stage = _Stage(open_job_dir(tmp_path / "job", TOOL))
    stage.run({"demos": 4})
    path = record_path(stage.out, "dataset")
    path.write_text(json.dumps({**json.loads(path.read_text()), "result": {"renamed_field": 7}}))
    assert stage.run({"demos": 4}) == (7, False) and stage.calls == 2


def test_fresh_stage_dir_deletes_only_inside_the_job_dir(tmp_path):
    out = open_job_dir(tmp_path / "job", TOOL)
    (out / "train" / "checkpoints").mkdir(parents=True)
    assert fresh_stage_dir(out, out / "train") == out / "train" and not (out / "train").exists()
    for outside in (tmp_path, out, tmp_path / "elsewhere"):
        with pytest.raises(JobDirError, match="not inside the job directory"):
            fresh_stage_dir(out, outside)
    assert out.is_dir()


def test_code_fingerprint_follows_the_source_files(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    first = code_fingerprint([tmp_path / "pkg"], ["pytest"])
    assert code_fingerprint([tmp_path / "pkg"], ["pytest"]) == first
    (tmp_path / "pkg" / "a.py").write_text("x = 2\n")
    assert code_fingerprint([tmp_path / "pkg"], ["pytest"]) != first
    single = code_fingerprint([tmp_path / "pkg" / "a.py"])
    (tmp_path / "pkg" / "b.py").write_text("y = 1\n")
    assert code_fingerprint([tmp_path / "pkg" / "a.py"]) == single


def test_a_resumable_stage_reports_how_far_its_run_with_the_same_inputs_got(tmp_path):
    out = open_job_dir(tmp_path / "job", TOOL)
    assert recorded_progress(out, "train", {"steps": 6}) is None
    start_record(out, "train", {"steps": 6})
    assert recorded_progress(out, "train", {"steps": 6}) == "started"
    assert recorded_progress(out, "train", {"steps": 8}) is None
    finish_record(out, "train", {"steps": 6}, {"checkpoint": "c"})
    assert recorded_progress(out, "train", {"steps": 6}) == "finished"
    record_path(out, "train").write_text("not json")
    assert recorded_progress(out, "train", {"steps": 6}) is None
