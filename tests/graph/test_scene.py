"""The graph read off a live sim agrees with robosuite's own observations."""

import numpy as np
import pytest

from lerobot_graphdiff.graph.rotation import (
    fold_yaw_symmetry,
    matrix_to_rot6d,
    quat_wxyz_to_matrix,
    quat_xyzw_to_wxyz,
)
from lerobot_graphdiff.graph.scene import SceneGraphReader
from lerobot_graphdiff.graph.spec import TASKS, get_task_spec
from lerobot_graphdiff.sim.make import make_task_env

OBJECT_OBS = {
    "cube": "cube",
    "square_nut": "SquareNut",
    "payload": "payload",
    "trash": "trash",
    "lid_handle": "lid_handle",
}
# Where a node sits in its object's frame, against robosuite's ``<object>_pos``: the square nut's node is its
# handle (robosuite's square-nut.xml: handle_site at x = 0.054 in the nut body).
NODE_OFFSET_IN_OBJECT = {"square_nut": np.array([0.054, 0.0, 0.0])}


@pytest.fixture(scope="module", params=TASKS)
def env_and_reader(request):
    env = make_task_env(request.param)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(5):
        env.step(rng.uniform(-0.3, 0.3, env.action_dim))
    obs = env.reset()  # robosuite's reset ends with sim.forward(): obs and sim data agree exactly
    yield env, SceneGraphReader(get_task_spec(request.param), env.sim), obs
    env.close()


def test_robot_features_equal_joint_observations(env_and_reader):
    env, reader, obs = env_and_reader
    graph = reader.read(env.sim)
    for r in range(reader.spec.num_robots):
        q = graph.state[9 * r : 9 * r + 9]
        assert np.allclose(q[:7], obs[f"robot{r}_joint_pos"], atol=1e-6)
        assert np.allclose(q[7:], obs[f"robot{r}_gripper_qpos"], atol=1e-6)
        assert np.allclose(graph.node_features[9 * r : 9 * r + 9, 0], q)
    robot_nodes = reader.spec.robot_node_mask
    assert np.all(graph.node_features[robot_nodes, 1:] == 0)


def test_object_nodes_equal_object_observations(env_and_reader):
    env, reader, obs = env_and_reader
    graph = reader.read(env.sim)
    first = 9 * reader.spec.num_robots
    for o, node in enumerate(reader.spec.objects):
        key = OBJECT_OBS[node.name]
        # robosuite reports xyzw; converting to wxyz first is what makes these equal
        rotation = quat_wxyz_to_matrix(quat_xyzw_to_wxyz(obs[f"{key}_quat"]))
        position = obs[f"{key}_pos"] + rotation @ NODE_OFFSET_IN_OBJECT.get(node.name, np.zeros(3))
        assert np.allclose(graph.node_positions[first + o], position, atol=1e-5)
        expected = matrix_to_rot6d(fold_yaw_symmetry(rotation, node.yaw_symmetry))
        assert np.allclose(graph.node_features[first + o, 1:7], expected, atol=1e-5)
        assert np.allclose(graph.environment_state[9 * o : 9 * o + 3], position, atol=1e-5)
        assert np.allclose(graph.environment_state[9 * o + 3 : 9 * o + 9], expected, atol=1e-5)


def test_node_positions_are_distinct(env_and_reader):
    env, reader, _ = env_and_reader
    pos = reader.read(env.sim).node_positions
    dist = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(len(pos))
    assert dist.min() > 0.01  # joint anchors coincide pairwise on the Panda; link centres must not


def test_positions_need_forward_after_set_state(env_and_reader):
    env, reader, _ = env_and_reader
    sim = env.sim
    start = sim.get_state().flatten()
    before = reader.read(sim).node_positions
    for _ in range(3):
        env.step(np.full(env.action_dim, 0.5))
    sim.set_state_from_flattened(start)
    stale = reader.read(sim).node_positions
    sim.forward()
    fresh = reader.read(sim).node_positions
    assert not np.allclose(stale, before, atol=1e-4)  # without forward() the kinematics are those of the last step
    assert np.allclose(fresh, before, atol=1e-6)
