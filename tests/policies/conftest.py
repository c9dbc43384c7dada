"""Fixtures for the policy tests: a small real Lift LeRobotDataset made of sim readings, training windows, and the
two-mode toy problem (thesis Fig. 4.5)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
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


def _check_validation_loss_uses_ema(policy, batch: dict) -> None:
    """In eval mode (lerobot-train's validation loss) forward must score the weights rollouts use, the EMA ones:
    moving the live weights changes the training loss only."""

    def loss(mode: str) -> float:
        torch.manual_seed(0)
        return getattr(policy, mode)().forward(batch)[0].item()

    before = loss("eval")
    with torch.no_grad():
        for p in policy.model.parameters():
            p.add_(0.1)
    assert loss("eval") == before and loss("train") != before


@pytest.fixture(scope="session")
def check_validation_loss_uses_ema():
    """function(policy, processed batch): asserts that an eval-mode forward scores the EMA weights."""
    return _check_validation_loss_uses_ema


class TwoModeToy:
    """One Lift observation whose demonstrations go one of two ways: every action entry (arm joints and the
    gripper) is +MODE or -MODE over the whole window, with equal probability."""

    MODE = 0.6

    def __init__(self, horizon: int = 8):
        self.spec = get_task_spec("Lift")
        self.horizon = horizon
        self.observation = None  # drawn from the global random stream by the first train()

    def configure(self, config):
        """Set the toy's graph and features on a graph policy config (n_obs_steps=1)."""
        n = self.spec.num_nodes
        config.graph_topology = self.spec.to_dict()
        config.input_features = {
            OBS_NODE_FEATURES: PolicyFeature(FeatureType.STATE, (n, 7)),
            OBS_NODE_POSITIONS: PolicyFeature(FeatureType.STATE, (n, 3)),
        }
        config.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (self.spec.action_dim,))}
        return config

    def train(self, policy, steps: int, lr: float, batch_size: int = 64) -> None:
        optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=lr)
        if self.observation is None:
            n = self.spec.num_nodes
            self.observation = {OBS_NODE_FEATURES: torch.randn(1, 1, n, 7), OBS_NODE_POSITIONS: torch.randn(1, 1, n, 3)}
        observation = {k: v.expand(batch_size, -1, -1, -1) for k, v in self.observation.items()}
        policy.train()
        for _ in range(steps):
            sign = torch.randint(0, 2, (batch_size, 1, 1)) * 2.0 - 1.0
            actions = (sign * self.MODE).expand(batch_size, self.horizon, self.spec.action_dim)
            batch = {
                **observation,
                ACTION: actions,
                "action_is_pad": torch.zeros(batch_size, self.horizon, dtype=torch.bool),
            }
            loss, _ = policy.forward(batch)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            policy.update()
        policy.eval()

    def sample(self, policy, num_samples: int = 200) -> torch.Tensor:
        """(num_samples, n_action_steps, A) chunks for the toy observation (continuing the global random stream)."""
        return policy.predict_action_chunk({k: v.expand(num_samples, -1, -1, -1) for k, v in self.observation.items()})

    def fractions(self, values: torch.Tensor) -> tuple[float, float, float]:
        """Fractions of per-sample values within 0.2 of +MODE, of -MODE, and of 0 (the modes' average)."""
        near = lambda centre: float(((values - centre).abs() < 0.2).float().mean())  # noqa: E731
        return near(self.MODE), near(-self.MODE), near(0.0)


@pytest.fixture
def two_mode_toy():
    """The two-mode toy, with torch on one thread (tiny matmuls lose a lot when the cores are shared)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield TwoModeToy()
    torch.set_num_threads(previous)
