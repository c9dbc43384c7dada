"""The scene graph of each task, defined once.

A :class:`TaskGraphSpec` says which nodes a task's graph has (robot joints, fingers, objects), how they are
connected, what each node's feature vector holds and which entry of the action vector each node drives. The
converter, the env wrapper and the policies all read it from here; a converted dataset stores it as
``meta/graph_topology.json`` (see :meth:`TaskGraphSpec.to_dict`) so that a policy checkpoint is
self-contained.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

ARM_JOINTS_PER_ROBOT = 7
FINGERS_PER_ROBOT = 2
NODES_PER_ROBOT = ARM_JOINTS_PER_ROBOT + FINGERS_PER_ROBOT
# Per robot: 7 joint velocities + 1 gripper command (robosuite's JOINT_VELOCITY + GRIP action layout).
ACTION_DIM_PER_ROBOT = ARM_JOINTS_PER_ROBOT + 1
# Per robot in observation.state: 7 joint angles + 2 finger positions.
STATE_DIM_PER_ROBOT = ARM_JOINTS_PER_ROBOT + FINGERS_PER_ROBOT
# Per object in observation.environment_state: position (3) + 6D rotation (6).
ENV_STATE_DIM_PER_OBJECT = 9

# Node feature layout, shared by every node type so that all graphs have the same width F:
#   [0]    joint angle (arm joints) / finger slide position (fingers) / 0 (objects)
#   [1:7]  6D rotation of the object (first two columns of its rotation matrix, column-major; the yaw of a
#          symmetric object folded, see ObjectNode) / 0 (robot)
# The node id (the node's index in `node_names`) is not a column: it is static and stored in the topology.
NODE_FEATURE_NAMES = ("joint_position", "rot6d_0", "rot6d_1", "rot6d_2", "rot6d_3", "rot6d_4", "rot6d_5")
NODE_FEATURE_DIM = len(NODE_FEATURE_NAMES)

# What each topology version changed: a dataset or checkpoint of another version holds other graphs.
TOPOLOGY_CHANGES = {
    2: "objects also linked to every arm joint (OBJECT_ARM edges)",
    3: "the yaw of symmetric objects folded",
    4: "the square nut's node at its handle",
}
TOPOLOGY_VERSION = max(TOPOLOGY_CHANGES)


OBJECT_ELEMENTS = ("body", "geom", "site")


class NodeType(enum.IntEnum):
    ARM_JOINT = 0
    FINGER = 1
    OBJECT = 2


class EdgeType(enum.IntEnum):
    ROBOT_LINK = 0  # kinematic chain inside one robot (joint k -> joint k+1, joint7 -> each finger)
    BASE_LINK = 1  # virtual link joining the bases of two robots (TwoArmTransport)
    INTERACTION = 2  # robot gripper finger <-> object
    # Object <-> every arm joint of every robot: the object's geometry reaches every arm node in one hop, where
    # finger edges alone pass it up the kinematic chain one link per round (docs/design.md has the measurement).
    OBJECT_ARM = 3


@dataclass(frozen=True)
class ObjectNode:
    """An object node: its graph name, the MuJoCo element whose pose it takes (a body, a geom or a site), and its
    yaw symmetry: ``yaw_symmetry`` n means the object looks the same after a turn of 360/n deg about its own
    z-axis, and its orientation features are folded to one yaw in [-180/n, 180/n) deg (see
    ``fold_yaw_symmetry``)."""

    name: str
    element: str  # one of OBJECT_ELEMENTS
    mujoco_name: str
    yaw_symmetry: int = 1

    def __post_init__(self):
        if self.element not in OBJECT_ELEMENTS:
            raise ValueError(
                f"ObjectNode {self.name!r}: element must be one of {OBJECT_ELEMENTS}, got {self.element!r}"
            )
        if self.yaw_symmetry < 1:
            raise ValueError(f"ObjectNode {self.name!r}: yaw_symmetry must be >= 1, got {self.yaw_symmetry}")


@dataclass(frozen=True)
class TaskGraphSpec:
    """Static topology and feature layout of one task's scene graph.

    Nodes are ordered robot by robot (joint1..joint7, finger1, finger2), then objects. Edges are listed in
    both directions. ``action_index`` maps each node to the action-vector entry it generates (the two
    fingers of a robot share the gripper command; objects have -1).
    """

    task: str
    description: str  # the LeRobot task string of the dataset and the env
    robots: tuple[str, ...]
    objects: tuple[ObjectNode, ...]
    env_kwargs: dict = field(default_factory=dict, hash=False, compare=False)

    # --- nodes ---------------------------------------------------------------------------------------------
    @property
    def num_robots(self) -> int:
        return len(self.robots)

    @property
    def num_nodes(self) -> int:
        return self.num_robots * NODES_PER_ROBOT + len(self.objects)

    @cached_property
    def node_names(self) -> tuple[str, ...]:
        names = []
        for r in range(self.num_robots):
            names += [f"robot{r}_joint{k + 1}" for k in range(ARM_JOINTS_PER_ROBOT)]
            names += [f"robot{r}_finger{k + 1}" for k in range(FINGERS_PER_ROBOT)]
        return tuple(names) + tuple(obj.name for obj in self.objects)

    @cached_property
    def node_types(self) -> np.ndarray:
        robot = [NodeType.ARM_JOINT] * ARM_JOINTS_PER_ROBOT + [NodeType.FINGER] * FINGERS_PER_ROBOT
        types = robot * self.num_robots + [NodeType.OBJECT] * len(self.objects)
        return np.asarray(types, dtype=np.int64)

    @cached_property
    def robot_node_mask(self) -> np.ndarray:
        """True for nodes that carry an action (joints and fingers)."""
        return self.node_types != NodeType.OBJECT

    # --- edges ---------------------------------------------------------------------------------------------
    @cached_property
    def _edges(self) -> tuple[np.ndarray, np.ndarray]:
        pairs: list[tuple[int, int, EdgeType]] = []
        for r in range(self.num_robots):
            base = r * NODES_PER_ROBOT
            for k in range(ARM_JOINTS_PER_ROBOT - 1):
                pairs.append((base + k, base + k + 1, EdgeType.ROBOT_LINK))
            for f in range(FINGERS_PER_ROBOT):
                pairs.append((base + ARM_JOINTS_PER_ROBOT - 1, base + ARM_JOINTS_PER_ROBOT + f, EdgeType.ROBOT_LINK))
        for r in range(1, self.num_robots):
            pairs.append((0, r * NODES_PER_ROBOT, EdgeType.BASE_LINK))
        first_object = self.num_robots * NODES_PER_ROBOT
        for r in range(self.num_robots):
            for f in range(FINGERS_PER_ROBOT):
                finger = r * NODES_PER_ROBOT + ARM_JOINTS_PER_ROBOT + f
                for o in range(len(self.objects)):
                    pairs.append((finger, first_object + o, EdgeType.INTERACTION))
            for k in range(ARM_JOINTS_PER_ROBOT):
                for o in range(len(self.objects)):
                    pairs.append((r * NODES_PER_ROBOT + k, first_object + o, EdgeType.OBJECT_ARM))
        src = [a for a, b, _ in pairs] + [b for a, b, _ in pairs]
        dst = [b for a, b, _ in pairs] + [a for a, b, _ in pairs]
        types = [t for *_, t in pairs] * 2
        return np.asarray([src, dst], dtype=np.int64), np.asarray(types, dtype=np.int64)

    @property
    def edge_index(self) -> np.ndarray:
        """(2, E) int64: row 0 source, row 1 target; every undirected edge appears in both directions."""
        return self._edges[0]

    @property
    def edge_types(self) -> np.ndarray:
        """(E,) int64 :class:`EdgeType` per directed edge."""
        return self._edges[1]

    # --- vectors -------------------------------------------------------------------------------------------
    @property
    def action_dim(self) -> int:
        return self.num_robots * ACTION_DIM_PER_ROBOT

    @property
    def state_dim(self) -> int:
        return self.num_robots * STATE_DIM_PER_ROBOT

    @property
    def env_state_dim(self) -> int:
        return len(self.objects) * ENV_STATE_DIM_PER_OBJECT

    @cached_property
    def action_index(self) -> np.ndarray:
        """(N,) int64: the action-vector entry each node generates, -1 for objects."""
        idx = []
        for r in range(self.num_robots):
            base = r * ACTION_DIM_PER_ROBOT
            idx += [base + k for k in range(ARM_JOINTS_PER_ROBOT)]
            idx += [base + ARM_JOINTS_PER_ROBOT] * FINGERS_PER_ROBOT
        idx += [-1] * len(self.objects)
        return np.asarray(idx, dtype=np.int64)

    @cached_property
    def action_names(self) -> list[str]:
        names = []
        for r in range(self.num_robots):
            names += [f"robot{r}_joint{k + 1}_velocity" for k in range(ARM_JOINTS_PER_ROBOT)]
            names.append(f"robot{r}_gripper")
        return names

    @cached_property
    def state_names(self) -> list[str]:
        names = []
        for r in range(self.num_robots):
            names += [f"robot{r}_joint{k + 1}_position" for k in range(ARM_JOINTS_PER_ROBOT)]
            names += [f"robot{r}_finger{k + 1}_position" for k in range(FINGERS_PER_ROBOT)]
        return names

    @cached_property
    def env_state_names(self) -> list[str]:
        names = []
        for obj in self.objects:
            names += [f"{obj.name}_{axis}" for axis in ("x", "y", "z")]
            names += [f"{obj.name}_rot6d_{k}" for k in range(6)]
        return names

    # --- serialisation -------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-ready topology: what a policy needs to rebuild the graph without the sim or the dataset."""
        return {
            "version": TOPOLOGY_VERSION,
            "task": self.task,
            "description": self.description,
            "robots": list(self.robots),
            "node_names": list(self.node_names),
            "node_types": self.node_types.tolist(),
            "node_type_names": [t.name for t in NodeType],
            "edge_index": self.edge_index.tolist(),
            "edge_types": self.edge_types.tolist(),
            "edge_type_names": [t.name for t in EdgeType],
            "action_index": self.action_index.tolist(),
            "node_feature_names": list(NODE_FEATURE_NAMES),
            "object_yaw_symmetry": {obj.name: obj.yaw_symmetry for obj in self.objects},
        }


_SPECS = {
    spec.task: spec
    for spec in (
        TaskGraphSpec("Lift", "lift the cube", ("Panda",), (ObjectNode("cube", "body", "cube_main", yaw_symmetry=4),)),
        TaskGraphSpec(
            "NutAssemblySquare",
            "fit the square nut onto the square peg",
            ("Panda",),
            # The node sits at the handle, the point the gripper must reach (5.4 cm from the nut's centre); the
            # handle site has the nut body's orientation. Measured in docs/results.md (Square).
            (ObjectNode("square_nut", "site", "SquareNut_handle_site"),),
        ),
        TaskGraphSpec(
            "TwoArmTransport",
            "move the payload into the target bin and the trash into the trash bin",
            ("Panda", "Panda"),
            (
                ObjectNode("payload", "body", "payload_root"),
                ObjectNode("trash", "body", "trash_main"),
                ObjectNode("lid_handle", "geom", "transport_start_bin_lid_handle"),
            ),
            env_kwargs={"env_configuration": "opposed"},
        ),
    )
}

TASKS = tuple(_SPECS)


def get_task_spec(task: str) -> TaskGraphSpec:
    """The graph spec of a robosuite task name (``Lift``, ``NutAssemblySquare``, ``TwoArmTransport``)."""
    try:
        return _SPECS[task]
    except KeyError:
        raise ValueError(f"Unknown task {task!r}: lerobot_graphdiff supports {', '.join(TASKS)}") from None
