"""Guidance, navigation interfaces and control laws of the chaser and the target.

The chaser's GNC is split as in Section 5.1: a ``Navigator`` turns what the chaser knows
into a ``NavState``; guidance gives the reference; a ``ChaserController`` turns both into
a ``ChaserCommand``. The ground-truth run plugs in ``TruthNavigator`` (ideal feedback); the
closed-loop stage plugs in a filter on vision measurements without touching the rest.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from capturekit.core.config.scenario import ApproachConfig, ArmConfig, TargetConfig, TargetMode
from capturekit.core.spatial.frames import (
    FloatArray,
    Mat3,
    Vec3,
    cross_vec3,
    invert_transform,
    mat3_array,
    mat3_from_rotvec,
    mat3_t_mat3,
    mat3_t_vec,
    mat3_tuple,
    mat3_vec,
    rotation_from_euler_zyx_deg,
    rotvec_from_mat3,
    transform,
)


@dataclass(frozen=True)
class RigidState:
    """A body's frame in Σ_O2: attitude, origin, and world-frame velocities of the origin."""

    R_o2_from_body: FloatArray  # (3, 3)
    position_xyz: FloatArray  # (3,)
    velocity_xyz: FloatArray  # (3,), world frame
    omega_xyz: FloatArray  # (3,), world frame


@dataclass(frozen=True)
class NavState:
    """What the chaser's controller may use: the relative state of Σ_R2 seen from Σ_R1.

    ``velocity_in_r1`` and ``omega_in_r1`` are the rates of R2 relative to R1, in R1 axes;
    ``omega_base_in_base`` is the gyro-measured base rate (less the estimated bias);
    ``base_velocity_in_base`` the base CM's velocity in the target's orbital frame, base
    axes (the navigation's: the relative velocity of the CMs, the target's CM being the
    orbital frame's origin), None where the navigator gives none (taken as zero);
    ``pose_cov`` the estimate's covariance (the capture closes the gripper only where it
    allows), None where the navigator gives none (the truth: exact).
    """

    time_s: float
    T_r1_from_r2: FloatArray  # (4, 4)
    velocity_in_r1: FloatArray  # (3,)
    omega_in_r1: FloatArray  # (3,)
    omega_base_in_base: FloatArray  # (3,)
    valid: bool = True
    base_velocity_in_base: FloatArray | None = None  # (3,)
    pose_cov: FloatArray | None = None  # (6, 6) of T_r1_from_r2 (Σ_R1 position, Σ_R2 attitude)


@dataclass(frozen=True)
class ChaserCommand:
    """Force and torque on the base (base frame, at its CM) until the next GNC instant.

    ``segments``, when given, is the thrusters' piecewise-constant wrench within the period
    (``core.gnc.thrusters``): (control steps, force, torque) in order, nothing after the last;
    ``force_base_xyz`` and ``torque_base_xyz`` are then its means.
    """

    force_base_xyz: FloatArray
    torque_base_xyz: FloatArray
    segments: (
        tuple[tuple[int, tuple[float, float, float], tuple[float, float, float]], ...] | None
    ) = None


class Navigator(Protocol):
    """Anything that produces the chaser's navigation state at a GNC instant."""

    def update(self, time_s: float, base: RigidState, target: RigidState) -> NavState:
        """The navigation state at ``time_s``; the arguments are the simulator's truth,
        which a real navigator only uses to synthesise its sensors."""
        ...


class ChaserController(Protocol):
    """Base GNC: navigation state in, force and torque command out."""

    def command(self, nav: NavState) -> ChaserCommand: ...


_REFERENCE_DT_S = 1e-3
"""Step of the guidance's forward-difference rates (``StraightLineGuidance.reference``)."""


# ---- plain-float helpers ---------------------------------------------------------------
# The GNC below runs at 10 Hz inside the 200 Hz loop. Written with numpy/scipy on 3-vectors
# and 3×3 matrices (np.cross, 4×4 inverses, Slerp, Rotation) one navigator + controller call
# cost ~450 µs, nearly all dispatch; the same formulas on Python floats cost ~25 µs. The
# numpy arrays of the public types are built once, at the edges.


def _vec3(a: ArrayLike) -> Vec3:
    x, y, z = np.asarray(a, dtype=float).tolist()
    return (x, y, z)


def _mat3(R: ArrayLike) -> Mat3:
    """Row-major 9-tuple of a 3×3 matrix (``mat3_tuple`` at half the cost)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = np.asarray(R, dtype=float).ravel().tolist()
    return (r00, r01, r02, r10, r11, r12, r20, r21, r22)


def _rotation_translation(T: ArrayLike) -> tuple[Mat3, Vec3]:
    """(R, p) of a 4×4 homogeneous transform, as plain floats."""
    rows = np.asarray(T, dtype=float)[:3].tolist()
    (r00, r01, r02, px), (r10, r11, r12, py), (r20, r21, r22, pz) = rows
    return (r00, r01, r02, r10, r11, r12, r20, r21, r22), (px, py, pz)


def _transform_array(R: Mat3, p: Sequence[float]) -> FloatArray:
    """4×4 array of (R, p), as ``transform`` (one array from a flat list: ~0.7 µs, not ~3)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    px, py, pz = p
    flat = [r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz, 0.0, 0.0, 0.0, 1.0]
    return np.array(flat).reshape(4, 4)


def _mat3_transpose(R: Mat3) -> Mat3:
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    return (r00, r10, r20, r01, r11, r21, r02, r12, r22)


def _mat3_mat3(A: Mat3, B: Mat3) -> Mat3:
    """A @ B."""
    return mat3_t_mat3(_mat3_transpose(A), B)


def _mat3_mat3_t(A: Mat3, B: Mat3) -> Mat3:
    """A @ Bᵀ."""
    return mat3_t_mat3(_mat3_transpose(A), _mat3_transpose(B))


def _sub3(a: Sequence[float], b: Sequence[float]) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _clip3(v: Sequence[float], limit: float) -> Vec3:
    """``np.clip(v, -limit, limit)`` of a 3-vector (NaN stays NaN, as with np.clip)."""
    return (
        min(max(v[0], -limit), limit),
        min(max(v[1], -limit), limit),
        min(max(v[2], -limit), limit),
    )


def _rotvec(M: Mat3) -> Vec3:
    """``Rotation.from_matrix(M).as_rotvec()``, by frames' closed form where that is scipy's.

    scipy takes M as it is when M Mᵀ is I to ``isclose(atol=1e-12)`` (so rtol 1e-5 on the
    diagonal) and det M > 0; then ``rotvec_from_mat3`` is its method. Otherwise (a navigator
    handing over a matrix that is not quite a rotation) scipy orthogonalises M or raises, so
    it is asked itself: the check costs ~1 µs, scipy's path ~20 µs.
    """
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = M
    g00, g01, g02, _, g11, g12, _, _, g22 = mat3_t_mat3(_mat3_transpose(M), _mat3_transpose(M))
    det = (
        m00 * (m11 * m22 - m12 * m21)
        - m01 * (m10 * m22 - m12 * m20)
        + m02 * (m10 * m21 - m11 * m20)
    )
    diag_tol, off_tol = 1e-12 + 1e-5, 1e-12
    if (
        det > 0.0
        and abs(g00 - 1.0) <= diag_tol
        and abs(g11 - 1.0) <= diag_tol
        and abs(g22 - 1.0) <= diag_tol
        and abs(g01) <= off_tol
        and abs(g02) <= off_tol
        and abs(g12) <= off_tol
    ):
        return rotvec_from_mat3(M)
    return _vec3(Rotation.from_matrix(mat3_array(M)).as_rotvec())


def _relative_state(
    time_s: float,
    base: RigidState,
    target: RigidState,
    base_from_r1: tuple[Mat3, Vec3],
    target_from_r2: tuple[Mat3, Vec3],
) -> NavState:
    """``relative_state`` with the two mounting transforms already split into floats."""
    R_b1, p_b1 = base_from_r1
    R_t2, p_t2 = target_from_r2
    R_b, R_t = _mat3(base.R_o2_from_body), _mat3(target.R_o2_from_body)
    w_b, w_t = _vec3(base.omega_xyz), _vec3(target.omega_xyz)
    pb, pt = _vec3(base.position_xyz), _vec3(target.position_xyz)
    vb, vt = _vec3(base.velocity_xyz), _vec3(target.velocity_xyz)
    lever_1, lever_2 = mat3_vec(R_b, p_b1), mat3_vec(R_t, p_t2)  # R1, R2 origins from the CMs
    r1_in_o2 = (pb[0] + lever_1[0], pb[1] + lever_1[1], pb[2] + lever_1[2])
    r2_in_o2 = (pt[0] + lever_2[0], pt[1] + lever_2[1], pt[2] + lever_2[2])
    wxl_1, wxl_2 = cross_vec3(w_b, lever_1), cross_vec3(w_t, lever_2)
    R_o2_from_r1 = _mat3_mat3(R_b, R_b1)
    R_o2_from_r2 = _mat3_mat3(R_t, R_t2)
    d_in_o2 = _sub3(r2_in_o2, r1_in_o2)
    wxd = cross_vec3(w_b, d_in_o2)
    # Rate of the R1-frame coordinates of d: R1ᵀ (ḋ − ω_b × d), ḋ = v_r2 − v_r1.
    d_dot_rel = (
        (vt[0] + wxl_2[0]) - (vb[0] + wxl_1[0]) - wxd[0],
        (vt[1] + wxl_2[1]) - (vb[1] + wxl_1[1]) - wxd[1],
        (vt[2] + wxl_2[2]) - (vb[2] + wxl_1[2]) - wxd[2],
    )
    return NavState(
        time_s=time_s,
        # T_r1_from_r2 = T_o2_from_r1⁻¹ T_o2_from_r2 = (R1ᵀ R2, R1ᵀ d).
        T_r1_from_r2=_transform_array(
            mat3_t_mat3(R_o2_from_r1, R_o2_from_r2), mat3_t_vec(R_o2_from_r1, d_in_o2)
        ),
        velocity_in_r1=np.array(mat3_t_vec(R_o2_from_r1, d_dot_rel)),
        omega_in_r1=np.array(mat3_t_vec(R_o2_from_r1, _sub3(w_t, w_b))),
        omega_base_in_base=np.array(mat3_t_vec(R_b, w_b)),
        base_velocity_in_base=np.array(mat3_t_vec(R_b, vb)),
    )


def relative_state(
    base: RigidState, target: RigidState, T_base_from_r1: FloatArray, T_target_from_r2: FloatArray
) -> NavState:
    """Exact relative state of Σ_R2 with respect to Σ_R1 from the two bodies' states."""
    return _relative_state(
        0.0,
        base,
        target,
        _rotation_translation(T_base_from_r1),
        _rotation_translation(T_target_from_r2),
    )


@dataclass(frozen=True)
class TruthNavigator:
    """Ideal navigation: the exact relative state (the ground-truth run's feedback)."""

    T_base_from_r1: FloatArray
    T_target_from_r2: FloatArray

    # The mounting transforms as floats, split once (cached_property writes the instance
    # dict directly, which a frozen dataclass allows).
    @cached_property
    def _base_from_r1(self) -> tuple[Mat3, Vec3]:
        return _rotation_translation(self.T_base_from_r1)

    @cached_property
    def _target_from_r2(self) -> tuple[Mat3, Vec3]:
        return _rotation_translation(self.T_target_from_r2)

    def update(self, time_s: float, base: RigidState, target: RigidState) -> NavState:
        return _relative_state(time_s, base, target, self._base_from_r1, self._target_from_r2)


class StraightLineGuidance:
    """Straight-line final approach in the target's frame Σ_R2 (a target-fixed corridor).

    The origin of Σ_R1 moves along the line from its initial position in Σ_R2 to the
    desired one with a trapezoidal speed profile (``max_speed``, ``max_acceleration``);
    the relative attitude is slerped with the same progress. ``reference(t)`` gives the
    reference ``T_r1_from_r2`` and its rates in R1 axes.
    """

    def __init__(self, T_r1_from_r2_initial: ArrayLike, config: ApproachConfig, t0_s: float = 0.0):
        T_r2_from_r1_initial = invert_transform(T_r1_from_r2_initial)
        T_r1_from_r2_final = transform(
            rotation_from_euler_zyx_deg(config.desired_attitude_deg).as_matrix(),
            config.desired_position,
        )
        T_r2_from_r1_final = invert_transform(T_r1_from_r2_final)
        self._p0 = T_r2_from_r1_initial[:3, 3]
        self._p1 = T_r2_from_r1_final[:3, 3]
        # Slerp of R2→R1 between the two attitudes, R(s) = R0 · exp(s Ω), Ω = log(R0ᵀ R1),
        # which is what scipy's Slerp([0, 1], ...) computes; R0 and Ω are taken from scipy
        # (as Slerp does), the per-call exp is frames' Rodrigues on floats.
        rot_0 = Rotation.from_matrix(T_r2_from_r1_initial[:3, :3])
        rot_1 = Rotation.from_matrix(T_r2_from_r1_final[:3, :3])
        self._R0: Mat3 = mat3_tuple(rot_0.as_matrix())
        self._omega_total: Vec3 = _vec3((rot_0.inv() * rot_1).as_rotvec())
        self._p0_l: Vec3 = _vec3(self._p0)
        self._dp_l: Vec3 = _vec3(self._p1 - self._p0)
        self._t0 = t0_s
        self.distance_m = float(np.linalg.norm(self._p1 - self._p0))
        v, a = config.max_speed, config.max_acceleration
        if self.distance_m < v * v / a:  # triangular profile: never reaches cruise speed
            v = float(np.sqrt(self.distance_m * a))
        self._v, self._a = v, a
        self._t_acc = v / a
        self.duration_s = (self.distance_m / v + self._t_acc) if self.distance_m > 0 else 0.0

    def progress(self, t_s: float) -> float:
        """Travelled fraction s ∈ [0, 1] of the line at time t."""
        if self.distance_m == 0.0:
            return 1.0
        t = min(max(t_s - self._t0, 0.0), self.duration_s)
        v, a, ta, T = self._v, self._a, self._t_acc, self.duration_s
        if t < ta:
            d = 0.5 * a * t * t
        elif t <= T - ta:
            d = 0.5 * a * ta * ta + v * (t - ta)
        else:
            d = self.distance_m - 0.5 * a * (T - t) ** 2
        return min(max(d / self.distance_m, 0.0), 1.0)

    def _pose_at(self, s: float) -> tuple[Mat3, Vec3]:
        """(R, p) of T_r1_from_r2 at progress s: the inverse of (R0 exp(sΩ), p0 + s Δp)."""
        w = self._omega_total
        R_r2_r1 = _mat3_mat3(self._R0, mat3_from_rotvec((s * w[0], s * w[1], s * w[2])))
        p0, dp = self._p0_l, self._dp_l
        p = (p0[0] + s * dp[0], p0[1] + s * dp[1], p0[2] + s * dp[2])
        t = mat3_t_vec(R_r2_r1, p)
        return _mat3_transpose(R_r2_r1), (-t[0], -t[1], -t[2])

    def T_r1_from_r2(self, t_s: float) -> FloatArray:
        return _transform_array(*self._pose_at(self.progress(t_s)))

    def _reference(self, t_s: float, dt_s: float) -> tuple[Mat3, Vec3, Vec3, Vec3]:
        """``reference`` as floats: (R, p) of T_r1_from_r2, velocity, ω."""
        s_a, s_b = self.progress(t_s), self.progress(t_s + dt_s)
        R_a, p_a = self._pose_at(s_a)
        _, p_b = self._pose_at(s_b)
        vel = ((p_b[0] - p_a[0]) / dt_s, (p_b[1] - p_a[1]) / dt_s, (p_b[2] - p_a[2]) / dt_s)
        # The difference quotient log(R_b R_aᵀ)/dt of the attitude, in closed form: with
        # R_r1_r2(s) = exp(−sΩ) R0ᵀ, R_b R_aᵀ = exp((s_a − s_b) Ω), and |s_a − s_b|·|Ω| ≤ π,
        # so its rotation vector is (s_a − s_b) Ω exactly (no log of a near-identity matrix).
        k = (s_a - s_b) / dt_s
        w = self._omega_total
        return R_a, p_a, vel, (k * w[0], k * w[1], k * w[2])

    def reference(
        self, t_s: float, dt_s: float = _REFERENCE_DT_S
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(T_r1_from_r2, velocity_in_r1, omega_in_r1) of the reference at time t.

        The rates are forward differences over ``dt_s`` (the attitude's in closed form).
        """
        R, p, vel, omega = self._reference(t_s, dt_s)
        return _transform_array(R, p), np.array(vel), np.array(omega)


class HeldPose:
    """A reference that stays at one pose of Σ_R2 in Σ_R1, at rest relative to the target
    (``StraightLineGuidance``'s interface): the chaser holds station on the target's frame."""

    def __init__(self, T_r1_from_r2: ArrayLike):
        self._R, self._p = _rotation_translation(T_r1_from_r2)
        self._T = np.array(T_r1_from_r2, dtype=float)

    def T_r1_from_r2(self, t_s: float) -> FloatArray:
        return self._T.copy()

    def _reference(self, t_s: float, dt_s: float) -> tuple[Mat3, Vec3, Vec3, Vec3]:
        return self._R, self._p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)


class ApproachController:
    """PD control of the relative pose towards the guidance reference, saturated per axis.

    Position: the chaser accelerates so that R2's position in R1 tracks the reference
    (a critically damped second-order loop of ``position_bandwidth_rad_s``). Attitude: the
    base turns so that R1→R2's attitude tracks the reference, torque = I·(ωn² e + 2ζωn ė).
    """

    def __init__(
        self,
        guidance: StraightLineGuidance | HeldPose,
        config: ApproachConfig,
        mass_kg: float,
        inertia_kgm2: ArrayLike,
    ):
        self.guidance = guidance
        self.config = config
        self.mass_kg = float(mass_kg)
        self.inertia = np.asarray(inertia_kgm2, dtype=float)

    def command(self, nav: NavState) -> ChaserCommand:
        c = self.config
        # The guidance's float form of ``reference(nav.time_s)``: no arrays in between.
        R_ref, p_ref, v_ref, w_ref = self.guidance._reference(nav.time_s, _REFERENCE_DT_S)
        R_nav, p_nav = _rotation_translation(nav.T_r1_from_r2)
        wp, wa, z = c.position_bandwidth_rad_s, c.attitude_bandwidth_rad_s, c.damping_ratio
        e_p = _sub3(p_nav, p_ref)
        e_v = _sub3(_vec3(nav.velocity_in_r1), v_ref)
        # Relative position shrinks as the chaser accelerates towards +x of R1.
        kp, kd, m = wp * wp, 2.0 * z * wp, self.mass_kg
        force = _clip3(
            [m * (kp * e + kd * de) for e, de in zip(e_p, e_v, strict=True)], c.max_force
        )
        e_R = _rotvec(_mat3_mat3_t(R_nav, R_ref))
        e_w = _sub3(_vec3(nav.omega_in_r1), w_ref)
        w_b = _vec3(nav.omega_base_in_base)
        inertia = _mat3(self.inertia)
        ka, kda = wa * wa, 2.0 * z * wa
        Iu = mat3_vec(inertia, [ka * e + kda * de for e, de in zip(e_R, e_w, strict=True)])
        gyro = cross_vec3(w_b, mat3_vec(inertia, w_b))
        torque = _clip3([a + b for a, b in zip(Iu, gyro, strict=True)], c.max_torque)
        return ChaserCommand(force_base_xyz=np.array(force), torque_base_xyz=np.array(torque))


class JointHold:
    """200 Hz joint servo holding the arm at its set point (a PD on each joint).

    Gains follow from the configured bandwidth and each joint's effective inertia.
    """

    def __init__(self, arm: ArmConfig, joint_inertia_kgm2: ArrayLike):
        self.setpoint_rad = np.radians(arm.initial_joint_angles_deg)
        inertia = np.asarray(joint_inertia_kgm2, dtype=float)
        wn, z = arm.hold_natural_frequency_rad_s, arm.hold_damping_ratio
        self.kp = inertia * wn * wn
        self.kd = inertia * 2.0 * z * wn
        self.max_torque = np.array([link.max_torque for link in arm.links])
        # Per joint (set point, kp, kd, limit) as floats for ``torques_list``: six joints
        # (Table I; the configuration holds exactly six links).
        self._joints = tuple(
            zip(
                self.setpoint_rad.tolist(),
                self.kp.tolist(),
                self.kd.tolist(),
                self.max_torque.tolist(),
                strict=True,
            )
        )

    def torques(self, angles_rad: ArrayLike, rates_rad_s: ArrayLike) -> FloatArray:
        """Joint torques (6,) from the joint angles and rates."""
        return np.array(
            self.torques_list(
                np.asarray(angles_rad, dtype=float).tolist(),
                np.asarray(rates_rad_s, dtype=float).tolist(),
            )
        )

    def torques_list(
        self, angles_rad: Sequence[float], rates_rad_s: Sequence[float]
    ) -> list[float]:
        """``torques`` on plain floats for the 200 Hz loop, the six joints unrolled (~0.6 µs
        against ~3 for numpy or a loop): per joint the same IEEE operations as numpy's
        elementwise form (Python's float ``%`` is numpy's ``remainder``; the clip keeps
        NaN as ``np.minimum``/``np.maximum`` do), so the same torques bit for bit."""
        (s1, p1, d1, l1), (s2, p2, d2, l2), (s3, p3, d3, l3) = self._joints[:3]
        (s4, p4, d4, l4), (s5, p5, d5, l5), (s6, p6, d6, l6) = self._joints[3:]
        a1, a2, a3, a4, a5, a6 = angles_rad
        w1, w2, w3, w4, w5, w6 = rates_rad_s
        pi, two_pi = math.pi, 2.0 * math.pi
        # Angle errors wrapped to [-π, π) so that a set point of 180° is held from either
        # side; PD; saturation.
        t1 = p1 * ((s1 - a1 + pi) % two_pi - pi) - d1 * w1
        t2 = p2 * ((s2 - a2 + pi) % two_pi - pi) - d2 * w2
        t3 = p3 * ((s3 - a3 + pi) % two_pi - pi) - d3 * w3
        t4 = p4 * ((s4 - a4 + pi) % two_pi - pi) - d4 * w4
        t5 = p5 * ((s5 - a5 + pi) % two_pi - pi) - d5 * w5
        t6 = p6 * ((s6 - a6 + pi) % two_pi - pi) - d6 * w6
        return [
            -l1 if t1 < -l1 else (l1 if t1 > l1 else t1),
            -l2 if t2 < -l2 else (l2 if t2 > l2 else t2),
            -l3 if t3 < -l3 else (l3 if t3 > l3 else t3),
            -l4 if t4 < -l4 else (l4 if t4 > l4 else t4),
            -l5 if t5 < -l5 else (l5 if t5 > l5 else t5),
            -l6 if t6 < -l6 else (l6 if t6 > l6 else t6),
        ]


class TargetController:
    """The target's attitude controller (three-axis stabilised, spin-stabilised, tumbling)."""

    def __init__(self, config: TargetConfig, inertia_kgm2: ArrayLike):
        self.config = config
        self.inertia = np.asarray(inertia_kgm2, dtype=float)
        self._R_des = rotation_from_euler_zyx_deg(config.three_axis.attitude_deg).as_matrix()
        axis = np.asarray(config.spin.axis, dtype=float)
        self._spin_rate = axis / np.linalg.norm(axis) * np.radians(config.spin.rate_deg_s)

    def torque_body(self, R_o2_from_body: FloatArray, omega_body: FloatArray) -> FloatArray:
        """Control torque in the target body frame."""
        # Plain-float arithmetic (frames' Mat3/Vec3 helpers, the same formulas): with scipy's
        # Rotation, np.cross and np.clip on 3-vectors this cost ~80 µs a call, now ~4 µs.
        c = self.config
        if c.mode is TargetMode.TUMBLING:
            return np.zeros(3)
        inertia = mat3_tuple(self.inertia)
        w = np.asarray(omega_body, dtype=float).tolist()
        gyro = cross_vec3(w, mat3_vec(inertia, w))
        if c.mode is TargetMode.THREE_AXIS:
            wn, z = c.three_axis.natural_frequency_rad_s, c.three_axis.damping_ratio
            e = rotvec_from_mat3(mat3_t_mat3(mat3_tuple(self._R_des), mat3_tuple(R_o2_from_body)))
            kp, kd = wn * wn, 2.0 * z * wn
            Iu = mat3_vec(inertia, [kp * e_i + kd * w_i for e_i, w_i in zip(e, w, strict=True)])
            tau = [-a + b for a, b in zip(Iu, gyro, strict=True)]
            limit = c.three_axis.max_torque
        else:
            k = c.spin.gain
            spin = self._spin_rate.tolist()
            Iu = mat3_vec(inertia, [k * (s - w_i) for s, w_i in zip(spin, w, strict=True)])
            tau = [a + b for a, b in zip(Iu, gyro, strict=True)]
            limit = c.spin.max_torque
        return np.array([min(max(t, -limit), limit) for t in tau])
