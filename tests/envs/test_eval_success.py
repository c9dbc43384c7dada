"""LeRobot's own evaluation loop (``eval_policy``) on the `robosuite` env counts real successes: a policy that
replays each demo's converted actions from that demo's initial state (``--env.init_states``) succeeds, one that
never acts does not."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.factory import make_env
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.scripts.lerobot_eval import eval_policy

from conversion.robomimic_layout import EP_META_PUSHED_AT
from lerobot_graphdiff.envs.configuration_robosuite import RobosuiteEnvConfig
from lerobot_graphdiff.graph.features import ACTION, OBS_ENV_STATE
from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig

pytestmark = pytest.mark.slow


class _ScriptedPolicy(PreTrainedPolicy):
    """Base of the test policies: actions in dataset units (identity processors), no parameters."""

    config_class = GraphDDPMConfig
    name = "scripted_test_policy"

    def __init__(self, action_dim: int):
        super().__init__(GraphDDPMConfig(device="cpu", push_to_hub=False))
        self.action_dim = action_dim
        self.reset()

    def get_optim_params(self):
        return []

    def forward(self, batch):
        raise NotImplementedError("not trainable")

    def predict_action_chunk(self, batch):
        return self.select_action(batch).unsqueeze(1)


class DemoReplayPolicy(_ScriptedPolicy):
    """Recognises the demo an episode started from by its first environment state (nearest episode start of the
    dataset) and replays that episode's converted actions open loop."""

    def __init__(self, dataset: LeRobotDataset):
        self.starts, self.plans = [], []
        for episode in dataset.meta.episodes:
            rows = dataset.hf_dataset.select(range(episode["dataset_from_index"], episode["dataset_to_index"]))
            self.starts.append(np.asarray(rows[0][OBS_ENV_STATE]))
            self.plans.append(np.stack(rows[ACTION]))
        super().__init__(self.plans[0].shape[1])

    def reset(self):
        self._plans, self._step = None, 0

    def select_action(self, batch):
        if self._plans is None:
            env_states = batch[OBS_ENV_STATE].numpy()
            matches = [int(np.argmin([np.abs(s - start).max() for start in self.starts])) for s in env_states]
            self._plans = [self.plans[m] for m in matches]
        actions = [plan[min(self._step, len(plan) - 1)] for plan in self._plans]
        self._step += 1
        return torch.as_tensor(np.stack(actions), dtype=torch.float32)


class StillPolicy(_ScriptedPolicy):
    """Never moves: zero joint velocities, gripper command 0."""

    def reset(self):
        pass

    def select_action(self, batch):
        return torch.zeros(len(batch[OBS_ENV_STATE]), self.action_dim)


def _identity(batch):
    return batch


def _evaluate(policy, demo_file, n_episodes: int) -> dict:
    config = RobosuiteEnvConfig(
        task="Lift", render_mode=None, episode_length=150, init_states=str(demo_file), init_states_filter="all"
    )
    envs = make_env(config, n_envs=2)
    env = envs["Lift"][0]
    try:
        info = eval_policy(env, policy, _identity, _identity, _identity, _identity, n_episodes=n_episodes, start_seed=0)
    finally:
        env.close()
    return info


@pytest.fixture(scope="module")
def dataset(lift_dataset):
    return LeRobotDataset(lift_dataset.repo_id, root=lift_dataset.root)


def test_replaying_each_demo_from_its_initial_state_succeeds(dataset, lift_dataset):
    info = _evaluate(DemoReplayPolicy(dataset), lift_dataset.source, n_episodes=4)
    assert info["aggregated"]["pc_success"] == 100.0, info["aggregated"]
    assert len(info["per_episode"]) == 4


def test_a_policy_that_never_acts_scores_zero(dataset, lift_dataset):
    info = _evaluate(StillPolicy(dataset.meta.features[ACTION]["shape"][0]), lift_dataset.source, n_episodes=2)
    assert info["aggregated"]["pc_success"] == 0.0, info["aggregated"]


def test_init_states_must_be_a_file_of_the_task(lift_demo_file, tmp_path):
    with pytest.raises(FileNotFoundError, match="init_states"):
        RobosuiteEnvConfig(task="Lift", init_states=str(tmp_path / "missing.hdf5"))
    from lerobot_graphdiff.envs.robosuite_env import RobosuiteGraphEnv

    with pytest.raises(ValueError, match="holds Lift demos"):
        RobosuiteGraphEnv("NutAssemblySquare", render_mode=None, init_states=str(lift_demo_file))


def _in_demo_order(names):
    return sorted(names, key=lambda name: int(name.split("_")[1]))


def test_init_states_default_to_the_held_out_demos(lift_demo_file, tmp_path):
    """An evaluation from a file's states starts from its valid demos unless told otherwise, not the train ones."""
    from lerobot_graphdiff.envs.robosuite_env import _read_initial_states

    with h5py.File(lift_demo_file) as h5:
        first_state = {name: h5["data"][name]["states"][0] for name in h5["data"]}
        masks = {key: sorted(n.decode() for n in h5["mask"][key][()]) for key in h5["mask"]}

    def starts(filter_key, path=lift_demo_file):
        return [state for state, _ in _read_initial_states(str(path), filter_key, "Lift")]

    def expected(names):
        return [first_state[n] for n in _in_demo_order(names)]

    assert masks["valid"] and masks["train"]
    np.testing.assert_array_equal(starts(None), expected(masks["valid"]))
    np.testing.assert_array_equal(starts("train"), expected(masks["train"]))
    np.testing.assert_array_equal(starts("all"), expected(first_state))
    unmasked = tmp_path / "unmasked.hdf5"
    shutil.copy(lift_demo_file, unmasked)
    with h5py.File(unmasked, "r+") as h5:
        del h5["mask"]
    np.testing.assert_array_equal(starts(None, unmasked), expected(first_state))


def test_init_states_leave_out_demos_that_start_where_a_push_left_the_arm(lift_demo_file, tmp_path):
    """A pushed demo's first state is mid-episode: it cannot start an evaluation episode."""
    from lerobot_graphdiff.envs.robosuite_env import _read_initial_states

    copy = tmp_path / "pushed.hdf5"
    shutil.copy(lift_demo_file, copy)
    with h5py.File(copy, "r+") as h5:
        names = _in_demo_order(h5["data"])
        h5["data"][names[0]].attrs["ep_meta"] = json.dumps({EP_META_PUSHED_AT: 40})
        second_start = h5["data"][names[1]]["states"][0]
    starts = _read_initial_states(str(copy), "all", "Lift")
    assert len(starts) == len(names) - 1
    np.testing.assert_array_equal(starts[0][0], second_start)
    with h5py.File(copy, "r+") as h5:
        for name in names:
            h5["data"][name].attrs["ep_meta"] = json.dumps({EP_META_PUSHED_AT: 40})
    with pytest.raises(ValueError, match="every demo .* starts mid-episode"):
        _read_initial_states(str(copy), "all", "Lift")
