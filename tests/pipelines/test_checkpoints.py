"""Finding, pruning and dropping the step folders of a lerobot-train output directory (built by hand here; the
real train loop's folders are used in tests/pipelines/test_training_stage.py)."""

from pathlib import Path

from lerobot_graphdiff.pipelines.checkpoints import (
    PruneWhenLastMoves,
    checkpoint_step,
    drop_unfinished_checkpoints,
    last_checkpoint,
    prune_older_checkpoints,
)


def _checkpoint(train_dir: Path, step: int, complete: bool = True) -> Path:
    folder = train_dir / "checkpoints" / f"{step:06d}"
    (folder / "pretrained_model").mkdir(parents=True)
    if complete:
        (folder / "pretrained_model" / "train_config.json").write_text("{}")
        (folder / "training_state").mkdir()
    return folder


def _point_last_at(train_dir: Path, step: int) -> None:
    (train_dir / "checkpoints" / "last").symlink_to(f"{step:06d}")


def _steps(train_dir: Path) -> list[str]:
    return sorted(p.name for p in (train_dir / "checkpoints").iterdir())


def test_last_checkpoint_is_the_linked_folder_only_when_it_can_be_resumed(tmp_path):
    assert last_checkpoint(tmp_path) is None  # no run yet
    _checkpoint(tmp_path, 2000, complete=False)
    _point_last_at(tmp_path, 2000)
    assert last_checkpoint(tmp_path) is None  # no train config or training state
    (tmp_path / "checkpoints" / "last").unlink()
    folder = _checkpoint(tmp_path, 4000)
    _point_last_at(tmp_path, 4000)
    assert last_checkpoint(tmp_path) == folder.resolve() and checkpoint_step(folder) == 4000


def test_pruning_keeps_the_last_checkpoint_and_any_newer_one_being_written(tmp_path):
    for step in (1000, 2000, 3000):
        _checkpoint(tmp_path, step)
    _checkpoint(tmp_path, 4000, complete=False)
    _point_last_at(tmp_path, 3000)
    prune_older_checkpoints(tmp_path)
    assert _steps(tmp_path) == ["003000", "004000", "last"]
    drop_unfinished_checkpoints(tmp_path)
    assert _steps(tmp_path) == ["003000", "last"]


def test_without_a_resumable_last_checkpoint_nothing_is_deleted(tmp_path):
    for step in (1000, 2000):
        _checkpoint(tmp_path, step)
    prune_older_checkpoints(tmp_path)
    drop_unfinished_checkpoints(tmp_path)
    assert _steps(tmp_path) == ["001000", "002000"]


def test_a_running_trainings_older_checkpoints_go_as_soon_as_last_moves(tmp_path):
    prune = PruneWhenLastMoves(tmp_path)
    prune("Training:   1%|          | 1/3000")  # no checkpoint yet
    _checkpoint(tmp_path, 1000)
    _point_last_at(tmp_path, 1000)
    _checkpoint(tmp_path, 2000, complete=False)  # being written
    prune("INFO ... Checkpoint policy after step 2000")
    assert _steps(tmp_path) == ["001000", "002000", "last"]
    (tmp_path / "checkpoints" / "002000" / "pretrained_model" / "train_config.json").write_text("{}")
    (tmp_path / "checkpoints" / "002000" / "training_state").mkdir()
    (tmp_path / "checkpoints" / "last").unlink()
    _point_last_at(tmp_path, 2000)
    prune("Training:  67%|######6   | 2001/3000")
    assert _steps(tmp_path) == ["002000", "last"]
