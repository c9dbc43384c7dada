import numpy as np
import pytest

from lerobot_graphdiff.graph.spec import TASKS, EdgeType, NodeType, ObjectNode, get_task_spec


@pytest.mark.parametrize(
    "task, nodes, action_dim", [("Lift", 10, 8), ("NutAssemblySquare", 10, 8), ("TwoArmTransport", 21, 16)]
)
def test_node_counts_and_dims(task, nodes, action_dim):
    spec = get_task_spec(task)
    assert spec.num_nodes == nodes == len(spec.node_names) == len(spec.node_types)
    assert spec.action_dim == action_dim == len(spec.action_names)
    assert len(set(spec.node_names)) == nodes


@pytest.mark.parametrize("task", TASKS)
def test_edges_are_bidirectional_and_typed(task):
    spec = get_task_spec(task)
    src, dst = spec.edge_index
    pairs = set(zip(src.tolist(), dst.tolist(), spec.edge_types.tolist()))
    assert all((b, a, t) in pairs for a, b, t in pairs)
    assert not np.any(src == dst)
    assert len(pairs) == spec.edge_index.shape[1]  # no duplicates
    # every interaction edge joins a finger and an object
    inter = spec.edge_types == EdgeType.INTERACTION
    kinds = {(spec.node_types[a], spec.node_types[b]) for a, b in zip(src[inter], dst[inter])}
    assert kinds == {(NodeType.FINGER, NodeType.OBJECT), (NodeType.OBJECT, NodeType.FINGER)}


@pytest.mark.parametrize("task", TASKS)
def test_every_object_sees_every_robot_node(task):
    # distances to the fingers alone leave an object's direction from the gripper undetermined
    spec = get_task_spec(task)
    src, dst = spec.edge_index
    neighbours = {o: set(src[dst == o].tolist()) for o in np.flatnonzero(spec.node_types == NodeType.OBJECT)}
    robot_nodes = set(np.flatnonzero(spec.robot_node_mask).tolist())
    assert neighbours and all(n == robot_nodes for n in neighbours.values())
    arm = spec.edge_types == EdgeType.OBJECT_ARM
    assert {spec.node_types[a] for a in src[arm]} == {NodeType.ARM_JOINT, NodeType.OBJECT}


def test_kinematic_chain_lift():
    spec = get_task_spec("Lift")
    links = {(a, b) for a, b, t in zip(*spec.edge_index.tolist(), spec.edge_types.tolist()) if t == EdgeType.ROBOT_LINK}
    assert {(k, k + 1) for k in range(6)} <= links  # joint1 -> ... -> joint7
    assert {(6, 7), (6, 8)} <= links  # joint7 -> both fingers
    assert (7, 8) not in links


def test_transport_joins_bases_and_has_three_objects():
    spec = get_task_spec("TwoArmTransport")
    base = [(a, b) for a, b, t in zip(*spec.edge_index.tolist(), spec.edge_types.tolist()) if t == EdgeType.BASE_LINK]
    assert sorted(base) == [(0, 9), (9, 0)]
    assert spec.node_names[18:] == ("payload", "trash", "lid_handle")


def test_action_index_maps_joints_and_shares_gripper():
    spec = get_task_spec("TwoArmTransport")
    idx = spec.action_index
    assert idx[:7].tolist() == list(range(7)) and idx[7] == idx[8] == 7
    assert idx[9:16].tolist() == list(range(8, 15)) and idx[16] == idx[17] == 15
    assert (idx[18:] == -1).all()
    assert sorted(set(idx[idx >= 0].tolist())) == list(range(spec.action_dim))


def test_unknown_task_is_a_clear_error():
    with pytest.raises(ValueError, match="Unknown task 'Stack'"):
        get_task_spec("Stack")


def test_topology_dict_round_trips_through_json():
    import json

    spec = get_task_spec("Lift")
    topo = json.loads(json.dumps(spec.to_dict()))
    assert topo["node_names"] == list(spec.node_names)
    assert np.array_equal(np.array(topo["edge_index"]), spec.edge_index)


@pytest.mark.parametrize(
    "bad, message", [({"element": "joint"}, "element must be one of"), ({"yaw_symmetry": 0}, "yaw_symmetry")]
)
def test_object_node_rejects_what_the_scene_reader_cannot_read(bad, message):
    kwargs = {"name": "nut", "element": "site", "mujoco_name": "SquareNut_handle_site", **bad}
    with pytest.raises(ValueError, match=message):
        ObjectNode(**kwargs)
