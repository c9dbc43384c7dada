"""``graphdiff-train``: ``lerobot-train`` with the training items held in memory.

Same arguments, config files, checkpoints and logging as ``lerobot-train``: it *is* LeRobot's train loop, with
only the dataset factory wrapped so that datasets without cameras are served from
:class:`~lerobot_graphdiff.training.cached_dataset.CachedFrameDataset` (GraphDDPM on Lift: 410-470 instead of
57-79 samples/s on 2 CPU cores, where LeRobotDataset's window construction is the bottleneck). Datasets with
cameras are passed through unchanged.
"""

from __future__ import annotations

import functools


def _cached_factory(make_train_eval_datasets):
    from lerobot_graphdiff.training.cached_dataset import cache_in_memory

    @functools.wraps(make_train_eval_datasets)
    def make_cached(cfg):
        train_dataset, eval_dataset = make_train_eval_datasets(cfg)
        if cfg.dataset.streaming:
            return train_dataset, eval_dataset
        return cache_in_memory(train_dataset), (None if eval_dataset is None else cache_in_memory(eval_dataset))

    return make_cached


def main() -> None:
    from lerobot.scripts import lerobot_train

    import lerobot_graphdiff  # noqa: F401  registers the graphddpm policy and the robosuite env

    lerobot_train.make_train_eval_datasets = _cached_factory(lerobot_train.make_train_eval_datasets)
    lerobot_train.main()


if __name__ == "__main__":
    main()
