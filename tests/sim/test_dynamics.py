"""DART model and loop: kinematics, momentum, orbital forces."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.dynamics.orbit import cw_state_transition
from capturekit.core.gnc.control import ChaserCommand
from capturekit.core.spatial.frames import rotation_from_quat_wxyz, transform
from tests.conftest import short

dart = pytest.importorskip("dartpy")

from capturekit.sim.engine import Simulator  # noqa: E402
from capturekit.sim.models import build_models, free_joint_positions  # noqa: E402


class ZeroThrust:
    def command(self, nav):
        return ChaserCommand(np.zeros(3), np.zeros(3))


class ConstantThrust:
    def __init__(self, force, torque):
        self.cmd = ChaserCommand(np.asarray(force, float), np.asarray(torque, float))

    def command(self, nav):
        return self.cmd


class SineJointTorques:
    """Joint torques that swing the whole arm (no base actuation)."""

    def __init__(self, dt):
        self.k, self.dt = 0, dt
        self.omega = np.array([0.31, 0.57, 0.43, 0.9, 1.3, 1.7])
        self.amp = np.array([3.0, 4.0, 3.0, 0.5, 0.4, 0.2])

    def torques(self, angles, rates):
        t = self.k * self.dt
        self.k += 1
        return self.amp * np.sin(self.omega * t)


def body_sum_momentum(models, qc, dqc, qt, dqt):
    """Linear and angular momentum about Σ_O2's origin, summed over DART's bodies."""
    P, L = np.zeros(3), np.zeros(3)
    for skel, q, dq in ((models.chaser, qc, dqc), (models.target, qt, dqt)):
        skel.setPositions(q)
        skel.setVelocities(dq)
        for body in skel.getBodyNodes():
            m, c, v = body.getMass(), body.getCOM(), body.getCOMLinearVelocity()
            R = body.getWorldTransform().rotation()
            I = R @ body.getInertia().getMoment() @ R.T
            P += m * v
            L += I @ body.getAngularVelocity() + m * np.cross(c, v)
    return P, L


def logged_state(truth, i):
    qc = np.concatenate(
        [
            rotation_from_quat_wxyz(truth.base_quat_wxyz[i]).as_rotvec(),
            truth.base_position_xyz[i],
            truth.joint_angles_rad[i],
        ]
    )
    dqc = np.concatenate(
        [truth.base_omega_xyz[i], truth.base_velocity_xyz[i], truth.joint_rates_rad_s[i]]
    )
    qt = np.concatenate(
        [
            rotation_from_quat_wxyz(truth.target_quat_wxyz[i]).as_rotvec(),
            truth.target_position_xyz[i],
        ]
    )
    dqt = np.concatenate([truth.target_omega_xyz[i], truth.target_velocity_xyz[i]])
    return qc, dqc, qt, dqt


def test_end_effector_matches_independent_chain(paper):
    models = build_models(paper)
    rng = np.random.default_rng(11)
    for _ in range(50):
        T_base = transform(Rotation.random(random_state=rng).as_matrix(), rng.normal(size=3) * 5)
        theta = rng.uniform(-np.pi, np.pi, 6)
        models.chaser.setPositions(np.concatenate([free_joint_positions(T_base), theta]))
        T_dart = models.links[5].getWorldTransform().matrix() @ models.arm.T_link6_from_ee
        T_chain = T_base @ models.arm.T_base_from_ee(theta)
        assert np.abs(T_dart[:3, 3] - T_chain[:3, 3]).max() < 1e-9
        assert np.abs(T_dart[:3, :3] - T_chain[:3, :3]).max() < 1e-9
        for i, T_link in enumerate(models.arm.link_transforms(theta)):
            np.testing.assert_allclose(
                models.links[i].getWorldTransform().matrix(), T_base @ T_link, atol=1e-9
            )


def run_free_floating(duration_s, substeps=1, target_mode="tumbling"):
    sc = short(
        duration_s,
        'orbit.model="none"',
        f'target.mode="{target_mode}"',
        f"simulation.physics_substeps={substeps}",
    )
    sim = Simulator(sc, controller=ZeroThrust())
    sim.joint_hold = SineJointTorques(1.0 / sc.simulation.control_rate_hz)
    return sim, sim.run()


def test_momentum_conserved_under_joint_torques_alone():
    sim, result = run_free_floating(60.0)
    truth = result.truth
    assert np.ptp(truth.joint_angles_rad, axis=0).min() > 0.05  # the arm really moved
    P0, L0 = body_sum_momentum(sim.models, *logged_state(truth, 0))
    P1, L1 = body_sum_momentum(sim.models, *logged_state(truth, truth.n_rows - 1))
    assert np.linalg.norm(P1 - P0) / np.linalg.norm(P0) < 1e-8
    assert np.linalg.norm(L1 - L0) / np.linalg.norm(L0) < 1e-8
    np.testing.assert_allclose(truth.momentum_linear_xyz[-1], P1, rtol=1e-9, atol=1e-9)


def test_projection_does_not_distort_the_joint_motion(monkeypatch):
    """Against a 20× finer reference, the projected chaser is no further off than DART alone
    (the difference is DART's own O(h) integration error)."""
    import capturekit.sim.momentum as momentum

    _, ref = run_free_floating(5.0, substeps=20)
    _, projected = run_free_floating(5.0)
    monkeypatch.setattr(momentum, "project_root_twist", lambda M, dq, p, h: dq)
    _, plain = run_free_floating(5.0)
    err_proj = np.abs(projected.truth.joint_angles_rad - ref.truth.joint_angles_rad).max()
    err_plain = np.abs(plain.truth.joint_angles_rad - ref.truth.joint_angles_rad).max()
    assert err_proj < 1.2 * err_plain
    assert err_proj < 0.01


def test_momentum_follows_the_applied_impulse():
    sc = short(10.0, 'orbit.model="none"')
    force, torque = np.array([5.0, -3.0, 2.0]), np.array([0.5, 0.2, -0.4])
    sim = Simulator(sc, controller=ConstantThrust(force, torque))
    truth = sim.run().truth
    dt = 1.0 / sc.simulation.control_rate_hz
    R = rotation_from_quat_wxyz(truth.base_quat_wxyz[:-1]).as_matrix()
    impulse = (R @ force).sum(axis=0) * dt
    P0, _ = body_sum_momentum(sim.models, *logged_state(truth, 0))
    P1, _ = body_sum_momentum(sim.models, *logged_state(truth, truth.n_rows - 1))
    # Target torques change only the target's momentum; the chaser's comes from its thrust.
    np.testing.assert_allclose(P1 - P0, impulse, rtol=1e-6, atol=1e-9)


def test_orbital_forces_follow_clohessy_wiltshire():
    """A coasting chaser (arm held, no thrust) in LEO moves as the closed-form CW solution."""
    sc = short(
        300.0,
        "orbit.altitude_km=400.0",
        "chaser.initial.rate_deg_s=[0.0,0.0,0.0]",
        'target.mode="tumbling"',
        "target.initial.rate_deg_s=[0.0,0.0,0.0]",
        "simulation.control_rate_hz=50.0",
    )
    sim = Simulator(sc, controller=ZeroThrust())
    com0 = sim.models.chaser.getCOM()
    v0 = sim.models.chaser.getCOMLinearVelocity()
    truth = sim.run().truth
    qc, dqc, *_ = logged_state(truth, truth.n_rows - 1)
    sim.models.chaser.setPositions(qc)
    sim.models.chaser.setVelocities(dqc)
    com1 = sim.models.chaser.getCOM()
    n = sc.orbit.mean_motion_rad_s
    expected = cw_state_transition(n, truth.time_s[-1]) @ np.concatenate([com0, v0])
    moved = np.linalg.norm(expected[:3] - com0)
    assert moved > 1.0  # the orbital terms matter over this span
    assert np.linalg.norm(com1 - expected[:3]) < 1e-3 * moved


def test_three_axis_target_settles_to_its_attitude():
    sc = short(120.0, "chaser.initial.position=[-20.0,0.0,0.0]")
    sim = Simulator(sc, controller=ZeroThrust())
    truth = sim.run().truth
    R_des = Rotation.from_euler("ZYX", sc.target.three_axis.attitude_deg, degrees=True)
    R_end = rotation_from_quat_wxyz(truth.target_quat_wxyz[-1])
    assert np.degrees((R_des.inv() * R_end).magnitude()) < 0.1
