"""A gymnasium env around a robosuite task, observed through the project's scene graph.

Observations are built only by :class:`~lerobot_graphdiff.graph.scene.SceneGraphReader`, the code the converter
uses, and are keyed so that LeRobot's ``preprocess_observation`` turns them into exactly the dataset's columns
(``agent_pos`` -> ``observation.state``, ``environment_state`` -> ``observation.environment_state``,
``graph.node_positions`` -> ``observation.graph.node_positions``, ...). Actions are the dataset's action
vector, which is robosuite's JOINT_VELOCITY(+GRIP) action (see :func:`to_robosuite_action`).

An episode ends with ``terminated`` on success or when the simulation goes unstable (``info["sim_unstable"]``,
counted as a failure), and with ``truncated`` after ``episode_length`` steps. When it ends, the env logs the first
step at which each of the task's milestones held (:mod:`lerobot_graphdiff.sim.progress`), once per episode.
"""

from __future__ import annotations

import os

# Headless offscreen rendering; MuJoCo reads it when it is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

import contextlib  # noqa: E402
import logging  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402

from lerobot_graphdiff.envs.rendering import CameraRenderer  # noqa: E402
from lerobot_graphdiff.graph.features import OBS_ENV_STATE, OBS_STATE  # noqa: E402
from lerobot_graphdiff.graph.scene import SceneGraphReader, SceneObservation  # noqa: E402
from lerobot_graphdiff.graph.spec import NODE_FEATURE_DIM, TaskGraphSpec, get_task_spec  # noqa: E402
from lerobot_graphdiff.sim.make import CONTROL_FREQ, JOINT_VELOCITY, make_task_env  # noqa: E402
from lerobot_graphdiff.sim.progress import EpisodeProgress  # noqa: E402

logger = logging.getLogger(__name__)

# robomimic's rollout horizons.
DEFAULT_EPISODE_LENGTHS = {"Lift": 400, "NutAssemblySquare": 400, "TwoArmTransport": 700}

# Raw env keys that LeRobot's preprocess_observation renames specially; any other key `k` becomes `observation.k`.
_SPECIAL_RAW_KEYS = {OBS_STATE: "agent_pos", OBS_ENV_STATE: "environment_state"}
_OBS_PREFIX = "observation."

# MuJoCo warnings that mean the state or the control went non-finite or huge. On BADQACC MuJoCo silently resets
# the data to the model's reference pose, so the warning counter is the only trace it leaves.
_UNSTABLE_WARNINGS = ("mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADQACC", "mjWARN_BADCTRL")

# The robosuite model (object sizes, ...) is sampled once per env under this seed, so that every env instance
# has the same model and an episode's initial state depends on its seed only (see RobosuiteGraphEnv.reset).
MODEL_SEED = 0


def raw_observation_key(feature_key: str) -> str:
    """The env observation key that LeRobot's ``preprocess_observation`` maps to dataset column ``feature_key``."""
    if feature_key in _SPECIAL_RAW_KEYS:
        return _SPECIAL_RAW_KEYS[feature_key]
    if not feature_key.startswith(_OBS_PREFIX):
        raise ValueError(f"{feature_key!r} is not an observation column (expected an '{_OBS_PREFIX}*' key)")
    return feature_key.removeprefix(_OBS_PREFIX)


def raw_observation(obs: SceneObservation) -> dict[str, np.ndarray]:
    """A scene reading as the env's observation dict (float32 arrays)."""
    return {
        "agent_pos": obs.state,
        "environment_state": obs.environment_state,
        "graph.node_positions": obs.node_positions,
        "graph.node_features": obs.node_features,
    }


def to_robosuite_action(action: np.ndarray, spec: TaskGraphSpec) -> np.ndarray:
    """Policy / dataset action -> the action vector robosuite's JOINT_VELOCITY(+GRIP) controllers take.

    The mapping is the identity on the layout: per robot 7 joint velocities / JOINT_VELOCITY_LIMIT and the
    gripper command, all in [-1, 1], which the controller scales by JOINT_VELOCITY_LIMIT rad/s (the converter's
    labels are joint speeds divided by the same limit). Values are clipped to [-1, 1] as robosuite would.
    """
    action = np.asarray(action, dtype=np.float64)
    if action.shape != (spec.action_dim,):
        raise ValueError(f"{spec.task}: expected an action of shape ({spec.action_dim},), got {action.shape}")
    return np.clip(action, -1.0, 1.0)


@contextlib.contextmanager
def _global_numpy_seed(seed: int):
    """robosuite samples placements, robot init noise and object sizes from np.random's global state."""
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(saved)


def _unstable_warning_count(sim) -> int:
    import mujoco

    return sum(int(sim.data.warning[int(getattr(mujoco.mjtWarning, name))].number) for name in _UNSTABLE_WARNINGS)


# ``init_states_filter`` values: every demo of the file, and the default's split (robomimic's held-out demos).
ALL_DEMOS = "all"
HELD_OUT_FILTER = "valid"


def _read_initial_states(path: str, filter_key: str | None, task: str) -> list[tuple[np.ndarray, str]]:
    """(first state, model XML) of every demo of a robomimic file of ``task`` that starts at a reset (not from a
    push or a takeover, in its demo order), read once. ``filter_key`` None: the file's ``valid`` demos if it has
    that mask (so that an evaluation does not start from the training demos' scenes), else every demo;
    :data:`ALL_DEMOS`: every demo."""
    from conversion.robomimic_layout import starts_mid_episode
    from conversion.to_lerobot.robomimic_reader import RobomimicFile

    with RobomimicFile(path) as source:
        if source.spec.task != task:
            raise ValueError(f"{path} holds {source.spec.task} demos: it cannot start {task} episodes")
        if filter_key is None:
            filter_key = HELD_OUT_FILTER if HELD_OUT_FILTER in source.filter_keys() else ALL_DEMOS
        names = source.demo_names(None if filter_key == ALL_DEMOS else filter_key)
        if not names:
            raise ValueError(f"{path}: no demos to start episodes from (filter {filter_key!r})")
        demos = [source.read_demo(name) for name in names]
    # A demo recorded from a push or a takeover on (graphdiff-demos) starts mid-episode, not at a reset.
    resets = [demo for demo in demos if not starts_mid_episode(demo.ep_meta)]
    if not resets:
        raise ValueError(
            f"{path}: every demo (filter {filter_key!r}) starts mid-episode, where a push or a takeover left the "
            "arm: none can start an episode"
        )
    if len(resets) < len(demos):
        logger.info(
            "%s: %d demos recorded from a push or a takeover on skipped (they start mid-episode)",
            path,
            len(demos) - len(resets),
        )
    logger.info(
        "%s: episodes start from its %d %s demos (seed s: number s mod %d)", path, len(resets), filter_key, len(resets)
    )
    return [(demo.states[0], demo.model_file) for demo in resets]


class RobosuiteGraphEnv(gym.Env):
    """One robosuite task (JOINT_VELOCITY control, CONTROL_FREQ Hz) as a gymnasium env with graph observations.

    The robosuite env is built on first use and its renderer on the first ``render()``, both inside the
    process that steps the env (a vector-env worker owns its EGL context). ``reset(seed=s)`` gives the same
    initial state for the same ``s`` in any instance. ``render()`` returns an upright uint8 (H, W, 3) frame of
    ``camera_name`` (see :class:`~lerobot_graphdiff.envs.rendering.CameraRenderer`).

    Args:
        task: robosuite task name with a graph spec (Lift, NutAssemblySquare, TwoArmTransport).
        episode_length: steps before ``truncated`` (default: robomimic's horizon for the task).
        render_mode: "rgb_array", or None (``render()`` then raises).
        camera_name, visualization_width, visualization_height: the rendered view.
        render_reflection, render_skybox, render_antialiasing: MuJoCo render options (off: faster on a CPU).
        hard_reset: reload the model on every reset (~0.3 s; re-samples object sizes, as the demos were recorded:
            the default) instead of robosuite's soft reset (a few ms; re-samples object placements and robot init
            noise only, in the one model built with ``MODEL_SEED``).
        init_states: a robomimic hdf5 file: ``reset(seed=s)`` starts from demo number ``s mod n`` of the file
            (its ``model_file`` and first state, in the file's demo order), as robomimic evaluates from dataset
            states; ``init_states_filter`` picks the demos: a mask ("valid", "train"), "all", or by default the
            file's held-out "valid" demos when it has that mask, else all of them. Demos recorded from a
            push or a takeover on (``ep_meta["pushed_at"]``, ``ep_meta["taken_over_at"]``) are left out: their
            first state is mid-episode.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_FREQ}

    def __init__(
        self,
        task: str = "Lift",
        episode_length: int | None = None,
        render_mode: str | None = "rgb_array",
        camera_name: str = "frontview",
        visualization_width: int = 256,
        visualization_height: int = 256,
        render_reflection: bool = False,
        render_skybox: bool = False,
        render_antialiasing: bool = False,
        hard_reset: bool = True,
        init_states: str | None = None,
        init_states_filter: str | None = None,
    ):
        super().__init__()
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        self.graph_spec = get_task_spec(task)
        self.task = task
        self.task_description = self.graph_spec.description
        self._max_episode_steps = int(episode_length or DEFAULT_EPISODE_LENGTHS[task])
        if self._max_episode_steps <= 0:
            raise ValueError(f"episode_length must be positive, got {episode_length}")
        self.render_mode = render_mode
        self.camera_name = camera_name
        self.hard_reset = hard_reset
        self._initial_states = None
        if init_states is not None:
            self._initial_states = _read_initial_states(init_states, init_states_filter, task)
        self._renderer = CameraRenderer(
            visualization_width, visualization_height, render_reflection, render_skybox, render_antialiasing
        )

        spec = self.graph_spec
        box = lambda *shape: spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32)  # noqa: E731
        self.observation_space = spaces.Dict(
            {
                "agent_pos": box(spec.state_dim),
                "environment_state": box(spec.env_state_dim),
                "graph.node_positions": box(spec.num_nodes, 3),
                "graph.node_features": box(spec.num_nodes, NODE_FEATURE_DIM),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(spec.action_dim,), dtype=np.float32)

        self._env = None  # the robosuite env
        self._reader: SceneGraphReader | None = None
        self._reader_sim = None  # the MjSim the reader was set up for
        self._elapsed_steps = 0
        self._last_obs: dict[str, np.ndarray] | None = None
        self._progress: EpisodeProgress | None = None  # None once the ended episode's milestones are logged
        # The milestones of the episode that ended last (name -> first step or None); None while one runs.
        self.last_episode_milestones: dict[str, int | None] | None = None

    # --- robosuite -----------------------------------------------------------------------------------------
    @property
    def robosuite_env(self):
        """The wrapped robosuite env (built on first use)."""
        if self._env is None:
            with _global_numpy_seed(MODEL_SEED):
                self._env = make_task_env(self.task, JOINT_VELOCITY, render=False, hard_reset=self.hard_reset)
        return self._env

    @property
    def sim(self):
        return self.robosuite_env.sim

    def _sync_with_sim(self) -> None:
        """Rebuild the reader when robosuite replaced its sim (hard reset, model reload)."""
        sim = self.sim
        if sim is not self._reader_sim:
            self._reader = SceneGraphReader(self.graph_spec, sim)
            self._reader_sim = sim

    def observation(self) -> dict[str, np.ndarray]:
        """The observation of the sim's current state (runs ``sim.forward()`` first, as the converter does)."""
        self._sync_with_sim()
        self.sim.forward()
        return raw_observation(self._reader.read(self.sim))

    def is_success(self) -> bool:
        """The task's own success check on the current state."""
        return bool(self.robosuite_env._check_success())

    # --- gymnasium -----------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; the initial state is drawn from this env's generator (reseeded by ``seed``).

        robosuite draws placements and init noise from ``np.random``'s global state: it is seeded from this env's
        generator for the reset and restored afterwards, so episodes do not depend on what else uses it.
        """
        super().reset(seed=seed)
        if self._initial_states is not None:
            index = seed if seed is not None else int(self.np_random.integers(2**31))
            state, model_xml = self._initial_states[index % len(self._initial_states)]
            return self.reset_to_state(state, model_xml=model_xml)
        episode_seed = int(self.np_random.integers(2**32))
        env = self.robosuite_env
        with _global_numpy_seed(episode_seed):
            env.reset()
        return self._begin_episode()

    def reset_to_state(self, state: np.ndarray, model_xml: str | None = None):
        """Start an episode from a flattened MuJoCo state (robomimic's ``states[t]``).

        With ``model_xml`` (a robomimic ``model_file``) the sim is first reloaded from that model: use it to
        reproduce a demo's physics exactly; without, the current model is kept. Either way the episode starts
        with fresh controllers and grippers, not the previous episode's integrator and gripper targets. The
        grippers' integrated commands are not part of a sim state: from a state after a demo's first steps they
        start at rest (see :mod:`lerobot_graphdiff.sim.grippers`).
        """
        env = self.robosuite_env
        if model_xml is not None:
            env.reset_from_xml_string(env.edit_model_xml(model_xml))
        else:  # what a reload does: mj_resetData (warm start, ctrl), new controllers, gripper commands zeroed
            env.sim.reset()
            for robot in env.robots:
                robot.reset(deterministic=True)
        expected = 1 + env.sim.model.nq + env.sim.model.nv
        if np.shape(state) != (expected,):
            raise ValueError(f"{self.task}: a flattened state has {expected} entries, got shape {np.shape(state)}")
        env.sim.set_state_from_flattened(np.asarray(state, dtype=np.float64))
        return self._begin_episode()

    def _begin_episode(self):
        self._elapsed_steps = 0
        self._last_obs = self.observation()
        self._progress = EpisodeProgress(self.task, self.robosuite_env)
        self.last_episode_milestones = None
        return self._last_obs, {"is_success": self.is_success(), "sim_unstable": False}

    def step(self, action):
        if self._last_obs is None:
            raise RuntimeError("step() called before reset()")
        self._elapsed_steps += 1
        truncated = self._elapsed_steps >= self._max_episode_steps
        reward, obs, problem = self._simulate(np.asarray(action, dtype=np.float64))
        if problem is not None:
            logger.warning(
                "%s: simulation unstable at step %d (%s): episode ends as a failure",
                self.task,
                self._elapsed_steps,
                problem,
            )
            self._end_episode()
            # The last valid observation stands in for the broken state, so a policy never sees NaN.
            return self._last_obs, 0.0, True, truncated, {"is_success": False, "sim_unstable": True}
        success = self.is_success()
        self._last_obs = obs
        if self._progress is not None:
            self._progress.update(self._elapsed_steps, self.robosuite_env)
        if success or truncated:
            self._end_episode()
        return obs, reward, success, truncated, {"is_success": success, "sim_unstable": False}

    def _end_episode(self) -> None:
        """Log the episode's milestones (``PROGRESS_LINE``), once, however often the ended episode is stepped."""
        if self._progress is not None:
            self.last_episode_milestones = dict(self._progress.reached_at)
            logger.info("%s: episode milestones: %s", self.task, self._progress.log_text())
            self._progress = None

    def _simulate(self, action: np.ndarray) -> tuple[float, dict | None, str | None]:
        """One control step: (reward, observation, None), or (0, None, what went wrong) if the sim broke."""
        if not np.all(np.isfinite(action)):
            return 0.0, None, f"non-finite action {action.tolist()}"
        command = to_robosuite_action(action, self.graph_spec)  # a wrong shape is the caller's error, not the sim's
        sim = self.sim
        warnings_before = _unstable_warning_count(sim)
        try:
            _, reward, _, _ = self.robosuite_env.step(command)
        except Exception as err:  # noqa: BLE001 - any failure inside robosuite ends only this episode
            return 0.0, None, f"robosuite raised {type(err).__name__}: {err}"
        if _unstable_warning_count(sim) > warnings_before:
            return 0.0, None, "MuJoCo reported a non-finite or huge qpos/qvel/qacc/ctrl"
        if not (np.all(np.isfinite(sim.data.qpos)) and np.all(np.isfinite(sim.data.qvel))):
            return 0.0, None, "non-finite qpos/qvel"
        obs = self.observation()
        if not all(np.all(np.isfinite(v)) for v in obs.values()):
            return 0.0, None, "non-finite observation"
        return float(reward), obs, None

    def render(self):
        if self.render_mode is None:
            raise RuntimeError(f"{self.task}: render() needs render_mode='rgb_array'")
        return self._renderer.render(self.sim.model._model, self.sim.data._data, self.camera_name)

    def close(self):
        self._renderer.close()
        if self._env is not None:
            self._env.close()
        self._env = self._reader = self._reader_sim = self._last_obs = self._progress = None
