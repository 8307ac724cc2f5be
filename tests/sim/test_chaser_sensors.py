"""The chaser's sensors synthesised from DART: joint encoders, the wrist force/torque sensor,
the gyro behind the closed loop's navigation."""

from dataclasses import replace

import numpy as np
import pytest

from capturekit.core.arm.capture import T_cap_from_grasp
from capturekit.core.gnc.readings import ArmReadings, GyroReading
from capturekit.core.spatial.frames import invert_transform, transform
from capturekit.core.spatial.geometry import target_support_frames

pytest.importorskip("dartpy")

from capturekit.sim.arm_model import ArmModel
from capturekit.sim.chaser_sensors import (
    Gyro,
    JointEncoders,
    SensedNavigator,
    WristForceTorqueSensor,
    sensor_rng,
)
from capturekit.sim.models import build_models, free_joint_positions


def test_encoders_quantise_the_angles_and_add_rate_noise(paper):
    cfg = paper.chaser.encoders
    enc = JointEncoders(cfg, np.random.default_rng(1))
    step = 2 * np.pi / cfg.counts_per_revolution
    assert enc.angle_step_rad == step
    rng = np.random.default_rng(2)
    q_true = rng.uniform(-np.pi, np.pi, (2000, 6))
    reads = [enc.read(q, np.zeros(6)) for q in q_true]
    q = np.array([r[0] for r in reads])
    qd = np.array([r[1] for r in reads])
    np.testing.assert_allclose(q / step, np.round(q / step), atol=1e-6)  # whole counts
    assert np.abs(q - q_true).max() <= 0.5 * step + 1e-15
    assert np.std(qd) == pytest.approx(np.radians(cfg.rate_noise_deg_s), rel=0.05)
    ideal = JointEncoders(
        replace(cfg, counts_per_revolution=0, rate_noise_deg_s=0.0), np.random.default_rng(3)
    )
    a, b = ideal.read(q_true[0], q_true[1])
    np.testing.assert_array_equal(a, q_true[0])
    np.testing.assert_array_equal(b, q_true[1])


def test_encoder_readings_are_the_previous_formula_bit_for_bit_and_kept_uncopied(paper):
    """``read`` (np.rint, fresh read-only arrays) gives what the previous form gave
    (np.round on a copy, the same noise draws), halves of a count included, and
    ``ArmReadings`` keeps its arrays without copying them; the wrist's and the gyro's
    readings likewise."""
    cfg = paper.chaser.encoders
    enc = JointEncoders(cfg, np.random.default_rng(5))
    ref_rng = np.random.default_rng(5)
    step = 2 * np.pi / cfg.counts_per_revolution
    rng = np.random.default_rng(6)
    for k in range(500):
        q_true = rng.uniform(-np.pi, np.pi, 6)
        if k % 5 == 0:
            q_true = (np.round(q_true / step) + 0.5) * step  # ties: half to even
        qd_true = rng.normal(0.0, 0.1, 6)
        q, qd = enc.read(q_true, qd_true)
        q_ref = np.round(np.array(q_true) / step) * step
        qd_ref = np.array(qd_true) + ref_rng.normal(0.0, np.radians(cfg.rate_noise_deg_s), 6)
        np.testing.assert_array_equal(q, q_ref)
        np.testing.assert_array_equal(qd, qd_ref)
    assert not q.flags.writeable and not qd.flags.writeable
    r = ArmReadings(0.0, q, qd)
    assert r.joint_angles_rad is q and r.joint_rates_rad_s is qd
    with pytest.raises(ValueError):
        r.joint_angles_rad[0] = 1.0
    g = Gyro(paper.navigation.gyro, 0.1, np.random.default_rng(7)).sample(np.zeros(3))
    assert GyroReading(0.0, g).rate_rad_s is g


def test_the_gyros_stream_is_the_closed_loops(paper):
    """The gyro moved to the simulator's side keeps its seeded stream (same readings)."""
    g1 = Gyro(paper.navigation.gyro, 0.1, sensor_rng(paper.seed, "gyro"))
    old_stream = np.random.default_rng(np.random.SeedSequence([paper.seed, 0x6779]))
    g2 = Gyro(paper.navigation.gyro, 0.1, old_stream)
    w = np.array([0.01, -0.02, 0.005])
    for _ in range(5):
        np.testing.assert_array_equal(g1.sample(w), g2.sample(w))


def test_the_sensed_navigator_hands_the_gnc_the_encoders_reading(paper):
    """With an arm, the GNC gets the gyro's reading and the encoders' latest; without, the
    gyro's only."""
    from capturekit.core.gnc.control import RigidState
    from capturekit.core.gnc.readings import ArmReadings

    calls = []

    class RecordingGnc:
        def update(self, gyro, arm=None):
            calls.append((gyro, arm))
            return None

    reading = ArmReadings(0.2, np.ones(6), np.zeros(6))

    class Encoders:
        def encoder_readings(self, time_s):
            assert time_s == 0.2
            return reading

    base = RigidState(np.eye(3), np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 0.01]))
    gyro = Gyro(paper.navigation.gyro, 0.1, sensor_rng(paper.seed, "gyro"))
    SensedNavigator(RecordingGnc(), gyro, Encoders()).update(0.2, base, base)
    SensedNavigator(RecordingGnc(), gyro).update(0.2, base, base)
    assert calls[0][1] is reading and calls[1][1] is None
    assert calls[0][0].time_s == 0.2


def _palm_on_the_bar(paper, models, depth_m):
    """Both bodies at rest, the target placed so that the lower bar sits ``depth_m`` into the
    gripper's palm (Σ_E moved from the grasp pose along the tool axis by the 15 mm gap and
    ``depth_m``); every other chaser body is kept out of the collision checks."""
    q0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    models.chaser.setPositions(np.concatenate([np.zeros(6), q0]))
    T_o2_from_ee = models.links[5].getWorldTransform().matrix() @ models.arm.T_link6_from_ee
    frames = target_support_frames(paper.target)
    gap = paper.chaser.gripper.palm_offset - 0.5 * paper.target.support.bar_thickness
    T_ee_from_cap = invert_transform(
        T_cap_from_grasp(paper.capture) @ transform(np.eye(3), [0, 0, gap + depth_m])
    )
    T_o2_from_target = T_o2_from_ee @ T_ee_from_cap @ invert_transform(frames.T_points_from_cap)
    models.target.setPositions(free_joint_positions(T_o2_from_target))
    models.chaser.setVelocities(np.zeros(12))
    models.target.setVelocities(np.zeros(6))
    filt = models.world.getConstraintSolver().getCollisionOption().collisionFilter
    for body in models.chaser.getBodyNodes():
        if body.getName() != models.links[5].getName():
            filt.addBodyNodePairToBlackList(body, models.target_body)


def test_the_wrist_sensor_reads_the_contact_wrench_on_link_6(paper):
    """Pressed into the bar, link 6 receives what the target loses: the sensor's force (no
    noise) is the target's momentum change over the step, reversed, in link 6's axes, and
    its torque about link 6's origin the target's angular momentum change about it."""
    models = build_models(paper)
    _palm_on_the_bar(paper, models, 0.004)
    cfg = replace(paper.chaser.wrist_sensor, force_noise_n=0.0, torque_noise_nm=0.0)
    sensor = WristForceTorqueSensor(models, cfg, np.random.default_rng(0))
    dt = models.world.getTimeStep()
    mass = models.target.getMass()
    models.world.step()
    sensor.after_step(dt)
    assert models.world.getLastCollisionResult().getNumContacts() > 0
    reading = sensor.read(dt)
    R_w6 = models.links[5].getWorldTransform().rotation()
    T6 = models.links[5].getWorldTransform().translation()
    v_t = models.target_body.getCOMLinearVelocity()
    force_world = -mass * v_t / dt
    assert np.linalg.norm(force_world) > 1.0
    np.testing.assert_allclose(R_w6 @ reading.force_n, force_world, rtol=1e-6, atol=1e-9)
    R_wt = models.target_body.getWorldTransform().rotation()
    I_t = R_wt @ models.target_body.getInertia().getMoment() @ R_wt.T
    c_t = models.target_body.getCOM()
    L_t = I_t @ models.target_body.getAngularVelocity() + mass * np.cross(c_t - T6, v_t)
    np.testing.assert_allclose(R_w6 @ reading.torque_nm, -L_t / dt, rtol=1e-2, atol=1e-3)
    # Apart, nothing but the noise.
    models.target.setPositions(free_joint_positions(transform(np.eye(3), [30.0, 0, 0])))
    models.world.step()
    sensor.after_step(2 * dt)
    quiet = sensor.read(2 * dt)
    np.testing.assert_array_equal(quiet.force_n, np.zeros(3))
    assert [t for t, _, _ in sensor.readings] == [dt, 2 * dt]


def test_the_wrist_sensors_noise_and_mean_over_the_substeps(paper):
    models = build_models(paper)
    models.target.setPositions(free_joint_positions(transform(np.eye(3), [30.0, 0, 0])))
    cfg = paper.chaser.wrist_sensor
    sensor = WristForceTorqueSensor(models, cfg, np.random.default_rng(5))
    f = np.array([sensor.read(0.0).force_n for _ in range(3000)])
    tau = np.array([sensor.read(0.0).torque_nm for _ in range(3000)])
    assert np.std(f) == pytest.approx(cfg.force_noise_n, rel=0.05)
    assert np.std(tau) == pytest.approx(cfg.torque_noise_nm, rel=0.05)
    assert np.abs(f.mean(axis=0)).max() < 4 * cfg.force_noise_n / np.sqrt(3000)


def test_the_servos_dart_model_is_the_reference_dynamics_and_not_the_world(paper):
    """The arm servo's model on DART (a skeleton of its own) gives joint_space_dynamics's
    numbers from the readings alone, and posing it leaves the simulated world alone."""
    from capturekit.core.arm.dynamics import joint_space_dynamics
    from capturekit.core.arm.momentum import MomentumModel

    models = build_models(paper)
    before = models.chaser.getPositions().copy(), models.chaser.getVelocities().copy()
    model, ref = ArmModel(paper), MomentumModel(paper.chaser)
    assert model.skeleton is not models.chaser and models.world.getNumSkeletons() == 2
    rng = np.random.default_rng(9)
    for _ in range(10):
        q, qd, w = rng.uniform(-np.pi, np.pi, 6), rng.normal(size=6), rng.normal(size=3) * 0.1
        inertia, c_m = model(q, qd, w)
        inertia_ref, c_ref = joint_space_dynamics(ref, q, qd, w)
        np.testing.assert_allclose(c_m, c_ref, atol=1e-12)
        for name in ("H_b", "H_bm", "H_m"):
            np.testing.assert_allclose(
                getattr(inertia, name), getattr(inertia_ref, name), atol=1e-10
            )
    np.testing.assert_array_equal(models.chaser.getPositions(), before[0])
    np.testing.assert_array_equal(models.chaser.getVelocities(), before[1])
