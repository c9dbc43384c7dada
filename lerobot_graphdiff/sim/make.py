"""Building robosuite envs: for a task name, or from a robomimic file's ``env_args``."""

from __future__ import annotations

import inspect
import logging
import os
import warnings

from conversion.robomimic_layout import ENV_KWARGS, ENV_NAME
from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.sim.joint_velocity import joint_velocity_controller_config, osc_pose_controller_config

logger = logging.getLogger(__name__)

CONTROL_FREQ = 20
# Controller names this project builds envs with.
JOINT_VELOCITY = "JOINT_VELOCITY"
OSC_POSE = "OSC_POSE"

# The object distributions an evaluation draws from, headline first, as RobosuiteEnvConfig fields: "randomised"
# re-samples the object sizes at every reset (hard_reset), as the demos were recorded; "fixed" keeps the env's one
# model (MODEL_SEED) and re-samples placements only.
OBJECT_DISTRIBUTIONS: dict[str, dict] = {"randomised": {"hard_reset": True}, "fixed": {"hard_reset": False}}

# robosuite <= 1.4 names of TwoArmTransport's robot placements (found in older robomimic files).
_LEGACY_ENV_CONFIGURATIONS = {
    "single-arm-opposed": "opposed",
    "single-arm-parallel": "parallel",
    "bimanual": "single-robot",
}


def _quiet_import_robosuite():
    os.environ.setdefault("MUJOCO_GL", "egl")
    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import robosuite
    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
    return robosuite


def controller_config(controller: str) -> dict:
    if controller == JOINT_VELOCITY:
        return joint_velocity_controller_config()
    if controller == OSC_POSE:
        return osc_pose_controller_config()
    raise ValueError(f"Unknown controller {controller!r}: expected {JOINT_VELOCITY} or {OSC_POSE}")


def base_env_kwargs(task: str, controller: str, *, render: bool = False, camera_size: int = 128) -> dict:
    """The suite.make kwargs this project uses for a task (JSON-serialisable: they go into env_args)."""
    spec = get_task_spec(task)
    kwargs = {
        "robots": list(spec.robots),
        "controller_configs": controller_config(controller),
        "has_renderer": False,
        "has_offscreen_renderer": render,
        "use_camera_obs": False,
        "use_object_obs": True,
        "ignore_done": True,
        "reward_shaping": False,
        "control_freq": CONTROL_FREQ,
        "camera_heights": camera_size,
        "camera_widths": camera_size,
        **spec.env_kwargs,
    }
    return kwargs


def make_task_env(task: str, controller: str = JOINT_VELOCITY, **overrides):
    """A robosuite env for ``task`` with this project's settings; ``overrides`` go to suite.make."""
    robosuite = _quiet_import_robosuite()
    render = overrides.pop("render", False)
    kwargs = base_env_kwargs(task, controller, render=render)
    kwargs.update(overrides)
    return robosuite.make(task, **kwargs)


def _accepted_init_kwargs(env_cls) -> set[str]:
    """Keyword arguments ``env_cls(...)`` accepts, following ``**kwargs`` pass-through up the MRO
    (e.g. ``NutAssemblySquare.__init__(self, **kwargs)`` forwards to ``NutAssembly.__init__``)."""
    accepted = set()
    for cls in env_cls.__mro__:
        if "__init__" not in vars(cls):
            continue
        params = inspect.signature(cls.__init__).parameters.values()
        accepted |= {p.name for p in params if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)}
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            break
    return accepted


def make_env_from_env_args(env_args: dict, controller: str = JOINT_VELOCITY, render: bool = False):
    """Rebuild the env a robomimic file was recorded in, with ``controller`` in place of the recorded one.

    Accepts robomimic's ``env_args`` as stored in ``data.attrs["env_args"]`` (robosuite 1.2 to 1.5 files):
    keys that the installed robosuite does not accept are dropped with a warning, legacy robot placements are
    renamed. Raises ValueError for an env this project has no graph spec for.
    """
    robosuite = _quiet_import_robosuite()
    env_name = env_args[ENV_NAME]
    spec = get_task_spec(env_name)
    kwargs = dict(env_args.get(ENV_KWARGS, {}))
    kwargs.update(
        controller_configs=controller_config(controller),
        has_renderer=False,
        has_offscreen_renderer=render,
        use_camera_obs=False,
        ignore_done=True,
    )
    kwargs.setdefault("robots", list(spec.robots))
    placement = kwargs.get("env_configuration")
    if placement in _LEGACY_ENV_CONFIGURATIONS:
        kwargs["env_configuration"] = _LEGACY_ENV_CONFIGURATIONS[placement]
    env_cls = robosuite.environments.base.REGISTERED_ENVS[env_name]
    accepted = _accepted_init_kwargs(env_cls)
    dropped = sorted(k for k in kwargs if k not in accepted)
    if dropped:
        logger.warning("%s: ignoring env_kwargs this robosuite does not accept: %s", env_name, ", ".join(dropped))
        for key in dropped:
            kwargs.pop(key)
    return robosuite.make(env_name, **kwargs)
