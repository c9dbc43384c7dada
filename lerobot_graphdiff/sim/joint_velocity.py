"""robosuite's JOINT_VELOCITY controller: the command range, and a guarded fix for its 1.5.2 crash.

robosuite 1.5.2 (PR #679) added ``self.torque_compensation = kwargs.get(...)`` to
``JointVelocityController.__init__``, which collides with the read-only ``torque_compensation`` property
(gravity compensation, ``qfrc_bias``) and makes ``suite.make`` raise ``AttributeError: ... has no setter``
(upstream PRs #794 / #795, unmerged). robosuite 1.5.1, which this project pins, does not have the
assignment. :func:`ensure_joint_velocity_controller` detects the faulty ``__init__`` and, only then, gives
the property a setter that stores the flag under another name and keeps gravity compensation on by default.

The command range is the contract between the converter (which turns demo joint speeds into actions in
[-1, 1]) and the env (which turns actions back into joint speeds): both use :data:`JOINT_VELOCITY_LIMIT`.
"""

from __future__ import annotations

import copy
import inspect

import numpy as np

# rad/s that an action of +-1 commands. robosuite's default (0.5) is too slow for human-speed demos, which
# reach ~1.3 rad/s; with 1.5 an open-loop replay of demo joint speeds reproduces the demos (README, verify).
JOINT_VELOCITY_LIMIT = 1.5

_BUG_MARKER = "self.torque_compensation ="


def joint_velocity_controller_needs_fix() -> bool:
    """True when the installed robosuite's JointVelocityController assigns to its read-only property."""
    from robosuite.controllers.parts.generic.joint_vel import JointVelocityController

    prop = inspect.getattr_static(JointVelocityController, "torque_compensation", None)
    has_setter = isinstance(prop, property) and prop.fset is not None
    return not has_setter and _BUG_MARKER in inspect.getsource(JointVelocityController.__init__)


def _get_torque_compensation(self):
    if not getattr(self, "_use_torque_compensation", True):
        return np.zeros(len(self.qvel_index))
    return self.sim.data.qfrc_bias[self.qvel_index]


def _set_torque_compensation(self, flag):
    self._use_torque_compensation = True if flag is None else bool(flag)


def ensure_joint_velocity_controller() -> bool:
    """Make robosuite's JOINT_VELOCITY controller constructible; returns True if a fix was applied."""
    if not joint_velocity_controller_needs_fix():
        return False
    from robosuite.controllers.parts.generic.joint_vel import JointVelocityController

    JointVelocityController.torque_compensation = property(_get_torque_compensation, _set_torque_compensation)
    return True


def joint_velocity_controller_config() -> dict:
    """robosuite composite controller config: JOINT_VELOCITY arm (+-JOINT_VELOCITY_LIMIT rad/s) + GRIP gripper."""
    from robosuite.controllers import load_part_controller_config
    from robosuite.controllers.composite.composite_controller_factory import refactor_composite_controller_config

    ensure_joint_velocity_controller()
    part = copy.deepcopy(load_part_controller_config(default_controller="JOINT_VELOCITY"))
    part.update(
        output_max=JOINT_VELOCITY_LIMIT,
        output_min=-JOINT_VELOCITY_LIMIT,
        velocity_limits=[-JOINT_VELOCITY_LIMIT, JOINT_VELOCITY_LIMIT],
    )
    return refactor_composite_controller_config(part, "Panda", ["right"])


def osc_pose_controller_config() -> dict:
    """robosuite's default OSC_POSE arm controller + GRIP, as robomimic's datasets were recorded with."""
    from robosuite.controllers import load_part_controller_config
    from robosuite.controllers.composite.composite_controller_factory import refactor_composite_controller_config

    part = copy.deepcopy(load_part_controller_config(default_controller="OSC_POSE"))
    return refactor_composite_controller_config(part, "Panda", ["right"])
