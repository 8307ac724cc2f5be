"""Relative navigation: an error-state Kalman filter on the target's state seen from the base.

State (docs/closed-loop.md), all in the chaser base's body frame B (Σ_R1 is fixed to it):

- ``p``: the target's CM relative to the base's CM, B axes (to the whole chaser's CM where
  the arm's offset is given: "The arm's reaction" below);
- ``u``: the inertial relative velocity of the two CMs, B axes (not ṗ: ṗ = u − ω_B × p);
- ``R_bt``: the target body's attitude in B;
- ``omega_t``: the target's inertial angular rate, target axes: a random walk, or with
  ``navigation.target_rotation_model = "torque_free"`` Euler's equations of the target's
  inertia (a tumbling target: its body rate turns about its axes) plus that random walk;
- ``bias``: the base gyro's bias (a random walk).

The filter propagates with the gyro's rate (less the bias) and the thrusters' known mean
force; it fuses the stereo poses of Σ_R2 in Σ_R1. With CMs as the translational state the
only modelled acceleration is the thrust (differential gravity, ~n²·r, enters as process
noise). Attitude errors are right-multiplicative rotation vectors: R = R̂ Exp(δθ). Error
state, 15: δp, δu, δθ, δω, δb.

The arm's reaction (``advance``'s ``arm_offset``). Where the chaser hands the filter its
encoders' reading, converted to c, the whole chaser's CM relative to the base CM (base
axes), and ċ, its rate relative to the base (``core.arm.momentum.chaser_cm_offset``), p and
u are kept relative to the *chaser's* CM, which the arm cannot move: only the thrust
accelerates it. The base's own, as the outputs and the measurement use them, are then
p_base = p + c and u_base = u + ċ + ω_B × c: the base's translation that the arm induces
(its momentum conserved) is predicted from the chaser's own model and encoders; the base's
rotation is the gyro's. Without a reading c = ċ = 0: p, u are the base CM's.

Latency. A pose measured at image time t_i arrives at t_i + latency. With compensation
the filter keeps its states and inputs since then, rolls back to t_i, fuses the
measurement there and re-propagates with the recorded inputs to now; without, it fuses
the old measurement as if it were taken now.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation
from scipy.special import gammaincinv

from capturekit.core.config.scenario import (
    MeasurementNoise,
    NavigationConfig,
    TargetRotationModel,
)
from capturekit.core.gnc.noise_scale import MeasurementNoiseScale
from capturekit.core.spatial.frames import FloatArray, cross3, mat3_array, mat3_from_rotvec, skew

log = logging.getLogger(__name__)

N_STATE = 15
P, U, TH, OM, BI = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15))


def vision_measurement_covariance(config: NavigationConfig, T_meas: ArrayLike) -> FloatArray:
    """R (6×6: position in Σ_R1, attitude error in Σ_R2) of a stereo pose: the configured
    1σ at the reference range, scaled with the range (depth as r², across and attitude as
    r), floored at ``min_std_scale``."""
    c = config
    T = np.asarray(T_meas, dtype=float)
    k = max(float(np.linalg.norm(T[:3, 3])) / c.reference_range_m, c.min_std_scale)
    pos = np.asarray(c.position_std_m) * np.array([k * k, k, k])
    att = np.radians(c.attitude_std_deg) * k
    return np.diag(np.concatenate([pos, att]) ** 2)


def _exp(rotvec: FloatArray) -> FloatArray:
    """Rotation matrix of a rotation vector (frames' Rodrigues formula, as scipy's)."""
    return mat3_array(mat3_from_rotvec(np.asarray(rotvec, dtype=float).tolist()))


def _log(R: FloatArray) -> FloatArray:
    return np.asarray(Rotation.from_matrix(R).as_rotvec())


@dataclass
class FilterState:
    """Nominal state, covariance of the error state, and the state's time."""

    time_s: float
    p: FloatArray
    u: FloatArray
    R_bt: FloatArray
    omega_t: FloatArray
    bias: FloatArray
    cov: FloatArray

    def copy(self) -> FilterState:
        return FilterState(
            self.time_s,
            self.p.copy(),
            self.u.copy(),
            self.R_bt.copy(),
            self.omega_t.copy(),
            self.bias.copy(),
            self.cov.copy(),
        )


@dataclass(frozen=True)
class PoseMeasurement:
    """A stereo pose of Σ_R2 in Σ_R1 taken at ``image_time_s``, with its own 6×6 covariance
    when the measuring algorithm gives one (position in Σ_R1, m²; attitude residual
    Log(R_trueᵀ R_meas) in Σ_R2, rad²; ``core.camera.measurement.PoseNoise``)."""

    image_time_s: float
    T_r1_from_r2: FloatArray  # (4, 4)
    covariance: FloatArray | None = None  # (6, 6); None, or not finite: none given


@dataclass(frozen=True)
class FusionResult:
    accepted: bool
    mahalanobis2: float
    reinitialised: bool = False


@dataclass
class _Step:
    """Filter state at a GNC instant and the inputs held until the next one."""

    state: FilterState
    gyro_rad_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    accel_body: FloatArray = field(default_factory=lambda: np.zeros(3))
    alpha_body: FloatArray = field(default_factory=lambda: np.zeros(3))


class RelativeNavigationFilter:
    """The filter of the module doc.

    ``T_base_from_r1`` mounts Σ_R1 on the base (CM frame); ``T_target_from_r2`` mounts Σ_R2
    on the target body (CM frame): the target's geometry, which the chaser knows.
    ``target_inertia`` (3×3, target body axes) is the target's inertia as the chaser knows
    it, which the torque-free rotation model needs.
    """

    def __init__(
        self,
        config: NavigationConfig,
        T_base_from_r1: ArrayLike,
        T_target_from_r2: ArrayLike,
        latency_s: float,
        gyro_sample_s: float,
        target_inertia: ArrayLike | None = None,
    ):
        self.config = config
        self._J: FloatArray | None = None
        self._J_inv: FloatArray | None = None
        if config.target_rotation_model is TargetRotationModel.TORQUE_FREE:
            if target_inertia is None:
                raise ValueError("the torque-free rotation model needs the target's inertia")
            self._J = np.asarray(target_inertia, dtype=float).reshape(3, 3)
            self._J_inv = np.asarray(np.linalg.inv(self._J), dtype=float)
        T1 = np.asarray(T_base_from_r1, dtype=float)
        T2 = np.asarray(T_target_from_r2, dtype=float)
        self.R_b1, self.l_b1 = T1[:3, :3], T1[:3, 3]
        self.R_t2, self.l_t2 = T2[:3, :3], T2[:3, 3]
        self.latency_s = float(latency_s)
        g = config.gyro
        dt = float(gyro_sample_s)
        # Continuous noise densities; the gyro's white noise is its angle random walk.
        self._q_gyro = math.radians(g.noise_density_deg_sqrt_s) ** 2
        self._q_bias = math.radians(g.bias_walk_deg_s_sqrt_s) ** 2
        self._q_acc = config.acceleration_noise**2
        self._q_om = config.target_rate_noise**2
        self._bias0_var = math.radians(g.bias_initial_deg_s) ** 2
        # The χ²(6) quantile, as scipy.stats.chi2.ppf computes it (2·P⁻¹(k/2, p)), without
        # importing scipy.stats (~1 s at every stage start).
        self._gate = float(2.0 * gammaincinv(3.0, config.gate_probability))
        self._gyro_dt = dt
        self.state: FilterState | None = None
        self._history: list[_Step] = []
        self._inputs: list[tuple[float, FloatArray, FloatArray, FloatArray]] = []
        self._rejections = 0
        # (time, c, ċ) of the arm's offset of the chaser's CM (module doc), kept as long as
        # the history; none: zero.
        self._offsets: list[tuple[float, FloatArray, FloatArray]] = []
        self._gyro_now = np.zeros(3)
        # One scale on every R, matched to the accepted innovations (core.gnc.noise_scale).
        lo, hi = config.noise_scale_bounds
        self.noise_scale = MeasurementNoiseScale(config.noise_scale_window, (lo, hi))
        # Cleared by the GNC while the arm works in front of the cameras: its edges can
        # make wrong poses look valid, and a restart from one of them is worse than coasting.
        self.allow_reinitialisation = True
        # Cleared with it: the scale matched on the unobstructed views does not hold for
        # the partly hidden support; each R is then used as given.
        self.match_noise_scale = True

    # ---- outputs ---------------------------------------------------------------------

    @property
    def initialised(self) -> bool:
        return self.state is not None

    def T_r1_from_r2(self, s: FilterState | None = None) -> FloatArray:
        """The estimated pose of Σ_R2 in Σ_R1."""
        s = s or self._require()
        c, _ = self.arm_offset_at(s.time_s)
        T = np.eye(4)
        T[:3, :3] = self.R_b1.T @ s.R_bt @ self.R_t2
        T[:3, 3] = self.R_b1.T @ (s.p + c + s.R_bt @ self.l_t2 - self.l_b1)
        return T

    def arm_offset_at(self, time_s: float) -> tuple[FloatArray, FloatArray]:
        """(c, ċ) at ``time_s`` (module doc), linear between the recorded instants, held
        beyond them; zeros without any."""
        offs = self._offsets
        if not offs:
            return np.zeros(3), np.zeros(3)
        if time_s <= offs[0][0]:
            return offs[0][1], offs[0][2]
        for (t0, c0, d0), (t1, c1, d1) in pairwise(offs):
            if time_s <= t1:
                a = (time_s - t0) / (t1 - t0) if t1 > t0 else 1.0
                return c0 + a * (c1 - c0), d0 + a * (d1 - d0)
        return offs[-1][1], offs[-1][2]

    def _base_u(self, s: FilterState, w_b: FloatArray) -> FloatArray:
        """The base CM's u (module doc) from the state's, with the base rate ``w_b``."""
        c, c_dot = self.arm_offset_at(s.time_s)
        return np.asarray(s.u + c_dot + cross3(w_b, c))

    def relative_rates(self, gyro_rad_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(velocity_in_r1, omega_in_r1, omega_base_in_base) of the estimate.

        velocity_in_r1 is the rate of Σ_R2's origin's coordinates in Σ_R1, omega_in_r1
        Σ_R2's angular rate relative to Σ_R1 (both as ``core.control.NavState`` defines).
        """
        s = self._require()
        w_b = np.asarray(gyro_rad_s, float) - s.bias
        lever = s.R_bt @ self.l_t2
        w_t_b = s.R_bt @ s.omega_t
        c, _ = self.arm_offset_at(s.time_s)
        p_dot = self._base_u(s, w_b) - cross3(w_b, s.p + c)
        lever_dot = cross3(w_t_b - w_b, lever)
        return self.R_b1.T @ (p_dot + lever_dot), self.R_b1.T @ (w_t_b - w_b), w_b

    def base_velocity(self) -> FloatArray:
        """The base CM's velocity, base axes, relative to the target's CM: −u. The target's
        CM is the origin of its orbital frame (it moves on its orbit; its controller acts
        by torques only), so this is the base's velocity in that frame."""
        s = self._require()
        out: FloatArray = -self._base_u(s, self._gyro_now - s.bias)
        return out

    def pose_covariance(self, s: FilterState | None = None) -> FloatArray:
        """6×6 covariance of the estimated Σ_R1→Σ_R2 pose: position (Σ_R1), attitude (Σ_R2)."""
        s = s or self._require()
        H = self._H(s)
        return np.asarray(H @ s.cov @ H.T)

    def _require(self) -> FilterState:
        if self.state is None:
            raise RuntimeError("the filter has no estimate yet")
        return self.state

    # ---- measurement model -----------------------------------------------------------

    def _H(self, s: FilterState) -> FloatArray:
        H = np.zeros((6, N_STATE))
        H[0:3, P] = self.R_b1.T
        H[0:3, TH] = -self.R_b1.T @ s.R_bt @ skew(self.l_t2)
        H[3:6, TH] = self.R_t2.T
        return H

    def _residual(self, s: FilterState, T_meas: FloatArray) -> FloatArray:
        T_hat = self.T_r1_from_r2(s)
        r = np.empty(6)
        r[:3] = T_meas[:3, 3] - T_hat[:3, 3]
        r[3:] = _log(T_hat[:3, :3].T @ T_meas[:3, :3])
        return r

    def measurement_covariance(
        self, T_meas: ArrayLike, covariance: ArrayLike | None = None
    ) -> FloatArray:
        """R of a stereo pose: its own ``covariance`` where it has a usable one and the
        configuration says so (``navigation.measurement_noise = "measurement"``), else the
        configured model (``vision_measurement_covariance``)."""
        if covariance is not None and self.config.measurement_noise is MeasurementNoise.MEASUREMENT:
            C = np.asarray(covariance, dtype=float)
            if C.shape == (6, 6) and np.all(np.isfinite(C)):
                C = 0.5 * (C + C.T)
                if np.linalg.eigvalsh(C)[0] > 0.0:
                    return C
        return vision_measurement_covariance(self.config, T_meas)

    @property
    def noise_scale_used(self) -> float:
        """The scale on each R now (1 while ``match_noise_scale`` is off)."""
        return self._scale()

    def covariance_of(self, m: PoseMeasurement) -> FloatArray:
        """R of a measurement as the filter uses it: ``measurement_covariance`` times the
        scale matched to the innovations (``noise_scale``; 1 until its window is full, and
        while ``match_noise_scale`` is off)."""
        out: FloatArray = self._scale() * self._unscaled(m)
        return out

    def _scale(self) -> float:
        return self.noise_scale.scale if self.match_noise_scale else 1.0

    def _unscaled(self, m: PoseMeasurement) -> FloatArray:
        return self.measurement_covariance(m.T_r1_from_r2, m.covariance)

    # ---- initialisation --------------------------------------------------------------

    def _initial_state(self, m: PoseMeasurement, time_s: float) -> FilterState:
        T = np.asarray(m.T_r1_from_r2, dtype=float)
        R_bt = self.R_b1 @ T[:3, :3] @ self.R_t2.T
        p = self.R_b1 @ T[:3, 3] + self.l_b1 - R_bt @ self.l_t2 - self.arm_offset_at(time_s)[0]
        c = self.config
        Rm = self.covariance_of(m)
        H = self._H(FilterState(time_s, p, np.zeros(3), R_bt, np.zeros(3), np.zeros(3), np.eye(15)))
        cov = np.zeros((N_STATE, N_STATE))
        # Pose errors as the measurement's, mapped back through the (invertible) pose block.
        Hp = H[:, np.r_[0:3, 6:9]]
        Hp_inv = np.linalg.inv(Hp)
        pose_cov = Hp_inv @ Rm @ Hp_inv.T
        idx = np.r_[0:3, 6:9]
        cov[np.ix_(idx, idx)] = pose_cov
        cov[U, U] = np.eye(3) * c.initial_velocity_std**2
        cov[OM, OM] = np.eye(3) * math.radians(c.initial_rate_std_deg_s) ** 2
        cov[BI, BI] = np.eye(3) * self._bias0_var
        return FilterState(time_s, p, np.zeros(3), R_bt, np.zeros(3), np.zeros(3), cov)

    # ---- propagation -----------------------------------------------------------------

    def _propagate(
        self,
        s: FilterState,
        dt: float,
        gyro: FloatArray,
        accel_body: FloatArray,
        alpha_body: FloatArray | None = None,
    ) -> FilterState:
        """The state ``dt`` later, inputs held (gyro rate, thrust acceleration of the base,
        and the base's angular acceleration the commanded torque gives, where known)."""
        if dt <= 0.0:
            return s.copy()
        w_b = gyro - s.bias
        if alpha_body is not None:
            # The gyro's rate is that of the step's start; the torque turns the base faster
            # or slower over it: its mean rate over the step, exact for a constant torque to
            # second order. At 5 m an unmodelled 0.01° of the base's turn is 1 mm across.
            w_b = w_b + 0.5 * dt * alpha_body
        w_t = s.omega_t
        # Nominal: p, u in the rotating base frame; exact rotations over the step.
        p_dot = s.u - cross3(w_b, s.p)
        u_dot = -cross3(w_b, s.u) - accel_body
        p = s.p + dt * p_dot + 0.5 * dt * dt * (u_dot - cross3(w_b, p_dot))
        u = s.u + dt * u_dot
        w_t_end, w_t_turn, A_om = self._target_rotation(w_t, dt)
        R_bt = _exp(-w_b * dt) @ s.R_bt @ _exp(w_t_turn * dt)
        # Error dynamics δẋ = F δx + G n (module doc), discretised to second order.
        F = np.zeros((N_STATE, N_STATE))
        Wb = skew(w_b)
        F[P, P] = -Wb
        F[P, U] = np.eye(3)
        F[P, BI] = -skew(s.p)
        F[U, U] = -Wb
        F[U, BI] = -skew(s.u)
        F[TH, TH] = -skew(w_t)
        F[TH, OM] = np.eye(3)
        F[TH, BI] = s.R_bt.T
        if A_om is not None:
            F[OM, OM] = A_om
        Fdt = F * dt
        Phi = np.eye(N_STATE) + Fdt + 0.5 * Fdt @ Fdt
        Qc = np.zeros((N_STATE, N_STATE))
        # Gyro white noise enters like the bias error (sign included in G).
        G_n = np.zeros((N_STATE, 3))
        G_n[P] = -skew(s.p)
        G_n[U] = -skew(s.u)
        G_n[TH] = s.R_bt.T
        Qc += self._q_gyro * (G_n @ G_n.T)
        Qc[U, U] += self._q_acc * np.eye(3)
        Qc[OM, OM] += self._q_om * np.eye(3)
        Qc[BI, BI] += self._q_bias * np.eye(3)
        Qd = 0.5 * (Phi @ Qc @ Phi.T + Qc) * dt
        cov = Phi @ s.cov @ Phi.T + Qd
        return FilterState(s.time_s + dt, p, u, R_bt, w_t_end, s.bias.copy(), 0.5 * (cov + cov.T))

    def _target_rotation(
        self, w_t: FloatArray, dt: float
    ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """(the target's body rate ``dt`` later, its mean over the step, the Jacobian of its
        rate's derivative or None). Constant rate: the rate itself. Torque-free: Euler's
        equations J ω̇ = −ω × Jω by the midpoint rule (second order, as the rest of the
        step); the Jacobian of ω̇ is J⁻¹([Jω]× − [ω]× J)."""
        J, J_inv = self._J, self._J_inv
        if J is None or J_inv is None:
            return w_t.copy(), w_t, None

        def rate_of_change(w: FloatArray) -> FloatArray:
            out: FloatArray = J_inv @ -np.cross(w, J @ w)
            return out

        w_mid = w_t + 0.5 * dt * rate_of_change(w_t)
        w_end = w_t + dt * rate_of_change(w_mid)
        A: FloatArray = J_inv @ (skew(J @ w_t) - skew(w_t) @ J)
        return w_end, w_mid, A

    def _held(self, s: FilterState, until_s: float, step: _Step) -> FilterState:
        """``s`` propagated to ``until_s`` with the inputs ``step`` recorded."""
        return self._propagate(
            s, until_s - s.time_s, step.gyro_rad_s, step.accel_body, step.alpha_body
        )

    def _update(self, s: FilterState, m: PoseMeasurement) -> tuple[FilterState, FusionResult]:
        """Fuse ``m`` into ``s`` with its covariance (``covariance_of``), which the χ² gate
        of the innovation uses too."""
        H = self._H(s)
        r = self._residual(s, np.asarray(m.T_r1_from_r2, dtype=float))
        R_given = self._unscaled(m)
        R_m = self._scale() * R_given
        HPHt = H @ s.cov @ H.T
        S = HPHt + R_m
        S_inv = np.linalg.inv(S)
        d2 = float(r @ S_inv @ r)
        if d2 > self._gate:
            return s, FusionResult(False, d2)
        if self.match_noise_scale:
            self.noise_scale.add(r, HPHt, R_given)
        K = s.cov @ H.T @ S_inv
        dx = K @ r
        IKH = np.eye(N_STATE) - K @ H
        cov = IKH @ s.cov @ IKH.T + K @ R_m @ K.T  # Joseph
        out = FilterState(
            s.time_s,
            s.p + dx[P],
            s.u + dx[U],
            s.R_bt @ _exp(dx[TH]),
            s.omega_t + dx[OM],
            s.bias + dx[BI],
            0.5 * (cov + cov.T),
        )
        return out, FusionResult(True, d2)

    # ---- the GNC-facing interface ----------------------------------------------------

    def advance(
        self,
        time_s: float,
        gyro_rad_s: ArrayLike,
        accel_body: ArrayLike,
        arm_offset: tuple[ArrayLike, ArrayLike] | None = None,
    ) -> None:
        """Propagate to ``time_s`` with the inputs held since the last call, then record
        the new inputs (the gyro at ``time_s``, the thrust acceleration until the next call)
        and, where given, the arm's offset (c, ċ) at ``time_s`` (module doc)."""
        gyro = np.asarray(gyro_rad_s, dtype=float)
        acc = np.asarray(accel_body, dtype=float)
        self._gyro_now = gyro
        horizon = self.latency_s + 2.0 * self._gyro_dt + 1e-9
        if arm_offset is not None:
            c, c_dot = (np.asarray(v, dtype=float) for v in arm_offset)
            self._offsets.append((time_s, c, c_dot))
            while len(self._offsets) > 2 and self._offsets[1][0] < time_s - horizon - 1.0:
                self._offsets.pop(0)
        # Inputs are kept before the first estimate too: an initialisation from a delayed
        # image propagates through them.
        self._inputs.append((time_s, gyro, acc, np.zeros(3)))
        while len(self._inputs) > 2 and self._inputs[1][0] < time_s - horizon:
            self._inputs.pop(0)
        if self.state is None:
            return
        last = self._history[-1] if self._history else None
        if last is not None and time_s > self.state.time_s:
            self.state = self._held(self.state, time_s, last)
        self._history.append(_Step(self.state.copy(), gyro, acc))
        while len(self._history) > 2 and self._history[1].state.time_s < time_s - horizon:
            self._history.pop(0)

    def set_input(
        self, gyro_rad_s: ArrayLike, accel_body: ArrayLike, alpha_body: ArrayLike | None = None
    ) -> None:
        """Replace the inputs recorded at the current instant (thrust is known only after
        the controller has run on the navigation state); ``alpha_body``: the base's angular
        acceleration its commanded torque gives until the next instant (rad/s², base axes;
        None: not known, the gyro's rate held)."""
        gyro = np.asarray(gyro_rad_s, dtype=float)
        acc = np.asarray(accel_body, dtype=float)
        alpha = np.zeros(3) if alpha_body is None else np.asarray(alpha_body, dtype=float)
        if self._inputs:
            t = self._inputs[-1][0]
            self._inputs[-1] = (t, gyro, acc, alpha)
        if self._history:
            self._history[-1].gyro_rad_s = gyro
            self._history[-1].accel_body = acc
            self._history[-1].alpha_body = alpha

    def fuse(
        self, m: PoseMeasurement, now_s: float, gyro_rad_s: ArrayLike, accel_body: ArrayLike
    ) -> FusionResult:
        """Fuse a pose measurement that is available at ``now_s``."""
        gyro = np.asarray(gyro_rad_s, dtype=float)
        acc = np.asarray(accel_body, dtype=float)
        comp = self.config.latency_compensation
        if self.state is None:
            t0 = m.image_time_s if comp else now_s
            self._initialise(m, t0, now_s, gyro, acc)
            self._rejections = 0
            log.info("navigation initialised at %.2f s from the image of %.2f s", now_s, t0)
            return FusionResult(True, 0.0, reinitialised=True)
        if not comp or m.image_time_s >= self.state.time_s:
            self.state, res = self._update(self.state, m)
            if self._history:
                self._history[-1].state = self.state.copy()
        else:
            res = self._fuse_delayed(m)
        if res.accepted:
            self._rejections = 0
            return res
        self._rejections += 1
        if self._rejections >= self.config.max_rejections and self.allow_reinitialisation:
            log.warning(
                "navigation: %d measurements rejected in a row; re-initialised at %.2f s",
                self._rejections,
                now_s,
            )
            self.state = None
            self._history = []
            r = self.fuse(m, now_s, gyro, acc)
            return FusionResult(False, res.mahalanobis2, reinitialised=r.reinitialised)
        return res

    def _initialise(
        self, m: PoseMeasurement, t0: float, now_s: float, gyro: FloatArray, acc: FloatArray
    ) -> None:
        """Start from a measurement of time t0 and propagate it to now through the recorded
        inputs, keeping a history from t0 on for the delayed measurements to come."""
        s = self._initial_state(m, t0)
        inputs = [x for x in self._inputs if t0 < x[0] <= now_s + 1e-9]
        before = [x for x in self._inputs if x[0] <= t0 + 1e-9]
        g0, a0, al0 = before[-1][1:] if before else (gyro, acc, np.zeros(3))
        history = [_Step(s.copy(), g0, a0, al0)]
        for t, g, a, al in inputs:
            prev = history[-1]
            s = self._held(s, t, prev)
            history.append(_Step(s.copy(), g, a, al))
        if s.time_s < now_s - 1e-9:
            prev = history[-1]
            s = self._held(s, now_s, prev)
            history.append(_Step(s.copy(), gyro, acc))
        self.state = s
        self._history = history

    def _fuse_delayed(self, m: PoseMeasurement) -> FusionResult:
        """Roll back to the image time, fuse, and re-propagate through the history."""
        hist = self._history
        t_img = m.image_time_s
        j = max((i for i, h in enumerate(hist) if h.state.time_s <= t_img), default=None)
        if j is None:
            # Older than anything kept: fuse at the oldest state (no better choice).
            j, t_img = 0, hist[0].state.time_s
        base = hist[j]
        s = self._held(base.state, t_img, base)
        s, res = self._update(s, m)
        if not res.accepted:
            return res
        for i in range(j + 1, len(hist)):
            prev = hist[i - 1]
            s = self._held(s, hist[i].state.time_s, prev)
            hist[i].state = s.copy()
        self.state = s
        return res
