import numpy as np
import pytest

from lerobot_graphdiff.graph.rotation import (
    fold_yaw_symmetry,
    matrix_to_rot6d,
    matrix_yaw,
    nearest_equivalent,
    quat_wxyz_to_matrix,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    quat_xyzw_yaw,
    rot6d_to_matrix,
    rot_z,
    wrap_angle,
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


ANGLES = np.linspace(-np.pi + 1e-6, np.pi, 13)


def test_rot_z_is_a_rotation_about_z():
    for angle in ANGLES:
        mat = rot_z(angle)
        assert mat.shape == (3, 3)
        assert np.allclose(mat.T @ mat, np.eye(3), atol=1e-12) and np.linalg.det(mat) == pytest.approx(1.0)
        assert np.allclose(mat @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0])  # the axis stays put
        assert np.allclose(mat @ [1.0, 0.0, 0.0], [np.cos(angle), np.sin(angle), 0.0])  # x turns counter-clockwise
        half = angle / 2
        assert np.allclose(mat, quat_wxyz_to_matrix(np.array([np.cos(half), 0.0, 0.0, np.sin(half)])), atol=1e-12)
        assert matrix_yaw(mat) == pytest.approx(angle)
    assert np.allclose(rot_z(ANGLES), np.stack([rot_z(a) for a in ANGLES]))  # batched: (n, 3, 3)
    assert np.allclose(rot_z(0.4) @ rot_z(0.3), rot_z(0.7))


def test_quat_xyzw_yaw_of_a_yaw_only_quaternion_is_that_yaw():
    for yaw in ANGLES:
        q = np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])  # robosuite's (x, y, z, w)
        assert quat_xyzw_yaw(q) == pytest.approx(yaw)
        assert quat_xyzw_yaw(-q) == pytest.approx(yaw)  # q and -q are one rotation
        assert quat_xyzw_yaw(3.0 * q) == pytest.approx(yaw)  # not necessarily unit length
        assert isinstance(quat_xyzw_yaw(q), float)
    assert quat_xyzw_yaw(quat_wxyz_to_xyzw(np.array([np.cos(0.15), 0.0, 0.0, np.sin(0.15)]))) == pytest.approx(0.3)


def test_wrap_angle_and_nearest_equivalent():
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)
    assert wrap_angle(-np.pi) == pytest.approx(-np.pi) and wrap_angle(np.pi) == pytest.approx(-np.pi)
    assert wrap_angle(0.3 + 4 * np.pi) == pytest.approx(0.3)
    assert nearest_equivalent(0.1, reference=np.pi / 2, period=np.pi / 2) == pytest.approx(0.1 + np.pi / 2)
    assert nearest_equivalent(0.1, reference=-4.0, period=2 * np.pi) == pytest.approx(0.1 - 2 * np.pi)
    assert nearest_equivalent(0.1, reference=0.2, period=np.pi) == pytest.approx(0.1)


def test_fold_yaw_symmetry_maps_equivalent_yaws_to_one_rotation():
    tilt = quat_wxyz_to_matrix(np.array([0.99, 0.05, -0.08, 0.0]))  # slightly tipped, as a cube in a grasp
    for yaw in np.linspace(-np.pi, np.pi, 13):
        base = rot_z(yaw) @ tilt
        folded = fold_yaw_symmetry(base, 4)
        assert np.allclose(folded.T @ folded, np.eye(3), atol=1e-12) and np.linalg.det(folded) == pytest.approx(1.0)
        assert -np.pi / 4 - 1e-9 <= np.arctan2(folded[1, 0], folded[0, 0]) < np.pi / 4 + 1e-9
        for k in range(1, 4):  # the same physical cube, body turned by k * 90 deg about its own z-axis
            assert np.allclose(fold_yaw_symmetry(base @ rot_z(k * np.pi / 2), 4), folded, atol=1e-9)
    assert np.allclose(fold_yaw_symmetry(rot_z(0.3), 4), rot_z(0.3))
    assert np.allclose(fold_yaw_symmetry(rot_z(1.2), 4), rot_z(1.2 - np.pi / 2))
    mats = quat_wxyz_to_matrix(_random_quats(4, seed=3))
    assert np.array_equal(fold_yaw_symmetry(mats, 1), mats)
    with pytest.raises(ValueError, match="order"):
        fold_yaw_symmetry(mats, 0)
