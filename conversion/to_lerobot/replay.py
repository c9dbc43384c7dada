"""Replaying robomimic ``states`` in a rebuilt sim, and turning joint motion into joint-velocity actions."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import robosuite

from conversion.robomimic_layout import ACTIONS, STATES, low_dim_obs_shapes, robot_obs_key
from conversion.to_lerobot.robomimic_reader import MODEL_FILE_KEY, RobomimicDemo, RobomimicFile, RobomimicFormatError
from lerobot_graphdiff.graph.scene import SceneGraphReader
from lerobot_graphdiff.graph.spec import ARM_JOINTS_PER_ROBOT, STATE_DIM_PER_ROBOT
from lerobot_graphdiff.sim.joint_velocity import JOINT_VELOCITY_LIMIT
from lerobot_graphdiff.sim.make import JOINT_VELOCITY, make_env_from_env_args

OSC_ACTION_DIM_PER_ROBOT = 7  # robomimic's OSC_POSE: 6 pose deltas + gripper


@dataclass
class EpisodeArrays:
    """A demo's per-frame dataset columns (float32) plus the arm joint angles used for the labels."""

    node_positions: np.ndarray  # (T, N, 3)
    node_features: np.ndarray  # (T, N, F)
    state: np.ndarray  # (T, S)
    environment_state: np.ndarray  # (T, E)
    action: np.ndarray  # (T, A)
    arm_qpos: np.ndarray  # (T + 1, R, 7): joint angles before each action and after the last one
    clipped_fraction: float  # share of joint-velocity labels clipped to the command range


def kinematic_signature(model_xml: str) -> tuple:
    """What of an MJCF model determines the node positions: the body tree, its joints and inertial frames.

    robosuite re-randomises object geom sizes and materials at every reset, so every demo's ``model_file``
    differs; reloading the sim costs ~0.4 s, while the graph only reads body frames and centres of mass,
    which do not depend on geoms. Demos with equal signatures can share a loaded sim.
    """
    root = ET.fromstring(model_xml)
    world = root.find("worldbody")
    kept = ("body", "joint", "freejoint", "inertial")
    return tuple((el.tag, tuple(sorted(el.attrib.items()))) for el in world.iter() if el.tag in kept)


class StateReplayer:
    """A JOINT_VELOCITY env rebuilt from a file's ``env_args``, into which demo states are loaded.

    For reading graphs, the sim is reloaded from a demo's ``model_file`` only when its kinematics differ
    from the model loaded last (see :func:`kinematic_signature`); ``load_model(..., force=True)`` loads the
    exact model, as physics (``verify``) needs.
    """

    def __init__(self, source: RobomimicFile, render: bool = False):
        self.source = source
        self.spec = source.spec
        self.env = make_env_from_env_args(source.env_args, JOINT_VELOCITY, render=render)
        # What a demo's obs/<k> must look like per frame: the rebuilt env's own observation.
        self.obs_shapes = low_dim_obs_shapes(self.env.reset(), self.spec.num_robots)
        self._loaded_signature: tuple | None = None
        self.reader = SceneGraphReader(self.spec, self.env.sim)

    def load_model(self, model_file: str, force: bool = False) -> None:
        signature = kinematic_signature(model_file)
        if force or signature != self._loaded_signature:
            self._loaded_signature = None  # a model that fails half-way must not be taken for the last good one
            self.env.reset_from_xml_string(self.env.edit_model_xml(model_file))
            self.reader = SceneGraphReader(self.spec, self.env.sim)
            self._loaded_signature = signature

    def set_state(self, demo: RobomimicDemo, t: int) -> None:
        sim = self.env.sim
        sim.set_state_from_flattened(demo.states[t])
        sim.forward()  # positions (xpos, xipos) are only updated by forward kinematics

    def check_state_size(self, demo: RobomimicDemo) -> None:
        model = self.env.sim.model
        expected = 1 + model.nq + model.nv
        if demo.states.shape[1] != expected:
            raise RobomimicFormatError(
                self.source.path,
                f"states have {demo.states.shape[1]} columns, the rebuilt sim expects 1 + nq + nv = {expected}",
                demo=demo.name,
                key=STATES,
            )

    def check_obs_shapes(self, demo: RobomimicDemo) -> None:
        """Every recorded low-dim ``obs/<k>`` / ``next_obs/<k>`` has the rebuilt env's per-frame shape."""
        for path, shape in demo.obs_shapes.items():
            expected = self.obs_shapes.get(path.split("/", 1)[1])
            if expected is not None and tuple(shape[1:]) != tuple(expected):
                raise RobomimicFormatError(
                    self.source.path,
                    f"per-frame shape {tuple(shape[1:])}, the rebuilt {self.spec.task} env observes {tuple(expected)}",
                    demo=demo.name,
                    key=path,
                )

    def _load_demo_model(self, demo: RobomimicDemo) -> None:
        try:
            self.load_model(demo.model_file)
        except ET.ParseError as err:
            raise RobomimicFormatError(
                self.source.path, f"model_file is not MJCF XML: {err}", demo=demo.name, key=MODEL_FILE_KEY
            ) from None
        except ValueError as err:  # MuJoCo's compiler, or a body / joint name the env or the graph looks up
            raise RobomimicFormatError(
                self.source.path,
                f"model_file does not load as robosuite {robosuite.__version__}'s {self.spec.task} model: {err} "
                "(files recorded with robosuite < 1.5, e.g. robomimic's v141 datasets, name their joints differently)",
                demo=demo.name,
                key=MODEL_FILE_KEY,
            ) from None

    def replay(self, demo: RobomimicDemo) -> EpisodeArrays:
        """Every frame's graph observation and joint-velocity action label."""
        self.check_obs_shapes(demo)
        self._load_demo_model(demo)
        self.check_state_size(demo)
        spec, reader, T = self.spec, self.reader, demo.num_frames
        n_act = spec.num_robots * OSC_ACTION_DIM_PER_ROBOT
        if demo.actions.shape[1] != n_act:
            raise RobomimicFormatError(
                self.source.path,
                f"actions have {demo.actions.shape[1]} columns, expected {n_act} (OSC_POSE + gripper per robot)",
                demo=demo.name,
                key=ACTIONS,
            )
        positions = np.empty((T, spec.num_nodes, 3), np.float32)
        features = np.empty((T, spec.num_nodes, 7), np.float32)
        state = np.empty((T, spec.state_dim), np.float32)
        env_state = np.empty((T, spec.env_state_dim), np.float32)
        for t in range(T):
            self.set_state(demo, t)
            obs = reader.read(self.env.sim)
            positions[t], features[t], state[t], env_state[t] = (
                obs.node_positions,
                obs.node_features,
                obs.state,
                obs.environment_state,
            )
        arm_q = state.astype(np.float64).reshape(T, spec.num_robots, STATE_DIM_PER_ROBOT)[..., :ARM_JOINTS_PER_ROBOT]
        arm_q = np.concatenate([arm_q, self._final_arm_qpos(demo, arm_q)[None]], axis=0)
        action, clipped = joint_velocity_actions(arm_q, demo.actions, self.source.control_freq)
        return EpisodeArrays(positions, features, state, env_state, action, arm_q, clipped)

    def _final_arm_qpos(self, demo: RobomimicDemo, arm_q: np.ndarray) -> np.ndarray:
        """Joint angles after the last action: from ``next_obs`` if recorded, else a constant-speed guess."""
        keys = [robot_obs_key(r, "joint_pos") for r in range(self.spec.num_robots)]
        if all(k in demo.next_obs for k in keys):
            return np.stack([demo.next_obs[k][-1] for k in keys]).astype(np.float64)
        if len(arm_q) >= 2:
            return 2 * arm_q[-1] - arm_q[-2]
        return arm_q[-1]


def joint_velocity_actions(arm_q: np.ndarray, osc_actions: np.ndarray, control_freq: float) -> tuple[np.ndarray, float]:
    """(T+1, R, 7) joint angles + (T, 7R) recorded actions -> (T, 8R) actions in [-1, 1], clipped share.

    Joint velocity labels are the average speed over each control step, (q[t+1] - q[t]) * control_freq,
    divided by the controller's command range; the gripper command is the recorded one.
    """
    velocity = np.diff(arm_q, axis=0) * control_freq / JOINT_VELOCITY_LIMIT  # (T, R, 7)
    clipped = float(np.mean(np.abs(velocity) > 1.0))
    T, R = velocity.shape[:2]
    gripper = osc_actions.reshape(T, R, OSC_ACTION_DIM_PER_ROBOT)[..., -1:]
    action = np.concatenate([np.clip(velocity, -1, 1), np.clip(gripper, -1, 1)], axis=-1)
    return action.reshape(T, R * (ARM_JOINTS_PER_ROBOT + 1)).astype(np.float32), clipped
