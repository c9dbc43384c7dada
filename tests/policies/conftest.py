"""Fixtures for the policy tests: a small real Lift LeRobotDataset made of sim readings, and training windows."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.datasets import LeRobotDataset
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.policies.factory import make_policy, make_pre_post_processors

import lerobot_graphdiff  # noqa: F401  (registers the policy types)
from lerobot_graphdiff.graph.features import (
    ACTION,
    OBS_ENV_STATE,
    OBS_NODE_FEATURES,
    OBS_NODE_POSITIONS,
    OBS_STATE,
    dataset_features,
    write_topology,
)
from lerobot_graphdiff.graph.scene import SceneGraphReader
from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.sim.make import CONTROL_FREQ, make_task_env

torch.set_num_threads(2)


def build_random_sim_dataset(root, task="Lift", episodes=3, steps=30, seed=0) -> LeRobotDataset:
    """A real dataset of ``task``: sim readings under smoothed random joint-velocity actions."""
    spec = get_task_spec(task)
    rng = np.random.default_rng(seed)
    dataset = LeRobotDataset.create(
        f"local/{task.lower()}_random", fps=CONTROL_FREQ, features=dataset_features(spec), root=root, use_videos=False
    )
    env = make_task_env(task)
    for _ in range(episodes):
        env.reset()
        reader = SceneGraphReader(spec, env.sim)
        action = np.zeros(spec.action_dim)
        for _ in range(steps):
            action = np.clip(0.8 * action + 0.2 * rng.uniform(-1, 1, spec.action_dim), -1, 1)
            env.sim.forward()
            obs = reader.read(env.sim)
            dataset.add_frame(
                {
                    OBS_STATE: obs.state,
                    OBS_ENV_STATE: obs.environment_state,
                    OBS_NODE_POSITIONS: obs.node_positions,
                    OBS_NODE_FEATURES: obs.node_features,
                    ACTION: action.astype(np.float32),
                    "task": f"{task} random",
                }
            )
            env.step(action)
        dataset.save_episode()
    dataset.finalize()
    env.close()
    write_topology(root, spec)
    return dataset


@pytest.fixture(scope="session")
def lift_random_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("policies") / "lift_random"
    build_random_sim_dataset(root)
    return LeRobotDataset("local/lift_random", root=root)


def _training_batch(dataset: LeRobotDataset, config, indices) -> dict:
    windowed = LeRobotDataset(
        dataset.repo_id, root=dataset.root, delta_timestamps=resolve_delta_timestamps(config, dataset.meta)
    )
    items = [windowed[i] for i in indices]
    return {k: torch.stack([it[k] for it in items]) for k in items[0] if isinstance(items[0][k], torch.Tensor)}


@pytest.fixture(scope="session")
def training_batch():
    """function(dataset, config, indices) -> raw (unprocessed) windows stacked like the DataLoader does."""
    return _training_batch


def _build_with_lerobot(config, dataset: LeRobotDataset):
    policy = make_policy(config, ds_meta=dataset.meta)
    pre, post = make_pre_post_processors(config, dataset_stats=dataset.meta.stats)
    return policy, pre, post


@pytest.fixture(scope="session")
def build_policy():
    """function(config, dataset) -> (policy, preprocessor, postprocessor), built through LeRobot's own
    make_policy / make_pre_post_processors as lerobot-train builds them."""
    return _build_with_lerobot
