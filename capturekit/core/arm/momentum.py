"""The chaser's momentum: its mass-matrix blocks (Eq. 5) and the free-floating base's motion.

The chaser's generalized velocity is ``[ω_b; v_b; Θ̇]`` (base twist of its CM in base axes,
then the six joint rates). Its mass matrix splits as

    M = [[H_b, H_bm], [H_bmᵀ, H_m]]   (Eq. 5).

If no external wrench acts on the base, its momentum rows ``H_b V_b + H_bm Θ̇`` stay
constant and the base reacts by ``ΔV_b = −H_b⁻¹ H_bm ΔΘ̇``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.config.scenario import ChaserConfig
from capturekit.core.spatial.frames import FloatArray, cross3, mat3_array, mat3_from_rotvec, skew


@dataclass(frozen=True)
class ChaserInertia:
    """The blocks of the chaser's mass matrix in base-axes coordinates (Eq. 5)."""

    H_b: FloatArray  # (6, 6) locked inertia about the base CM
    H_bm: FloatArray  # (6, 6) coupling
    H_m: FloatArray  # (6, 6) arm

    @classmethod
    def from_world(cls, M_world: ArrayLike, R_world_from_base: ArrayLike) -> ChaserInertia:
        """From a mass matrix whose base coordinates are the base twist in *world* axes
        (DART's FreeJoint): with S = diag(R, R), H_b = Sᵀ M_bb S and H_bm = Sᵀ M_bm."""
        M = np.asarray(M_world, dtype=float)
        R = np.asarray(R_world_from_base, dtype=float)
        S = np.zeros((6, 6))
        S[:3, :3] = S[3:, 3:] = R
        return cls(H_b=S.T @ M[:6, :6] @ S, H_bm=S.T @ M[:6, 6:], H_m=M[6:, 6:].copy())

    def base_reaction(self) -> FloatArray:
        """H_b⁻¹ H_bm: the base twist change per unit joint-rate change, free-floating."""
        return np.asarray(np.linalg.solve(self.H_b, self.H_bm), dtype=np.float64)


class MomentumModel:
    """The chaser's mass matrix blocks as functions of the joints, from Table I's masses
    and inertias and the chain (what DART's ``getMassMatrix`` gives, without DART): for
    planning ahead along a joint path, where no simulator state exists.

    Momentum about the base CM, base axes: link i's CM velocity is
    v_b + ω_b × r_i + Σ_{j≤i} k_j × (r_i − p_j) Θ̇_j and its angular velocity
    ω_b + Σ_{j≤i} k_j Θ̇_j; summing m_i v_i and I_i ω_i + m_i r_i × v_i gives the rows
    [L; P] = [H_b H_bm] [ω_b; v_b; Θ̇].
    """

    def __init__(self, chaser: ChaserConfig):
        from capturekit.core.config.scenario import inertia_matrix

        self.arm = ArmGeometry.from_config(chaser)
        self.m0 = float(chaser.base.mass)
        self.I0 = inertia_matrix(chaser.base.moments, chaser.base.products)
        self.m = np.array([link.mass for link in chaser.arm.links])
        self.I_link = np.array(
            [inertia_matrix(link.moments, link.products) for link in chaser.arm.links]
        )
        self.a = np.array([link.a for link in chaser.arm.links], dtype=float)
        self.total_mass = self.m0 + float(self.m.sum())

    def inertia(self, joint_angles_rad: ArrayLike) -> ChaserInertia:
        Ts = self.arm.link_transforms_batch(np.asarray(joint_angles_rad, dtype=float)[None, :])[0]
        R, p = Ts[:, :3, :3], Ts[:, :3, 3]
        k = R[:, :, 2]  # joint axes
        r = np.einsum("nij,nj->ni", R, self.a) + p  # link CMs
        I_w = np.einsum("nij,njk,nlk->nil", R, self.I_link, R)  # about the CMs, base axes
        m = self.m
        c = (m[:, None] * r).sum(axis=0)
        H_b = np.zeros((6, 6))
        L_w = self.I0.copy()
        for i in range(6):
            S = skew(r[i])
            L_w += I_w[i] - m[i] * S @ S
        H_b[:3, :3] = L_w
        H_b[:3, 3:] = skew(c)  # L from v_b: Σ m_i r_i × v_b
        H_b[3:, :3] = -skew(c)  # P from ω_b: Σ m_i ω_b × r_i
        H_b[3:, 3:] = self.total_mass * np.eye(3)
        H_bm = np.zeros((6, 6))
        H_m = np.zeros((6, 6))
        # Per link, its CM's Jacobian columns (linear, angular) for joints j ≤ i.
        for i in range(6):
            Jv = np.zeros((3, 6))
            Jw = np.zeros((3, 6))
            for j in range(i + 1):
                Jw[:, j] = k[j]
                Jv[:, j] = cross3(k[j], r[i] - p[j])
            H_bm[3:] += m[i] * Jv
            H_bm[:3] += I_w[i] @ Jw + m[i] * skew(r[i]) @ Jv
            H_m += m[i] * Jv.T @ Jv + Jw.T @ I_w[i] @ Jw
        return ChaserInertia(H_b=H_b, H_bm=H_bm, H_m=H_m)


def chaser_cm_offset(
    model: MomentumModel, joint_angles_rad: ArrayLike, joint_rates_rad_s: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """(c, ċ): the whole chaser's CM relative to the base CM, base axes, and its rate of
    change relative to the base (from the joints alone), m and m/s.

    c = Σ m_i r_i / M and ċ = Σ m_i J_v,i Θ̇ / M (the link CMs' Jacobian columns of
    ``MomentumModel.inertia``'s ``H_bm``). With no external force the chaser's CM moves
    uniformly, so the base CM's inertial velocity is that of the CM less ċ + ω_b × c: the
    base's translation the arm induces, from the encoders' angles and rates."""
    q = np.asarray(joint_angles_rad, dtype=float)
    qd = np.asarray(joint_rates_rad_s, dtype=float)
    Ts = model.arm.link_transforms_batch(q[None, :])[0]
    R, p = Ts[:, :3, :3], Ts[:, :3, 3]
    k = R[:, :, 2]  # joint axes
    r = np.einsum("nij,nj->ni", R, model.a) + p  # link CMs
    m = model.m
    c = (m[:, None] * r).sum(axis=0) / model.total_mass
    # ċ = Σ_i m_i Σ_{j≤i} k_j × (r_i − p_j) Θ̇_j / M: per joint j, the mass beyond it.
    c_dot = np.zeros(3)
    for j in range(6):
        beyond = m[j:]
        lever = (beyond[:, None] * (r[j:] - p[j])).sum(axis=0)
        c_dot += cross3(k[j], lever) * qd[j]
    return c, c_dot / model.total_mass


def predict_base_motion(
    model: MomentumModel,
    q_path: ArrayLike,
    times_s: ArrayLike,
    h0_body: ArrayLike | None = None,
) -> FloatArray:
    """(n, 4, 4) poses of the free-floating base along a joint path, relative to its pose
    at the first sample: the base moves so that the chaser's momentum stays ``h0_body``
    (``[L; P]`` about the base CM in the first sample's base axes; zero by default) while
    the joints follow ``q_path`` at ``times_s``. No external wrench acts on the chaser."""
    q = np.asarray(q_path, dtype=float)
    t = np.asarray(times_s, dtype=float)
    h0 = np.zeros(6) if h0_body is None else np.asarray(h0_body, dtype=float)
    out = np.tile(np.eye(4), (len(t), 1, 1))
    R, pos = np.eye(3), np.zeros(3)
    for n in range(1, len(t)):
        dt = t[n] - t[n - 1]
        if dt <= 0.0:
            out[n] = out[n - 1]
            continue
        qm = 0.5 * (q[n] + q[n - 1])
        qd = (q[n] - q[n - 1]) / dt
        inertia = model.inertia(qm)
        # The conserved momentum, about the moving base CM, in the current base axes.
        L0, P0 = h0[:3], h0[3:]
        L = L0 - cross3(pos, P0)
        h = np.concatenate([R.T @ L, R.T @ P0])
        V = np.linalg.solve(inertia.H_b, h - inertia.H_bm @ qd)
        R = R @ mat3_array(mat3_from_rotvec((V[:3] * dt).tolist()))
        pos = pos + R @ V[3:] * dt
        out[n, :3, :3], out[n, :3, 3] = R, pos
    return out


def feedforward_wrench(
    inertia: ChaserInertia,
    qd: FloatArray,
    qdd: FloatArray,
    V_b: FloatArray,
    dt: float,
    previous: tuple[FloatArray, FloatArray] | None,
    limit: FloatArray,
) -> tuple[FloatArray, float, tuple[FloatArray, FloatArray]]:
    """CP&C's feed-forward to the base for one control step: (``[τ; f]`` base axes about
    its CM, saturation scale α, the state for the next step).

    The wrench that keeps the base's twist ``V_b`` as it is while the arm follows the set
    point (rates ``qd``, accelerations ``qdd``): the rate of change of the momentum
    ``H_b(Θ) V_b + H_bm(Θ) Θ̇`` beyond what a base of constant inertia needs (by difference
    with ``previous``, the last step's ``(H_bm Θ̇, H_b)``; on the first step ḣ_arm = H_bm Θ̈),
    plus the transport term ω × (arm's share) of the rotating base axes. Clipped per axis to
    ``limit``, keeping its direction (scale α ≤ 1)."""
    h_arm = inertia.H_bm @ qd  # the arm's share of the momentum about the base CM
    if previous is None:  # first step: ḣ_arm = H_bm Θ̈
        previous = (h_arm - inertia.H_bm @ qdd * dt, inertia.H_b)
    h_arm_prev, H_b_prev = previous
    # d/dt (H_b V_b + H_bm Θ̇) with V_b held (its own change is the base controller's).
    dh = ((inertia.H_b - H_b_prev) @ V_b + h_arm - h_arm_prev) / dt
    w = V_b[:3]
    ff = dh + np.concatenate([cross3(w, h_arm[:3]), cross3(w, h_arm[3:])])
    scale = float(np.min(limit / np.maximum(np.abs(ff), 1e-12)))
    alpha = min(1.0, scale)
    return ff * alpha, alpha, (h_arm, inertia.H_b)
