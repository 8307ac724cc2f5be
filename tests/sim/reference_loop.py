"""The straightforward form of ``Simulator._hot_loop``: the reference its truth is checked
against bit for bit (``test_hot_loop.py``).

This is the loop as it was before it was inlined for speed: each step through the helper
functions (``frames.mat3_vec``, ``momentum.add_impulse``, ``orbit.cw_acceleration_xyz``,
``momentum.project_rigid_body``), the arm held by the array form of ``JointHold`` and the
root twist projected by the array form below. It is kept here, not in the library, so
that the library has one loop; the test runs both on the same scenario.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from capturekit.core.config.scenario import OrbitModel
from capturekit.core.dynamics.orbit import cw_acceleration_xyz
from capturekit.core.gnc.control import JointHold
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.core.spatial.frames import (
    FloatArray,
    Vec3,
    cross_vec3,
    mat3_array,
    mat3_t_vec,
    mat3_tuple,
    mat3_vec,
)
from capturekit.sim.engine import Simulator
from capturekit.sim.momentum import (
    add_impulse,
    free_joint_rotation,
    project_rigid_body,
    rigid_state,
    spatial_momentum_about_origin,
)
from capturekit.sim.records import RunLog


def hold_torques(hold: JointHold, angles_rad: FloatArray, rates_rad_s: FloatArray) -> FloatArray:
    """``JointHold.torques`` in numpy's elementwise form."""
    err = (hold.setpoint_rad - angles_rad + np.pi) % (2.0 * np.pi) - np.pi
    tau = hold.kp * err - hold.kd * rates_rad_s
    return np.minimum(np.maximum(tau, -hold.max_torque), hold.max_torque)


def project_root_twist(
    M: FloatArray, dq: FloatArray, root_position: Sequence[float], h_world: Sequence[float]
) -> FloatArray:
    """``momentum.project_root_twist`` with numpy scalars and slices (its earlier form)."""
    g = (M[:6] @ dq).tolist()
    rows = M[:3, :6].tolist()
    (i00, i01, i02, _, _, cy), (_, i11, i12, cz, _, _), (_, _, i22, _, cx, _) = rows
    m = M[3, 3]
    px, py, pz = root_position
    hlx, hly, hlz, hpx, hpy, hpz = h_world
    ex = hpx - g[3]
    ey = hpy - g[4]
    ez = hpz - g[5]
    bx = hlx - (py * hpz - pz * hpy) - g[0] - (cy * ez - cz * ey) / m
    by = hly - (pz * hpx - px * hpz) - g[1] - (cz * ex - cx * ez) / m
    bz = hlz - (px * hpy - py * hpx) - g[2] - (cx * ey - cy * ex) / m
    a00 = i00 - (cy * cy + cz * cz) / m
    a11 = i11 - (cx * cx + cz * cz) / m
    a22 = i22 - (cx * cx + cy * cy) / m
    a01 = i01 + cx * cy / m
    a02 = i02 + cx * cz / m
    a12 = i12 + cy * cz / m
    k00 = a11 * a22 - a12 * a12
    k01 = a02 * a12 - a01 * a22
    k02 = a01 * a12 - a02 * a11
    k11 = a00 * a22 - a02 * a02
    k12 = a01 * a02 - a00 * a12
    k22 = a00 * a11 - a01 * a01
    det = a00 * k00 + a01 * k01 + a02 * k02
    wx = (k00 * bx + k01 * by + k02 * bz) / det
    wy = (k01 * bx + k11 * by + k12 * bz) / det
    wz = (k02 * bx + k12 * by + k22 * bz) / det
    out = dq.copy()
    d = out[:6].tolist()
    out[:6] = (
        d[0] + wx,
        d[1] + wy,
        d[2] + wz,
        d[3] + (ex + cy * wz - cz * wy) / m,
        d[4] + (ey + cz * wx - cx * wz) / m,
        d[5] + (ez + cx * wy - cy * wx) / m,
    )
    return out


def reference_truth(sim: Simulator) -> TruthTrajectory:
    """Run ``sim`` (fresh, its samplers included) through the reference loop; its truth."""
    n_steps = round(sim.scenario.simulation.duration_s * sim.scenario.simulation.control_rate_hz)
    log = RunLog()
    _loop(sim, n_steps, sim._samplers_by_period(), log)
    t = np.arange(n_steps + 1, dtype=float) * (1.0 / sim.scenario.simulation.control_rate_hz)
    return sim._truth(t, *log.stacked(n_steps))


def _loop(sim: Simulator, n_steps: int, samplers: list, log: RunLog) -> None:
    sc, m = sim.scenario, sim.models
    scn = sc.simulation
    n_rows = n_steps + 1
    dt_ctrl = 1.0 / scn.control_rate_hz
    dt = m.world.getTimeStep()
    substeps = scn.physics_substeps
    gnc_every = max(1, round(scn.control_rate_hz / sc.approach.gnc_rate_hz))
    tgt_every = max(1, round(scn.control_rate_hz / sc.target.control_rate_hz))
    n_orbit = sc.orbit.mean_motion_rad_s if sc.orbit.model is OrbitModel.CW else 0.0
    chaser, target = m.chaser, m.target
    m_chaser, m_target = sim.chaser_mass_kg, float(target.getMass())
    target_I_inv = mat3_tuple(np.linalg.inv(m.target_body.getInertia().getMoment()))
    arm, monitor = sim.arm_controller, sim.contact_monitor
    max_f, max_t = sc.approach.max_force, sc.approach.max_torque

    def joint_torques(q: FloatArray, dq: FloatArray) -> FloatArray:
        if isinstance(sim.joint_hold, JointHold):
            return hold_torques(sim.joint_hold, q, dq)
        return np.asarray(sim.joint_hold.torques(q, dq))

    qc, dqc = chaser.getPositions(), chaser.getVelocities()
    qt_l, dqt_l = target.getPositions().tolist(), target.getVelocities().tolist()
    h_c = spatial_momentum_about_origin(chaser.getMassMatrix(), dqc, qc[3:6]).tolist()
    h_t = spatial_momentum_about_origin(
        target.getMassMatrix(), np.array(dqt_l), np.array(qt_l[3:6])
    ).tolist()
    qc_l = qc.tolist()
    R_t = free_joint_rotation(qt_l[:3])
    force_b: Sequence[float] = [0.0, 0.0, 0.0]
    torque_b: Sequence[float] = [0.0, 0.0, 0.0]
    tau_target_body: list[float] = [0.0, 0.0, 0.0]
    zero3: Vec3 = (0.0, 0.0, 0.0)
    step_wrench: list[tuple[Sequence[float], Sequence[float]]] = []
    for k in range(n_rows):
        R_b = free_joint_rotation(qc_l[:3])
        log.qc.append(qc)
        log.dqc.append(dqc)
        log.qt.append(qt_l)
        log.dqt.append(dqt_l)
        log.link6.append(m.links[5].getTransform().matrix())
        log.hc.append(h_c)
        log.ht.append(h_t)
        if k == n_steps:
            break
        for every, sampler in samplers:
            if k % every == 0:
                sampler.sample(k * dt_ctrl, qc, np.array(qt_l))
        if k % gnc_every == 0:
            base_state = rigid_state(qc, dqc, m.base.getWorldTransform().rotation())
            target_state = rigid_state(np.array(qt_l), np.array(dqt_l))
            nav = sim.navigator.update(k * dt_ctrl, base_state, target_state)
            cmd = sim.controller.command(nav)
            if arm is not None:
                arm.on_nav(nav)
            if cmd.segments is None:
                force_b = np.asarray(cmd.force_base_xyz, dtype=float).tolist()
                torque_b = np.asarray(cmd.torque_base_xyz, dtype=float).tolist()
                step_wrench = []
            else:
                step_wrench = [(f, t) for n, f, t in cmd.segments for _ in range(n)]
                pad = gnc_every - len(step_wrench)
                step_wrench += [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))] * max(pad, 0)
        if step_wrench:
            force_b, torque_b = step_wrench[k % gnc_every]
        if k % tgt_every == 0:
            omega_body = np.array(mat3_t_vec(R_t, dqt_l[:3]))
            tau = sim.target_controller.torque_body(mat3_array(R_t), omega_body)
            tau_target_body = tau.tolist()
        fb, tb = force_b, torque_b
        if arm is None:
            tau_joints = joint_torques(qc[6:], dqc[6:])
        else:
            tau_joints = arm.torques(k * dt_ctrl, qc, dqc)
            if not step_wrench:
                ff_f, ff_t = arm.base_feedforward()
                fb = np.clip(np.add(force_b, ff_f), -max_f, max_f).tolist()
                tb = np.clip(np.add(torque_b, ff_t), -max_t, max_t).tolist()
        tau_joints_l = np.asarray(tau_joints, dtype=float).tolist()
        log.cmd.append((*fb, *tb, *tau_joints_l, *tau_target_body))
        f_c = mat3_vec(R_b, fb)
        tau_c = mat3_vec(R_b, tb)
        if n_orbit:
            com = chaser.getCOM().tolist()
            a_c = cw_acceleration_xyz(com, chaser.getCOMLinearVelocity().tolist(), n_orbit)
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
            chaser.setForces(gen_c)
            target.setForces(gen_t)
            h_c = add_impulse(h_c, dt, tau_c, f_c, qc_l[3:6])
            h_t = add_impulse(h_t, dt, tau_t, f_t, qt_l[3:6])
            m.world.step()
            qc = chaser.getPositions()
            qc_l, qt_l = qc.tolist(), target.getPositions().tolist()
            R_t = free_joint_rotation(qt_l[:3])
            contacts = m.world.getLastCollisionResult().getNumContacts()
            if contacts or m.world.getConstraintSolver().getNumConstraints():
                dqc = chaser.getVelocities()
                dqt_l = target.getVelocities().tolist()
                h_c = spatial_momentum_about_origin(chaser.getMassMatrix(), dqc, qc[3:6]).tolist()
                h_t = spatial_momentum_about_origin(
                    target.getMassMatrix(), np.array(dqt_l), np.array(qt_l[3:6])
                ).tolist()
            else:
                dqc = project_root_twist(
                    chaser.getMassMatrix(), chaser.getVelocities(), qc_l[3:6], h_c
                )
                dqt_l = project_rigid_body(R_t, target_I_inv, m_target, qt_l[3:6], h_t)
                chaser.setVelocities(dqc)
                target.setVelocities(dqt_l)
            if monitor is not None:
                monitor.after_step(k * dt_ctrl + (sub + 1) * dt)
