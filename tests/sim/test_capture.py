"""The arm in the DART loop: Jacobians from DART, hold, feed-forward, capture, contacts."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.arm.capture import chaser_com_in_base
from capturekit.core.arm.jacobians import arm_jacobian, base_jacobian, generalized_jacobian
from capturekit.core.arm.momentum import ChaserInertia
from capturekit.core.config.scenario import PlannerKind
from capturekit.core.gnc.control import ChaserCommand
from capturekit.core.spatial.frames import invert_transform, rotation_from_quat_wxyz, transform

dart = pytest.importorskip("dartpy")

from capturekit.sim.arm_control import ArmController, ArmStatus, CaptureHooks  # noqa: E402
from capturekit.sim.capture_run import capture_scenario, run_capture  # noqa: E402
from capturekit.sim.contacts import ContactMonitor  # noqa: E402
from capturekit.sim.engine import Simulator  # noqa: E402
from capturekit.sim.models import build_models, free_joint_positions  # noqa: E402


class ZeroThrust:
    def command(self, nav):
        return ChaserCommand(np.zeros(3), np.zeros(3))


def body_sum_momentum(models):
    """Linear and angular momentum about Σ_O2's origin, summed over DART's bodies."""
    P, L = np.zeros(3), np.zeros(3)
    for skel in (models.chaser, models.target):
        for body in skel.getBodyNodes():
            m, c, v = body.getMass(), body.getCOM(), body.getCOMLinearVelocity()
            R = body.getWorldTransform().rotation()
            I = R @ body.getInertia().getMoment() @ R.T
            P += m * v
            L += I @ body.getAngularVelocity() + m * np.cross(c, v)
    return P, L


def S(R):
    out = np.zeros((6, 6))
    out[:3, :3] = out[3:, 3:] = R
    return out


@pytest.fixture(scope="module")
def at_rendezvous(paper):
    return capture_scenario(paper, "simulation.duration_s=2.0")


# ---- DART's Jacobians and J* ---------------------------------------------------------


def test_dart_jacobians_match_the_chain(paper):
    models = build_models(paper)
    rng = np.random.default_rng(1)
    offset = models.arm.T_link6_from_ee[:3, 3]
    for _ in range(20):
        R = Rotation.random(random_state=rng).as_matrix()
        T_o2_from_base = transform(R, rng.normal(size=3))
        q = rng.uniform(-np.pi, np.pi, 6)
        models.chaser.setPositions(np.concatenate([free_joint_positions(T_o2_from_base), q]))
        J_w = models.links[5].getWorldJacobian(offset)  # (6, 12), rows [ω; v]
        T_base_from_ee, J_m = arm_jacobian(models.arm, q)
        np.testing.assert_allclose(S(R).T @ J_w[:, 6:], J_m, atol=1e-10)
        J_b = S(R).T @ J_w[:, :6] @ S(R)  # base twist in base axes
        np.testing.assert_allclose(J_b, base_jacobian(T_base_from_ee[:3, 3]), atol=1e-10)


def test_generalized_jacobian_gives_the_free_floating_end_effector_velocity(paper):
    """Base twist set so that the chaser's momentum is zero, joints moving: DART's Σ_E
    velocity is J* Θ̇ (from DART's mass matrix), and the momentum summed over DART's bodies
    is indeed zero."""
    models = build_models(paper)
    models.target.setPositions(free_joint_positions(transform(np.eye(3), [50.0, 0, 0])))
    rng = np.random.default_rng(2)
    offset = models.arm.T_link6_from_ee[:3, 3]
    for _ in range(10):
        R = Rotation.random(random_state=rng).as_matrix()
        q = rng.uniform(-np.pi, np.pi, 6)
        models.chaser.setPositions(
            np.concatenate([free_joint_positions(transform(R, rng.normal(size=3))), q])
        )
        inertia = ChaserInertia.from_world(models.chaser.getMassMatrix(), R)
        qd = rng.normal(size=6) * 0.1
        V_b = -inertia.base_reaction() @ qd  # base axes
        models.chaser.setVelocities(np.concatenate([S(R) @ V_b, qd]))
        P, L = body_sum_momentum(models)
        assert np.abs(P).max() < 1e-10 and np.abs(L).max() < 1e-10
        T_base_from_ee, J_m = arm_jacobian(models.arm, q)
        J_star = generalized_jacobian(inertia, base_jacobian(T_base_from_ee[:3, 3]), J_m)
        e = models.links[5]
        twist = np.concatenate([e.getAngularVelocity(), e.getLinearVelocity(offset)])
        np.testing.assert_allclose(S(R).T @ twist, J_star @ qd, atol=1e-10)
        # And it differs from the fixed-base answer: the base does react.
        assert np.linalg.norm(J_m @ qd - J_star @ qd) > 1e-3 * np.linalg.norm(J_m @ qd)


def test_rendezvous_start_state(paper, at_rendezvous):
    sim = Simulator(at_rendezvous)
    base, target = sim.states()
    from capturekit.core.gnc.control import relative_state

    nav = relative_state(base, target, sim.T_base_from_r1, sim.T_target_from_r2)
    np.testing.assert_allclose(nav.T_r1_from_r2[:3, 3], paper.approach.desired_position, atol=1e-9)
    np.testing.assert_allclose(nav.T_r1_from_r2[:3, :3], np.eye(3), atol=1e-9)
    assert np.abs(nav.velocity_in_r1).max() < 1e-4  # the arm's CM offset: within 0.1 mm/s
    np.testing.assert_allclose(nav.omega_in_r1, 0.0, atol=1e-12)
    theta = sim.models.chaser.getPositions()[6:]
    T_o2_from_base = sim.models.base.getWorldTransform().matrix()
    com = T_o2_from_base[:3, :3] @ chaser_com_in_base(paper.chaser, theta) + T_o2_from_base[:3, 3]
    np.testing.assert_allclose(com, sim.models.chaser.getCOM(), atol=1e-12)


# ---- hold, feed-forward -------------------------------------------------------------


def test_arm_controller_on_hold_with_ideal_encoders_is_bit_identical_to_joint_hold(
    at_rendezvous,
):
    """The servo holds Θ0 on the encoders' readings: with ideal encoders (no quantisation,
    no rate noise) it is the ground-truth loop's JointHold on DART's joints, bit for bit."""
    ideal = capture_scenario(
        at_rendezvous,
        "chaser.encoders.counts_per_revolution=0",
        "chaser.encoders.rate_noise_deg_s=0.0",
        settle_target=False,
    )
    ref = Simulator(ideal).run().truth
    sim = Simulator(ideal, arm_controller=lambda m: ArmController(ideal, m, auto_start=False))
    got = sim.run().truth
    assert sim.arm_controller.status is ArmStatus.HOLD
    for name, value in ref.__dict__.items():
        np.testing.assert_array_equal(getattr(got, name), value, err_msg=name)


def test_arm_controller_on_hold_with_the_scenarios_encoders(at_rendezvous):
    """With the scenario's 20-bit encoders and rate noise the hold differs from the ideal
    one by about a count (6 µrad) in the joints, and not at all in what it holds."""
    ref = Simulator(at_rendezvous).run().truth
    sim = Simulator(
        at_rendezvous, arm_controller=lambda m: ArmController(at_rendezvous, m, auto_start=False)
    )
    got = sim.run().truth
    diff = np.abs(got.joint_angles_rad - ref.joint_angles_rad).max()
    step = 2 * np.pi / at_rendezvous.chaser.encoders.counts_per_revolution
    assert 0.0 < diff < 2 * step, diff
    hold = np.radians(at_rendezvous.chaser.arm.initial_joint_angles_deg)
    assert np.abs(got.joint_angles_rad[-1] - hold).max() < 2 * step


@pytest.mark.parametrize("planner", ["cpc", "separated"])
def test_feedforward_keeps_a_free_floating_base_still(paper, planner):
    """No base control at all: with CP&C's feed-forward the base barely moves while the
    arm reaches; without it (separated) it turns and shifts by the reaction."""
    sc = capture_scenario(paper, 'orbit.model="none"', "simulation.duration_s=12.0")
    sim = Simulator(
        sc,
        controller=ZeroThrust(),
        arm_controller=lambda m: ArmController(sc, m, planner=planner, auto_start=True),
    )
    truth = sim.run().truth
    assert sim.arm_controller.status is ArmStatus.REACH
    R = rotation_from_quat_wxyz(truth.base_quat_wxyz)
    turn = np.degrees((R[0].inv() * R).magnitude().max())
    shift = np.linalg.norm(truth.base_position_xyz - truth.base_position_xyz[0], axis=1).max()
    moved = np.degrees(np.ptp(truth.joint_angles_rad, axis=0).max())
    assert moved > 30.0
    if planner == "cpc":
        assert turn < 0.01 and shift < 1e-4
    else:
        assert turn > 0.5 and shift > 5e-3


# ---- capture and contacts ------------------------------------------------------------


def test_capture_of_the_three_axis_target(paper):
    sc = capture_scenario(paper)
    run = run_capture(sc, PlannerKind.CPC)
    ev = run.events
    assert ev.success, ev.failure_reason
    assert ev.capture_started_s == 0.0
    assert 30.0 < ev.capture_duration_s < 48.25  # the paper's arm took 48.25 s
    assert ev.ee_error_at_grasp_m < 1e-3 and ev.ee_error_at_grasp_deg < 0.1
    c = run.contacts
    assert c["collisions"] == []
    # The palm stops 15 mm short of the bar by design; the bus and panel stay clear.
    assert c["min_clearance_m"] == pytest.approx(0.015, abs=2e-3)
    for shape in ("bus", "panel"):
        assert c["min_clearance_by_target_shape_m"][shape] > sc.capture.arm.reach_clearance
    # Welded: after the grasp Σ_E stays put on Σ_Cap.
    tr = run.truth
    after = tr.time_s >= ev.captured_s
    assert after.sum() > 300
    T_o2_from_target = np.tile(np.eye(4), (after.sum(), 1, 1))
    T_o2_from_target[:, :3, :3] = Rotation.from_quat(
        np.roll(tr.target_quat_wxyz[after], -1, 1)
    ).as_matrix()
    T_o2_from_target[:, :3, 3] = tr.target_position_xyz[after]
    p_e_in_t = np.einsum(
        "nji,nj->ni",
        T_o2_from_target[:, :3, :3],
        tr.ee_position_xyz[after] - T_o2_from_target[:, :3, 3],
    )
    assert np.ptp(p_e_in_t, axis=0).max() < 1e-3
    # The base kept station: CP&C fed the arm's reaction forward.
    assert run.base_attitude_disturbance_deg < 0.1
    assert run.base_position_disturbance_m < 5e-3


def _biased(estimate_from_nav):
    """The arm believes the support is 8 cm further along the grasp axis than it is."""

    def biased(nav):
        est = estimate_from_nav(nav)
        T = est.T_r1_from_cap.copy()
        T[:3, 3] += 0.08 * T[:3, 1]  # along o_Cap = the tool axis at the grasp
        return type(est)(est.time_s, T, est.velocity_in_r1, est.omega_in_r1, est.centre_in_cap)

    return biased


def test_driving_the_arm_into_the_target_is_felt_at_the_wrist_and_aborts(paper):
    """The hand driven into the bar: the simulator's contact monitor records the contact
    (bookkeeping), the wrist force/torque sensor feels it, and the servo, which sees only
    the sensor, aborts the capture on that reading within the control step."""
    sc = capture_scenario(paper, "simulation.duration_s=40.0")
    hooks = CaptureHooks(sc, planner="cpc", auto_start=True)

    def arm(m):
        ctrl = hooks.arm_controller(m)
        ctrl.servo.estimate_from_nav = _biased(ctrl.servo.estimate_from_nav)
        return ctrl

    sim = Simulator(sc, contact_monitor=hooks.step_monitor, arm_controller=arm)
    sim.run()
    mon, arm_ctrl, wrist = hooks.contacts, hooks.arm, hooks.wrist
    assert mon.contacts, "no contact reported"
    first = mon.contacts[0]
    assert first.body_a == "B6" and first.body_b == "target"
    assert first.shape_b == "bar_lower" and first.shape_a in ("B6_1", "finger_left", "finger_right")
    assert first.depth_m > 0.0
    ev = arm_ctrl.events
    assert ev.reach_end_s < first.time_s < ev.reach_end_s + 12.0
    assert arm_ctrl.status is ArmStatus.FAILED and not ev.success
    # The abort came from the wrist sensor's reading of the step the contact began in.
    t_abort, reading = arm_ctrl.servo.contact
    dt = 1.0 / sc.simulation.control_rate_hz
    assert first.time_s <= t_abort + 1e-9 <= first.time_s + dt + 1e-9
    c = sc.capture.contact
    assert reading.force_magnitude_n > c.force_threshold_n or (
        reading.torque_magnitude_nm > c.torque_threshold_nm
    )
    assert ev.failure_reason.startswith("contact: wrist force")
    # Before the contact the sensor read its noise only.
    log = wrist.log()
    quiet = log["time"] < first.time_s - 1e-9
    assert np.linalg.norm(log["force"][quiet], axis=1).max() < 0.5 * c.force_threshold_n
    assert mon.summary()["collisions"][0]["depth_m"] == first.depth_m


def test_contact_impulses_keep_the_total_momentum(paper):
    """The base pushed into the bus, nothing else acting (no thrust, no orbit, a torque-free
    target): DART's contact moves momentum
    between the two skeletons, and the loop, which takes DART's momenta after a contact
    step, keeps their sum."""
    sc = capture_scenario(
        paper, 'orbit.model="none"', 'target.mode="tumbling"', "simulation.duration_s=6.0"
    )
    sim = Simulator(sc, controller=ZeroThrust(), contact_monitor=ContactMonitor)
    m = sim.models
    # Aim the base at the target's bus at 0.4 m/s.
    dq = m.chaser.getVelocities()
    T_o2_from_base = m.base.getWorldTransform().matrix()
    towards = m.target_body.getWorldTransform().translation() - T_o2_from_base[:3, 3]
    dq[3:6] += 0.4 * towards / np.linalg.norm(towards)
    m.chaser.setVelocities(dq)
    P0, L0 = body_sum_momentum(m)
    truth = sim.run().truth
    assert sim.contact_monitor.contacts
    assert {(c.body_a, c.body_b) for c in sim.contact_monitor.contacts} <= {
        ("base", "target"), ("B2", "target"), ("B3", "target"), ("B4", "target"),
        ("B5", "target"), ("B6", "target"),
    }  # fmt: skip
    # The target was pushed (a loop projecting each skeleton onto its own momentum would
    # undo the contact impulses and leave it at rest); DART's contact steps balance the
    # two impulses to ~1e-5 of what they exchange, and the loop adds nothing to that.
    mass_t = m.target.getMass()
    exchanged = mass_t * np.linalg.norm(
        truth.target_velocity_xyz[-1] - truth.target_velocity_xyz[0]
    )
    assert exchanged > 50.0
    P1, L1 = body_sum_momentum(m)
    assert np.linalg.norm(P1 - P0) < 1e-4 * exchanged
    assert np.linalg.norm(L1 - L0) < 1e-3 * exchanged


def test_momentum_model_predicts_the_free_floating_base(paper):
    """The base left free while the arm reaches: the base pose predicted from the joint
    trajectory alone (momentum model, no DART) is where DART's base went."""
    from capturekit.core.arm.momentum import MomentumModel, predict_base_motion

    sc = capture_scenario(paper, 'orbit.model="none"', "simulation.duration_s=20.0")
    sim = Simulator(
        sc,
        controller=ZeroThrust(),
        arm_controller=lambda m: ArmController(sc, m, planner="separated", auto_start=True),
    )
    tr = sim.run().truth
    R = rotation_from_quat_wxyz(tr.base_quat_wxyz).as_matrix()
    T_o2_from_base = np.tile(np.eye(4), (len(tr.time_s), 1, 1))
    T_o2_from_base[:, :3, :3], T_o2_from_base[:, :3, 3] = R, tr.base_position_xyz
    T_base0_from_base = invert_transform(T_o2_from_base[0]) @ T_o2_from_base
    turn = np.degrees(Rotation.from_matrix(T_base0_from_base[-1, :3, :3]).magnitude())
    assert turn > 5.0  # the reaction is large: this is what CP&C's feed-forward cancels
    model = MomentumModel(sc.chaser)
    pred = predict_base_motion(model, tr.joint_angles_rad, tr.time_s)
    err = np.degrees(
        Rotation.from_matrix(pred[-1, :3, :3].T @ T_base0_from_base[-1, :3, :3]).magnitude()
    )
    assert err < 0.01 * turn
    assert np.linalg.norm(pred[-1, :3, 3] - T_base0_from_base[-1, :3, 3]) < 2e-3


def test_free_floating_capture_from_stowed_is_refused_with_its_reason(paper):
    """With the base left free, every collision-free reach from Θ0 turns the base by
    ~20–30°, and the re-aimed reach leaves the joint limits or meets the base."""
    sc = capture_scenario(paper, 'orbit.model="none"', "simulation.duration_s=0.1")
    sim = Simulator(
        sc,
        controller=ZeroThrust(),
        arm_controller=lambda m: ArmController(sc, m, planner="free_floating", auto_start=True),
    )
    sim.run()
    arm = sim.arm_controller
    assert arm.status is ArmStatus.FAILED
    assert "the free base turns by" in arm.events.failure_reason
