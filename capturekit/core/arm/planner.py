"""The arm's capture plan and its execution (Section 5.2, ref. 25 in spirit).

Frames, Jacobians and the momentum model (and CP&C's feed-forward): ``core.arm.jacobians``
and ``core.arm.momentum``. The plan (``CapturePlanner``), from the start of the capture:

1. **Reach** (joint space): from the current joints to the pre-grasp pose (the grasp pose
   moved back along the tool axis by ``pregrasp_standoff``) as the target is *predicted*
   to be when the reach ends. The path is the straight joint-space line bowed by
   ``sin(πs)·b`` with a bias ``b`` on the shoulder and elbow; the IK branch and the bias are
   the fastest pair that keeps ``reach_clearance`` from the target and ``base_clearance``
   from the base at the predicted target poses (``core.arm.reach_search``). The time
   scaling: sine-squared acceleration ramps and a cruise within the joint limits. Each new
   target estimate re-solves the end joints (a few Newton steps).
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
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from capturekit.core.arm.capture import T_cap_from_grasp, T_cap_from_pregrasp
from capturekit.core.arm.clearance import Clearance, ClearanceModel
from capturekit.core.arm.clearance_screen import ClearanceScreen
from capturekit.core.arm.jacobians import (
    arm_jacobian,
    base_jacobian,
    dls_solve,
    ik_newton,
    rotvec_between,
)
from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.arm.momentum import (
    ChaserInertia,
    MomentumModel,
    feedforward_wrench,
    predict_base_motion,
)
from capturekit.core.arm.profiles import SmoothProfile
from capturekit.core.arm.reach import ArmLimits, ReachPlan, ik_candidates, reach_profile
from capturekit.core.arm.reach_search import (
    MAX_FREE_FLOATING_CHECKS,
    MAX_REACH_CHECKS,
    ReachSearch,
    ReAim,
    SearchProblem,
    reach_options,
    search_reference,
    search_screened,
)
from capturekit.core.arm.target_motion import TargetEstimate
from capturekit.core.config.scenario import CaptureArmConfig, GraspConfig, PlannerKind, Scenario
from capturekit.core.spatial.frames import FloatArray, cross3, invert_transform, transform
from capturekit.core.spatial.geometry import target_support_frames


class CapturePhase(enum.Enum):
    """Where the capture stands."""

    IDLE = "idle"  # not started: the arm is held at Θ0
    REACH = "reach"  # joint-space motion to the pre-grasp pose
    APPROACH = "approach"  # straight along the grasp axis to the grasp pose
    SETTLE = "settle"  # at the grasp pose, waiting for the tolerances
    READY = "ready"  # within the tolerances: close the gripper
    CAPTURED = "captured"
    FAILED = "failed"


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

    def __init__(
        self,
        scenario: Scenario,
        planner: PlannerKind,
        control_dt_s: float,
        *,
        search: ReachSearch = ReachSearch.SCREENED,
    ):
        self.scenario = scenario
        self.search = search
        self.kind = planner
        self.cfg: CaptureArmConfig = scenario.capture.arm
        self.grasp_cfg: GraspConfig = scenario.capture.grasp
        self.dt = float(control_dt_s)
        self.arm = ArmGeometry.from_config(scenario.chaser)
        self.limits = ArmLimits.from_config(self.cfg)
        frames = target_support_frames(scenario.target)
        self.T_target_from_cap = frames.T_points_from_cap
        self.T_cap_from_target = invert_transform(frames.T_points_from_cap)
        self.centre_in_cap = self.T_cap_from_target[:3, 3].copy()
        self.T_cap_from_grasp = T_cap_from_grasp(scenario.capture)
        self.T_cap_from_pregrasp = T_cap_from_pregrasp(
            self.T_cap_from_grasp, self.cfg.pregrasp_standoff
        )
        self.clearance_model = ClearanceModel(scenario)
        self._screen: ClearanceScreen | None = None  # built on the first screened search
        self.free_floating = planner is PlannerKind.FREE_FLOATING
        self.momentum = MomentumModel(scenario.chaser)
        self._V_b = np.zeros(6)  # last base twist [ω; v], base axes
        self._last_base_turn_deg = 0.0
        self.phase = CapturePhase.IDLE
        self.events = PlannerEvents()
        # The estimate's largest 1σ of the capture point's position (m) and attitude (rad)
        # (the servo's, from the navigation's covariance; None: taken as exact). The
        # gripper closes only where they leave the fingers' envelope (``_confident``).
        self.estimate_std: tuple[float, float] | None = None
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
        self._ff_limit = np.array(
            [self.cfg.feedforward_max_torque] * 3 + [self.cfg.feedforward_max_force] * 3
        )
        self._last_error = np.full(6, np.nan)

    # ---- poses from the estimate ------------------------------------------------------

    def T_base_from_cap(self, time_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Predicted Σ_Cap in the base frame and its rates (base = R1 axes) at ``time_s``."""
        assert self.estimate is not None
        T_r1_from_cap, v, w = self.estimate.predict(time_s)
        return self.arm.T_base_from_r1 @ T_r1_from_cap, v, w

    def T_base_from_cap_batch(self, times_s: ArrayLike) -> FloatArray:
        """(n, 4, 4) predicted Σ_Cap in the base frame at several times."""
        assert self.estimate is not None
        out: FloatArray = self.arm.T_base_from_r1 @ self.estimate.predict_poses(times_s)
        return out

    def _reference(self, time_s: float) -> tuple[FloatArray, FloatArray]:
        """Σ_E's reference pose (base frame) and twist ``[ω; v]`` on the approach line."""
        assert self.events.reach_end_s is not None
        T_base_from_cap, v_cap, w = self.T_base_from_cap(time_s)
        sigma, sigma_d, _ = self.approach.at(time_s - self.events.reach_end_s)
        back = self.cfg.pregrasp_standoff - sigma
        T_cap_from_ee = self.T_cap_from_grasp @ transform(np.eye(3), [0.0, 0.0, -back])
        T_ref = T_base_from_cap @ T_cap_from_ee
        axis = T_ref[:3, 2]
        v_ref = v_cap + cross3(w, T_ref[:3, 3] - T_base_from_cap[:3, 3]) + axis * sigma_d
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
        T_base_from_cap, _, _ = self.T_base_from_cap(time_s)
        return T_base_from_cap @ self.T_cap_from_pregrasp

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
        T_base0_from_base = predict_base_motion(self.momentum, q_path, times, h0_body)
        self._last_base_turn_deg = math.degrees(
            float(np.linalg.norm(Rotation.from_matrix(T_base0_from_base[-1, :3, :3]).as_rotvec()))
        )
        T_base0_from_cap = self.arm.T_base_from_r1 @ self._inertial_estimate().predict_poses(times)
        T_base_from_cap = invert_transform(T_base0_from_base) @ T_base0_from_cap
        return T_base_from_cap[-1] @ self.T_cap_from_pregrasp, T_base_from_cap

    def _plan_reach(self, t0: float, q0: FloatArray) -> ReachPlan:
        cfg = self.cfg
        duration = 30.0  # first guess of when the reach ends, for the prediction
        best: ReachPlan | None = None
        screened = self.search is ReachSearch.SCREENED
        for _ in range(2):
            goal = self._pregrasp_goal(t0 + duration)
            cands = ik_candidates(self.arm, goal, q0, self.limits, batched=screened)
            if not cands:
                raise _PlanningError(
                    "pre-grasp pose unreachable: no inverse-kinematics solution within the "
                    f"joint limits for the target predicted at t={t0 + duration:.1f} s"
                )
            checks = MAX_FREE_FLOATING_CHECKS if self.free_floating else MAX_REACH_CHECKS
            options = reach_options(cands, q0, self.limits, batched=screened)[:checks]
            problem = SearchProblem(
                t0, q0, self._T_base_from_target_batch, self.clearance_model, self.limits,
                cfg.reach_clearance, cfg.base_clearance,
            )  # fmt: skip
            if self.free_floating:
                out = search_reference(problem, options, self._reaim(q0))
            elif screened:
                if self._screen is None:
                    self._screen = ClearanceScreen(self.clearance_model)
                out = search_screened(problem, options, self._screen)
            else:
                out = search_reference(problem, options)
            best = out.reach
            if best is None:
                raise _PlanningError(out.failure_reason(cfg.reach_clearance, cfg.base_clearance))
            duration = best.profile.duration_s
        assert best is not None
        self._check_approach_line(best)
        return best

    def _T_base_from_target_batch(self, times_s: FloatArray) -> FloatArray:
        out: FloatArray = self.T_base_from_cap_batch(times_s) @ self.T_cap_from_target
        return out

    def _reaim(self, q0: FloatArray) -> ReAim:
        def reaim(plan: ReachPlan, times: FloatArray) -> tuple[ReachPlan | None, FloatArray, float]:
            aimed, T_base_from_cap = self._free_floating_reach(plan, times, q0)
            return aimed, T_base_from_cap @ self.T_cap_from_target, self._last_base_turn_deg

        return reaim

    def _free_floating_reach(
        self, plan: ReachPlan, times: FloatArray, q0: FloatArray
    ) -> tuple[ReachPlan | None, FloatArray]:
        """Re-aim a reach at the pre-grasp pose seen from the base's predicted final pose:
        the base's motion depends on the path, the path's end on the goal, so iterate."""
        h0 = self.momentum.inertia(q0).H_b @ self._V_b
        T_base_from_cap = np.empty((0, 4, 4))
        for _ in range(6):
            goal, T_base_from_cap = self._free_floating_goal(plan, times, h0)
            q1, dp, dr = ik_newton(self.arm, goal, plan.q1, iterations=6)
            if dp > 1e-6 or dr > 1e-6:
                return None, T_base_from_cap
            prof = reach_profile(q1 - q0, plan.bias, self.limits)
            if prof is None:
                return None, T_base_from_cap
            moved = float(np.abs(q1 - plan.q1).max())
            plan = ReachPlan(plan.t0_s, q0, q1, plan.bias, prof, plan.min_clearance)
            times = plan.t0_s + (times - times[0]) * prof.duration_s / max(
                times[-1] - times[0], 1e-9
            )
            if moved < 1e-5:
                break
        goal, T_base_from_cap = self._free_floating_goal(plan, times, h0)
        return plan, T_base_from_cap

    def _check_approach_line(self, reach: ReachPlan) -> None:
        """The straight approach from the reach's end: reachable, within the joint limits,
        the gripper clear of the bar and the rest of the arm ``reach_clearance`` from the
        target (at the target pose predicted for the approach's end)."""
        t_end = reach.t_end_s + self.approach.duration_s
        if self.free_floating:
            times = np.linspace(reach.t0_s, reach.t_end_s, 41)
            h0 = self.momentum.inertia(reach.q0).H_b @ self._V_b
            T_base_from_cap = self._free_floating_goal(reach, times, h0)[1][-1]
        else:
            T_base_from_cap, _, _ = self.T_base_from_cap(t_end)
        q = reach.q1.copy()
        qs = []
        for back in np.linspace(self.cfg.pregrasp_standoff, 0.0, 7):
            goal = T_base_from_cap @ self.T_cap_from_grasp @ transform(np.eye(3), [0.0, 0.0, -back])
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
        cl = self.clearance_model.clearance(q_path, T_base_from_cap @ self.T_cap_from_target)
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
        qd, dqd = lim.limit_rates(st.qd, qd, self.dt)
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

        T_base_from_cap, _, _ = self.T_base_from_cap(time_s)
        T_base_from_ee = self.arm.T_base_from_ee(q_meas)
        return grasp_error(
            invert_transform(T_base_from_cap) @ T_base_from_ee, self.T_cap_from_grasp
        )

    def _check_settle(self, time_s: float, q_meas: FloatArray, qd_meas: FloatArray) -> None:
        if self.phase is not CapturePhase.SETTLE:
            return
        g = self.grasp_cfg
        err = self.estimated_grasp_error(time_s, q_meas)
        T_base_from_cap, v_cap, w = self.T_base_from_cap(time_s)
        T_e, J_m = arm_jacobian(self.arm, q_meas)
        tw = J_m @ qd_meas
        v_rel = tw[3:] - (v_cap + cross3(w, T_e[:3, 3] - T_base_from_cap[:3, 3]))
        w_rel = tw[:3] - w
        confident = self._confident()
        ok = (
            confident
            and np.linalg.norm(err[:3]) <= g.position_tolerance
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
                f"{math.degrees(float(np.linalg.norm(w_rel))):.2f}°/s"
                + ("" if confident else self._unconfident_detail()),
            )

    def _confident(self) -> bool:
        """Whether the estimate is certain enough to close on: the grasp tolerance plus
        ``confidence_sigmas`` of its 1σ within the envelope the fingers hold the bar over,
        in position and in attitude (a coasting estimate, the support hidden by the arm or
        unlit, grows its σ as its model says)."""
        if self.estimate_std is None:
            return True
        g, (pos, att) = self.grasp_cfg, self.estimate_std
        k = g.confidence_sigmas
        return (
            g.position_tolerance + k * pos <= g.envelope_position
            and g.attitude_tolerance_deg + k * math.degrees(att) <= g.envelope_attitude_deg
        )

    def _unconfident_detail(self) -> str:
        assert self.estimate_std is not None
        pos, att = self.estimate_std
        return f", the estimate's 1σ {pos * 1e3:.1f} mm, {math.degrees(att):.2f}° (too uncertain)"

    # ---- CP&C feed-forward ----------------------------------------------------------------

    def _update_feedforward(
        self,
        sp: tuple[FloatArray, FloatArray, FloatArray],
        inertia: ChaserInertia | None,
        V_b: FloatArray,
    ) -> None:
        """The base's feed-forward for this step (``momentum.feedforward_wrench``; CP&C
        only, during the capture), and its saturation scale α for the next resolved-rate
        step."""
        if (
            self.kind is not PlannerKind.CPC
            or inertia is None
            or self.phase in (CapturePhase.IDLE, CapturePhase.CAPTURED)
        ):
            self._ff = np.zeros(6)
            self._ff_prev = None
            return
        self._ff, alpha, self._ff_prev = feedforward_wrench(
            inertia, sp[1], sp[2], V_b, self.dt, self._ff_prev, self._ff_limit
        )
        if self._clik is not None:
            self._clik.alpha = alpha

    def feedforward_wrench(self) -> FloatArray:
        """The last feed-forward ``[τ; f]`` for the base (base axes, about its CM)."""
        return self._ff.copy()

    @property
    def tracking_error(self) -> FloatArray:
        """Last resolved-rate error ``[rotation vector; position]`` (base axes)."""
        return self._last_error.copy()


class _PlanningError(Exception):
    """No plan: the message is the capture's failure reason."""
