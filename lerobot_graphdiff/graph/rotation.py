"""Rotation conventions in one place.

MuJoCo stores quaternions as (w, x, y, z); robosuite's observations use (x, y, z, w). The graph never stores
quaternions: object orientations are 6D rotations (Zhou et al. 2019), the first two columns of the rotation
matrix, which are continuous and free of the double cover q ~ -q. Yaw is the angle of a frame's x-axis in the
world xy-plane (a rotation about world z).
"""

from __future__ import annotations

import numpy as np


def quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = (q[..., i] for i in range(4))
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def rot_z(angle: float | np.ndarray) -> np.ndarray:
    """The rotation by ``angle`` (rad) about z: (3, 3), or (..., 3, 3) for an array of angles."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    zeros, ones = np.zeros_like(angle), np.ones_like(angle)
    return np.stack([np.stack([c, -s, zeros], -1), np.stack([s, c, zeros], -1), np.stack([zeros, zeros, ones], -1)], -2)


def matrix_yaw(mat: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (...,) yaw: the angle of the rotated x-axis in the world xy-plane, in (-pi, pi]."""
    mat = np.asarray(mat)
    return np.arctan2(mat[..., 1, 0], mat[..., 0, 0])


def quat_xyzw_yaw(quat_xyzw: np.ndarray) -> float:
    """Rotation about world z of an object whose orientation (a robosuite (x, y, z, w) quaternion) is (about) a
    pure yaw."""
    return float(matrix_yaw(quat_wxyz_to_matrix(quat_xyzw_to_wxyz(np.asarray(quat_xyzw, dtype=np.float64)))))


def wrap_angle(angle: float) -> float:
    """``angle`` (rad) wrapped into [-pi, pi)."""
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def nearest_equivalent(angle: float, reference: float, period: float) -> float:
    """The angle ``angle + k * period`` closest to ``reference``."""
    return reference + wrap_angle((angle - reference) * 2 * np.pi / period) * period / (2 * np.pi)


def fold_yaw_symmetry(mat: np.ndarray, order: int) -> np.ndarray:
    """(..., 3, 3) rotations of an object that looks the same after turning by 2*pi/order about its own z-axis ->
    the equivalent rotation R @ Rz(-k * 2*pi/order) whose yaw (angle of its x-axis in the world xy-plane) lies in
    [-pi/order, pi/order) for an upright object. ``order`` 1 returns the rotation unchanged.

    ``k`` comes from the raw rotation's yaw while the turn is about the object's own z-axis, so a tilted object
    can land a few degrees outside that range, and near the fold boundary two equivalent rotations can fold
    differently (about 0.6 % of random poses at 10 deg of tilt, 2.6 % at 20 deg, 14 % at 45 deg). Picking the
    candidate of smallest |yaw| would be exact but changes the features (a conversion change): left as is, the
    Lift cube stays near upright.

    The Lift cube's four yaws that differ by 90 deg are one physical state; its raw rotation makes the grasp's
    wrist turn (cube yaw relative to the gripper, modulo 90 deg) a sawtooth of the features, which the policy
    did not learn (measured: the first chunk of a demo turned the wrist the wrong way in most demos).
    """
    mat = np.asarray(mat, dtype=np.float64)
    if order < 1:
        raise ValueError(f"a yaw symmetry order must be >= 1, got {order}")
    if order == 1:
        return mat
    period = 2 * np.pi / order
    turn = -np.floor(matrix_yaw(mat) / period + 0.5) * period
    return mat @ rot_z(turn)


def matrix_to_rot6d(mat: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6): first column then second column."""
    mat = np.asarray(mat)
    return np.concatenate([mat[..., :, 0], mat[..., :, 1]], axis=-1)


def rot6d_to_matrix(r6: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt; exact inverse of :func:`matrix_to_rot6d` on rotations."""
    r6 = np.asarray(r6, dtype=np.float64)
    a1, a2 = r6[..., :3], r6[..., 3:]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2 / np.linalg.norm(a2, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)
