"""Stand-in for the project-wide ``lift_dataset`` fixture (a converted Lift dataset), until tests/conftest.py
provides one from graphdiff-demos + graphdiff-convert; delete this file then.

It writes a real graph dataset the way the converter does: real robosuite Lift frames read with
SceneGraphReader, LeRobotDataset.create(features=dataset_features(spec)) and write_topology.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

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

NUM_EPISODES = 2
FRAMES_PER_EPISODE = 25


@dataclass(frozen=True)
class GraphDataset:
    root: Path
    repo_id: str


@pytest.fixture(scope="session")
def lift_dataset(tmp_path_factory) -> GraphDataset:
    from lerobot.datasets import LeRobotDataset

    spec = get_task_spec("Lift")
    root = tmp_path_factory.mktemp("viz") / "lift"
    repo_id = "local/lift_viz"
    dataset = LeRobotDataset.create(repo_id, fps=CONTROL_FREQ, features=dataset_features(spec), root=root, use_videos=False)
    write_topology(root, spec)
    env = make_task_env("Lift")
    rng = np.random.default_rng(0)
    for _ in range(NUM_EPISODES):
        env.reset()
        env.sim.forward()
        reader = SceneGraphReader(spec, env.sim)
        for _ in range(FRAMES_PER_EPISODE):
            obs = reader.read(env.sim)
            action = rng.uniform(-0.5, 0.5, size=spec.action_dim).astype(np.float32)
            dataset.add_frame(
                {
                    OBS_STATE: obs.state,
                    OBS_ENV_STATE: obs.environment_state,
                    OBS_NODE_POSITIONS: obs.node_positions,
                    OBS_NODE_FEATURES: obs.node_features,
                    ACTION: action,
                    "task": "lift the cube",
                }
            )
            env.step(action)
            env.sim.forward()
        dataset.save_episode()
    dataset.finalize()
    env.close()
    return GraphDataset(root=root, repo_id=repo_id)
