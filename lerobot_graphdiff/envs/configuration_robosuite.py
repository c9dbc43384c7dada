"""LeRobot env type ``robosuite``: ``--env.type=robosuite --env.task=Lift`` in ``lerobot-eval`` / ``lerobot-train``."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import gymnasium as gym
from lerobot.configs import PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.feature_utils import dataset_to_policy_features

from lerobot_graphdiff.envs.robosuite_env import DEFAULT_EPISODE_LENGTHS, RobosuiteGraphEnv, raw_observation_key
from lerobot_graphdiff.graph.features import ACTION, dataset_features
from lerobot_graphdiff.graph.spec import TASKS, get_task_spec
from lerobot_graphdiff.sim.make import CONTROL_FREQ


def env_features(task: str) -> tuple[dict[str, PolicyFeature], dict[str, str]]:
    """(features, features_map) of a task: raw env keys -> policy features / the converted dataset's columns."""
    policy_features = dataset_to_policy_features(dataset_features(get_task_spec(task)))
    raw_keys = {key: ACTION if key == ACTION else raw_observation_key(key) for key in policy_features}
    features = {raw_keys[key]: ft for key, ft in policy_features.items()}
    features_map = {raw_keys[key]: key for key in policy_features}
    return features, features_map


@EnvConfig.register_subclass("robosuite")
@dataclass
class RobosuiteEnvConfig(EnvConfig):
    """A robosuite task under the converter's JOINT_VELOCITY controller, observed as the dataset's columns.

    ``episode_length`` defaults to robomimic's rollout horizon (Lift 400, NutAssemblySquare 400,
    TwoArmTransport 700). ``fps`` is fixed by the controller (CONTROL_FREQ). ``hard_reset`` defaults to on: every
    episode re-samples the object sizes, the distribution the demos were recorded from (``--env.hard_reset=false``:
    the env's one fixed model). See
    :class:`~lerobot_graphdiff.envs.robosuite_env.RobosuiteGraphEnv` for the render and reset options.
    """

    task: str = "Lift"
    fps: int = CONTROL_FREQ
    episode_length: int | None = None
    render_mode: str | None = "rgb_array"
    camera_name: str = "frontview"
    visualization_width: int = 256
    visualization_height: int = 256
    render_reflection: bool = False
    render_skybox: bool = False
    render_antialiasing: bool = False
    hard_reset: bool = True
    init_states: str | None = None
    init_states_filter: str | None = None
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        if self.task not in TASKS:
            raise ValueError(
                f"--env.task={self.task!r} is not supported by env type robosuite: choose one of {', '.join(TASKS)}"
            )
        if self.fps != CONTROL_FREQ:
            raise ValueError(
                f"--env.fps={self.fps}: the robosuite env runs at the converter's control rate, {CONTROL_FREQ} Hz"
            )
        if self.episode_length is None:
            self.episode_length = DEFAULT_EPISODE_LENGTHS[self.task]
        if self.episode_length <= 0:
            raise ValueError(f"--env.episode_length must be positive, got {self.episode_length}")
        if self.init_states is not None and not Path(self.init_states).is_file():
            raise FileNotFoundError(f"--env.init_states={self.init_states}: no such robomimic file")
        self.features, self.features_map = env_features(self.task)

    @property
    def gym_kwargs(self) -> dict:
        return {
            "task": self.task,
            "episode_length": self.episode_length,
            "render_mode": self.render_mode,
            "camera_name": self.camera_name,
            "visualization_width": self.visualization_width,
            "visualization_height": self.visualization_height,
            "render_reflection": self.render_reflection,
            "render_skybox": self.render_skybox,
            "render_antialiasing": self.render_antialiasing,
            "hard_reset": self.hard_reset,
            "init_states": self.init_states,
            "init_states_filter": self.init_states_filter,
        }

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """``{task: {0: VectorEnv}}`` of ``n_envs`` envs; async envs run in forkserver worker processes.

        Each env freezes once its episode has ended (LeRobot's ``FreezeAfterEpisodeEnd``): the eval loop keeps
        stepping a batch until its slowest episode ends, and a finished env then costs no simulation.
        """
        from lerobot.envs.utils import freeze_after_episode_end

        if n_envs < 1:
            raise ValueError(f"n_envs must be at least 1, got {n_envs}")
        make_one = freeze_after_episode_end(partial(RobosuiteGraphEnv, **self.gym_kwargs))
        env_fns = [make_one] * n_envs
        # NEXT_STEP: a finished env is reset on the following step, so its terminal info["is_success"] is
        # reported in the step that ended it (as LIBERO's envs do).
        autoreset = gym.vector.AutoresetMode.NEXT_STEP
        if use_async_envs and n_envs > 1:
            vec = gym.vector.AsyncVectorEnv(env_fns, context="forkserver", shared_memory=True, autoreset_mode=autoreset)
        else:
            vec = gym.vector.SyncVectorEnv(env_fns, autoreset_mode=autoreset)
        return {self.task: {0: vec}}
