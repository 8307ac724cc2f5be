"""The arm's joint-space dynamics from what the chaser measures: the mass-matrix blocks
(Eq. 5) and the Coriolis and centrifugal joint torques, without the simulator.

The arm's servo (``core.arm.servo``) needs, at each control step, the chaser's mass matrix
in base-axes coordinates ``[ω_b; v_b; Θ̇]`` and the joint torques that the velocities alone
call for (c_m: zero joint accelerations, the base's angular and linear acceleration zero).
In base axes both depend only on the joint angles Θ, the joint rates Θ̇ and the base's
angular rate ω_b — never on the base's attitude or its linear velocity (a rigid
translation adds no inertial force, and the equations have no preferred orientation
without gravity) — so the encoders and the gyro give all of it. DART's ``getMassMatrix``
and ``getCoriolisForces`` on the simulator's full true state give the same numbers
(``tests/core/arm/test_dynamics.py``: 1e-12).

``joint_space_dynamics`` evaluates Table I's chain (``MomentumModel``'s parameters) at once
for all links: the composite mass matrix from each link CM's Jacobian, and c_m by the
recursive Newton–Euler algorithm written as cumulative sums over the chain (outward:
link rates and accelerations; inward: the forces and moments each joint carries).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.arm.momentum import ChaserInertia, MomentumModel
from capturekit.core.spatial.frames import FloatArray

_LOWER = np.tril(np.ones((6, 6)))  # [i, j] = 1 where joint j moves link i
_I1, _I2 = [1, 2, 0], [2, 0, 1]


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise a × b of (..., 3) arrays (``np.cross`` costs several times more)."""
    out: FloatArray = a[..., _I1] * b[..., _I2] - a[..., _I2] * b[..., _I1]
    return out


def _skew_rows(v: FloatArray) -> FloatArray:
    """(n, 3, 3) cross-product matrices of the rows of ``v`` (n, 3)."""
    S = np.zeros((v.shape[0], 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -v[:, 2], v[:, 1]
    S[:, 1, 0], S[:, 1, 2] = v[:, 2], -v[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -v[:, 1], v[:, 0]
    return S


def _reverse_cumsum(x: FloatArray) -> FloatArray:
    """Row i: the sum of rows i… (what link i and the links beyond it carry)."""
    out: FloatArray = np.cumsum(x[::-1], axis=0)[::-1]
    return out


def joint_space_dynamics(
    model: MomentumModel,
    joint_angles_rad: ArrayLike,
    joint_rates_rad_s: ArrayLike,
    base_rate_body_rad_s: ArrayLike,
) -> tuple[ChaserInertia, FloatArray]:
    """(mass-matrix blocks in base-axes coordinates, c_m (6,) N·m) at Θ, Θ̇ and ω_b (base
    axes): the module docstring's two quantities, from the chain of ``model``."""
    q = np.asarray(joint_angles_rad, dtype=float)
    qd = np.asarray(joint_rates_rad_s, dtype=float)
    w0 = np.asarray(base_rate_body_rad_s, dtype=float)
    Ts = model.arm.link_transforms_batch(q[None, :])[0]
    R, p = Ts[:, :3, :3], Ts[:, :3, 3]  # link frames: joint i on its z axis
    k = R[:, :, 2]  # joint axes
    r = np.einsum("nij,nj->ni", R, model.a) + p  # link CMs
    I_w = R @ model.I_link @ R.transpose(0, 2, 1)  # about the CMs, base axes
    mass = model.m
    inertia = _mass_matrix(model, k, p, r, I_w)

    # Outward: link i's angular rate and acceleration, joint i's and CM i's acceleration,
    # with Θ̈ = 0 and the base's accelerations zero.
    kq = k * qd[:, None]
    w = w0 + np.cumsum(kq, axis=0)
    w_in = np.vstack([w0, w[:-1]])  # the rate of the body joint i sits on
    alpha = np.cumsum(_cross(w_in, kq), axis=0)
    alpha_in = np.vstack([np.zeros(3), alpha[:-1]])
    d = p - np.vstack([np.zeros(3), p[:-1]])  # joint i from joint i−1 (the base CM for i = 1)
    a_joint = np.cumsum(_cross(alpha_in, d) + _cross(w_in, _cross(w_in, d)), axis=0)
    rc = r - p
    a_cm = a_joint + _cross(alpha, rc) + _cross(w, _cross(w, rc))
    # Inward: the force and the moment about joint i that links i… need.
    F = mass[:, None] * a_cm
    N = np.einsum("nij,nj->ni", I_w, alpha) + _cross(w, np.einsum("nij,nj->ni", I_w, w))
    f_out = _reverse_cumsum(F)
    n_out = _reverse_cumsum(N + _cross(r, F)) - _cross(p, f_out)
    c_m: FloatArray = np.einsum("ni,ni->n", k, n_out)
    return inertia, c_m


def _mass_matrix(
    model: MomentumModel, k: FloatArray, p: FloatArray, r: FloatArray, I_w: FloatArray
) -> ChaserInertia:
    """``MomentumModel.inertia`` (the same sums), all links at once."""
    mass = model.m
    Jw = k.T[None, :, :] * _LOWER[:, None, :]  # (link, 3, joint)
    Jv = (_cross(k[None, :, :], r[:, None, :] - p[None, :, :]) * _LOWER[:, :, None]).transpose(
        0, 2, 1
    )
    mJv = mass[:, None, None] * Jv
    Sr = _skew_rows(r)
    c = mass @ r
    H_b = np.zeros((6, 6))
    H_b[:3, :3] = model.I0 + (I_w - mass[:, None, None] * Sr @ Sr).sum(axis=0)
    Sc = _skew_rows(c[None, :])[0]
    H_b[:3, 3:], H_b[3:, :3] = Sc, -Sc
    H_b[3:, 3:] = model.total_mass * np.eye(3)
    H_bm = np.empty((6, 6))
    H_bm[3:] = mJv.sum(axis=0)
    H_bm[:3] = (I_w @ Jw + Sr @ mJv).sum(axis=0)
    Jw_t = Jw.transpose(0, 2, 1)
    H_m = (Jv.transpose(0, 2, 1) @ mJv).sum(axis=0) + (Jw_t @ I_w @ Jw).sum(axis=0)
    return ChaserInertia(H_b=H_b, H_bm=H_bm, H_m=H_m)
