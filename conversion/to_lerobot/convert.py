"""robomimic hdf5 -> LeRobotDataset v3 with joint-velocity actions and graph columns (``graphdiff-convert``).

The dataset is written into a temporary directory beside the output and moved into place only once it is
complete, so an error or Ctrl-C never leaves a partial dataset behind (nor harms the one ``--overwrite`` replaces).
Every statistic in ``meta/stats.json`` comes from the train split (``mask/train``) when the file has one: the
validation demos that ``graphdiff-metrics`` scores must not leak into the normalisation.
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from conversion.robomimic_layout import DATA_GROUP, MASK_GROUP, TRAIN_MASK
from conversion.to_lerobot.replay import EpisodeArrays, StateReplayer
from conversion.to_lerobot.robomimic_reader import RobomimicFile, RobomimicFormatError
from lerobot_graphdiff.graph.features import (
    ACTION,
    CONVERSION_INFO_FILE,
    OBS_ENV_STATE,
    OBS_NODE_FEATURES,
    OBS_NODE_POSITIONS,
    OBS_STATE,
    dataset_features,
    write_topology,
)
from lerobot_graphdiff.sim.joint_velocity import JOINT_VELOCITY_LIMIT

logger = logging.getLogger(__name__)


@dataclass
class ConversionReport:
    """What a conversion did; ``seconds`` covers reading, state replay and dataset writing, not ``verify``."""

    output: str
    repo_id: str
    task: str
    num_episodes: int
    num_frames: int
    skipped_demos: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0
    loop_seconds: float = 0.0  # the per-demo loop only: reading, state replay, writing (no sim start-up)
    clipped_fraction: float = 0.0
    stats_from: str = ""  # which episodes meta/stats.json was computed from (see _stats_episodes)
    stats_episodes: list[int] = field(default_factory=list)
    verify: dict | None = None

    @property
    def frames_per_second(self) -> float:
        return self.num_frames / self.loop_seconds if self.loop_seconds > 0 else float("nan")


def _episode_buffer(arrays: EpisodeArrays, episode_index: int, fps: float, task: str) -> dict:
    T = len(arrays.action)
    return {
        "size": T,
        "task": [task] * T,
        "episode_index": episode_index,
        "index": None,  # index and task_index are filled in by save_episode
        "task_index": None,
        "frame_index": np.arange(T),
        "timestamp": (np.arange(T) / fps).astype(np.float32),
        OBS_STATE: arrays.state,
        OBS_ENV_STATE: arrays.environment_state,
        OBS_NODE_POSITIONS: arrays.node_positions,
        OBS_NODE_FEATURES: arrays.node_features,
        ACTION: arrays.action,
    }


@contextlib.contextmanager
def _fast_episode_writing(features: dict):
    """Skip LeRobot's per-row image-embedding pass for datasets that have no image or video columns.

    ``DatasetWriter._save_episode_data`` always runs ``embed_images`` (a non-batched ``datasets.map``),
    which is a no-op without images but takes ~60 % of the conversion time of a 50-frame episode.
    """
    import datasets
    from lerobot.datasets import dataset_writer

    if any(ft["dtype"] in ("image", "video") for ft in features.values()) or not hasattr(
        dataset_writer, "embed_images"
    ):
        yield
        return
    original, caching = dataset_writer.embed_images, datasets.is_caching_enabled()
    dataset_writer.embed_images = lambda dataset: dataset
    datasets.disable_caching()  # no transform fingerprints (dill hashing) for throw-away episode tables
    try:
        yield
    finally:
        dataset_writer.embed_images = original
        if caching:
            datasets.enable_caching()


def _prepare_output(output: Path, overwrite: bool) -> None:
    if output.exists():
        if not overwrite:
            raise FileExistsError(f"{output} already exists: pass --overwrite to replace it")
        if not (output / "meta" / "info.json").is_file() and any(output.iterdir()):
            raise FileExistsError(f"{output} exists and is not a LeRobotDataset: refusing to delete it")


@contextlib.contextmanager
def _staging_directory(output: Path):
    """A hidden directory beside ``output``; whatever the body leaves in ``<staging>/dataset`` replaces
    ``output`` on success. On any error (Ctrl-C included) the staging directory is removed."""
    output.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{output.name}.partial-", dir=output.parent))
    try:
        yield staging / "dataset"
        _swap_in(staging / "dataset", output, set_aside=staging / "previous")
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _swap_in(new: Path, output: Path, set_aside: Path) -> None:
    """Rename ``new`` to ``output``. An existing ``output`` is first renamed to ``set_aside`` (the caller deletes
    it) and renamed back if the swap fails or is interrupted, so it is never lost half-deleted."""
    if not output.exists():
        new.rename(output)
        return
    output.rename(set_aside)
    try:
        new.rename(output)
    except BaseException:
        set_aside.rename(output)
        raise


GRAPH_COLUMNS = (OBS_NODE_POSITIONS, OBS_NODE_FEATURES)


@dataclass
class _WrittenEpisodes:
    episodes: list[dict] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    num_frames: int = 0
    clipped_frames: float = 0.0
    graph_columns: dict[str, list[np.ndarray]] = field(default_factory=lambda: {k: [] for k in GRAPH_COLUMNS})


def _stats_episodes(episodes: list[dict], masks: dict[str, list[str]]) -> tuple[list[int], str]:
    """The episodes the normalisation stats are computed from, and a note saying why those.

    With a ``mask/train`` in the source file: the converted episodes in it. Without one, or when no converted
    episode is in it (``--filter-key valid``), every converted episode.
    """
    everything = [e["episode_index"] for e in episodes]
    if TRAIN_MASK not in masks:
        return everything, f"all episodes (the source has no {MASK_GROUP}/{TRAIN_MASK})"
    train = [e["episode_index"] for e in episodes if TRAIN_MASK in e["masks"]]
    if not train:
        logger.warning("no converted demo is in %s/%s: stats from all episodes", MASK_GROUP, TRAIN_MASK)
        return everything, f"all episodes (none is in {MASK_GROUP}/{TRAIN_MASK})"
    return train, f"{MASK_GROUP}/{TRAIN_MASK}"


def _saved_episode_stats(root: Path) -> dict[int, dict[str, dict[str, np.ndarray]]]:
    """Per-episode stats as LeRobot's ``save_episode`` stored them (``meta/episodes`` columns
    ``stats/<feature>/<stat>``), by episode index."""
    import pandas as pd
    from lerobot.datasets.utils import EPISODES_DIR
    from lerobot.utils.utils import unflatten_dict

    table = pd.concat([pd.read_parquet(p) for p in sorted((root / EPISODES_DIR).rglob("*.parquet"))])
    columns = [c for c in table.columns if c.startswith("stats/")]
    return {
        int(row["episode_index"]): unflatten_dict({c: np.asarray(row[c]) for c in columns})["stats"]
        for _, row in table.iterrows()
    }


def _per_node_stats(chunks: list[np.ndarray]) -> dict[str, np.ndarray]:
    """Stats of (T, N, C) episodes per node and channel: (N, C) each (``count`` (1,)).

    LeRobot pools (N, C) columns over nodes, giving one range to every joint angle, the finger positions and
    the objects' zero entries; per-node stats let the normalizer scale each node's channels by their own range.
    """
    from lerobot.datasets.compute_stats import get_feature_stats

    # float64: LeRobot's running std is E[x^2] - E[x]^2, which in float32 cancels for a node that barely moves
    values = np.concatenate(chunks).astype(np.float64)
    flat = get_feature_stats(values.reshape(len(values), -1), axis=0, keepdims=False)  # takes (samples, features)
    return {k: v if k == "count" else v.reshape(values.shape[1:]) for k, v in flat.items()}


def _write_stats(root: Path, graph_columns: dict[str, list[np.ndarray]], episodes: list[int]) -> None:
    """Rewrite ``meta/stats.json`` from ``episodes`` only (same keys and shapes as LeRobot's): every feature
    aggregated from its stored per-episode stats as LeRobot does, the graph columns per node."""
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.io_utils import write_stats

    per_episode = _saved_episode_stats(root)
    stats = aggregate_stats([per_episode[i] for i in episodes])
    for key, chunks in graph_columns.items():
        stats[key] = _per_node_stats([chunks[i] for i in episodes])
    write_stats(stats, root)


def _write_episodes(
    dataset, source: RobomimicFile, replayer: StateReplayer, names: list[str], skip_bad_demos: bool, progress: bool
) -> _WrittenEpisodes:
    """Replay and save every demo as one episode; returns what was written and skipped."""
    masks = source.masks_of()
    out = _WrittenEpisodes()
    with _fast_episode_writing(dataset.features):
        for name in tqdm(names, desc=f"converting {source.path.name}", unit="demo", disable=not progress):
            try:
                demo = source.read_demo(name)
                arrays = replayer.replay(demo)
            except RobomimicFormatError as err:
                if not skip_bad_demos:
                    raise
                logger.warning("skipping demo: %s", err)
                out.skipped[name] = str(err)
                continue
            index = len(out.episodes)
            dataset.save_episode(
                episode_data=_episode_buffer(arrays, index, source.control_freq, source.spec.description)
            )
            in_masks = sorted(k for k, v in masks.items() if name in v)
            out.episodes.append(
                {"episode_index": index, "demo": name, "num_frames": demo.num_frames, "masks": in_masks}
            )
            out.num_frames += demo.num_frames
            out.graph_columns[OBS_NODE_POSITIONS].append(arrays.node_positions)
            out.graph_columns[OBS_NODE_FEATURES].append(arrays.node_features)
            out.clipped_frames += arrays.clipped_fraction * demo.num_frames
    if not out.episodes:
        raise RobomimicFormatError(source.path, "every demo was skipped: nothing to write")
    return out


def convert_robomimic_file(
    input_path: str | Path,
    output: str | Path,
    repo_id: str | None = None,
    filter_key: str | None = None,
    overwrite: bool = False,
    skip_bad_demos: bool = False,
    verify: bool = False,
    progress: bool = True,
    workers: int = 1,
    verify_episodes: int | None = None,
) -> ConversionReport:
    """Convert one robomimic file into a LeRobotDataset at ``output`` (one episode per demo).

    Raises :class:`RobomimicFormatError` for bad input. With ``skip_bad_demos`` a demo-level problem (missing
    ``states``, NaN, zero length, wrong sizes) is logged and the demo skipped; file-level problems always raise.
    ``meta/stats.json`` covers the episodes :func:`_stats_episodes` picks (the train split, where there is one);
    ``meta/graphdiff_conversion.json`` lists them under ``stats``. ``verify`` replays the converted actions
    open-loop (:func:`conversion.to_lerobot.verify.verify_conversion`) in ``workers`` processes: every episode, or
    ``verify_episodes`` of them spread evenly over the dataset.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if verify_episodes is not None and verify_episodes < 1:
        raise ValueError(f"verify_episodes must be >= 1, got {verify_episodes}")
    start = time.perf_counter()
    output = Path(output).resolve()
    repo_id = repo_id or f"local/{output.name}"
    _prepare_output(output, overwrite)

    with RobomimicFile(input_path) as source, _staging_directory(output) as root:
        spec = source.spec
        names = source.demo_names(filter_key)
        if not names:
            raise RobomimicFormatError(
                source.path, "no demos to convert", key=f"{MASK_GROUP}/{filter_key}" if filter_key else DATA_GROUP
            )
        dataset = LeRobotDataset.create(
            repo_id,
            fps=int(round(source.control_freq)),
            features=dataset_features(spec),
            root=root,
            robot_type="panda" if spec.num_robots == 1 else "panda_bimanual",
            use_videos=False,
        )
        replayer = StateReplayer(source)
        loop_start = time.perf_counter()
        try:
            written = _write_episodes(dataset, source, replayer, names, skip_bad_demos, progress)
        finally:
            # Also on errors: LeRobot's open writers, left to garbage collection, would flush their buffers
            # into the staging directory after it has been removed.
            dataset.finalize()
        stats_episodes, stats_from = _stats_episodes(written.episodes, source.masks_of())
        _write_stats(root, written.graph_columns, stats_episodes)
        loop_seconds = time.perf_counter() - loop_start
        write_topology(root, spec)
        info = {
            "source": str(source.path),
            "env_args": source.env_args,
            "filter_key": filter_key,
            "control_freq": source.control_freq,
            "joint_velocity_limit": JOINT_VELOCITY_LIMIT,
            "episodes": written.episodes,
            "skipped_demos": written.skipped,
            "stats": {"from": stats_from, "episodes": stats_episodes},
        }
        (root / CONVERSION_INFO_FILE).write_text(json.dumps(info, indent=2))
        report = ConversionReport(
            output=str(output),
            repo_id=repo_id,
            task=spec.task,
            num_episodes=len(written.episodes),
            num_frames=written.num_frames,
            skipped_demos=written.skipped,
            clipped_fraction=written.clipped_frames / max(written.num_frames, 1),
            stats_from=stats_from,
            stats_episodes=stats_episodes,
            seconds=time.perf_counter() - start,
            loop_seconds=loop_seconds,
        )
        if verify:
            from conversion.to_lerobot.verify import verify_conversion

            report.verify = verify_conversion(
                root, source.path, progress=progress, workers=workers, episodes=verify_episodes
            ).to_dict()
    return report
