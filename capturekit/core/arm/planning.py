"""Planning of the free-floating arm's capture motion (Section 5.2, ref. 25 in spirit).

Frames and orderings. Everything here is in the chaser base's CM frame (Σ_R1 has the same
axes, Eq. 44): positions in the base frame, twists ``[ω; v]`` in base axes (DART's order,
angular first). The chaser's generalized velocity is ``[ω_b; v_b; Θ̇]``: the base twist
(of its CM) then the six joint rates. Its mass matrix in these coordinates splits as

    M = [[H_b, H_bm], [H_bmᵀ, H_m]]   (Eq. 5),

and Σ_E's twist is ``J_b V_b + J_m Θ̇`` (Eq. 1). If no external wrench acts on the base,
its momentum rows ``H_b V_b + H_bm Θ̇`` stay constant, the base reacts by
``ΔV_b = −H_b⁻¹ H_bm ΔΘ̇``, and Σ_E moves by the generalized Jacobian (Umetani–Yoshida)

    J* = J_m − J_b H_b⁻¹ H_bm.

The plan (``CapturePlanner``), from the start of the capture:

1. **Reach** (joint space): from the current joints to the pre-grasp pose (the grasp pose
   moved back along the tool axis by ``pregrasp_standoff``) as the target is *predicted*
   to be when the reach ends. The path is the straight joint-space line bowed by
   ``sin(πs)·b`` with a bias ``b`` on the shoulder and elbow; the IK branch and the bias are
   chosen for the shortest time that keeps ``reach_clearance`` from the target and
   ``base_clearance`` from the base (checked along the path on a sphere model of the arm
   against the target's boxes, at the predicted target poses). The time scaling is a
   trapezoid with sine-squared acceleration ramps within the joint rate and acceleration
   limits. Each new target estimate re-solves the end joints (a few Newton steps).
2. **Approach** (Cartesian): straight along the grasp axis from the pre-grasp to the grasp
   pose, with the same time scaling, by resolved-rate control (closed-loop inverse
   kinematics on the planned joints, damped least squares near singularities) tracking
   the moving grasp pose predicted from the target estimate.
3. **Settle**: the grasp pose is held until the estimated error and relative velocity are
   within the grasp tolerances; then the planner is ``READY`` (the gripper closes).

The two planners (Section 5.3):

- ``separated``: the arm plans on a fixed base (J_m), no feed-forward to the base.
- ``cpc``: the base controller gets the wrench that keeps the base still given the planned
  joint motion (``feedforward_wrench``: the rate of the arm's share of the momentum),
  within ``feedforward_max_*``; the arm's resolved-rate step predicts the base motion that
  this feed-forward does not cancel (a fraction 1−α of the reaction, α its saturation
  scale) and plans through ``J_m − (1−α) J_b H_b⁻¹ H_bm``: J_m when the feed-forward is
  within its limits, the generalized Jacobian J* when there is none.
"""

from __future__ import annotations

import enum
import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from capturekit.core.arm.capture import T_cap_from_grasp, T_cap_from_pregrasp
from capturekit.core.arm.kinematics import ArmGeometry, solve_ik
from capturekit.core.config.scenario import (
    CaptureArmConfig,
    ChaserConfig,
    GraspConfig,
    PlannerKind,
    Scenario,
)
from capturekit.core.spatial.frames import (
    FloatArray,
    cross3,
    invert_transform,
    mat3_array,
    mat3_from_rotvec,
    mat3_tuple,
    rotvec_from_mat3,
    skew,
    transform,
)
from capturekit.core.spatial.geometry import Solid, SolidKind, target_solids, target_support_frames

# ---- kinematics and dynamics -------------------------------------------------------------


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


# ---- the target's motion ------------------------------------------------------------------


@dataclass(frozen=True)
class TargetEstimate:
    """What the chaser knows of Σ_Cap at ``time_s``: its pose in Σ_R1 and its rates relative
    to Σ_R1 in R1 axes (the rate of its R1 coordinates; ω of R_r1_cap: Ṙ = [ω]× R), and the
    point the target turns about (its CM, from the target's geometry) in Σ_Cap."""

    time_s: float
    T_r1_from_cap: FloatArray  # (4, 4)
    velocity_in_r1: FloatArray  # (3,) of Σ_Cap's origin
    omega_in_r1: FloatArray  # (3,)
    centre_in_cap: FloatArray  # (3,)

    @classmethod
    def from_r2(
        cls,
        time_s: float,
        T_r1_from_r2: ArrayLike,
        velocity_r2_in_r1: ArrayLike,
        omega_in_r1: ArrayLike,
        T_r2_from_cap: ArrayLike,
        centre_in_cap: ArrayLike,
    ) -> TargetEstimate:
        """From Σ_R2's relative state (what the navigation estimates)."""
        T_r1_r2 = np.asarray(T_r1_from_r2, dtype=float)
        T = T_r1_r2 @ np.asarray(T_r2_from_cap, dtype=float)
        w = np.asarray(omega_in_r1, dtype=float)
        v = np.asarray(velocity_r2_in_r1, dtype=float) + cross3(w, T[:3, 3] - T_r1_r2[:3, 3])
        return cls(time_s, T, v, w.copy(), np.asarray(centre_in_cap, dtype=float))

    def predict_poses(self, times_s: ArrayLike) -> FloatArray:
        """(n, 4, 4) ``T_r1_from_cap`` at several times (``predict``'s poses, vectorised)."""
        tau = np.asarray(times_s, dtype=float) - self.time_s
        R0, p0 = self.T_r1_from_cap[:3, :3], self.T_r1_from_cap[:3, 3]
        w = self.omega_in_r1
        c0 = R0 @ self.centre_in_cap + p0
        v_c = self.velocity_in_r1 + cross3(w, c0 - p0)
        dR = Rotation.from_rotvec(tau[:, None] * w[None, :]).as_matrix()
        out = np.tile(np.eye(4), (len(tau), 1, 1))
        out[:, :3, :3] = dR @ R0
        out[:, :3, 3] = c0 + tau[:, None] * v_c + dR @ (p0 - c0)
        return out

    def predict(self, time_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(T_r1_from_cap, velocity of Σ_Cap's origin, ω) at ``time_s``: the relative motion
        held as a constant screw, the target turning about its centre at ω while the
        centre moves at constant velocity."""
        tau = time_s - self.time_s
        R0, p0 = self.T_r1_from_cap[:3, :3], self.T_r1_from_cap[:3, 3]
        w = self.omega_in_r1
        c0 = R0 @ self.centre_in_cap + p0
        v_c = self.velocity_in_r1 + cross3(w, c0 - p0)
        dR = mat3_array(mat3_from_rotvec((w * tau).tolist()))
        c = c0 + v_c * tau
        p = c + dR @ (p0 - c0)
        return transform(dR @ R0, p), v_c + cross3(w, p - c), w.copy()


# ---- time scaling -------------------------------------------------------------------------


@dataclass(frozen=True)
class SmoothProfile:
    """Rest-to-rest motion over a distance with bounded speed and acceleration: cruise at
    ``v`` between two ramps whose acceleration is ``a_peak sin²(π t / t_ramp)`` (smooth, so
    the commanded torques have no steps)."""

    distance: float
    v: float
    t_ramp: float

    @classmethod
    def fit(cls, distance: float, v_max: float, a_max: float) -> SmoothProfile:
        """Shortest such profile with speed ≤ ``v_max`` and peak acceleration ≤ ``a_max``."""
        if distance <= 0.0:
            return cls(0.0, 0.0, 0.0)
        v = v_max
        if distance < 2.0 * v * v / a_max:  # no cruise: the ramps meet
            v = math.sqrt(0.5 * distance * a_max)
        return cls(distance, v, 2.0 * v / a_max)

    @property
    def duration_s(self) -> float:
        return self.distance / self.v + self.t_ramp if self.distance > 0.0 else 0.0

    def at(self, t: float) -> tuple[float, float, float]:
        """(position, speed, acceleration) at time t from the start (held outside)."""
        if self.distance <= 0.0 or t <= 0.0:
            return (
                (0.0, 0.0, 0.0) if t <= 0.0 or self.distance <= 0.0 else (self.distance, 0.0, 0.0)
            )
        T, tr, v = self.duration_s, self.t_ramp, self.v
        if t >= T:
            return self.distance, 0.0, 0.0
        a_peak = 2.0 * v / tr
        w = 2.0 * math.pi / tr

        def ramp(u: float) -> tuple[float, float, float]:
            # Accelerating ramp, u ∈ [0, t_ramp]: a = a_peak sin²(πu/tr).
            acc = 0.5 * a_peak * (1.0 - math.cos(w * u))
            vel = 0.5 * a_peak * (u - math.sin(w * u) / w)
            pos = 0.5 * a_peak * (0.5 * u * u + (math.cos(w * u) - 1.0) / (w * w))
            return pos, vel, acc

        if t < tr:
            return ramp(t)
        if t <= T - tr:
            return 0.5 * v * tr + v * (t - tr), v, 0.0
        pos, vel, acc = ramp(T - t)
        return self.distance - pos, vel, -acc


# ---- clearance model ----------------------------------------------------------------------


@dataclass(frozen=True)
class _Box:
    name: str
    T_parent_from_box: FloatArray
    half: FloatArray


def _capsule_points(p0: FloatArray, p1: FloatArray, radius: float, spacing: float) -> FloatArray:
    """Sphere centres along a segment, inset by the radius at both ends (a capsule that
    ends where the cylinder does)."""
    d = p1 - p0
    length = float(np.linalg.norm(d))
    inset = min(radius, 0.5 * length)
    a, b = p0 + d / max(length, 1e-12) * inset, p1 - d / max(length, 1e-12) * inset
    n = max(2, math.ceil(float(np.linalg.norm(b - a)) / spacing) + 1)
    out: FloatArray = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    return out


def _box_distance(points: FloatArray, box: _Box) -> FloatArray:
    """Distance of points (..., 3) in the box's parent frame to the box (negative inside)."""
    R, t = box.T_parent_from_box[:3, :3], box.T_parent_from_box[:3, 3]
    local = np.abs((points - t) @ R) - box.half
    outside = np.linalg.norm(np.maximum(local, 0.0), axis=-1)
    inside = np.minimum(local.max(axis=-1), 0.0)
    out: FloatArray = outside + inside
    return out


def _boxes_of(solids: list[Solid]) -> list[_Box]:
    boxes = []
    for s in solids:
        if s.kind is not SolidKind.BOX:
            raise ValueError(f"clearance model: {s.name} is not a box")
        boxes.append(_Box(s.name, s.T_body_from_solid, 0.5 * np.asarray(s.size, dtype=float)))
    return boxes


@dataclass(frozen=True)
class Clearance:
    """Smallest distances of the arm model from the target and from the base (m)."""

    target_m: float
    base_m: float
    grasped_bar_m: float  # from the solid the gripper closes on
    other_target_m: float  # from the rest of the target


class ClearanceModel:
    """Spheres along the arm's links and fingers against the target's and the base's boxes.

    Each link cylinder of ``core.geometry.chaser_solids`` becomes a capsule of spheres 1 cm
    apart; each finger three lines of spheres of its half-thickness. The distances are
    those of the sphere surfaces to the boxes, exact up to the sampling (≤ 1 mm here). The
    base is checked against links 2–6 (link 1 is the shoulder module on it).
    """

    def __init__(self, scenario: Scenario, spacing_m: float = 0.01):
        chaser, target = scenario.chaser, scenario.target
        arm = ArmGeometry.from_config(chaser)
        ends = [*(T0[:3, 3] for T0 in arm.T_parent_from_joint_zero[1:]), arm.T_link6_from_ee[:3, 3]]
        T_l6_e = arm.T_link6_from_ee
        g = chaser.gripper
        palm = T_l6_e[:3, :3] @ np.array([0.0, 0.0, -g.palm_offset]) + T_l6_e[:3, 3]
        ends[-1] = palm
        pts, radii, link = [], [], []
        for i, (lk, com, end) in enumerate(
            zip(chaser.arm.links, arm.com_in_link, ends, strict=True)
        ):
            for p0, p1 in ((np.zeros(3), np.asarray(com)), (np.asarray(com), end)):
                if np.linalg.norm(p1 - p0) < 1e-6:
                    continue
                c = _capsule_points(p0, p1, lk.radius, spacing_m)
                pts.append(c)
                radii.append(np.full(len(c), lk.radius))
                link.append(np.full(len(c), i))
        half_t = 0.5 * g.finger_thickness
        y_mid = g.finger_gap + half_t
        for side in (-1.0, 1.0):
            for x in np.linspace(-0.5 * g.finger_width + half_t, 0.5 * g.finger_width - half_t, 3):
                a = np.array([x, side * y_mid, -g.palm_offset])
                b = a + np.array([0.0, 0.0, g.finger_length])
                c = _capsule_points(a, b, half_t, spacing_m)
                c = c @ T_l6_e[:3, :3].T + T_l6_e[:3, 3]
                pts.append(c)
                radii.append(np.full(len(c), half_t))
                link.append(np.full(len(c), 5))
        self.arm = arm
        self._pts_local = np.vstack(pts)
        self._radii = np.concatenate(radii)
        self._link = np.concatenate(link).astype(int)
        self._base_mask = self._link >= 1
        self._base_box = _Box("base", np.eye(4), 0.5 * np.asarray(chaser.base.size, dtype=float))
        self.target_boxes = _boxes_of(target_solids(target))
        # The solid the gripper closes on: the one nearest Σ_Cap's origin.
        cap = target_support_frames(target).T_w_from_cap[:3, 3]
        d = [float(_box_distance(cap[None, :], b)[0]) for b in self.target_boxes]
        self.grasped_index = int(np.argmin(d))

    @property
    def n_spheres(self) -> int:
        return len(self._radii)

    def sphere_centres(self, joint_angles_rad: ArrayLike) -> FloatArray:
        """(n, N, 3) sphere centres in the base frame for joint rows (n, 6)."""
        q = np.atleast_2d(np.asarray(joint_angles_rad, dtype=float))
        Ts = self.arm.link_transforms_batch(q)  # (n, 6, 4, 4)
        T = Ts[:, self._link]  # (n, N, 4, 4)
        R, t = T[..., :3, :3], T[..., :3, 3]
        out: FloatArray = np.einsum("nkij,kj->nki", R, self._pts_local) + t
        return out

    def clearance(
        self, joint_angles_rad: ArrayLike, T_base_from_target: ArrayLike
    ) -> list[Clearance]:
        """Clearances for each joint row, the target at ``T_base_from_target`` — one (4, 4)
        for all rows or (n, 4, 4), one per row."""
        P = self.sphere_centres(joint_angles_rad)
        n = P.shape[0]
        T_bt = np.asarray(T_base_from_target, dtype=float)
        if T_bt.ndim == 2:
            T_bt = np.broadcast_to(T_bt, (n, 4, 4))
        T_tb = invert_transform(T_bt)
        P_t = np.einsum("nij,nkj->nki", T_tb[:, :3, :3], P) + T_tb[:, None, :3, 3]
        d_t = np.stack([_box_distance(P_t, b) - self._radii for b in self.target_boxes])
        d_base = _box_distance(P[:, self._base_mask], self._base_box) - self._radii[self._base_mask]
        grasped = d_t[self.grasped_index].min(axis=1)
        others = np.delete(d_t, self.grasped_index, axis=0).min(axis=(0, 2))
        return [
            Clearance(
                target_m=float(min(grasped[k], others[k])),
                base_m=float(d_base[k].min()),
                grasped_bar_m=float(grasped[k]),
                other_target_m=float(others[k]),
            )
            for k in range(n)
        ]


# ---- the plan -----------------------------------------------------------------------------


class CapturePhase(enum.Enum):
    """Where the capture stands."""

    IDLE = "idle"  # not started: the arm is held at Θ0
    REACH = "reach"  # joint-space motion to the pre-grasp pose
    APPROACH = "approach"  # straight along the grasp axis to the grasp pose
    SETTLE = "settle"  # at the grasp pose, waiting for the tolerances
    READY = "ready"  # within the tolerances: close the gripper
    CAPTURED = "captured"
    FAILED = "failed"


@dataclass(frozen=True)
class ArmLimits:
    q_min: FloatArray
    q_max: FloatArray
    qd_max: FloatArray
    qdd_max: FloatArray

    @classmethod
    def from_config(cls, cfg: CaptureArmConfig) -> ArmLimits:
        return cls(
            q_min=np.radians(cfg.joint_min_deg),
            q_max=np.radians(cfg.joint_max_deg),
            qd_max=np.radians(cfg.max_rate_deg_s),
            qdd_max=np.radians(cfg.max_acceleration_deg_s2),
        )


@dataclass(frozen=True)
class ReachPlan:
    """q(t) = q0 + s(t)·(q1 − q0) + sin(π s(t))·bias, s from a ``SmoothProfile`` of length 1."""

    t0_s: float
    q0: FloatArray
    q1: FloatArray
    bias: FloatArray
    profile: SmoothProfile
    min_clearance: Clearance

    @property
    def t_end_s(self) -> float:
        return self.t0_s + self.profile.duration_s

    def at(
        self, time_s: float, q1_rate: FloatArray | None = None, q1_acc: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(q, q̇, q̈) at ``time_s``, with the end joints ``q1`` moving at ``q1_rate`` and
        ``q1_acc`` (re-targeting) if given."""
        s, sd, sdd = self.profile.at(time_s - self.t0_s)
        q, qd, qdd = self.at_progress(s, sd, sdd)
        if q1_rate is not None and q1_acc is not None:
            qd = qd + s * q1_rate
            qdd = qdd + 2.0 * sd * q1_rate + s * q1_acc
        return q, qd, qdd

    def at_progress(
        self, s: float, sd: float = 0.0, sdd: float = 0.0
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        d = self.q1 - self.q0
        sn, cs = math.sin(math.pi * s), math.cos(math.pi * s)
        dq_ds = d + math.pi * cs * self.bias
        d2q_ds2 = -(math.pi**2) * sn * self.bias
        return self.q0 + s * d + sn * self.bias, dq_ds * sd, dq_ds * sdd + d2q_ds2 * sd * sd


def _reach_profile(delta: FloatArray, bias: FloatArray, limits: ArmLimits) -> SmoothProfile | None:
    """Fastest s-profile whose joint rates and accelerations stay within the limits.

    |dq/ds| ≤ |Δ| + π|b| and |d²q/ds²| ≤ π²|b| bound q̇ = q' ṡ and q̈ = q' s̈ + q'' ṡ².
    """
    g1 = np.abs(delta) + math.pi * np.abs(bias)
    g2 = math.pi**2 * np.abs(bias)
    if g1.max() < 1e-12:
        return SmoothProfile(0.0, 0.0, 0.0)
    sd_max = float(np.min(limits.qd_max / np.maximum(g1, 1e-12)))
    # Share the acceleration budget: the ramp's peak s̈ and the centripetal q'' ṡ² term.
    for _ in range(30):
        room = limits.qdd_max - g2 * sd_max * sd_max
        if room.min() > 0.2 * limits.qdd_max.min():
            break
        sd_max *= 0.8
    else:
        return None
    sdd_max = float(np.min(room / np.maximum(g1, 1e-12)))
    return SmoothProfile.fit(1.0, sd_max, sdd_max)


def _wrap_near(q: FloatArray, ref: FloatArray, limits: ArmLimits) -> list[FloatArray]:
    """Representations of q (mod 2π per joint) within the limits: for joints 2–6 the one
    nearest ``ref``; for joint 1 the nearest two (both ways round)."""
    options: list[list[float]] = []
    for j in range(6):
        cands = [
            q[j] + 2.0 * math.pi * k
            for k in range(-3, 4)
            if limits.q_min[j] <= q[j] + 2.0 * math.pi * k <= limits.q_max[j]
        ]
        cands.sort(key=lambda x, j=j: abs(x - ref[j]))  # type: ignore[misc]
        options.append(cands[: 2 if j == 0 else 1])
    if any(not o for o in options):
        return []
    return [np.array(c) for c in itertools.product(*options)]


@dataclass
class _ClikState:
    q: FloatArray
    qd: FloatArray
    alpha: float = 1.0  # feed-forward saturation scale of the last step (CP&C)


@dataclass
class PlannerEvents:
    """Times and outcome the planner records (``None`` until they happen)."""

    started_s: float | None = None
    reach_end_s: float | None = None
    approach_end_s: float | None = None
    ready_s: float | None = None
    captured_s: float | None = None
    failed_s: float | None = None
    failure_reason: str | None = None
    reach_clearance: Clearance | None = None
    grasp_error_estimate: FloatArray | None = None  # at READY, Σ_Cap axes [m; rad]
    notes: list[str] = field(default_factory=list)


class CapturePlanner:
    """The arm's capture plan and its resolved-rate execution (module docstring).

    Use: ``start(t, q, estimate)``; then at each control step ``step(...)`` for the joint
    set point and, with CP&C, ``feedforward_wrench`` for the base; ``update_target`` with
    each new estimate. ``phase`` becomes ``READY`` when the gripper may close; the caller
    then reports ``mark_captured`` or ``fail``.
    """

    def __init__(self, scenario: Scenario, planner: PlannerKind, control_dt_s: float):
        self.scenario = scenario
        self.kind = planner
        self.cfg: CaptureArmConfig = scenario.capture.arm
        self.grasp_cfg: GraspConfig = scenario.capture.grasp
        self.dt = float(control_dt_s)
        self.arm = ArmGeometry.from_config(scenario.chaser)
        self.limits = ArmLimits.from_config(self.cfg)
        frames = target_support_frames(scenario.target)
        self.T_target_from_cap = frames.T_w_from_cap
        self.T_cap_from_target = invert_transform(frames.T_w_from_cap)
        self.centre_in_cap = self.T_cap_from_target[:3, 3].copy()
        self.T_cap_from_grasp = T_cap_from_grasp(scenario.capture)
        self.T_cap_from_pregrasp = T_cap_from_pregrasp(
            self.T_cap_from_grasp, self.cfg.pregrasp_standoff
        )
        self.clearance_model = ClearanceModel(scenario)
        self.free_floating = planner is PlannerKind.FREE_FLOATING
        self.momentum = MomentumModel(scenario.chaser)
        self._V_b = np.zeros(6)  # last base twist [ω; v], base axes
        self._last_base_turn_deg = 0.0
        self.phase = CapturePhase.IDLE
        self.events = PlannerEvents()
        self.estimate: TargetEstimate | None = None
        self.reach: ReachPlan | None = None
        self.approach = SmoothProfile.fit(
            self.cfg.pregrasp_standoff, self.cfg.approach_speed, self.cfg.approach_acceleration
        )
        self._clik: _ClikState | None = None
        self._q1_goal = np.zeros(6)
        self._q1_rate = np.zeros(6)
        self._hold_q: FloatArray | None = None
        self._qdd = np.zeros(6)
        self._setpoint: tuple[FloatArray, FloatArray, FloatArray] | None = None
        self._ff_prev: tuple[FloatArray, FloatArray] | None = None  # (H_bm Θ̇, H_b)
        self._ff = np.zeros(6)
        self._last_error = np.full(6, np.nan)

    # ---- poses from the estimate ------------------------------------------------------

    def T_base_from_cap(self, time_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Predicted Σ_Cap in the base frame and its rates (base = R1 axes) at ``time_s``."""
        assert self.estimate is not None
        T_r1_cap, v, w = self.estimate.predict(time_s)
        return self.arm.T_base_from_r1 @ T_r1_cap, v, w

    def T_base_from_cap_batch(self, times_s: ArrayLike) -> FloatArray:
        """(n, 4, 4) predicted Σ_Cap in the base frame at several times."""
        assert self.estimate is not None
        out: FloatArray = self.arm.T_base_from_r1 @ self.estimate.predict_poses(times_s)
        return out

    def _reference(self, time_s: float) -> tuple[FloatArray, FloatArray]:
        """Σ_E's reference pose (base frame) and twist ``[ω; v]`` on the approach line."""
        assert self.events.reach_end_s is not None
        T_b_cap, v_cap, w = self.T_base_from_cap(time_s)
        sigma, sigma_d, _ = self.approach.at(time_s - self.events.reach_end_s)
        back = self.cfg.pregrasp_standoff - sigma
        T_cap_ee = self.T_cap_from_grasp @ transform(np.eye(3), [0.0, 0.0, -back])
        T_ref = T_b_cap @ T_cap_ee
        axis = T_ref[:3, 2]
        v_ref = v_cap + cross3(w, T_ref[:3, 3] - T_b_cap[:3, 3]) + axis * sigma_d
        return T_ref, np.concatenate([w, v_ref])

    # ---- start and re-targeting --------------------------------------------------------

    def start(
        self,
        time_s: float,
        q_rad: ArrayLike,
        estimate: TargetEstimate,
        base_twist_body: ArrayLike | None = None,
    ) -> None:
        """Plan the reach from joints ``q_rad`` (at rest) with the target estimate at hand;
        ``base_twist_body`` (``[ω; v]``, base axes) matters to the free-floating plan."""
        self.estimate = estimate
        if base_twist_body is not None:
            self._V_b = np.asarray(base_twist_body, dtype=float).copy()
        self.events = PlannerEvents(started_s=time_s)
        q0 = np.asarray(q_rad, dtype=float).copy()
        self._hold_q = q0.copy()
        try:
            self.reach = self._plan_reach(time_s, q0)
        except _PlanningError as exc:
            self.fail(time_s, str(exc))
            return
        self.events.reach_clearance = self.reach.min_clearance
        self._q1_goal = self.reach.q1.copy()
        self._q1_rate = np.zeros(6)
        self.phase = CapturePhase.REACH

    def update_target(self, estimate: TargetEstimate) -> None:
        """A new target estimate: the predictions use it from now on; during the reach
        it re-solves the end joints for the new predicted pre-grasp pose, which the
        reach's end then follows through a critically damped filter (``retarget_*``),
        so that the joint set point stays smooth."""
        self.estimate = estimate
        if self.phase is not CapturePhase.REACH or self.reach is None:
            return
        if self.free_floating:
            t_now = max(estimate.time_s, self.reach.t0_s)
            times = np.linspace(t_now, self.reach.t_end_s, 41)
            goal = self._free_floating_goal(self.reach, times, self._momentum_now())[0]
        else:
            goal = self._pregrasp_goal(self.reach.t_end_s)
        q1, dp, dr = ik_newton(self.arm, goal, self._q1_goal)
        if dp > 1e-4 or dr > 1e-3:
            return  # keep the old end; the approach's feedback absorbs the difference
        self._q1_goal = np.clip(q1, self.limits.q_min, self.limits.q_max)

    def _retarget_step(self) -> tuple[FloatArray, FloatArray]:
        """Advance the reach's end joints one control step towards their goal: returns
        their rate and acceleration."""
        assert self.reach is not None
        wf = self.cfg.retarget_bandwidth_rad_s
        v_max = math.radians(self.cfg.retarget_max_rate_deg_s)
        acc = wf * wf * (self._q1_goal - self.reach.q1) - 2.0 * wf * self._q1_rate
        rate = np.clip(self._q1_rate + acc * self.dt, -v_max, v_max)
        acc = (rate - self._q1_rate) / self.dt
        self._q1_rate = rate
        r = self.reach
        q1 = np.clip(r.q1 + rate * self.dt, self.limits.q_min, self.limits.q_max)
        self.reach = ReachPlan(r.t0_s, r.q0, q1, r.bias, r.profile, r.min_clearance)
        return rate, acc

    def _pregrasp_goal(self, time_s: float) -> FloatArray:
        T_b_cap, _, _ = self.T_base_from_cap(time_s)
        return T_b_cap @ self.T_cap_from_pregrasp

    def _momentum_now(self) -> FloatArray:
        """The chaser's momentum ``[L; P]`` about the base CM in base axes, from the last
        base twist and joint set point (the momentum model)."""
        q, qd = (
            (self._setpoint[0], self._setpoint[1])
            if self._setpoint is not None
            else (self._hold_q if self._hold_q is not None else np.zeros(6), np.zeros(6))
        )
        inertia = self.momentum.inertia(q)
        out: FloatArray = inertia.H_b @ self._V_b + inertia.H_bm @ qd
        return out

    def _inertial_estimate(self) -> TargetEstimate:
        """The target's motion in the frame of the base at the estimate's time, frozen
        there: its relative rates plus the base's own twist (free-floating prediction)."""
        assert self.estimate is not None
        e = self.estimate
        w_b, v_b = self._V_b[:3], self._V_b[3:]
        p_base = (self.arm.T_base_from_r1 @ e.T_r1_from_cap)[:3, 3]
        return TargetEstimate(
            e.time_s,
            e.T_r1_from_cap,
            e.velocity_in_r1 + v_b + cross3(w_b, p_base),
            e.omega_in_r1 + w_b,
            e.centre_in_cap,
        )

    def _free_floating_goal(
        self, reach: ReachPlan, times: FloatArray, h0_body: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """(pre-grasp goal in the base frame predicted for the reach's end, Σ_Cap in the
        predicted base frame at each of ``times``) when the base floats: its motion from
        ``times[0]`` along the planned joints keeps the momentum ``h0_body``."""
        q_path = np.array([reach.at(t)[0] for t in times])
        T_f_b = predict_base_motion(self.momentum, q_path, times, h0_body)
        self._last_base_turn_deg = math.degrees(
            float(np.linalg.norm(Rotation.from_matrix(T_f_b[-1, :3, :3]).as_rotvec()))
        )
        T_f_cap = self.arm.T_base_from_r1 @ self._inertial_estimate().predict_poses(times)
        T_b_cap = invert_transform(T_f_b) @ T_f_cap
        return T_b_cap[-1] @ self.T_cap_from_pregrasp, T_b_cap

    def _ik_candidates(self, goal: FloatArray, q0: FloatArray) -> list[FloatArray]:
        seeds = [q0]
        for d1, flip in itertools.product((0.0, math.pi), (False, True)):
            s = q0.copy()
            s[0] += d1
            if flip:
                s[3] += math.pi
                s[4] = -s[4]
                s[5] += math.pi
            seeds.append(s)
        rng = np.random.default_rng(0)
        seeds += list(rng.uniform(-math.pi, math.pi, (8, 6)))
        sols: list[FloatArray] = []
        for seed in seeds:
            q, dp, dr = ik_newton(self.arm, goal, seed, iterations=40, damping=0.05)
            if dp > 1e-3 or dr > 1e-3:
                continue
            q, dp, dr = ik_newton(self.arm, goal, q, iterations=5)
            if dp > 1e-9 or dr > 1e-9:
                q, dp, dr = solve_ik(self.arm, goal, q)
            if dp > 1e-6 or dr > 1e-6:
                continue
            w = (q + math.pi) % (2.0 * math.pi) - math.pi
            if not any(np.allclose(w, s, atol=1e-3) for s in sols):
                sols.append(w)
        out: list[FloatArray] = []
        for s in sols:
            out.extend(_wrap_near(s, q0, self.limits))
        return out

    def _plan_reach(self, t0: float, q0: FloatArray) -> ReachPlan:
        cfg = self.cfg
        biases = [
            np.radians([0.0, b2, b3, 0.0, 0.0, 0.0])
            for b2, b3 in itertools.product((-30.0, -15.0, 0.0, 15.0, 30.0), repeat=2)
        ]
        samples = np.linspace(0.0, 1.0, 41)
        duration = 30.0  # first guess of when the reach ends, for the prediction
        best: ReachPlan | None = None
        best_clear: Clearance | None = None
        for _ in range(2):
            goal = self._pregrasp_goal(t0 + duration)
            cands = self._ik_candidates(goal, q0)
            if not cands:
                raise _PlanningError(
                    "pre-grasp pose unreachable: no inverse-kinematics solution within the "
                    f"joint limits for the target predicted at t={t0 + duration:.1f} s"
                )
            best, best_clear = None, None
            options = []
            for q1, bias in itertools.product(cands, biases):
                prof = _reach_profile(q1 - q0, bias, self.limits)
                if prof is not None:
                    options.append((prof.duration_s, q1, bias, prof))
            options.sort(key=lambda o: o[0])
            checks = _MAX_FREE_FLOATING_CHECKS if self.free_floating else _MAX_REACH_CHECKS
            turns: list[float] = []
            for _dur, q1, bias, prof in options[:checks]:
                plan = ReachPlan(t0, q0, q1, bias, prof, Clearance(0.0, 0.0, 0.0, 0.0))
                times = t0 + np.array([self._time_at_progress(prof, s) for s in samples])
                if self.free_floating:
                    # The base turns as the arm moves: aim at the pre-grasp pose as seen
                    # from the base's predicted final pose (a fixed point in q1).
                    aimed, T_b_cap = self._free_floating_reach(plan, times, q0)
                    turns.append(self._last_base_turn_deg)
                    if aimed is None:
                        continue
                    plan, prof = aimed, aimed.profile
                    T_bt = T_b_cap @ self.T_cap_from_target
                else:
                    T_bt = self.T_base_from_cap_batch(times) @ self.T_cap_from_target
                qs = np.array([plan.at_progress(s)[0] for s in samples])
                if np.any(qs < self.limits.q_min - 1e-9) or np.any(qs > self.limits.q_max + 1e-9):
                    continue
                cl = self.clearance_model.clearance(qs, T_bt)
                worst = Clearance(
                    target_m=min(c.target_m for c in cl),
                    base_m=min(c.base_m for c in cl),
                    grasped_bar_m=min(c.grasped_bar_m for c in cl),
                    other_target_m=min(c.other_target_m for c in cl),
                )
                if best_clear is None or worst.target_m > best_clear.target_m:
                    best_clear = worst
                if worst.target_m >= cfg.reach_clearance and worst.base_m >= cfg.base_clearance:
                    best = ReachPlan(t0, q0, plan.q1, bias, prof, worst)
                    break
            if best is None:
                shown = "none" if best_clear is None else f"{best_clear.target_m:.3f} m"
                free = (
                    f"; the free base turns by {min(turns):.0f}–{max(turns):.0f}° during the "
                    "reaches tried"
                    if turns
                    else ""
                )
                raise _PlanningError(
                    f"no reach path keeps {cfg.reach_clearance} m from the target and "
                    f"{cfg.base_clearance} m from the base within the joint limits "
                    f"(best target clearance {shown}{free})"
                )
            duration = best.profile.duration_s
        assert best is not None
        self._check_approach_line(best)
        return best

    def _free_floating_reach(
        self, plan: ReachPlan, times: FloatArray, q0: FloatArray
    ) -> tuple[ReachPlan | None, FloatArray]:
        """Re-aim a reach at the pre-grasp pose seen from the base's predicted final pose:
        the base's motion depends on the path, the path's end on the goal, so iterate."""
        h0 = self.momentum.inertia(q0).H_b @ self._V_b
        T_b_cap = np.empty((0, 4, 4))
        for _ in range(6):
            goal, T_b_cap = self._free_floating_goal(plan, times, h0)
            q1, dp, dr = ik_newton(self.arm, goal, plan.q1, iterations=6)
            if dp > 1e-6 or dr > 1e-6:
                return None, T_b_cap
            prof = _reach_profile(q1 - q0, plan.bias, self.limits)
            if prof is None:
                return None, T_b_cap
            moved = float(np.abs(q1 - plan.q1).max())
            plan = ReachPlan(plan.t0_s, q0, q1, plan.bias, prof, plan.min_clearance)
            times = plan.t0_s + (times - times[0]) * prof.duration_s / max(
                times[-1] - times[0], 1e-9
            )
            if moved < 1e-5:
                break
        goal, T_b_cap = self._free_floating_goal(plan, times, h0)
        return plan, T_b_cap

    @staticmethod
    def _time_at_progress(prof: SmoothProfile, s: float) -> float:
        """Inverse of the profile's position (bisection)."""
        lo, hi = 0.0, prof.duration_s
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if prof.at(mid)[0] < s:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def _check_approach_line(self, reach: ReachPlan) -> None:
        """The straight approach from the reach's end: reachable, within the joint limits,
        the gripper clear of the bar and the rest of the arm ``reach_clearance`` from the
        target (at the target pose predicted for the approach's end)."""
        t_end = reach.t_end_s + self.approach.duration_s
        if self.free_floating:
            times = np.linspace(reach.t0_s, reach.t_end_s, 41)
            h0 = self.momentum.inertia(reach.q0).H_b @ self._V_b
            T_b_cap = self._free_floating_goal(reach, times, h0)[1][-1]
        else:
            T_b_cap, _, _ = self.T_base_from_cap(t_end)
        q = reach.q1.copy()
        qs = []
        for back in np.linspace(self.cfg.pregrasp_standoff, 0.0, 7):
            goal = T_b_cap @ self.T_cap_from_grasp @ transform(np.eye(3), [0.0, 0.0, -back])
            q, dp, dr = ik_newton(self.arm, goal, q, iterations=8)
            if dp > 1e-4 or dr > 1e-3:
                raise _PlanningError(
                    f"grasp pose unreachable along the approach from the pre-grasp pose "
                    f"(IK residual {dp:.3g} m, {math.degrees(dr):.3g}°)"
                )
            qs.append(q)
        q_path = np.array(qs)
        if np.any(q_path < self.limits.q_min) or np.any(q_path > self.limits.q_max):
            raise _PlanningError("the approach to the grasp pose leaves the joint limits")
        cl = self.clearance_model.clearance(q_path, T_b_cap @ self.T_cap_from_target)
        bar = min(c.grasped_bar_m for c in cl)
        other = min(c.other_target_m for c in cl)
        if bar <= 0.0 or other < self.cfg.reach_clearance:
            raise _PlanningError(
                f"the approach to the grasp pose comes too close to the target (gripper to "
                f"bar {bar:.3f} m, arm to the rest {other:.3f} m)"
            )

    # ---- execution ---------------------------------------------------------------------

    def fail(self, time_s: float, reason: str) -> None:
        if self.phase in (CapturePhase.FAILED, CapturePhase.CAPTURED):
            return
        self.phase = CapturePhase.FAILED
        self.events.failed_s = time_s
        self.events.failure_reason = reason
        if self._setpoint is not None:
            self._hold_q = self._setpoint[0].copy()

    def mark_captured(self, time_s: float) -> None:
        self.phase = CapturePhase.CAPTURED
        self.events.captured_s = time_s
        if self._setpoint is not None:
            self._hold_q = self._setpoint[0].copy()

    @property
    def setpoint(self) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """The last (q, q̇, q̈) set point, or None before the first step."""
        return self._setpoint

    def step(
        self,
        time_s: float,
        q_meas: ArrayLike,
        qd_meas: ArrayLike,
        inertia: ChaserInertia | None = None,
        base_twist_body: ArrayLike | None = None,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The joint set point (q, q̇, q̈) for the control step starting at ``time_s``.

        ``inertia`` (base axes, at the measured state) drives the CP&C feed-forward and
        base-motion prediction; ``base_twist_body`` is the base twist ``[ω; v]`` in base
        axes (from the navigation).
        """
        q_meas = np.asarray(q_meas, dtype=float)
        qd_meas = np.asarray(qd_meas, dtype=float)
        V_b = np.zeros(6) if base_twist_body is None else np.asarray(base_twist_body, float)
        self._V_b = V_b.copy()
        if self.phase is CapturePhase.REACH:
            assert self.reach is not None
            rate, acc = self._retarget_step()
            sp = self.reach.at(time_s, rate, acc)
            if time_s >= self.reach.t_end_s:
                self.phase = CapturePhase.APPROACH
                self.events.reach_end_s = time_s
                self._clik = _ClikState(q=self.reach.q1.copy(), qd=rate.copy())
                sp = self._clik_step(time_s, inertia)
        elif self.phase in (CapturePhase.APPROACH, CapturePhase.SETTLE, CapturePhase.READY):
            sp = self._clik_step(time_s, inertia)
            if self.phase is not CapturePhase.FAILED:
                self._check_settle(time_s, q_meas, qd_meas)
        else:
            q_hold = q_meas if self._hold_q is None else self._hold_q
            sp = (q_hold.copy(), np.zeros(6), np.zeros(6))
        self._setpoint = sp
        self._update_feedforward(sp, inertia, V_b)
        return sp

    def _clik_step(
        self, time_s: float, inertia: ChaserInertia | None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        assert self._clik is not None and self.events.reach_end_s is not None
        cfg, st, lim = self.cfg, self._clik, self.limits
        if self.phase is CapturePhase.APPROACH and (
            time_s - self.events.reach_end_s >= self.approach.duration_s
        ):
            self.phase = CapturePhase.SETTLE
            self.events.approach_end_s = time_s
        T_ref, V_ref = self._reference(time_s + self.dt)
        T_e, J_m = arm_jacobian(self.arm, st.q)
        e_R = rotvec_between(T_e[:3, :3], T_ref[:3, :3])
        e_p = T_ref[:3, 3] - T_e[:3, 3]
        self._last_error = np.concatenate([e_R, e_p])
        w_cmd = V_ref[:3] + cfg.attitude_gain * e_R
        v_cmd = V_ref[3:] + cfg.position_gain * e_p
        w_lim, v_lim = math.radians(cfg.max_ee_rate_deg_s), cfg.max_ee_speed
        if np.linalg.norm(w_cmd) > w_lim:
            w_cmd *= w_lim / np.linalg.norm(w_cmd)
        if np.linalg.norm(v_cmd) > v_lim:
            v_cmd *= v_lim / np.linalg.norm(v_cmd)
        rhs = np.concatenate([w_cmd, v_cmd])
        J = J_m
        if self.free_floating:
            st.alpha = 0.0  # nothing compensates the reaction: J*
            if inertia is None:
                inertia = self.momentum.inertia(st.q)
        if self.kind is not PlannerKind.SEPARATED and inertia is not None and st.alpha < 1.0:
            # The base reaction the feed-forward does not cancel moves the goal relative to
            # the base: J_m Θ̇ − (1−α) J_b H_b⁻¹ H_bm (Θ̇ − Θ̇_now) = V_cmd.
            K = (1.0 - st.alpha) * base_jacobian(T_e[:3, 3]) @ inertia.base_reaction()
            J = J_m - K
            rhs = rhs - K @ st.qd
        qd, _s_min = dls_solve(J, rhs, cfg.dls_damping, cfg.dls_threshold)
        # Joint rate and acceleration limits, keeping the direction of the motion.
        scale = float(np.min(lim.qd_max / np.maximum(np.abs(qd), 1e-12)))
        if scale < 1.0:
            qd = qd * scale
        dqd = qd - st.qd
        a_scale = float(np.min(lim.qdd_max * self.dt / np.maximum(np.abs(dqd), 1e-12)))
        if a_scale < 1.0:
            dqd = dqd * a_scale
        qd = st.qd + dqd
        q = st.q + qd * self.dt
        bad = np.flatnonzero((q < lim.q_min) | (q > lim.q_max))
        if bad.size:
            j = int(bad[0])
            self.fail(
                time_s,
                f"joint {j + 1} reached its limit ({math.degrees(q[j]):.1f}° outside "
                f"[{math.degrees(lim.q_min[j]):.0f}, {math.degrees(lim.q_max[j]):.0f}]°) "
                "during the approach",
            )
            return st.q.copy(), np.zeros(6), np.zeros(6)
        qdd = dqd / self.dt
        st.q, st.qd = q, qd
        return q.copy(), qd.copy(), qdd

    def estimated_grasp_error(self, time_s: float, q_meas: ArrayLike) -> FloatArray:
        """Σ_E relative to the grasp pose, [position; rotation vector] in Σ_Cap axes, from
        the measured joints and the predicted target (what the chaser believes)."""
        from capturekit.core.arm.capture import grasp_error

        T_b_cap, _, _ = self.T_base_from_cap(time_s)
        T_b_e = self.arm.T_base_from_ee(q_meas)
        return grasp_error(invert_transform(T_b_cap) @ T_b_e, self.T_cap_from_grasp)

    def _check_settle(self, time_s: float, q_meas: FloatArray, qd_meas: FloatArray) -> None:
        if self.phase is not CapturePhase.SETTLE:
            return
        g = self.grasp_cfg
        err = self.estimated_grasp_error(time_s, q_meas)
        T_b_cap, v_cap, w = self.T_base_from_cap(time_s)
        T_e, J_m = arm_jacobian(self.arm, q_meas)
        tw = J_m @ qd_meas
        v_rel = tw[3:] - (v_cap + cross3(w, T_e[:3, 3] - T_b_cap[:3, 3]))
        w_rel = tw[:3] - w
        ok = (
            np.linalg.norm(err[:3]) <= g.position_tolerance
            and math.degrees(float(np.linalg.norm(err[3:]))) <= g.attitude_tolerance_deg
            and np.linalg.norm(v_rel) <= g.linear_speed_tolerance
            and math.degrees(float(np.linalg.norm(w_rel))) <= g.angular_rate_tolerance_deg_s
        )
        if ok:
            self.phase = CapturePhase.READY
            self.events.ready_s = time_s
            self.events.grasp_error_estimate = err
            return
        assert self.events.approach_end_s is not None
        if time_s - self.events.approach_end_s > g.settle_timeout_s:
            self.fail(
                time_s,
                f"grasp tolerances not met {g.settle_timeout_s:g} s after the approach: "
                f"estimated error {np.linalg.norm(err[:3]):.4f} m, "
                f"{math.degrees(float(np.linalg.norm(err[3:]))):.2f}°, relative speed "
                f"{np.linalg.norm(v_rel):.4f} m/s, "
                f"{math.degrees(float(np.linalg.norm(w_rel))):.2f}°/s",
            )

    # ---- CP&C feed-forward ----------------------------------------------------------------

    def _update_feedforward(
        self,
        sp: tuple[FloatArray, FloatArray, FloatArray],
        inertia: ChaserInertia | None,
        V_b: FloatArray,
    ) -> None:
        """The wrench on the base ``[τ; f]`` (base axes, about its CM) that keeps the base's
        twist as it is while the arm follows the set point: the rate of change of the
        momentum ``H_b(Θ) V_b + H_bm(Θ) Θ̇`` beyond what a base of constant inertia needs,
        plus the transport term ω × (arm's share) of the rotating base axes. Clipped per
        axis to ``feedforward_max_*``, keeping its direction (scale α)."""
        if (
            self.kind is not PlannerKind.CPC
            or inertia is None
            or self.phase
            in (
                CapturePhase.IDLE,
                CapturePhase.CAPTURED,
            )
        ):
            self._ff = np.zeros(6)
            self._ff_prev = None
            return
        _q, qd, qdd = sp
        h_arm = inertia.H_bm @ qd  # the arm's share of the momentum about the base CM
        if self._ff_prev is None:  # first step: ḣ_arm = H_bm Θ̈
            self._ff_prev = (h_arm - inertia.H_bm @ qdd * self.dt, inertia.H_b)
        h_arm_prev, H_b_prev = self._ff_prev
        # d/dt (H_b V_b + H_bm Θ̇) with V_b held (its own change is the base controller's).
        dh = ((inertia.H_b - H_b_prev) @ V_b + h_arm - h_arm_prev) / self.dt
        w = V_b[:3]
        ff = dh + np.concatenate([cross3(w, h_arm[:3]), cross3(w, h_arm[3:])])
        self._ff_prev = (h_arm, inertia.H_b)
        limit = np.array(
            [self.cfg.feedforward_max_torque] * 3 + [self.cfg.feedforward_max_force] * 3
        )
        scale = float(np.min(limit / np.maximum(np.abs(ff), 1e-12)))
        alpha = min(1.0, scale)
        self._ff = ff * alpha
        if self._clik is not None:
            self._clik.alpha = alpha

    def feedforward_wrench(self) -> FloatArray:
        """The last feed-forward ``[τ; f]`` for the base (base axes, about its CM)."""
        return self._ff.copy()

    @property
    def tracking_error(self) -> FloatArray:
        """Last resolved-rate error ``[rotation vector; position]`` (base axes)."""
        return self._last_error.copy()


_MAX_REACH_CHECKS = 200
"""Reach candidates (IK branch × bias, fastest first) checked for clearance before giving up."""

_MAX_FREE_FLOATING_CHECKS = 40
"""The same for the free-floating plan, whose candidates each cost a momentum integration."""


class _PlanningError(Exception):
    """No plan: the message is the capture's failure reason."""
