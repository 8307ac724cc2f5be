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
    invert_transform,
    mat3_array,
    mat3_tuple,
    quat_wxyz_from_rotation,
)
from capturekit.core.spatial.geometry import target_support_frames
from capturekit.errors import ScenarioError
from capturekit.sim import momentum
from capturekit.sim.hooks import ArmServo, ProgressCallback, Sampler, StepMonitor
from capturekit.sim.initial_state import set_initial_state
from capturekit.sim.models import Models, build_models
from capturekit.sim.momentum import (
    free_joint_rotation,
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
        (``*_l`` lists, tuples unpacked into locals): a step handles dozens of 3- and
        6-vectors, and numpy's ~1 µs dispatch per operation on them cost more than DART's
        step, and so does a Python call (~0.1–0.3 µs each). The arithmetic is that of the
        helpers it replaces (``frames.mat3_vec``, ``momentum.add_impulse``,
        ``orbit.cw_acceleration_xyz``, ``momentum.project_rigid_body``), term for term in
        the same order, so the truth is the same bit for bit (``tests/sim/test_hot_loop.py``
        checks it against ``sim.reference_loop``, the plain form). DART's bound methods
        are looked up once before the loop; rows go into lists.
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
        # cw_acceleration_xyz's factors, as it forms them: (2n)·v, (−n²)·y, (3n²)·z.
        two_n, n2 = 2.0 * n_orbit, n_orbit * n_orbit
        neg_n2, three_n2 = -n2, 3.0 * n2
        chaser, target = m.chaser, m.target
        m_chaser, m_target = self.chaser_mass_kg, float(target.getMass())
        i00, i01, i02, i10, i11, i12, i20, i21, i22 = mat3_tuple(
            np.linalg.inv(m.target_body.getInertia().getMoment())
        )
        # Bound methods, looked up once: the loop calls them ~10 times a step.
        world_step = m.world.step
        chaser_q, chaser_dq, chaser_M = (
            chaser.getPositions,
            chaser.getVelocities,
            chaser.getMassMatrix,
        )
        chaser_com, chaser_com_v = chaser.getCOM, chaser.getCOMLinearVelocity
        target_q, target_dq = target.getPositions, target.getVelocities
        set_chaser_f, set_target_f = chaser.setForces, target.setForces
        set_chaser_dq, set_target_dq = chaser.setVelocities, target.setVelocities
        link6_transform = m.links[5].getTransform  # = getWorldTransform, at half the cost
        project_root_twist = momentum.project_root_twist  # looked up here: tests replace it
        hold = self.joint_hold
        # JointHold's torques on floats (the same arithmetic as its array form); any other
        # servo put in its place (tests) is called with arrays.
        hold_l = hold.torques_list if isinstance(hold, JointHold) else None
        arm, monitor = self.arm_controller, self.contact_monitor
        last_contacts = m.world.getLastCollisionResult
        n_constraints = m.world.getConstraintSolver().getNumConstraints
        max_f, max_t = sc.approach.max_force, sc.approach.max_torque
        navigator, controller = self.navigator, self.controller
        base_transform = m.base.getWorldTransform
        target_torque = self.target_controller.torque_body

        log_qc, log_dqc, log_qt, log_dqt = (
            log.qc.append,
            log.dqc.append,
            log.qt.append,
            log.dqt.append,
        )
        log_link6, log_hc, log_ht = log.link6.append, log.hc.append, log.ht.append
        log_cmd, cmd_rows = log.cmd.append, log.cmd

        qc, dqc = chaser_q(), chaser_dq()
        qt_l, dqt_l = target_q().tolist(), target_dq().tolist()
        h_c = spatial_momentum_about_origin(chaser_M(), dqc, qc[3:6]).tolist()
        h_t = spatial_momentum_about_origin(
            target.getMassMatrix(), np.array(dqt_l), np.array(qt_l[3:6])
        ).tolist()
        qc_l = qc.tolist()
        R_t = free_joint_rotation(qt_l[:3])
        force_b: Sequence[float] = (0.0, 0.0, 0.0)
        torque_b: Sequence[float] = (0.0, 0.0, 0.0)
        tau_target_body: Sequence[float] = (0.0, 0.0, 0.0)
        report_every = max(1, n_steps // 200) if progress is not None else n_rows + 1
        step_wrench: list[tuple[Sequence[float], Sequence[float]]] = []
        t_wall = time.perf_counter()
        for k in range(n_rows):
            log_qc(qc)
            log_dqc(dqc)
            log_qt(qt_l)
            log_dqt(dqt_l)
            log_link6(link6_transform().matrix())
            log_hc(h_c)
            log_ht(h_t)
            if k == n_steps:
                break
            for every, sampler in samplers:
                if k % every == 0:
                    sampler.sample(k * dt_ctrl, qc, np.array(qt_l))
            k_gnc = k % gnc_every
            if k_gnc == 0:
                # The navigation inputs are built as before, from DART's base frame and
                # scipy's rotation vector map: the guidance differentiates numerically, which
                # turns a rounding-level change of its input into ~1e-9 N of command. At
                # 1 step in 20 the slower calls cost ~1 µs a step.
                base_state = rigid_state(qc, dqc, base_transform().rotation())
                target_state = rigid_state(np.array(qt_l), np.array(dqt_l))
                nav = navigator.update(k * dt_ctrl, base_state, target_state)
                cmd = controller.command(nav)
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
                force_b, torque_b = step_wrench[k_gnc]
            if k % tgt_every == 0:
                # The target's rate in its body axes: R_tᵀ ω (frames.mat3_t_vec).
                t00, t01, t02, t10, t11, t12, t20, t21, t22 = R_t
                wx, wy, wz = dqt_l[0], dqt_l[1], dqt_l[2]
                omega_body = np.array(
                    (
                        t00 * wx + t10 * wy + t20 * wz,
                        t01 * wx + t11 * wy + t21 * wz,
                        t02 * wx + t12 * wy + t22 * wz,
                    )
                )
                tau_target_body = target_torque(mat3_array(R_t), omega_body).tolist()
            fb, tb = force_b, torque_b
            if arm is not None:
                tau = arm.torques(k * dt_ctrl, qc, dqc)
                tau_joints_l = np.asarray(tau, dtype=float).tolist()
                if not step_wrench:
                    # CP&C: the arm's reaction fed forward to the base, within its actuators
                    # (a thruster-commanding controller allocates it itself: no segments
                    # are changed here).
                    ff_f, ff_t = arm.base_feedforward()
                    fb = np.clip(np.add(force_b, ff_f), -max_f, max_f).tolist()
                    tb = np.clip(np.add(torque_b, ff_t), -max_t, max_t).tolist()
            elif hold_l is not None:
                tau_joints_l = hold_l(qc_l[6:], dqc.tolist()[6:])
            else:
                tau_joints_l = np.asarray(hold.torques(qc[6:], dqc[6:]), dtype=float).tolist()
            fx, fy, fz = fb
            tx, ty, tz = tb
            tj1, tj2, tj3, tj4, tj5, tj6 = tau_joints_l
            ux, uy, uz = tau_target_body
            log_cmd((fx, fy, fz, tx, ty, tz, tj1, tj2, tj3, tj4, tj5, tj6, ux, uy, uz))
            if flush is not None and len(cmd_rows) >= block_rows:
                flush(log, False)  # every logged row has its command: hand them on

            # External wrench on the chaser, about the base CM, world axes: R_b·f, R_b·τ.
            b00, b01, b02, b10, b11, b12, b20, b21, b22 = free_joint_rotation(qc_l[:3])
            fcx = b00 * fx + b01 * fy + b02 * fz
            fcy = b10 * fx + b11 * fy + b12 * fz
            fcz = b20 * fx + b21 * fy + b22 * fz
            tcx = b00 * tx + b01 * ty + b02 * tz
            tcy = b10 * tx + b11 * ty + b12 * tz
            tcz = b20 * tx + b21 * ty + b22 * tz
            pbx, pby, pbz = qc_l[3], qc_l[4], qc_l[5]
            ptx, pty, ptz = qt_l[3], qt_l[4], qt_l[5]
            if n_orbit:
                cx, cy, cz = chaser_com().tolist()
                cvx, _cvy, cvz = chaser_com_v().tolist()
                # Clohessy–Wiltshire forces m·a on both CMs; the chaser's moment about its
                # base CM, lever × f.
                gx = m_chaser * (two_n * cvz)
                gy = m_chaser * (neg_n2 * cy)
                gz = m_chaser * (three_n2 * cz - two_n * cvx)
                lx, ly, lz = cx - pbx, cy - pby, cz - pbz
                fcx, fcy, fcz = fcx + gx, fcy + gy, fcz + gz
                tcx = tcx + (ly * gz - lz * gy)
                tcy = tcy + (lz * gx - lx * gz)
                tcz = tcz + (lx * gy - ly * gx)
                ftx = m_target * (two_n * dqt_l[5])
                fty = m_target * (neg_n2 * pty)
                ftz = m_target * (three_n2 * ptz - two_n * dqt_l[3])
            else:
                ftx = fty = ftz = 0.0
            t00, t01, t02, t10, t11, t12, t20, t21, t22 = R_t
            ttx = t00 * ux + t01 * uy + t02 * uz
            tty = t10 * ux + t11 * uy + t12 * uz
            ttz = t20 * ux + t21 * uy + t22 * uz
            gen_c = np.array((tcx, tcy, tcz, fcx, fcy, fcz, tj1, tj2, tj3, tj4, tj5, tj6))
            gen_t = np.array((ttx, tty, ttz, ftx, fty, ftz))
            for sub in range(substeps):
                set_chaser_f(gen_c)
                set_target_f(gen_t)
                # Momentum changes by the external impulse, about Σ_O2's origin; the base
                # moves little in one step, so the lever arm is that at the step's start:
                # h + dt·[τ + p × f; f] (momentum.add_impulse).
                h0, h1, h2, h3, h4, h5 = h_c
                h_c = [
                    h0 + dt * (tcx + (pby * fcz - pbz * fcy)),
                    h1 + dt * (tcy + (pbz * fcx - pbx * fcz)),
                    h2 + dt * (tcz + (pbx * fcy - pby * fcx)),
                    h3 + dt * fcx,
                    h4 + dt * fcy,
                    h5 + dt * fcz,
                ]
                h0, h1, h2, h3, h4, h5 = h_t
                h_t = [
                    h0 + dt * (ttx + (pty * ftz - ptz * fty)),
                    h1 + dt * (tty + (ptz * ftx - ptx * ftz)),
                    h2 + dt * (ttz + (ptx * fty - pty * ftx)),
                    h3 + dt * ftx,
                    h4 + dt * fty,
                    h5 + dt * ftz,
                ]
                world_step()
                qc = chaser_q()
                qc_l, qt_l = qc.tolist(), target_q().tolist()
                pbx, pby, pbz = qc_l[3], qc_l[4], qc_l[5]
                ptx, pty, ptz = qt_l[3], qt_l[4], qt_l[5]
                R_t = free_joint_rotation(qt_l[:3])
                if last_contacts().getNumContacts() or n_constraints():
                    # DART's constraint solver exchanged impulses between the two (contact,
                    # or the gripper's weld): its momenta are the new reference.
                    dqc = chaser_dq()
                    dqt_l = target_dq().tolist()
                    h_c = spatial_momentum_about_origin(chaser_M(), dqc, qc[3:6]).tolist()
                    h_t = spatial_momentum_about_origin(
                        target.getMassMatrix(), np.array(dqt_l), np.array(qt_l[3:6])
                    ).tolist()
                else:
                    dqc = project_root_twist(chaser_M(), chaser_dq(), (pbx, pby, pbz), h_c)
                    # The target, one rigid body: ω = R I⁻¹ Rᵀ (L − p × P), v = P / m
                    # (momentum.project_rigid_body).
                    h0, h1, h2, h3, h4, h5 = h_t
                    lx = h0 - (pty * h5 - ptz * h4)
                    ly = h1 - (ptz * h3 - ptx * h5)
                    lz = h2 - (ptx * h4 - pty * h3)
                    t00, t01, t02, t10, t11, t12, t20, t21, t22 = R_t
                    ax = t00 * lx + t10 * ly + t20 * lz
                    ay = t01 * lx + t11 * ly + t21 * lz
                    az = t02 * lx + t12 * ly + t22 * lz
                    bx = i00 * ax + i01 * ay + i02 * az
                    by = i10 * ax + i11 * ay + i12 * az
                    bz = i20 * ax + i21 * ay + i22 * az
                    dqt_l = [
                        t00 * bx + t01 * by + t02 * bz,
                        t10 * bx + t11 * by + t12 * bz,
                        t20 * bx + t21 * by + t22 * bz,
                        h3 / m_target,
                        h4 / m_target,
                        h5 / m_target,
                    ]
                    set_chaser_dq(dqc)
                    set_target_dq(dqt_l)
                if monitor is not None:
                    monitor.after_step(k * dt_ctrl + (sub + 1) * dt)
            if k % report_every == 0 and progress is not None:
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
