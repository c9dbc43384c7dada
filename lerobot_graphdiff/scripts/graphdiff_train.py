"""``graphdiff-train``: ``lerobot-train`` with the training items held in memory.

Same arguments (LeRobot's draccus parser), config files, checkpoints and logging as ``lerobot-train``: it runs
LeRobot's own train script after :func:`lerobot_graphdiff.training.train.use_cached_items` has patched it.
"""

from __future__ import annotations


def main() -> None:
    from lerobot.scripts import lerobot_train

    import lerobot_graphdiff  # noqa: F401  registers the graphddpm policy and the robosuite env
    from lerobot_graphdiff.training.train import use_cached_items

    use_cached_items(lerobot_train)
    lerobot_train.main()


if __name__ == "__main__":
    main()
