"""robomimic's v1.5 low-dim hdf5 layout (the layout `robomimic` itself reads and writes): its group, dataset,
attribute and observation key names, defined once for the writer (:mod:`conversion.demos.robomimic_writer`) and
the reader (:mod:`conversion.to_lerobot.robomimic_reader`).

Layout (one file)::

    data                attrs: total (sum of num_samples), env_args (JSON: env_name, env_version, type, env_kwargs)
    data/demo_<i>       attrs: num_samples, model_file (MJCF xml), ep_meta (JSON)
        states          (T, 1 + nq + nv)  flattened sim state before action t
        actions         (T, 7 * robots)   OSC_POSE deltas + gripper
        rewards (T,), dones (T,) (last 1)
        obs/<k>, next_obs/<k>   the keys of :func:`low_dim_obs_keys`
    mask/train, mask/valid      byte-string arrays of demo keys

``env_args`` (JSON) holds :data:`ENV_NAME`, :data:`ENV_VERSION`, :data:`ENV_TYPE` and :data:`ENV_KWARGS`.
"""

from __future__ import annotations

import numpy as np

# robomimic's EnvType.ROBOSUITE_TYPE
ROBOSUITE_ENV_TYPE = 1
DATA_GROUP = "data"
MASK_GROUP = "mask"
TRAIN_MASK = "train"
VALID_MASK = "valid"
DEMO_PREFIX = "demo_"
STATES = "states"
ACTIONS = "actions"
REWARDS = "rewards"
DONES = "dones"
OBS = "obs"
NEXT_OBS = "next_obs"
ATTR_TOTAL = "total"
ATTR_ENV_ARGS = "env_args"
ATTR_NUM_SAMPLES = "num_samples"
ATTR_MODEL_FILE = "model_file"
ATTR_EP_META = "ep_meta"
# This project's ep_meta entries of a demo recorded from a push on (conversion.demos.experts.base.Push): the step
# the push started at (such a demo's first state is mid-episode, not a reset), and the grippers' integrated
# commands at the first state (lerobot_graphdiff.sim.grippers: robosuite keeps them outside the sim state).
EP_META_PUSHED_AT = "pushed_at"
EP_META_GRIPPER_COMMANDS = "gripper_commands"
# The step of a policy's episode at which the expert took over (conversion.demos.takeover): also mid-episode.
EP_META_TAKEN_OVER_AT = "taken_over_at"


def starts_mid_episode(ep_meta: dict) -> bool:
    """Whether a demo's first state is mid-episode (a push's or a takeover's), not a reset an episode can start at."""
    return EP_META_PUSHED_AT in ep_meta or EP_META_TAKEN_OVER_AT in ep_meta


# The keys of the env_args dict.
ENV_NAME = "env_name"
ENV_VERSION = "env_version"
ENV_TYPE = "type"
ENV_KWARGS = "env_kwargs"

# robomimic's low-dim observation key for all objects, and robosuite's observable it is copied from.
OBJECT_OBS_KEY = "object"
ROBOSUITE_OBJECT_OBS_KEY = "object-state"
# Per-robot low-dim keys: f"robot{i}_{suffix}", taken from robosuite's observation under the same name.
ROBOT_OBS_SUFFIXES = (
    "joint_pos",
    "joint_pos_cos",
    "joint_pos_sin",
    "joint_vel",
    "eef_pos",
    "eef_quat",  # (x, y, z, w), as robosuite gives it
    "gripper_qpos",
    "gripper_qvel",
)


def robot_obs_key(robot: int, suffix: str) -> str:
    """robomimic's low-dim key of robot ``robot``'s observable ``suffix`` (one of :data:`ROBOT_OBS_SUFFIXES`)."""
    return f"robot{robot}_{suffix}"


def low_dim_obs_keys(num_robots: int) -> tuple[str, ...]:
    """robomimic's low-dim obs keys for an env with ``num_robots`` robots (``object`` first)."""
    robot_keys = [robot_obs_key(i, suffix) for i in range(num_robots) for suffix in ROBOT_OBS_SUFFIXES]
    return (OBJECT_OBS_KEY, *robot_keys)


def robosuite_obs_key(key: str) -> str:
    """The robosuite observable that robomimic's low-dim key ``key`` is copied from."""
    return ROBOSUITE_OBJECT_OBS_KEY if key == OBJECT_OBS_KEY else key


def low_dim_obs_shapes(robosuite_obs: dict, num_robots: int) -> dict[str, tuple[int, ...]]:
    """Per-frame shapes of robomimic's low-dim keys, for those ``robosuite_obs`` provides."""
    keys = [k for k in low_dim_obs_keys(num_robots) if robosuite_obs_key(k) in robosuite_obs]
    return {k: np.shape(robosuite_obs[robosuite_obs_key(k)]) for k in keys}
