"""CachedFrameDataset serves exactly LeRobotDataset's items, and refuses what it must not cache."""

from __future__ import annotations

import pickle

import pytest
import torch
from lerobot.datasets import LeRobotDataset

from lerobot_graphdiff.training.cached_dataset import CachedFrameDataset, cache_in_memory, why_not_cacheable

# GraphDDPM's windows: 2 observation steps, 16 action steps (padding at both episode ends is exercised).
DELTA_TIMESTAMPS = {
    "observation.graph.node_positions": [-0.05, 0.0],
    "observation.graph.node_features": [-0.05, 0.0],
    "observation.state": [-0.05, 0.0],
    "action": [i / 20 for i in range(-1, 15)],
}


@pytest.fixture(scope="module")
def source(lift_dataset):
    return LeRobotDataset(
        lift_dataset.repo_id, root=lift_dataset.root, episodes=[1, 3, 4], delta_timestamps=DELTA_TIMESTAMPS
    )


def test_every_item_equals_the_source_item(source):
    cached = cache_in_memory(source, num_workers=0)
    assert isinstance(cached, CachedFrameDataset)
    assert len(cached) == len(source)
    assert any(source[i]["action_is_pad"].any() for i in range(len(source)))  # windows with padding are covered
    for i in range(len(source)):
        expected, got = source[i], cached[i]
        assert got.keys() == expected.keys()
        for key, value in expected.items():
            if torch.is_tensor(value):
                assert got[key].dtype == value.dtype and torch.equal(got[key], value), (i, key)
            else:
                assert got[key] == value, (i, key)


def test_a_dataset_the_column_path_cannot_read_is_cached_item_by_item(source, monkeypatch):
    from lerobot_graphdiff.training import cached_dataset

    monkeypatch.setattr(cached_dataset, "_items_from_columns", lambda dataset, max_bytes: None)
    cached = cache_in_memory(source, num_workers=0)
    assert isinstance(cached, CachedFrameDataset)
    for i in range(0, len(source), 5):
        assert torch.equal(cached[i]["action"], source[i]["action"]) and cached[i]["task"] == source[i]["task"]


def test_dataset_attributes_are_the_sources(source):
    cached = cache_in_memory(source, num_workers=0)
    assert cached.meta is source.meta
    assert cached.episodes == source.episodes == [1, 3, 4]
    assert cached.num_frames == source.num_frames
    assert cached.absolute_to_relative_idx == source.absolute_to_relative_idx
    with pytest.raises(AttributeError):
        cached._not_an_attribute  # noqa: B018


def test_pickles_for_dataloader_workers(source):
    cached = cache_in_memory(source, num_workers=0)
    clone = pickle.loads(pickle.dumps(cached))
    assert torch.equal(clone[5]["action"], cached[5]["action"])
    loader = torch.utils.data.DataLoader(cached, batch_size=4, num_workers=1)
    batch = next(iter(loader))
    assert batch["action"].shape == (4, 16, 8)


def test_workers_fill_the_same_cache(source):
    one = cache_in_memory(source, num_workers=0)
    two = cache_in_memory(source, num_workers=2)
    assert all(torch.equal(one[i]["action"], two[i]["action"]) for i in range(0, len(source), 7))


def test_too_big_or_uncacheable_datasets_are_passed_through(source, caplog):
    assert cache_in_memory(source, max_gb=1e-6, num_workers=0) is source
    assert "exceed" in caplog.text
    source.image_transforms = lambda x: x
    try:
        assert "image transforms" in why_not_cacheable(source)
        assert cache_in_memory(source, num_workers=0) is source
    finally:
        source.image_transforms = None
    assert why_not_cacheable(object()) == "not a map-style LeRobotDataset"
