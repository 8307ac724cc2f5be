"""Jacobians of the arm's end effector Σ_E and the inverse kinematics built on them.

Frames and orderings: everything is in the chaser base's CM frame (Σ_R1 has the same axes,
Eq. 44), twists ``[ω; v]`` in base axes (DART's order, angular first). Σ_E's twist is
``J_b V_b + J_m Θ̇`` (Eq. 1); with the base floating freely at constant momentum it moves by
the generalized Jacobian (Umetani–Yoshida) J* = J_m − J_b H_b⁻¹ H_bm.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.spatial.frames import FloatArray, mat3_tuple, rotvec_from_mat3, skew

if TYPE_CHECKING:
    from capturekit.core.arm.momentum import ChaserInertia


def arm_jacobian(arm: ArmGeometry, joint_angles_rad: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """(``T_base_from_ee``, J_m): Σ_E's pose and its 6×6 Jacobian ``[ω; v]`` on a fixed base.

    Column i is ``[k_i; k_i × (p_e − p_i)]`` (Eq. 3, angular rows first), k_i joint i's axis
    and p_i a point on it, in base axes.
    """
    Ts = arm.link_transforms_batch(np.asarray(joint_angles_rad, dtype=float)[None, :])[0]
    T_e = Ts[5] @ arm.T_link6_from_ee
    k = Ts[:, :3, 2]  # (6, 3) joint axes
    r = T_e[:3, 3] - Ts[:, :3, 3]
    J = np.empty((6, 6))
    J[:3] = k.T
    J[3, :] = k[:, 1] * r[:, 2] - k[:, 2] * r[:, 1]  # k × r, without np.cross's overhead
    J[4, :] = k[:, 2] * r[:, 0] - k[:, 0] * r[:, 2]
    J[5, :] = k[:, 0] * r[:, 1] - k[:, 1] * r[:, 0]
    return T_e, J


def base_jacobian(p_base_to_point: ArrayLike) -> FloatArray:
    """J_b: the twist ``[ω; v]`` of a point rigidly attached to the base from the base's
    twist (Eq. 2 in DART's order): ω = ω_b, v = v_b + ω_b × p."""
    J = np.eye(6)
    J[3:, :3] = -skew(p_base_to_point)
    return J


def generalized_jacobian(inertia: ChaserInertia, J_b: ArrayLike, J_m: ArrayLike) -> FloatArray:
    """J* = J_m − J_b H_b⁻¹ H_bm (Umetani–Yoshida): Σ_E's twist per joint rate when the
    base floats freely with constant momentum."""
    out: FloatArray = np.asarray(J_m) - np.asarray(J_b) @ inertia.base_reaction()
    return out


def dls_solve(
    J: ArrayLike, v: ArrayLike, damping_max: float, threshold: float
) -> tuple[FloatArray, float]:
    """Damped least-squares solution of J x = v and J's smallest singular value.

    The damping is zero while every singular value is above ``threshold`` and grows to
    ``damping_max`` as the smallest one falls to zero: λ² = λ_max² (1 − (σ_min/ε)²).
    """
    U, s, Vt = np.linalg.svd(np.asarray(J, dtype=float))
    s_min = float(s[-1])
    lam2 = 0.0 if s_min >= threshold else damping_max**2 * (1.0 - (s_min / threshold) ** 2)
    x: FloatArray = Vt.T @ ((s / (s * s + lam2)) * (U.T @ np.asarray(v, dtype=float)))
    return x, s_min


def rotvec_between(R_from: FloatArray, R_to: FloatArray) -> FloatArray:
    """Rotation vector (axes of the common parent) of ``R_to R_fromᵀ``."""
    return np.array(rotvec_from_mat3(mat3_tuple(R_to @ R_from.T)))


def ik_newton(
    arm: ArmGeometry,
    T_base_from_ee_goal: FloatArray,
    q_init: ArrayLike,
    iterations: int = 4,
    damping: float = 1e-3,
) -> tuple[FloatArray, float, float]:
    """A few damped Newton steps of the inverse kinematics from a nearby solution:
    returns (angles, position error m, attitude error rad)."""
    q = np.asarray(q_init, dtype=float).copy()
    for _ in range(iterations):
        T, J = arm_jacobian(arm, q)
        e = np.concatenate(
            [
                rotvec_between(T[:3, :3], T_base_from_ee_goal[:3, :3]),
                T_base_from_ee_goal[:3, 3] - T[:3, 3],
            ]
        )
        if np.linalg.norm(e) < 1e-12:
            break
        dq, _ = dls_solve(J, e, damping, 1.0)
        q += dq
    T, _ = arm_jacobian(arm, q)
    dp = float(np.linalg.norm(T_base_from_ee_goal[:3, 3] - T[:3, 3]))
    dr = float(np.linalg.norm(rotvec_between(T[:3, :3], T_base_from_ee_goal[:3, :3])))
    return q, dp, dr


# ---- batches: the same arithmetic on many joint rows at once ------------------------------
# Each row of these gives the same floats, bit for bit, as the single-row functions above
# (the same numpy operations per row: stacked matmuls and SVDs call the same BLAS/LAPACK
# routine per matrix, elementwise arithmetic is IEEE-exact; tests/core/arm/test_reach_search.py
# checks it): the planner's IK from many seeds costs one numpy call per step instead of one
# per seed and step.


def arm_jacobian_batch(
    arm: ArmGeometry, joint_angles_rad: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """(n, 4, 4) ``T_base_from_ee`` and (n, 6, 6) J_m for joint rows (n, 6) (``arm_jacobian``)."""
    Ts = arm.link_transforms_batch(np.asarray(joint_angles_rad, dtype=float))
    T_e: FloatArray = Ts[:, 5] @ arm.T_link6_from_ee
    k = Ts[:, :, :3, 2]  # (n, 6, 3) joint axes
    r = T_e[:, None, :3, 3] - Ts[:, :, :3, 3]
    J = np.empty((Ts.shape[0], 6, 6))
    J[:, :3] = np.swapaxes(k, 1, 2)
    J[:, 3, :] = k[..., 1] * r[..., 2] - k[..., 2] * r[..., 1]
    J[:, 4, :] = k[..., 2] * r[..., 0] - k[..., 0] * r[..., 2]
    J[:, 5, :] = k[..., 0] * r[..., 1] - k[..., 1] * r[..., 0]
    return T_e, J


def _rotvecs_to(R_to: FloatArray, R_from: FloatArray) -> FloatArray:
    """(n, 3) ``rotvec_between(R_from[i], R_to)`` for a stack ``R_from`` (n, 3, 3)."""
    M = R_to @ np.swapaxes(R_from, 1, 2)
    rows = M.reshape(-1, 9).tolist()  # the floats mat3_tuple gives, without a call per row
    return np.array(
        [rotvec_from_mat3((a, b, c, d, e, f, g, h, i)) for a, b, c, d, e, f, g, h, i in rows]
    ).reshape(-1, 3)


def _row_norms(x: FloatArray) -> FloatArray:
    """(n,) ``np.linalg.norm`` of each row (the same dot product per row)."""
    out: FloatArray = np.sqrt((x[:, None, :] @ x[:, :, None])[:, 0, 0])
    return out


def ik_newton_batch(
    arm: ArmGeometry,
    T_base_from_ee_goal: FloatArray,
    q_init: ArrayLike,
    iterations: int = 4,
    damping: float = 1e-3,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``ik_newton`` from each row of ``q_init`` (n, 6) towards one goal: (angles (n, 6),
    position errors (n,), attitude errors (n,)), each row as ``ik_newton`` gives it."""
    q = np.array(q_init, dtype=float).reshape(-1, 6)
    R_goal, p_goal = T_base_from_ee_goal[:3, :3], T_base_from_ee_goal[:3, 3]
    active = np.arange(q.shape[0])
    for _ in range(iterations):
        T, J = arm_jacobian_batch(arm, q[active])
        e = np.empty((active.size, 6))
        e[:, :3] = _rotvecs_to(R_goal, T[:, :3, :3])
        e[:, 3:] = p_goal - T[:, :3, 3]
        going = _row_norms(e) >= 1e-12  # the others stop here, as ik_newton's break
        active, J, e = active[going], J[going], e[going]
        if not active.size:
            break
        U, s, Vt = np.linalg.svd(J)
        # dls_solve's damping per row (threshold 1), on Python floats as there.
        lam2 = np.array(
            [0.0 if sm >= 1.0 else damping**2 * (1.0 - (sm / 1.0) ** 2) for sm in s[:, -1].tolist()]
        )
        scaled = (s / (s * s + lam2[:, None])) * (np.swapaxes(U, 1, 2) @ e[:, :, None])[..., 0]
        q[active] += (np.swapaxes(Vt, 1, 2) @ scaled[:, :, None])[..., 0]
    T, _ = arm_jacobian_batch(arm, q)
    dp = _row_norms(p_goal - T[:, :3, 3])
    dr = _row_norms(_rotvecs_to(R_goal, T[:, :3, :3]))
    return q, dp, dr
