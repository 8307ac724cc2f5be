"""The arm's servo on sensor readings alone (no simulator): hold, the Coriolis term from the
gyro's rate, the base twist from the navigation, the contact abort on the wrist sensor."""

import numpy as np
import pytest

from capturekit.core.arm.dynamics import joint_space_dynamics
from capturekit.core.arm.servo import ArmServo, ArmStatus
from capturekit.core.config.scenario import PlannerKind
from capturekit.core.gnc.control import NavState
from capturekit.core.gnc.readings import ArmReadings, WristWrench
from capturekit.core.spatial.frames import transform_from_pose

DT = 0.005


def _servo(paper, planner=PlannerKind.CPC):
    return ArmServo(paper, planner, DT, np.full(6, 2.0))


def _nav(paper, t=0.0, omega=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)):
    ap = paper.approach
    T = transform_from_pose(ap.desired_position, ap.desired_attitude_deg)
    return NavState(
        t,
        T,
        np.zeros(3),
        np.zeros(3),
        np.asarray(omega, float),
        base_velocity_in_base=np.asarray(velocity, float),
    )


def _reading(q, t=0.0, qd=None, force=(0.0, 0.0, 0.0)):
    qd = np.zeros(6) if qd is None else qd
    return ArmReadings(t, q, qd, WristWrench(np.asarray(force, float), np.zeros(3)))


@pytest.fixture(scope="module")
def theta0(paper):
    return np.radians(paper.chaser.arm.initial_joint_angles_deg)


def test_hold_acts_on_the_encoders_reading(paper, theta0):
    servo = _servo(paper)
    np.testing.assert_allclose(servo.torques(_reading(theta0)), 0.0, atol=1e-12)
    off = theta0.copy()
    off[1] += 0.01
    tau = servo.torques(_reading(off))
    assert tau[1] < 0.0 and np.count_nonzero(tau) == 1  # back towards Θ0, that joint only
    assert servo.status is ArmStatus.HOLD


def test_the_base_twist_is_the_navigations(paper):
    servo = _servo(paper)
    np.testing.assert_array_equal(servo.base_twist(), np.zeros(6))
    servo.on_nav(_nav(paper, omega=(1e-3, 2e-3, 3e-3), velocity=(0.01, 0.0, -0.02)))
    np.testing.assert_array_equal(servo.base_twist(), [1e-3, 2e-3, 3e-3, 0.01, 0.0, -0.02])
    invalid = NavState(1.0, np.full((4, 4), np.nan), np.zeros(3), np.zeros(3), np.ones(3), False)
    servo.on_nav(invalid)  # an estimate-less state changes nothing
    np.testing.assert_array_equal(servo.base_twist()[:3], [1e-3, 2e-3, 3e-3])


def test_the_coriolis_term_takes_the_gyros_rate(paper, theta0):
    """Two separated-planner servos fed the same joints, one told the base turns: their
    torques differ by the Coriolis term of that rate (the planner ignores the base twist)."""
    w = np.array([0.04, -0.02, 0.05])
    servos = [_servo(paper, PlannerKind.SEPARATED) for _ in range(2)]
    qd = np.array([1.0, -2.0, 1.5, 3.0, -1.0, 2.0]) * 1e-3  # the torques stay within limits
    taus = []
    for servo, omega in zip(servos, (np.zeros(3), w), strict=True):
        servo.torques(_reading(theta0))
        servo.on_nav(_nav(paper, omega=omega))
        servo.start(0.0, _nav(paper, omega=omega))
        assert servo.status is ArmStatus.REACH
        taus.append(servo.torques(_reading(theta0, 0.0, qd)))
    _, c_0 = joint_space_dynamics(servos[0].model, theta0, qd, np.zeros(3))
    _, c_w = joint_space_dynamics(servos[0].model, theta0, qd, w)
    assert np.abs(c_w - c_0).max() > 1e-3
    assert np.abs(taus).max() < 0.5 * paper.chaser.arm.links[0].max_torque
    np.testing.assert_allclose(taus[1] - taus[0], c_w - c_0, atol=1e-9)


def test_a_wrist_reading_above_the_threshold_aborts_the_capture(paper, theta0):
    servo = _servo(paper)
    servo.torques(_reading(theta0))
    with pytest.raises(RuntimeError):
        _servo(paper).start(0.0, _nav(paper))  # no encoder reading yet: nothing to plan from
    servo.start(0.0, _nav(paper))
    assert servo.status is ArmStatus.REACH
    c = paper.capture.contact
    below = 0.9 * c.force_threshold_n
    servo.torques(_reading(theta0, DT, force=(below, 0.0, 0.0)))
    assert servo.status is ArmStatus.REACH and servo.contact is None
    above = 1.5 * c.force_threshold_n
    servo.torques(_reading(theta0, 2 * DT, force=(0.0, above, 0.0)))
    assert servo.status is ArmStatus.FAILED
    t, reading = servo.contact
    assert t == 2 * DT and reading.force_magnitude_n == above
    reason = servo.planner.events.failure_reason
    assert reason.startswith(f"contact: wrist force {above:.2f} N")
    held = servo.torques(_reading(theta0, 3 * DT))  # after the abort: held where it was
    assert np.all(np.isfinite(held))
    assert servo.base_feedforward()[0].tolist() == [0.0, 0.0, 0.0]


def test_the_capture_points_sigma_is_the_estimates_carried_to_it(paper):
    """The 1σ the gripper's confidence test uses (``_capture_point_std``): the pose
    covariance of Σ_R2 carried to the capture point, against pose errors drawn from it."""
    from dataclasses import replace

    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(7)
    servo = _servo(paper)
    A = rng.normal(size=(6, 6)) * np.r_[[0.002] * 3, [0.004] * 3][:, None]
    C = A @ A.T
    nav = replace(_nav(paper), pose_cov=C)
    pos, att = servo._capture_point_std(nav)
    T = nav.T_r1_from_r2
    lever = servo.T_r2_from_cap[:3, 3]
    e = rng.multivariate_normal(np.zeros(6), C, size=20000)
    # A pose error: Σ_R2's origin off by e[:3] (Σ_R1), its attitude by Exp(e[3:]) (Σ_R2).
    point = e[:, :3] + (T[:3, :3] @ (Rotation.from_rotvec(e[:, 3:]).apply(lever) - lever).T).T
    assert pos == pytest.approx(np.sqrt(np.linalg.eigvalsh(np.cov(point.T))[-1]), rel=0.03)
    assert att == pytest.approx(np.sqrt(np.linalg.eigvalsh(C[3:, 3:])[-1]), rel=1e-9)
    assert servo._capture_point_std(_nav(paper)) is None
