"""An in-memory copy of a LeRobotDataset's training items, for datasets small enough to hold in RAM.

``LeRobotDataset.__getitem__`` rebuilds every observation/action window from Arrow columns on each access
(~14 ms per item for a graph dataset on a 2-core CPU), which caps ``lerobot-train`` at ~55 samples/s while a
GraphDDPM model step (configs/graphddpm_lift.json) runs at ~780 (benchmarks/bench_policies.py). Low-dimensional
datasets (no images, no random image transforms) give the same item for the same index every epoch, so
computing each item once and indexing stacked tensors afterwards changes nothing but the speed.

The items are computed all at once from the Arrow columns (:func:`_items_from_columns`: LeRobot's
``DatasetReader.get_item`` done with array indexing, ~1 s for 40000 frames instead of ~5 min through
``__getitem__``); a dataset laid out otherwise falls back to reading every item through a DataLoader.
"""

from __future__ import annotations

import logging
import os
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

# Refuse to cache more than this (the items are decoded float tensors); GRAPHDIFF_CACHE_MAX_GB overrides it.
DEFAULT_MAX_CACHE_GB = 8.0


class CachedFrameDataset(Dataset):
    """The items of ``source`` (``source[i]`` for every ``i``), computed once and held as stacked tensors.

    ``self[i]`` equals ``source[i]`` (same keys, values and dtypes). Every other attribute (``meta``,
    ``episodes``, ``num_frames``, ``absolute_to_relative_idx``, ...) is read from ``source``, so LeRobot's
    train loop, sampler and checkpointing treat it as the dataset it wraps.
    """

    def __init__(self, source: Any, columns: dict[str, torch.Tensor | list], length: int):
        self._source = source
        self._columns = columns
        self._length = length

    def __len__(self) -> int:
        return self._length

    def __getitem__(self, idx: int) -> dict:
        return {key: column[idx] for key, column in self._columns.items()}

    def batch(self, indices: torch.Tensor) -> dict:
        """The items at ``indices`` as a DataLoader collates them: tensors stacked, ``task`` strings in a list."""
        return {
            key: column[indices] if torch.is_tensor(column) else [column[i] for i in indices.tolist()]
            for key, column in self._columns.items()
        }

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):  # not yet set (unpickling) or genuinely private: never delegate
            raise AttributeError(name)
        return getattr(self._source, name)

    @property
    def nbytes(self) -> int:
        return sum(c.element_size() * c.numel() for c in self._columns.values() if isinstance(c, torch.Tensor))


def why_not_cacheable(dataset: Any) -> str | None:
    """The reason ``dataset``'s items can't be cached (images or random transforms), or None."""
    meta = getattr(dataset, "meta", None)
    if meta is None or not hasattr(dataset, "__getitem__"):
        return "not a map-style LeRobotDataset"
    if meta.camera_keys:
        return f"it has camera keys {meta.camera_keys} (decoded frames are too big to hold in memory)"
    if getattr(dataset, "image_transforms", None) is not None:
        return "random image transforms must run on every access"
    return None


def cache_in_memory(dataset: Any, max_gb: float | None = None, num_workers: int | None = None) -> Any:
    """``dataset`` as a :class:`CachedFrameDataset`, or ``dataset`` itself (with a logged reason) when its
    items can't be cached or would need more than ``max_gb`` GiB. Items are computed at once from the Arrow
    columns (:func:`_items_from_columns`); a dataset laid out otherwise is read item by item by a DataLoader with
    ``num_workers`` processes (default: up to 2) behind a progress bar."""
    reason = why_not_cacheable(dataset)
    if reason is not None:
        logging.warning(f"Not caching the dataset in memory: {reason}.")
        return dataset
    max_gb = float(os.environ.get("GRAPHDIFF_CACHE_MAX_GB", DEFAULT_MAX_CACHE_GB)) if max_gb is None else max_gb
    length = len(dataset)
    columns = _items_from_columns(dataset, max_bytes=max_gb * 2**30)
    if columns == "too big":
        return dataset
    if columns is not None:
        cached = CachedFrameDataset(dataset, columns, length)
        logging.info(f"Cached {length} dataset items in memory ({cached.nbytes / 2**20:.1f} MiB).")
        return cached
    workers = min(2, os.cpu_count() or 1) if num_workers is None else num_workers
    loader = DataLoader(dataset, batch_size=256, shuffle=False, num_workers=workers, collate_fn=_stack_items)
    parts: dict[str, list] = {}
    done = 0
    # The loader draws its workers' seeds from torch's global generator: fork it, so that training after
    # caching sees the random stream lerobot-train would (same seed, same run).
    with (
        torch.random.fork_rng(devices=[]),
        tqdm(total=length, desc="caching dataset items", unit="item", mininterval=2.0) as bar,
    ):
        for batch in loader:
            if done == 0:
                per_item = sum(v[0].element_size() * v[0].numel() for v in batch.values() if torch.is_tensor(v))
                if per_item * length > max_gb * 2**30:
                    logging.warning(
                        f"Not caching the dataset in memory: {length} items x {per_item} bytes exceed "
                        f"{max_gb} GiB (GRAPHDIFF_CACHE_MAX_GB)."
                    )
                    return dataset
            for key, value in batch.items():
                parts.setdefault(key, []).append(value)
            done += len(next(iter(batch.values())))
            bar.update(done - bar.n)
    columns = {k: torch.cat(v) if torch.is_tensor(v[0]) else [x for part in v for x in part] for k, v in parts.items()}
    cached = CachedFrameDataset(dataset, columns, length)
    logging.info(f"Cached {length} dataset items in memory ({cached.nbytes / 2**20:.1f} MiB).")
    return cached


def _stack_items(items: list[dict]) -> dict[str, torch.Tensor | list]:
    """Collate that stacks tensors and keeps everything else (task strings) as lists."""
    out: dict[str, torch.Tensor | list] = {}
    for key in items[0]:
        values = [item[key] for item in items]
        out[key] = torch.stack(values) if torch.is_tensor(values[0]) else values
    return out


def _torch_column(values: np.ndarray) -> torch.Tensor | None:
    """A numeric Arrow column as LeRobot's ``hf_transform_to_torch`` types each value (``torch.tensor`` of a
    Python value: floats float32, integers int64), or None for anything else."""
    if values.dtype == object:
        return None
    kind = values.dtype.kind
    dtypes = {"f": torch.float32, "i": torch.int64, "u": torch.int64, "b": torch.bool}
    return torch.from_numpy(np.ascontiguousarray(values)).to(dtypes[kind]) if kind in dtypes else None


def _items_from_columns(dataset: Any, max_bytes: float) -> dict[str, torch.Tensor | list] | str | None:
    """Every item of a LeRobotDataset without videos, as stacked tensors computed from its Arrow columns.

    What ``DatasetReader.get_item`` does per index, with array indexing: each ``delta_timestamps`` key gets the
    window ``index + delta`` clipped to the frame's episode, ``<key>_is_pad`` marks the clipped steps, and
    ``task`` is the name of the row's ``task_index``. Returns None (the caller then reads every item) when the
    dataset is not a plain LeRobotDataset of numeric columns, and "too big" (with a logged warning) when the
    items would take more than ``max_bytes``.
    """
    from lerobot.datasets.feature_utils import get_delta_indices

    meta = dataset.meta
    if meta.video_keys or not all(hasattr(dataset, name) for name in ("hf_dataset", "delta_timestamps")):
        return None
    table = dataset.hf_dataset.with_format("numpy")[:]
    raw = {key: _torch_column(np.asarray(values)) for key, values in table.items()}
    if any(column is None for column in raw.values()) or not {"index", "episode_index", "task_index"} <= raw.keys():
        return None
    absolute = raw["index"].numpy()
    relative = np.full(int(absolute.max()) + 1, -1, dtype=np.int64)
    relative[absolute] = np.arange(len(absolute))
    episodes = meta.episodes.with_format("numpy")
    episode_of_row = raw["episode_index"].numpy()
    starts = np.asarray(episodes["dataset_from_index"])[episode_of_row]
    ends = np.asarray(episodes["dataset_to_index"])[episode_of_row]
    if not np.array_equal(np.asarray(episodes["episode_index"]), np.arange(len(episodes))):
        return None  # episodes[i] must be episode i, as get_item reads it

    windows = {} if dataset.delta_timestamps is None else get_delta_indices(dataset.delta_timestamps, meta.fps)
    nbytes = sum(c.element_size() * c.numel() * len(windows.get(key, [0])) for key, c in raw.items())
    if nbytes > max_bytes:
        logging.warning(
            f"Not caching the dataset in memory: its {len(absolute)} items ({nbytes / 2**30:.2f} GiB) exceed "
            f"{max_bytes / 2**30:g} GiB (GRAPHDIFF_CACHE_MAX_GB)."
        )
        return "too big"
    columns: dict[str, torch.Tensor | list] = dict(raw)
    for key, deltas in windows.items():
        wanted = absolute[:, None] + np.asarray(deltas)[None, :]
        rows = relative[np.clip(wanted, starts[:, None], ends[:, None] - 1)]
        if (rows < 0).any():
            return None  # a window reaches a frame that is not in the (episode-filtered) table
        columns[key] = raw[key][torch.from_numpy(rows)]
        columns[f"{key}_is_pad"] = torch.from_numpy((wanted < starts[:, None]) | (wanted >= ends[:, None]))
    task_names = list(meta.tasks.index)
    columns["task"] = [task_names[i] for i in raw["task_index"].tolist()]
    return columns
