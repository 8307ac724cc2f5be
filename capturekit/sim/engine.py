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
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.control import (
    ApproachController,
    ChaserCommand,
    ChaserController,
    JointHold,
    Navigator,
    RigidState,
    StraightLineGuidance,
    TargetController,
    TruthNavigator,
    relative_state,
)
from capturekit.core.frames import (
    FloatArray,
    cross3,
    invert_transform,
    quat_wxyz_from_rotation,
    rotation_from_euler_zyx_deg,
    transform,
)
from capturekit.core.geometry import target_support_frames
from capturekit.core.orbit import cw_acceleration
from capturekit.core.scenario import OrbitModel, Scenario
from capturekit.core.truth import TruthTrajectory
from capturekit.sim.models import Models, build_models, free_joint_positions

log = logging.getLogger(__name__)

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class SimulationResult:
    truth: TruthTrajectory
    wall_time_s: float
    steps: int

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        span = float(self.truth.time_s[-1] - self.truth.time_s[0])
        return span / self.wall_time_s if self.wall_time_s > 0 else float("inf")


def _spatial_momentum_about_origin(
    M: FloatArray, dq: FloatArray, root_position: FloatArray
) -> FloatArray:
    """[L about Σ_O2's origin; P] of a skeleton from its root rows of M·q̇."""
    g = M[:6] @ dq  # [L about the root origin; P], world axes
    return np.concatenate([g[:3] + cross3(root_position, g[3:]), g[3:]])


def _project_root_twist(
    M: FloatArray, dq: FloatArray, root_position: FloatArray, h_world: FloatArray
) -> FloatArray:
    """Root twist changed so that the skeleton's momentum about the origin is ``h_world``."""
    want = np.concatenate([h_world[:3] - cross3(root_position, h_world[3:]), h_world[3:]])
    dq = dq.copy()
    dq[:6] += np.linalg.solve(M[:6, :6], want - M[:6] @ dq)
    return dq


def _project_rigid_body(
    R_w_b: FloatArray,
    inertia_body_inv: FloatArray,
    mass: float,
    position: FloatArray,
    h_world: FloatArray,
) -> FloatArray:
    """Twist of a single rigid body (origin at its CM) with momentum ``h_world``."""
    L_cm = h_world[:3] - cross3(position, h_world[3:])
    out = np.empty(6)
    out[:3] = R_w_b @ (inertia_body_inv @ (R_w_b.T @ L_cm))
    out[3:] = h_world[3:] / mass
    return out


def _rigid_state(positions: FloatArray, velocities: FloatArray) -> RigidState:
    return RigidState(
        R_o2_from_body=Rotation.from_rotvec(positions[:3]).as_matrix(),
        position_xyz=positions[3:6].copy(),
        velocity_xyz=velocities[3:6].copy(),
        omega_xyz=velocities[:3].copy(),
    )


class Simulator:
    """One mission run: models, initial state, controllers and the stepping loop.

    ``navigator`` and ``controller`` default to ideal feedback and the straight-line
    approach; the closed-loop stage passes its own.
    """

    def __init__(
        self,
        scenario: Scenario,
        navigator: Navigator | None = None,
        controller: ChaserController | None = None,
    ):
        self.scenario = scenario
        self.models: Models = build_models(scenario)
        self._set_initial_state()
        m = self.models
        frames = target_support_frames(scenario.target)
        self.T_target_from_r2 = frames.T_w_from_r2
        self.T_target_from_cap = frames.T_w_from_cap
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
        target_I = m.target_body.getInertia().getMoment()
        self.target_controller = TargetController(scenario.target, target_I)

    def _set_initial_state(self) -> None:
        sc, m = self.scenario, self.models
        ci, ti = sc.chaser.initial, sc.target.initial
        q = np.zeros(12)
        q[:6] = free_joint_positions(
            transform(rotation_from_euler_zyx_deg(ci.attitude_deg).as_matrix(), ci.position)
        )
        q[6:] = np.radians(sc.chaser.arm.initial_joint_angles_deg)
        m.chaser.setPositions(q)
        omega = np.radians(ci.rate_deg_s)
        # Eq. 45 gives the velocity of the chaser's CM: the base moves so that, with the arm
        # rigid and the base turning at ω, the system CM has that velocity.
        com_offset = m.chaser.getCOM() - np.asarray(ci.position, dtype=float)
        dq = np.zeros(12)
        dq[:3] = omega
        dq[3:6] = np.asarray(ci.velocity, dtype=float) - cross3(omega, com_offset)
        m.chaser.setVelocities(dq)
        m.target.setPositions(
            free_joint_positions(
                transform(rotation_from_euler_zyx_deg(ti.attitude_deg).as_matrix(), ti.position)
            )
        )
        m.target.setVelocities(np.concatenate([np.radians(ti.rate_deg_s), ti.velocity]))

    def states(self) -> tuple[RigidState, RigidState]:
        """Current truth of the base and the target."""
        m = self.models
        return (
            _rigid_state(m.chaser.getPositions(), m.chaser.getVelocities()),
            _rigid_state(m.target.getPositions(), m.target.getVelocities()),
        )

    def run(self, progress: ProgressCallback | None = None) -> SimulationResult:
        """Step to the scenario's duration; one truth row per control step."""
        sc, m = self.scenario, self.models
        sim = sc.simulation
        n_steps = round(sim.duration_s * sim.control_rate_hz)
        dt_ctrl = 1.0 / sim.control_rate_hz
        dt_phys = m.world.getTimeStep()
        gnc_every = max(1, round(sim.control_rate_hz / sc.approach.gnc_rate_hz))
        tgt_every = max(1, round(sim.control_rate_hz / sc.target.control_rate_hz))
        n_orbit = sc.orbit.mean_motion_rad_s if sc.orbit.model is OrbitModel.CW else 0.0
        chaser, target = m.chaser, m.target
        m_chaser, m_target = self.chaser_mass_kg, float(target.getMass())
        target_I_inv = np.linalg.inv(m.target_body.getInertia().getMoment())

        n_rows = n_steps + 1
        log_qc = np.empty((n_rows, 12))
        log_dqc = np.empty((n_rows, 12))
        log_qt = np.empty((n_rows, 6))
        log_dqt = np.empty((n_rows, 6))
        log_link6 = np.empty((n_rows, 4, 4))
        log_h = np.empty((n_rows, 6))
        log_cmd = np.zeros((n_rows, 6 + 6 + 3))  # base force, torque (body); joints; target

        qc, dqc = chaser.getPositions(), chaser.getVelocities()
        qt, dqt = target.getPositions(), target.getVelocities()
        h_c = _spatial_momentum_about_origin(chaser.getMassMatrix(), dqc, qc[3:6])
        h_t = _spatial_momentum_about_origin(target.getMassMatrix(), dqt, qt[3:6])
        cmd = ChaserCommand(np.zeros(3), np.zeros(3))
        tau_target_body = np.zeros(3)
        link6 = m.links[5]
        gen_c = np.zeros(12)
        gen_t = np.zeros(6)
        report_every = max(1, n_steps // 200)
        t_wall = time.perf_counter()
        for k in range(n_rows):
            t = k * dt_ctrl
            R_b = m.base.getWorldTransform().rotation()
            log_qc[k], log_dqc[k], log_qt[k], log_dqt[k] = qc, dqc, qt, dqt
            log_link6[k] = link6.getWorldTransform().matrix()
            log_h[k] = h_c + h_t
            if k == n_steps:
                break
            if k % gnc_every == 0:
                base_state = RigidState(R_b, qc[3:6].copy(), dqc[3:6].copy(), dqc[:3].copy())
                target_state = _rigid_state(qt, dqt)
                cmd = self.controller.command(self.navigator.update(t, base_state, target_state))
            if k == 0:
                R_t = m.target_body.getWorldTransform().rotation()
            if k % tgt_every == 0:
                tau_target_body = self.target_controller.torque_body(R_t, R_t.T @ dqt[:3])
            tau_joints = self.joint_hold.torques(qc[6:], dqc[6:])
            log_cmd[k, :3], log_cmd[k, 3:6] = cmd.force_base_xyz, cmd.torque_base_xyz
            log_cmd[k, 6:12], log_cmd[k, 12:] = tau_joints, tau_target_body

            # External wrench on the chaser, about the base CM, world axes.
            f_c = R_b @ cmd.force_base_xyz
            tau_c = R_b @ cmd.torque_base_xyz
            if n_orbit:
                com, com_v = chaser.getCOM(), chaser.getCOMLinearVelocity()
                f_cw = m_chaser * cw_acceleration(com, com_v, n_orbit)
                f_c = f_c + f_cw
                tau_c = tau_c + cross3(com - qc[3:6], f_cw)
                f_t = m_target * cw_acceleration(qt[3:6], dqt[3:6], n_orbit)
            else:
                f_t = np.zeros(3)
            tau_t = R_t @ tau_target_body
            gen_c[:3], gen_c[3:6], gen_c[6:] = tau_c, f_c, tau_joints
            gen_t[:3], gen_t[3:6] = tau_t, f_t
            for _ in range(sim.physics_substeps):
                chaser.setForces(gen_c)
                target.setForces(gen_t)
                # Momentum changes by the external impulse, about Σ_O2's origin; the base
                # moves little in one step, so the lever arm is that at the step's start.
                h_c = h_c + dt_phys * np.concatenate([tau_c + cross3(qc[3:6], f_c), f_c])
                h_t = h_t + dt_phys * np.concatenate([tau_t + cross3(qt[3:6], f_t), f_t])
                m.world.step()
                qc, qt = chaser.getPositions(), target.getPositions()
                dqc = _project_root_twist(
                    chaser.getMassMatrix(), chaser.getVelocities(), qc[3:6], h_c
                )
                R_t = m.target_body.getWorldTransform().rotation()
                dqt = _project_rigid_body(R_t, target_I_inv, m_target, qt[3:6], h_t)
                chaser.setVelocities(dqc)
                target.setVelocities(dqt)
            if progress is not None and k % report_every == 0:
                progress(k, n_steps)
        wall = time.perf_counter() - t_wall
        if progress is not None:
            progress(n_steps, n_steps)
        truth = self._truth(
            np.arange(n_rows, dtype=float) * dt_ctrl,
            log_qc,
            log_dqc,
            log_qt,
            log_dqt,
            log_link6,
            log_h,
            log_cmd,
        )
        return SimulationResult(truth=truth, wall_time_s=wall, steps=n_steps)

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
        T_w_b = np.tile(np.eye(4), (n, 1, 1))
        T_w_b[:, :3, :3], T_w_b[:, :3, 3] = rot_b.as_matrix(), qc[:, 3:6]
        T_w_t = np.tile(np.eye(4), (n, 1, 1))
        T_w_t[:, :3, :3], T_w_t[:, :3, 3] = rot_t.as_matrix(), qt[:, 3:6]
        T_r1_w = invert_transform(T_w_b @ self.T_base_from_r1)
        T_r1_r2 = T_r1_w @ T_w_t @ self.T_target_from_r2
        T_r1_cap = T_r1_w @ T_w_t @ self.T_target_from_cap
        T_w_e = link6 @ self.T_link6_from_ee
        T_r1_e = T_r1_w @ T_w_e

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
            r1_r2_position_xyz=T_r1_r2[:, :3, 3],
            r1_r2_quat_wxyz=quat(T_r1_r2),
            r1_cap_position_xyz=T_r1_cap[:, :3, 3],
            r1_cap_quat_wxyz=quat(T_r1_cap),
            ee_position_xyz=T_w_e[:, :3, 3],
            ee_quat_wxyz=quat(T_w_e),
            r1_ee_position_xyz=T_r1_e[:, :3, 3],
            r1_ee_quat_wxyz=quat(T_r1_e),
            momentum_linear_xyz=h[:, 3:],
            momentum_angular_xyz=h[:, :3],
            base_force_xyz=cmd[:, :3],
            base_torque_xyz=cmd[:, 3:6],
            joint_torques_nm=cmd[:, 6:12],
            target_torque_xyz=cmd[:, 12:],
        )
