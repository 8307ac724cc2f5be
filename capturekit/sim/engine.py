"""The simulation loop: DART dynamics, orbital forces, controllers, momentum bookkeeping.

DART's world frame is Σ_O2, the target's orbital frame. Its FreeJoint (dartpy ≥ 6.10)
uses world-frame coordinates: velocities [ω; v] of the body origin and forces [τ; f]
about it, in Σ_O2 axes. Both body frames have their origin at the CM.

Momentum. DART integrates with semi-implicit Euler, which lets the momentum of a
free-floating multibody drift by O(h) (measured: 3e-3 relative over 10 s at 5 ms). The
physics of a free-floating robot is that momentum changes only by external impulses, so
each step the loop integrates the external wrench exactly into the momentum and projects
the root twist onto it (a manifold projection; only the base's 6 DOF change, by O(h)).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.config.scenario import OrbitModel, Scenario
from capturekit.core.dynamics.orbit import cw_acceleration_xyz
from capturekit.core.gnc.control import (
    ApproachController,
    ChaserController,
    JointHold,
    Navigator,
    RigidState,
    StraightLineGuidance,
    TargetController,
    TruthNavigator,
    relative_state,
)
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.core.spatial.frames import (
    FloatArray,
    Vec3,
    cross_vec3,
    invert_transform,
    mat3_array,
    mat3_t_vec,
    mat3_tuple,
    mat3_vec,
    quat_wxyz_from_rotation,
)
from capturekit.core.spatial.geometry import target_support_frames
from capturekit.errors import ScenarioError
from capturekit.sim import momentum
from capturekit.sim.hooks import ArmServo, ProgressCallback, Sampler, StepMonitor
from capturekit.sim.initial_state import set_initial_state
from capturekit.sim.models import Models, build_models
from capturekit.sim.momentum import (
    add_impulse,
    free_joint_rotation,
    project_rigid_body,
    rigid_state,
    spatial_momentum_about_origin,
)
from capturekit.sim.records import RunLog, SimulationResult, StreamedRun
from capturekit.sim.resources import check_resources

log = logging.getLogger(__name__)


STREAM_BLOCK_ROWS = 32_768
"""Rows per block of ``Simulator.run_streamed`` (one Parquet row group each): 164 s at
200 Hz, so the paper's 75 s run is one block, as ``run`` writes it."""


class Simulator:
    """One mission run: models, initial state, controllers and the stepping loop.

    ``navigator`` and ``controller`` default to ideal feedback and the straight-line
    approach; the closed-loop stage passes its own. ``arm_controller`` and
    ``contact_monitor`` (each built from the models by the given factory, or set as
    attributes before ``run``) replace the fixed ``JointHold`` of the arm and watch every
    DART step; without them the loop is what it was.
    """

    def __init__(
        self,
        scenario: Scenario,
        navigator: Navigator | None = None,
        controller: ChaserController | None = None,
        samplers: Sequence[Sampler] = (),
        arm_controller: Callable[[Models], ArmServo] | None = None,
        contact_monitor: Callable[[Models], StepMonitor] | None = None,
    ):
        self.scenario = scenario
        self.samplers = list(samplers)
        self.models: Models = build_models(scenario)
        set_initial_state(scenario, self.models)
        m = self.models
        frames = target_support_frames(scenario.target)
        self.T_target_from_r2 = frames.T_points_from_r2
        self.T_target_from_cap = frames.T_points_from_cap
        self.T_base_from_r1 = m.arm.T_base_from_r1
        self.T_link6_from_ee = m.arm.T_link6_from_ee
        M = m.chaser.getMassMatrix()
        R_b = Rotation.from_rotvec(m.chaser.getPositions()[:3]).as_matrix()
        self.chaser_mass_kg = float(m.chaser.getMass())
        # Locked inertia of the whole chaser about the base CM, base axes.
        self.chaser_inertia_base = R_b.T @ M[:3, :3] @ R_b
        self.navigator: Navigator = navigator or TruthNavigator(
            self.T_base_from_r1, self.T_target_from_r2
        )
        if controller is None:
            base_state, target_state = self.states()
            nav0 = relative_state(
                base_state, target_state, self.T_base_from_r1, self.T_target_from_r2
            )
            guidance = StraightLineGuidance(nav0.T_r1_from_r2, scenario.approach)
            controller = ApproachController(
                guidance, scenario.approach, self.chaser_mass_kg, self.chaser_inertia_base
            )
            log.info(
                "approach: %.3f m in %.2f s (straight line in Σ_R2)",
                guidance.distance_m,
                guidance.duration_s,
            )
        self.controller: ChaserController = controller
        self.joint_hold = JointHold(scenario.chaser.arm, np.diag(M)[6:])
        self.contact_monitor: StepMonitor | None = (
            contact_monitor(m) if contact_monitor is not None else None
        )
        self.arm_controller: ArmServo | None = (
            arm_controller(m) if arm_controller is not None else None
        )
        target_I = m.target_body.getInertia().getMoment()
        self.target_controller = TargetController(scenario.target, target_I)

    def states(self) -> tuple[RigidState, RigidState]:
        """Current truth of the base and the target."""
        m = self.models
        return (
            rigid_state(m.chaser.getPositions(), m.chaser.getVelocities()),
            rigid_state(m.target.getPositions(), m.target.getVelocities()),
        )

    def run(self, progress: ProgressCallback | None = None) -> SimulationResult:
        """Step to the scenario's duration; one truth row per control step."""
        sim = self.scenario.simulation
        n_steps = round(sim.duration_s * sim.control_rate_hz)
        check_resources(n_steps)
        samplers = self._samplers_by_period()
        log = RunLog()
        wall = self._hot_loop(n_steps, samplers, log, progress)
        if progress is not None:
            progress(n_steps, n_steps)
        dt_ctrl = 1.0 / sim.control_rate_hz
        t = np.arange(n_steps + 1, dtype=float) * dt_ctrl
        truth = self._truth(t, *log.stacked(n_steps))
        return SimulationResult(truth=truth, wall_time_s=wall, steps=n_steps)

    def run_streamed(
        self,
        sink: Callable[[TruthTrajectory], None],
        progress: ProgressCallback | None = None,
        block_rows: int = STREAM_BLOCK_ROWS,
    ) -> StreamedRun:
        """``run``, with the truth handed to ``sink`` in blocks of about ``block_rows``
        rows as it is simulated (the same rows as ``run``'s truth, in order): memory stays
        flat in the mission's length."""
        sim = self.scenario.simulation
        n_steps = round(sim.duration_s * sim.control_rate_hz)
        check_resources(min(n_steps, block_rows))
        dt_ctrl = 1.0 / sim.control_rate_hz
        first_row = [0]

        def flush(log: RunLog, final: bool) -> None:
            arrays = log.take(final)
            rows = arrays[0].shape[0]
            t = np.arange(first_row[0], first_row[0] + rows, dtype=float) * dt_ctrl
            sink(self._truth(t, *arrays))
            first_row[0] += rows

        log = RunLog()
        wall = self._hot_loop(n_steps, self._samplers_by_period(), log, progress, flush, block_rows)
        flush(log, True)
        if progress is not None:
            progress(n_steps, n_steps)
        return StreamedRun(wall_time_s=wall, steps=n_steps, end_time_s=n_steps * dt_ctrl)

    def _samplers_by_period(self) -> list[tuple[int, Sampler]]:
        """Each sampler with its period in control steps (its rate must divide the control
        rate)."""
        sim = self.scenario.simulation
        samplers: list[tuple[int, Sampler]] = []
        for sampler in self.samplers:
            per = sim.control_rate_hz / sampler.rate_hz
            if abs(per - round(per)) > 1e-9 or round(per) < 1:
                raise ScenarioError(
                    f"vision.rate_hz: expected a divisor of simulation.control_rate_hz "
                    f"({sim.control_rate_hz}), got {sampler.rate_hz}"
                )
            samplers.append((round(per), sampler))
        return samplers

    def _hot_loop(
        self,
        n_steps: int,
        samplers: list[tuple[int, Sampler]],
        log: RunLog,
        progress: ProgressCallback | None,
        flush: Callable[[RunLog, bool], None] | None = None,
        block_rows: int = 0,
    ) -> float:
        """The hot loop: every control step of the run, logged into ``log``; returns the
        loop's wall time (s).

        The one long function of the simulator, on purpose: it runs once per control step
        (~10⁵ times a run), so its per-step work stays inline and on plain Python floats
        (``*_l`` lists, ``Vec3`` tuples): a step handles dozens of 3- and 6-vectors, and
        numpy's ~1 µs dispatch per operation on them cost more than DART's step. DART's
        bound methods are looked up once before the loop; rows go into lists.
        """
        sc, m = self.scenario, self.models
        sim = sc.simulation
        n_rows = n_steps + 1
        dt_ctrl = 1.0 / sim.control_rate_hz
        dt = m.world.getTimeStep()
        substeps = sim.physics_substeps
        gnc_every = max(1, round(sim.control_rate_hz / sc.approach.gnc_rate_hz))
        tgt_every = max(1, round(sim.control_rate_hz / sc.target.control_rate_hz))
        n_orbit = sc.orbit.mean_motion_rad_s if sc.orbit.model is OrbitModel.CW else 0.0
        chaser, target = m.chaser, m.target
        m_chaser, m_target = self.chaser_mass_kg, float(target.getMass())
        target_I_inv = mat3_tuple(np.linalg.inv(m.target_body.getInertia().getMoment()))
        # Bound methods, looked up once: the loop calls them ~10 times a step.
        world_step = m.world.step
        chaser_q, chaser_dq, chaser_M = (
            chaser.getPositions,
            chaser.getVelocities,
            chaser.getMassMatrix,
        )
        chaser_com, chaser_com_v = chaser.getCOM, chaser.getCOMLinearVelocity
        target_q = target.getPositions
        set_chaser_f, set_target_f = chaser.setForces, target.setForces
        set_chaser_dq, set_target_dq = chaser.setVelocities, target.setVelocities
        link6_transform = m.links[5].getTransform  # = getWorldTransform, at half the cost
        project_root_twist = momentum.project_root_twist  # looked up here: tests replace it
        joint_torques = self.joint_hold.torques
        arm, monitor = self.arm_controller, self.contact_monitor
        last_contacts = m.world.getLastCollisionResult
        n_constraints = m.world.getConstraintSolver().getNumConstraints
        max_f, max_t = sc.approach.max_force, sc.approach.max_torque

        log_qc, log_dqc, log_qt, log_dqt = log.qc, log.dqc, log.qt, log.dqt
        log_link6, log_hc, log_ht, log_cmd = log.link6, log.hc, log.ht, log.cmd

        qc, dqc = chaser_q(), chaser_dq()
        qt_l, dqt_l = target_q().tolist(), target.getVelocities().tolist()
        h_c = spatial_momentum_about_origin(chaser_M(), dqc, qc[3:6]).tolist()
        h_t = spatial_momentum_about_origin(
            target.getMassMatrix(), np.array(dqt_l), np.array(qt_l[3:6])
        ).tolist()
        qc_l = qc.tolist()
        R_t = free_joint_rotation(qt_l[:3])
        force_b: Sequence[float] = [0.0, 0.0, 0.0]
        torque_b: Sequence[float] = [0.0, 0.0, 0.0]
        tau_target_body: list[float] = [0.0, 0.0, 0.0]
        zero3: Vec3 = (0.0, 0.0, 0.0)
        report_every = max(1, n_steps // 200)
        step_wrench: list[tuple[Sequence[float], Sequence[float]]] = []
        t_wall = time.perf_counter()
        for k in range(n_rows):
            R_b = free_joint_rotation(qc_l[:3])
            log_qc.append(qc)
            log_dqc.append(dqc)
            log_qt.append(qt_l)
            log_dqt.append(dqt_l)
            log_link6.append(link6_transform().matrix())
            log_hc.append(h_c)
            log_ht.append(h_t)
            if k == n_steps:
                break
            for every, sampler in samplers:
                if k % every == 0:
                    sampler.sample(k * dt_ctrl, qc, np.array(qt_l))
            if k % gnc_every == 0:
                # The navigation inputs are built as before, from DART's base frame and
                # scipy's rotation vector map: the guidance differentiates numerically, which
                # turns a rounding-level change of its input into ~1e-9 N of command. At
                # 1 step in 20 the slower calls cost ~1 µs a step.
                R_b_dart = m.base.getWorldTransform().rotation()
                base_state = rigid_state(qc, dqc, R_b_dart)
                target_state = rigid_state(np.array(qt_l), np.array(dqt_l))
                nav = self.navigator.update(k * dt_ctrl, base_state, target_state)
                cmd = self.controller.command(nav)
                if arm is not None:
                    arm.on_nav(nav)
                if cmd.segments is None:
                    force_b = np.asarray(cmd.force_base_xyz, dtype=float).tolist()
                    torque_b = np.asarray(cmd.torque_base_xyz, dtype=float).tolist()
                    step_wrench = []
                else:
                    # Thruster pulses: the wrench of each control step of the period.
                    step_wrench = [(f, t) for n, f, t in cmd.segments for _ in range(n)]
                    pad = gnc_every - len(step_wrench)
                    step_wrench += [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))] * max(pad, 0)
            if step_wrench:
                force_b, torque_b = step_wrench[k % gnc_every]
            if k % tgt_every == 0:
                omega_body = np.array(mat3_t_vec(R_t, dqt_l[:3]))
                tau = self.target_controller.torque_body(mat3_array(R_t), omega_body)
                tau_target_body = tau.tolist()
            fb, tb = force_b, torque_b
            if arm is None:
                tau_joints = joint_torques(qc[6:], dqc[6:])
            else:
                tau_joints = arm.torques(k * dt_ctrl, qc, dqc)
                if not step_wrench:
                    # CP&C: the arm's reaction fed forward to the base, within its actuators
                    # (a thruster-commanding controller allocates it itself: no segments
                    # are changed here).
                    ff_f, ff_t = arm.base_feedforward()
                    fb = np.clip(np.add(force_b, ff_f), -max_f, max_f).tolist()
                    tb = np.clip(np.add(torque_b, ff_t), -max_t, max_t).tolist()
            tau_joints_l = np.asarray(tau_joints, dtype=float).tolist()
            log_cmd.append((*fb, *tb, *tau_joints_l, *tau_target_body))
            if flush is not None and len(log_cmd) >= block_rows:
                flush(log, False)  # every logged row has its command: hand them on

            # External wrench on the chaser, about the base CM, world axes.
            f_c = mat3_vec(R_b, fb)
            tau_c = mat3_vec(R_b, tb)
            if n_orbit:
                com = chaser_com().tolist()
                a_c = cw_acceleration_xyz(com, chaser_com_v().tolist(), n_orbit)
                f_cw = (m_chaser * a_c[0], m_chaser * a_c[1], m_chaser * a_c[2])
                lever = (com[0] - qc_l[3], com[1] - qc_l[4], com[2] - qc_l[5])
                t_cw = cross_vec3(lever, f_cw)
                f_c = (f_c[0] + f_cw[0], f_c[1] + f_cw[1], f_c[2] + f_cw[2])
                tau_c = (tau_c[0] + t_cw[0], tau_c[1] + t_cw[1], tau_c[2] + t_cw[2])
                a_t = cw_acceleration_xyz(qt_l[3:6], dqt_l[3:6], n_orbit)
                f_t = (m_target * a_t[0], m_target * a_t[1], m_target * a_t[2])
            else:
                f_t = zero3
            tau_t = mat3_vec(R_t, tau_target_body)
            gen_c = np.array((*tau_c, *f_c, *tau_joints_l))
            gen_t = np.array((*tau_t, *f_t))
            for sub in range(substeps):
                set_chaser_f(gen_c)
                set_target_f(gen_t)
                # Momentum changes by the external impulse, about Σ_O2's origin; the base
                # moves little in one step, so the lever arm is that at the step's start.
                h_c = add_impulse(h_c, dt, tau_c, f_c, qc_l[3:6])
                h_t = add_impulse(h_t, dt, tau_t, f_t, qt_l[3:6])
                world_step()
                qc = chaser_q()
                qc_l, qt_l = qc.tolist(), target_q().tolist()
                R_t = free_joint_rotation(qt_l[:3])
                if last_contacts().getNumContacts() or n_constraints():
                    # DART's constraint solver exchanged impulses between the two (contact,
                    # or the gripper's weld): its momenta are the new reference.
                    dqc = chaser_dq()
                    dqt_l = target.getVelocities().tolist()
                    h_c = spatial_momentum_about_origin(chaser_M(), dqc, qc[3:6]).tolist()
                    h_t = spatial_momentum_about_origin(
                        target.getMassMatrix(), np.array(dqt_l), np.array(qt_l[3:6])
                    ).tolist()
                else:
                    dqc = project_root_twist(chaser_M(), chaser_dq(), qc_l[3:6], h_c)
                    dqt_l = project_rigid_body(R_t, target_I_inv, m_target, qt_l[3:6], h_t)
                    set_chaser_dq(dqc)
                    set_target_dq(dqt_l)
                if monitor is not None:
                    monitor.after_step(k * dt_ctrl + (sub + 1) * dt)
            if progress is not None and k % report_every == 0:
                progress(k, n_steps)
        return time.perf_counter() - t_wall

    def _truth(
        self,
        t: FloatArray,
        qc: FloatArray,
        dqc: FloatArray,
        qt: FloatArray,
        dqt: FloatArray,
        link6: FloatArray,
        h: FloatArray,
        cmd: FloatArray,
    ) -> TruthTrajectory:
        """Vectorised frames of the logged states (Σ_R1, Σ_R2, Σ_Cap, Σ_E)."""
        n = t.shape[0]
        rot_b = Rotation.from_rotvec(qc[:, :3])
        rot_t = Rotation.from_rotvec(qt[:, :3])
        T_o2_from_base = np.tile(np.eye(4), (n, 1, 1))
        T_o2_from_base[:, :3, :3], T_o2_from_base[:, :3, 3] = rot_b.as_matrix(), qc[:, 3:6]
        T_o2_from_target = np.tile(np.eye(4), (n, 1, 1))
        T_o2_from_target[:, :3, :3], T_o2_from_target[:, :3, 3] = rot_t.as_matrix(), qt[:, 3:6]
        T_r1_from_o2 = invert_transform(T_o2_from_base @ self.T_base_from_r1)
        T_r1_from_r2 = T_r1_from_o2 @ T_o2_from_target @ self.T_target_from_r2
        T_r1_from_cap = T_r1_from_o2 @ T_o2_from_target @ self.T_target_from_cap
        T_o2_from_ee = link6 @ self.T_link6_from_ee
        T_r1_from_ee = T_r1_from_o2 @ T_o2_from_ee

        def quat(T: FloatArray) -> FloatArray:
            return quat_wxyz_from_rotation(Rotation.from_matrix(T[:, :3, :3]))

        return TruthTrajectory(
            time_s=t,
            base_position_xyz=qc[:, 3:6],
            base_quat_wxyz=quat_wxyz_from_rotation(rot_b),
            base_velocity_xyz=dqc[:, 3:6],
            base_omega_xyz=dqc[:, :3],
            joint_angles_rad=qc[:, 6:],
            joint_rates_rad_s=dqc[:, 6:],
            target_position_xyz=qt[:, 3:6],
            target_quat_wxyz=quat_wxyz_from_rotation(rot_t),
            target_velocity_xyz=dqt[:, 3:6],
            target_omega_xyz=dqt[:, :3],
            r1_r2_position_xyz=T_r1_from_r2[:, :3, 3],
            r1_r2_quat_wxyz=quat(T_r1_from_r2),
            r1_cap_position_xyz=T_r1_from_cap[:, :3, 3],
            r1_cap_quat_wxyz=quat(T_r1_from_cap),
            ee_position_xyz=T_o2_from_ee[:, :3, 3],
            ee_quat_wxyz=quat(T_o2_from_ee),
            r1_ee_position_xyz=T_r1_from_ee[:, :3, 3],
            r1_ee_quat_wxyz=quat(T_r1_from_ee),
            momentum_linear_xyz=h[:, 3:],
            momentum_angular_xyz=h[:, :3],
            base_force_xyz=cmd[:, :3],
            base_torque_xyz=cmd[:, 3:6],
            joint_torques_nm=cmd[:, 6:12],
            target_torque_xyz=cmd[:, 12:],
        )
