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

import math
from collections.abc import Sequence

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


def quat_xyzw_from_wxyz(quat_wxyz: ArrayLike) -> FloatArray:
    """Scalar-last (scipy's order) from scalar-first quaternion(s), shape (..., 4).

    The only place quaternion components are reordered: the project's records and tables
    are scalar-first (``*_quat_wxyz``), scipy's ``Rotation.from_quat``/``as_quat`` scalar-last.
    """
    return np.asarray(np.asarray(quat_wxyz, dtype=float)[..., [1, 2, 3, 0]], dtype=float)


def quat_wxyz_from_xyzw(quat_xyzw: ArrayLike) -> FloatArray:
    """Scalar-first from scalar-last (scipy's order) quaternion(s), shape (..., 4)."""
    return np.asarray(np.asarray(quat_xyzw, dtype=float)[..., [3, 0, 1, 2]], dtype=float)


def quat_wxyz_from_rotation(rotation: Rotation) -> FloatArray:
    """Scalar-first unit quaternion(s) with a non-negative scalar part (unique sign)."""
    return quat_wxyz_from_xyzw(rotation.as_quat(canonical=True))


def rotation_from_quat_wxyz(quat_wxyz: ArrayLike) -> Rotation:
    """Rotation from scalar-first quaternion(s)."""
    return Rotation.from_quat(quat_xyzw_from_wxyz(quat_wxyz))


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


def rotation_angle_deg_from_quats(quat_wxyz: ArrayLike, reference_wxyz: ArrayLike) -> FloatArray:
    """Angle (deg) of the rotation between unit quaternions (n, 4), scalar first, and one
    reference quaternion (4,): 2 arccos |q·r| (either sign of a quaternion is the same
    attitude)."""
    q = np.asarray(quat_wxyz, float)
    r = np.asarray(reference_wxyz, float)
    dot = np.clip(np.abs(q @ r), 0.0, 1.0)
    return np.asarray(np.degrees(2.0 * np.arccos(dot)), dtype=float)


def cross3(a: FloatArray, b: FloatArray) -> FloatArray:
    """a × b of two 3-vectors; ``np.cross`` costs ~10 µs a call, this ~1 µs (hot loops)."""
    ax, ay, az = a.tolist()
    bx, by, bz = b.tolist()
    return np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])


# ---- plain-float 3-vectors and 3×3 matrices for per-step hot loops -----------------------
# A numpy operation on a 3-vector costs ~1 µs of dispatch, a few hundred times the arithmetic;
# the simulation loop does dozens per step. These helpers do the same arithmetic on Python
# floats (tuples), ~0.2–1 µs a call. Matrices are row-major 9-tuples.

Vec3 = tuple[float, float, float]
Mat3 = tuple[float, float, float, float, float, float, float, float, float]


def mat3_from_rotvec(rotvec: Sequence[float]) -> Mat3:
    """Rotation matrix of a rotation vector (Rodrigues), as ``Rotation.from_rotvec``.

    R = cos θ·I + (sin θ/θ)·[r]× + ((1 − cos θ)/θ²)·r rᵀ; near θ = 0 the two ratios are
    replaced by their Taylor series (exact to rounding below θ² = 1e-12).
    """
    x, y, z = rotvec
    th2 = x * x + y * y + z * z
    if th2 < 1e-12:
        s, c = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        half = math.sin(0.5 * th)
        s, c = math.sin(th) / th, 2.0 * half * half / th2  # 1 − cos θ = 2 sin²(θ/2)
    cx, cy, cz = c * x, c * y, c * z
    sx, sy, sz = s * x, s * y, s * z
    xy, xz, yz = cx * y, cx * z, cy * z
    return (
        1.0 - cy * y - cz * z, xy - sz, xz + sy,
        xy + sz, 1.0 - cx * x - cz * z, yz - sx,
        xz - sy, yz + sx, 1.0 - cx * x - cy * y,
    )  # fmt: skip


def rotvec_from_mat3(R: Mat3) -> Vec3:
    """Rotation vector of a rotation matrix, as ``Rotation.from_matrix(R).as_rotvec()``.

    Same method as scipy: Shepperd's quaternion (the largest of trace and diagonal picks the
    well-conditioned formula), normalised, then the angle by atan2 (|θ| ≤ π). For orthonormal
    R only: scipy also orthogonalises (SVD) a matrix that is off by more than 1e-12.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    trace = r00 + r11 + r22
    # The first maximum of (r00, r11, r22, trace), as scipy's argmax.
    if r00 >= r11 and r00 >= r22 and r00 >= trace:
        qx, qy, qz, qw = 1.0 - trace + 2.0 * r00, r10 + r01, r20 + r02, r21 - r12
    elif r11 >= r22 and r11 >= trace:
        qx, qy, qz, qw = r10 + r01, 1.0 - trace + 2.0 * r11, r21 + r12, r02 - r20
    elif r22 >= trace:
        qx, qy, qz, qw = r20 + r02, r21 + r12, 1.0 - trace + 2.0 * r22, r10 - r01
    else:
        qx, qy, qz, qw = r21 - r12, r02 - r20, r10 - r01, 1.0 + trace
    if qw < 0.0:  # canonical sign: w ≥ 0
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    angle = 2.0 * math.atan2(math.sqrt(qx * qx + qy * qy + qz * qz), qw)
    if angle <= 1e-3:
        a2 = angle * angle
        scale = 2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0
    else:
        scale = angle / math.sin(0.5 * angle)
    return (scale * qx, scale * qy, scale * qz)


def mat3_array(R: Mat3) -> FloatArray:
    """(3, 3) array of a row-major 9-tuple."""
    return np.array(R, dtype=float).reshape(3, 3)


def mat3_tuple(R: ArrayLike) -> Mat3:
    """Row-major 9-tuple of a 3×3 matrix."""
    r = np.asarray(R, dtype=float).reshape(9).tolist()
    return (r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8])


def mat3_vec(R: Mat3, v: Sequence[float]) -> Vec3:
    """R @ v."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    x, y, z = v
    return (
        r00 * x + r01 * y + r02 * z,
        r10 * x + r11 * y + r12 * z,
        r20 * x + r21 * y + r22 * z,
    )


def mat3_t_vec(R: Mat3, v: Sequence[float]) -> Vec3:
    """Rᵀ @ v."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    x, y, z = v
    return (
        r00 * x + r10 * y + r20 * z,
        r01 * x + r11 * y + r21 * z,
        r02 * x + r12 * y + r22 * z,
    )


def mat3_t_mat3(A: Mat3, B: Mat3) -> Mat3:
    """Aᵀ @ B."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = A
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = B
    return (
        a00 * b00 + a10 * b10 + a20 * b20,
        a00 * b01 + a10 * b11 + a20 * b21,
        a00 * b02 + a10 * b12 + a20 * b22,
        a01 * b00 + a11 * b10 + a21 * b20,
        a01 * b01 + a11 * b11 + a21 * b21,
        a01 * b02 + a11 * b12 + a21 * b22,
        a02 * b00 + a12 * b10 + a22 * b20,
        a02 * b01 + a12 * b11 + a22 * b21,
        a02 * b02 + a12 * b12 + a22 * b22,
    )


def cross_vec3(a: Sequence[float], b: Sequence[float]) -> Vec3:
    """a × b of two plain-float 3-vectors."""
    ax, ay, az = a
    bx, by, bz = b
    return (ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)
