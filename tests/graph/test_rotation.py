import numpy as np

from lerobot_graphdiff.graph.rotation import (
    matrix_to_rot6d,
    quat_wxyz_to_matrix,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    rot6d_to_matrix,
)


def _random_quats(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quaternion_order_round_trip():
    q = _random_quats(5)
    assert np.allclose(quat_xyzw_to_wxyz(quat_wxyz_to_xyzw(q)), q)
    assert np.allclose(quat_wxyz_to_xyzw(np.array([1.0, 0, 0, 0])), [0, 0, 0, 1])


def test_quaternion_matches_mujoco():
    import mujoco

    for q in _random_quats(5):
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, q)  # MuJoCo takes wxyz
        assert np.allclose(quat_wxyz_to_matrix(q), mat.reshape(3, 3), atol=1e-12)


def test_rot6d_is_first_two_columns_and_inverts():
    mats = quat_wxyz_to_matrix(_random_quats(8, seed=1))
    r6 = matrix_to_rot6d(mats)
    assert np.allclose(r6[:, :3], mats[:, :, 0]) and np.allclose(r6[:, 3:], mats[:, :, 1])
    assert np.allclose(rot6d_to_matrix(r6), mats, atol=1e-12)


def test_rot6d_same_for_q_and_minus_q():
    q = _random_quats(3, seed=2)
    assert np.allclose(matrix_to_rot6d(quat_wxyz_to_matrix(q)), matrix_to_rot6d(quat_wxyz_to_matrix(-q)))
