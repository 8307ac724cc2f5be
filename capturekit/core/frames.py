"""Frames, rotations and homogeneous transforms.

The one place where the paper's attitude convention is defined. The paper's attitude
triples Ψ = [ψ1, ψ2, ψ3] are intrinsic Z-Y-X Euler angles, and the rotation matrix they give
maps vectors of the child frame into the parent frame: ``v_parent = R @ v_child``
(``../shared/paper/NOTES.md`` derives this from Eqs. 32–33).

Inside capturekit every quaternion is scalar-first, ``quat_wxyz``; scipy's scalar-last
order only appears inside the conversions below. A homogeneous transform named
``T_a_from_b`` maps points of frame ``b`` into frame ``a``: ``p_a = T_a_from_b @ p_b``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

EULER_SEQUENCE = "ZYX"
"""The paper's attitude convention: intrinsic rotations about z, then y', then x''."""

FloatArray = NDArray[np.float64]


def rotation_from_euler_zyx_deg(psi_deg: ArrayLike) -> Rotation:
    """Rotation (child to parent) from the paper's Z-Y-X Euler angles in degrees."""
    return Rotation.from_euler(EULER_SEQUENCE, np.asarray(psi_deg, dtype=float), degrees=True)


def euler_zyx_deg(rotation: Rotation) -> FloatArray:
    """The paper's Z-Y-X Euler angles in degrees of a rotation (child to parent).

    Works on single rotations (shape (3,)) and stacks (shape (n, 3)).
    """
    return np.asarray(rotation.as_euler(EULER_SEQUENCE, degrees=True), dtype=float)


def quat_wxyz_from_rotation(rotation: Rotation) -> FloatArray:
    """Scalar-first unit quaternion(s) with a non-negative scalar part (unique sign)."""
    xyzw = rotation.as_quat(canonical=True)
    return np.asarray(np.roll(xyzw, 1, axis=-1), dtype=float)


def rotation_from_quat_wxyz(quat_wxyz: ArrayLike) -> Rotation:
    """Rotation from scalar-first quaternion(s)."""
    q = np.asarray(quat_wxyz, dtype=float)
    return Rotation.from_quat(np.roll(q, -1, axis=-1))


def transform(rotation_matrix: ArrayLike, translation_xyz: ArrayLike) -> FloatArray:
    """4×4 homogeneous transform from a 3×3 rotation matrix and a translation."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(rotation_matrix, dtype=float)
    T[:3, 3] = np.asarray(translation_xyz, dtype=float)
    return T


def transform_from_pose(position_xyz: ArrayLike, psi_deg: ArrayLike) -> FloatArray:
    """4×4 transform from a position and the paper's Z-Y-X Euler angles in degrees."""
    return transform(rotation_from_euler_zyx_deg(psi_deg).as_matrix(), position_xyz)


def invert_transform(T_a_from_b: ArrayLike) -> FloatArray:
    """``T_b_from_a`` from ``T_a_from_b``; works on stacks of shape (..., 4, 4)."""
    T = np.asarray(T_a_from_b, dtype=float)
    R_t = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = R_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", R_t, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def pose_of_transform(T_a_from_b: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """(position_xyz, psi_deg) of frame b in frame a, the paper's way of quoting a pose."""
    T = np.asarray(T_a_from_b, dtype=float)
    return T[..., :3, 3].copy(), euler_zyx_deg(Rotation.from_matrix(T[..., :3, :3]))


def skew(v_xyz: ArrayLike) -> FloatArray:
    """Cross-product matrix of Eq. 4: ``skew(a) @ b == a × b``."""
    x, y, z = np.asarray(v_xyz, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_angle_deg(R_a: ArrayLike, R_b: ArrayLike) -> FloatArray:
    """Angle of the rotation between two attitudes given as matrices, in degrees."""
    R_rel = np.einsum("...ji,...jk->...ik", np.asarray(R_a, float), np.asarray(R_b, float))
    return np.degrees(Rotation.from_matrix(R_rel).magnitude())


def cross3(a: FloatArray, b: FloatArray) -> FloatArray:
    """a × b of two 3-vectors; ``np.cross`` costs ~10 µs a call, this ~1 µs (hot loops)."""
    ax, ay, az = a.tolist()
    bx, by, bz = b.tolist()
    return np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])
