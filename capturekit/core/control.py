"""Guidance, navigation interfaces and control laws of the chaser and the target.

The chaser's GNC is split as in Section 5.1: a ``Navigator`` turns what the chaser knows
into a ``NavState``; guidance gives the reference; a ``ChaserController`` turns both into
a ``ChaserCommand``. The ground-truth run plugs in ``TruthNavigator`` (ideal feedback); the
closed-loop stage plugs in a filter on vision measurements without touching the rest.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation, Slerp

from capturekit.core.frames import (
    FloatArray,
    cross_vec3,
    invert_transform,
    mat3_t_mat3,
    mat3_tuple,
    mat3_vec,
    rotation_from_euler_zyx_deg,
    rotvec_from_mat3,
    transform,
)
from capturekit.core.scenario import ApproachConfig, ArmConfig, TargetConfig, TargetMode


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
    ``omega_base_in_base`` is the gyro-measured base rate.
    """

    time_s: float
    T_r1_from_r2: FloatArray  # (4, 4)
    velocity_in_r1: FloatArray  # (3,)
    omega_in_r1: FloatArray  # (3,)
    omega_base_in_base: FloatArray  # (3,)
    valid: bool = True


@dataclass(frozen=True)
class ChaserCommand:
    """Force and torque on the base (base frame, at its CM) and the arm's joint torques."""

    force_base_xyz: FloatArray
    torque_base_xyz: FloatArray


class Navigator(Protocol):
    """Anything that produces the chaser's navigation state at a GNC instant."""

    def update(self, time_s: float, base: RigidState, target: RigidState) -> NavState:
        """The navigation state at ``time_s``; the arguments are the simulator's truth,
        which a real navigator only uses to synthesise its sensors."""
        ...


class ChaserController(Protocol):
    """Base GNC: navigation state in, force and torque command out."""

    def command(self, nav: NavState) -> ChaserCommand: ...


def relative_state(
    base: RigidState, target: RigidState, T_base_from_r1: FloatArray, T_target_from_r2: FloatArray
) -> NavState:
    """Exact relative state of Σ_R2 with respect to Σ_R1 from the two bodies' states."""
    R_b, R_t = base.R_o2_from_body, target.R_o2_from_body
    r1_w = base.position_xyz + R_b @ T_base_from_r1[:3, 3]
    r2_w = target.position_xyz + R_t @ T_target_from_r2[:3, 3]
    v_r1 = base.velocity_xyz + np.cross(base.omega_xyz, r1_w - base.position_xyz)
    v_r2 = target.velocity_xyz + np.cross(target.omega_xyz, r2_w - target.position_xyz)
    R_w_r1 = R_b @ T_base_from_r1[:3, :3]
    T_w_r1 = transform(R_w_r1, r1_w)
    T_w_r2 = transform(R_t @ T_target_from_r2[:3, :3], r2_w)
    T_r1_r2 = invert_transform(T_w_r1) @ T_w_r2
    d_w = r2_w - r1_w
    # Rate of the R1-frame coordinates of d: R1ᵀ (ḋ − ω_b × d).
    vel_r1 = R_w_r1.T @ (v_r2 - v_r1 - np.cross(base.omega_xyz, d_w))
    omega_r1 = R_w_r1.T @ (target.omega_xyz - base.omega_xyz)
    return NavState(
        time_s=0.0,
        T_r1_from_r2=T_r1_r2,
        velocity_in_r1=vel_r1,
        omega_in_r1=omega_r1,
        omega_base_in_base=R_b.T @ base.omega_xyz,
    )


@dataclass(frozen=True)
class TruthNavigator:
    """Ideal navigation: the exact relative state (the ground-truth run's feedback)."""

    T_base_from_r1: FloatArray
    T_target_from_r2: FloatArray

    def update(self, time_s: float, base: RigidState, target: RigidState) -> NavState:
        nav = relative_state(base, target, self.T_base_from_r1, self.T_target_from_r2)
        return NavState(
            time_s=time_s,
            T_r1_from_r2=nav.T_r1_from_r2,
            velocity_in_r1=nav.velocity_in_r1,
            omega_in_r1=nav.omega_in_r1,
            omega_base_in_base=nav.omega_base_in_base,
        )


class StraightLineGuidance:
    """Straight-line final approach in the target's frame Σ_R2 (a target-fixed corridor).

    The origin of Σ_R1 moves along the line from its initial position in Σ_R2 to the
    desired one with a trapezoidal speed profile (``max_speed``, ``max_acceleration``);
    the relative attitude is slerped with the same progress. ``reference(t)`` gives the
    reference ``T_r1_from_r2`` and its rates in R1 axes.
    """

    def __init__(self, T_r1_from_r2_initial: ArrayLike, config: ApproachConfig, t0_s: float = 0.0):
        T_r2_r1_0 = invert_transform(T_r1_from_r2_initial)
        T_r1_r2_f = transform(
            rotation_from_euler_zyx_deg(config.desired_attitude_deg).as_matrix(),
            config.desired_position,
        )
        T_r2_r1_f = invert_transform(T_r1_r2_f)
        self._p0 = T_r2_r1_0[:3, 3]
        self._p1 = T_r2_r1_f[:3, 3]
        self._slerp = Slerp(
            [0.0, 1.0], Rotation.from_matrix(np.stack([T_r2_r1_0[:3, :3], T_r2_r1_f[:3, :3]]))
        )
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

    def T_r1_from_r2(self, t_s: float) -> FloatArray:
        s = self.progress(t_s)
        R = self._slerp([s]).as_matrix()[0]
        return invert_transform(transform(R, self._p0 + s * (self._p1 - self._p0)))

    def reference(
        self, t_s: float, dt_s: float = 1e-3
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(T_r1_from_r2, velocity_in_r1, omega_in_r1) of the reference at time t."""
        T_a, T_b = self.T_r1_from_r2(t_s), self.T_r1_from_r2(t_s + dt_s)
        vel = (T_b[:3, 3] - T_a[:3, 3]) / dt_s
        dR = T_b[:3, :3] @ T_a[:3, :3].T
        omega = Rotation.from_matrix(dR).as_rotvec() / dt_s
        return T_a, vel, omega


class ApproachController:
    """PD control of the relative pose towards the guidance reference, saturated per axis.

    Position: the chaser accelerates so that R2's position in R1 tracks the reference
    (a critically damped second-order loop of ``position_bandwidth_rad_s``). Attitude: the
    base turns so that R1→R2's attitude tracks the reference, torque = I·(ωn² e + 2ζωn ė).
    """

    def __init__(
        self,
        guidance: StraightLineGuidance,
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
        T_ref, v_ref, w_ref = self.guidance.reference(nav.time_s)
        wp, wa, z = c.position_bandwidth_rad_s, c.attitude_bandwidth_rad_s, c.damping_ratio
        e_p = nav.T_r1_from_r2[:3, 3] - T_ref[:3, 3]
        e_v = nav.velocity_in_r1 - v_ref
        # Relative position shrinks as the chaser accelerates towards +x of R1.
        accel = wp * wp * e_p + 2.0 * z * wp * e_v
        force = np.clip(self.mass_kg * accel, -c.max_force, c.max_force)
        e_R = Rotation.from_matrix(nav.T_r1_from_r2[:3, :3] @ T_ref[:3, :3].T).as_rotvec()
        e_w = nav.omega_in_r1 - w_ref
        w_b = nav.omega_base_in_base
        torque = self.inertia @ (wa * wa * e_R + 2.0 * z * wa * e_w) + np.cross(
            w_b, self.inertia @ w_b
        )
        torque = np.clip(torque, -c.max_torque, c.max_torque)
        return ChaserCommand(force_base_xyz=force, torque_base_xyz=torque)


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
        self._neg_max = -self.max_torque

    def torques(self, angles_rad: FloatArray, rates_rad_s: FloatArray) -> FloatArray:
        # Angle error wrapped to [-π, π) so that a set point of 180° is held from either side.
        err = (self.setpoint_rad - angles_rad + np.pi) % (2.0 * np.pi) - np.pi
        tau = self.kp * err - self.kd * rates_rad_s
        return np.minimum(np.maximum(tau, self._neg_max), self.max_torque)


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
