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

import math
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.arm.momentum import ChaserInertia, MomentumModel
from capturekit.core.spatial.frames import FloatArray, Mat3, mat3_tuple, mat3_vec

# Vectors of the six links are held component-major, (3, 6): a component is a basic-index
# view, and a cross product of all links is six products of 6-vectors (~5 µs), where
# ``np.cross`` or fancy indexing on (6, 3) rows costs several times more per call.
_LOWER = np.tril(np.ones((6, 6)))  # [i, j] = 1 where joint j moves link i


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """a × b over the leading axis of (3, ...) arrays."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _reverse_cumsum(x: FloatArray) -> FloatArray:
    """Column i: the sum of columns i… (what link i and the links beyond it carry)."""
    out: FloatArray = np.cumsum(x[:, ::-1], axis=1)[:, ::-1]
    return out


class _Chain:
    """The chain's constant parts from ``MomentumModel``, arranged for ``joint_space_dynamics``."""

    def __init__(self, model: MomentumModel):
        T0 = model.arm.T_parent_from_joint_zero
        self.R0 = [mat3_tuple(T[:3, :3]) for T in T0]
        self.t0 = [tuple(float(x) for x in T[:3, 3]) for T in T0]
        self.a = np.asarray(model.a, dtype=float)
        self.I_link = np.asarray(model.I_link, dtype=float)
        self.m = np.asarray(model.m, dtype=float)

    def frames(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(R (6, 3, 3), p (3, 6)): link frames in the base frame (``link_transforms``), on
        plain floats (six 3×3 products: numpy's dispatch would cost more than the sums)."""
        R_prev: Mat3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        p_prev = (0.0, 0.0, 0.0)
        Rs, ps = [], []
        for i, th in enumerate(q.tolist()):
            c, s = math.cos(th), math.sin(th)
            t = mat3_vec(R_prev, self.t0[i])
            p_prev = (p_prev[0] + t[0], p_prev[1] + t[1], p_prev[2] + t[2])
            a00, a01, a02, a10, a11, a12, a20, a21, a22 = _mat3_mat3(R_prev, self.R0[i])
            # (R_prev R0) Rz(θ): the first two columns turn by θ, the third stays.
            R_prev = (
                a00 * c + a01 * s, a01 * c - a00 * s, a02,
                a10 * c + a11 * s, a11 * c - a10 * s, a12,
                a20 * c + a21 * s, a21 * c - a20 * s, a22,
            )  # fmt: skip
            Rs.append(R_prev)
            ps.append(p_prev)
        return np.array(Rs).reshape(6, 3, 3), np.array(ps).T


def _mat3_mat3(A: Mat3, B: Mat3) -> Mat3:
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = A
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = B
    return (
        a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21,
        a00 * b02 + a01 * b12 + a02 * b22,
        a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21,
        a10 * b02 + a11 * b12 + a12 * b22,
        a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21,
        a20 * b02 + a21 * b12 + a22 * b22,
    )  # fmt: skip


class JointSpaceDynamics(Protocol):
    """What the arm's servo evaluates each control step: (mass-matrix blocks, c_m) at the
    measured joints, joint rates and base rate (``joint_space_dynamics``'s signature, the
    model bound). The simulator hands the servo a faster one on a dynamics library
    (``sim.arm_model.ArmModel``); this module's is the reference and the default."""

    def __call__(
        self,
        joint_angles_rad: ArrayLike,
        joint_rates_rad_s: ArrayLike,
        base_rate_body_rad_s: ArrayLike,
    ) -> tuple[ChaserInertia, FloatArray]: ...


_CHAINS: dict[int, tuple[MomentumModel, _Chain]] = {}


def _chain(model: MomentumModel) -> _Chain:
    hit = _CHAINS.get(id(model))
    if hit is None or hit[0] is not model:
        hit = (model, _Chain(model))
        _CHAINS[id(model)] = hit
    return hit[1]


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
    w0 = np.asarray(base_rate_body_rad_s, dtype=float)[:, None]
    ch = _chain(model)
    R, p = ch.frames(q)  # link frames: joint i on its z axis
    k = R[:, :, 2].T  # (3, 6) joint axes
    r = np.einsum("nij,nj->in", R, ch.a) + p  # (3, 6) link CMs
    I_w = R @ ch.I_link @ R.transpose(0, 2, 1)  # (6, 3, 3) about the CMs, base axes
    inertia = _mass_matrix(model, k, p, r, I_w)

    # Outward: link i's angular rate and acceleration, joint i's and CM i's acceleration,
    # with Θ̈ = 0 and the base's accelerations zero.
    kq = k * qd
    w = w0 + np.cumsum(kq, axis=1)
    w_in = np.concatenate([w0, w[:, :-1]], axis=1)  # the rate of the body joint i sits on
    alpha = np.cumsum(_cross(w_in, kq), axis=1)
    alpha_in = np.concatenate([np.zeros((3, 1)), alpha[:, :-1]], axis=1)
    d = np.diff(p, axis=1, prepend=0.0)  # joint i from joint i−1 (the base CM for i = 1)
    a_joint = np.cumsum(_cross(alpha_in, d) + _cross(w_in, _cross(w_in, d)), axis=1)
    rc = r - p
    a_cm = a_joint + _cross(alpha, rc) + _cross(w, _cross(w, rc))
    # Inward: the force and the moment about joint i that links i… need.
    F = ch.m * a_cm
    N = _per_link(I_w, alpha) + _cross(w, _per_link(I_w, w))
    f_out = _reverse_cumsum(F)
    n_out = _reverse_cumsum(N + _cross(r, F)) - _cross(p, f_out)
    c_m: FloatArray = (k * n_out).sum(axis=0)
    return inertia, c_m


def _per_link(M: FloatArray, v: FloatArray) -> FloatArray:
    """(3, 6): each link's (3, 3) matrix of ``M`` (6, 3, 3) times its column of ``v``."""
    out: FloatArray = (M @ v.T[:, :, None])[:, :, 0].T
    return out


def _skew(v: FloatArray) -> FloatArray:
    """(n, 3, 3) cross-product matrices of the columns of a (3, n) array."""
    S = np.zeros((v.shape[1], 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -v[2], v[1]
    S[:, 1, 0], S[:, 1, 2] = v[2], -v[0]
    S[:, 2, 0], S[:, 2, 1] = -v[1], v[0]
    return S


def _mass_matrix(
    model: MomentumModel, k: FloatArray, p: FloatArray, r: FloatArray, I_w: FloatArray
) -> ChaserInertia:
    """``MomentumModel.inertia`` (the same sums), all links at once."""
    mass = np.asarray(model.m, dtype=float)
    Jw = k[None, :, :] * _LOWER[:, None, :]  # (link, 3, joint)
    # Jv[i, :, j] = k_j × (r_i − p_j) for j ≤ i.
    Jv = _cross(k[:, None, :], r[:, :, None] - p[:, None, :]).transpose(1, 0, 2)
    Jv *= _LOWER[:, None, :]
    mJv = mass[:, None, None] * Jv
    Sr = _skew(r)
    c = r @ mass
    H_b = np.zeros((6, 6))
    H_b[:3, :3] = model.I0 + (I_w - mass[:, None, None] * Sr @ Sr).sum(axis=0)
    Sc = _skew(c[:, None])[0]
    H_b[:3, 3:], H_b[3:, :3] = Sc, -Sc
    H_b[3:, 3:] = model.total_mass * np.eye(3)
    H_bm = np.empty((6, 6))
    H_bm[3:] = mJv.sum(axis=0)
    H_bm[:3] = (I_w @ Jw + Sr @ mJv).sum(axis=0)
    Jw_t = Jw.transpose(0, 2, 1)
    H_m = (Jv.transpose(0, 2, 1) @ mJv).sum(axis=0) + (Jw_t @ I_w @ Jw).sum(axis=0)
    return ChaserInertia(H_b=H_b, H_bm=H_bm, H_m=H_m)
