"""Read a task's scene graph off a live robosuite / MuJoCo sim.

This is the only code that turns a sim state into graph tensors; the converter (replaying demo states) and
the env wrapper (live rollouts) both call :meth:`SceneGraphReader.read`.

Node positions (world frame, metres):
- arm joint k: the centre of mass of the link that joint k moves (``xipos``). Joint anchors coincide pairwise
  on the Panda (joint1 = joint2, joint5 = joint6), link centres do not;
- finger: the finger body origin, which slides with the finger (the two finger joint anchors coincide);
- object: the origin of the body, geom or site its :class:`ObjectNode` names: for a body exactly robosuite's
  ``<object>_pos`` observation; a site marks the point a gripper takes hold of (the square nut's handle).

The caller must have run ``sim.forward()`` after setting a state, otherwise positions lag one step behind.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_graphdiff.graph.rotation import fold_yaw_symmetry, matrix_to_rot6d
from lerobot_graphdiff.graph.spec import (
    ARM_JOINTS_PER_ROBOT,
    FINGERS_PER_ROBOT,
    NODE_FEATURE_DIM,
    TaskGraphSpec,
)


@dataclass
class SceneObservation:
    """Everything the dataset / env observation holds for one sim state (float32 arrays)."""

    node_positions: np.ndarray  # (N, 3)
    node_features: np.ndarray  # (N, F)
    state: np.ndarray  # (num_robots * 9,) joint angles + finger positions
    environment_state: np.ndarray  # (num_objects * 9,) position + 6D rotation per object


def arm_joint_name(robot: int, k: int) -> str:
    return f"robot{robot}_joint{k + 1}"


def finger_joint_name(robot: int, k: int) -> str:
    return f"gripper{robot}_right_finger_joint{k + 1}"


class SceneGraphReader:
    """Resolves the spec's nodes to MuJoCo ids once, then reads graph tensors from any state of that model.

    Build one per sim model (ids change when the model is reloaded, e.g. after ``reset_from_xml_string``).
    """

    def __init__(self, spec: TaskGraphSpec, sim):
        self.spec = spec
        model = sim.model
        joint_ids = []
        for r in range(spec.num_robots):
            joint_ids += [model.joint_name2id(arm_joint_name(r, k)) for k in range(ARM_JOINTS_PER_ROBOT)]
            joint_ids += [model.joint_name2id(finger_joint_name(r, k)) for k in range(FINGERS_PER_ROBOT)]
        joint_ids = np.asarray(joint_ids)
        self._robot_qpos_adr = np.asarray(model.jnt_qposadr)[joint_ids]
        bodies = np.asarray(model.jnt_bodyid)[joint_ids].reshape(spec.num_robots, -1)
        self._link_bodies = bodies[:, :ARM_JOINTS_PER_ROBOT].ravel()
        self._finger_bodies = bodies[:, ARM_JOINTS_PER_ROBOT:].ravel()
        self._object_ids = []
        for obj in spec.objects:
            lookup = getattr(model, f"{obj.element}_name2id")
            try:
                self._object_ids.append((obj.element, lookup(obj.mujoco_name)))
            except ValueError as err:
                raise ValueError(f"{spec.task}: the sim has no {obj.element} {obj.mujoco_name!r}") from err
        n_robot_nodes = len(joint_ids)
        self._is_link = np.zeros(n_robot_nodes, dtype=bool)
        self._is_link[
            (np.arange(n_robot_nodes) % (ARM_JOINTS_PER_ROBOT + FINGERS_PER_ROBOT)) < ARM_JOINTS_PER_ROBOT
        ] = True

    @property
    def robot_qpos_indices(self) -> np.ndarray:
        """Indices into ``sim.data.qpos`` of the robot nodes' joints, in node order."""
        return self._robot_qpos_adr

    def robot_qpos(self, sim) -> np.ndarray:
        """(num_robots * 9,) joint angles and finger positions, in node order."""
        return np.asarray(sim.data.qpos)[self._robot_qpos_adr]

    def object_poses(self, sim) -> tuple[np.ndarray, np.ndarray]:
        """(O, 3) positions and (O, 3, 3) rotation matrices of the objects."""
        data = sim.data
        pos, rot = [], []
        for element, idx in self._object_ids:
            prefix = "" if element == "body" else f"{element}_"
            pos.append(getattr(data, f"{prefix}xpos")[idx])
            rot.append(getattr(data, f"{prefix}xmat")[idx])
        return np.asarray(pos).reshape(-1, 3), np.asarray(rot).reshape(-1, 3, 3)

    def read(self, sim) -> SceneObservation:
        data = sim.data
        spec = self.spec
        q = self.robot_qpos(sim)
        robot_pos = np.empty((len(q), 3))
        robot_pos[self._is_link] = data.xipos[self._link_bodies]
        robot_pos[~self._is_link] = data.xpos[self._finger_bodies]
        obj_pos, obj_rot = self.object_poses(sim)
        folded = [fold_yaw_symmetry(rot, obj.yaw_symmetry) for rot, obj in zip(obj_rot, spec.objects, strict=True)]
        obj_rot6d = matrix_to_rot6d(np.asarray(folded).reshape(-1, 3, 3))

        features = np.zeros((spec.num_nodes, NODE_FEATURE_DIM), dtype=np.float32)
        features[: len(q), 0] = q
        features[len(q) :, 1:7] = obj_rot6d
        return SceneObservation(
            node_positions=np.concatenate([robot_pos, obj_pos]).astype(np.float32),
            node_features=features,
            state=q.astype(np.float32),
            environment_state=np.concatenate([obj_pos, obj_rot6d], axis=1).ravel().astype(np.float32),
        )
