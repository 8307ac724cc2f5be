import numpy as np
import pytest

from capturekit.core.control import JointHold, StraightLineGuidance, TargetController
from capturekit.core.frames import (
    invert_transform,
    rotation_from_euler_zyx_deg,
    transform_from_pose,
)
from capturekit.core.scenario import TargetMode


def test_guidance_straight_line_with_trapezoid(paper):
    T0 = transform_from_pose([4.6256, 0.7285, 0.7390], [6.5, -7.4, 11.6])
    g = StraightLineGuidance(T0, paper.approach)
    ts = np.linspace(0, g.duration_s + 5, 400)
    s = np.array([g.progress(t) for t in ts])
    assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) >= -1e-12)
    speed = np.diff(s) * g.distance_m / np.diff(ts)
    assert speed.max() <= paper.approach.max_speed * 1.001
    # R1's origin stays on the straight line in Σ_R2.
    pts = np.array([invert_transform(g.T_r1_from_r2(t))[:3, 3] for t in ts])
    d = pts[-1] - pts[0]
    off = np.cross(pts - pts[0], d / np.linalg.norm(d))
    assert np.abs(off).max() < 1e-12
    np.testing.assert_allclose(
        g.T_r1_from_r2(g.duration_s)[:3, 3], paper.approach.desired_position, atol=1e-12
    )
    np.testing.assert_allclose(g.T_r1_from_r2(0.0), T0, atol=1e-12)


def test_short_line_uses_triangular_profile(paper):
    T0 = transform_from_pose([1.65, 0, 0], [0, 0, 0])
    g = StraightLineGuidance(T0, paper.approach)
    assert g.duration_s == pytest.approx(2 * np.sqrt(0.05 / paper.approach.max_acceleration))


def test_joint_hold_wraps_angle(paper):
    hold = JointHold(paper.chaser.arm, np.ones(6))
    theta = np.radians(paper.chaser.arm.initial_joint_angles_deg).copy()
    theta[3] = -np.pi + 0.01  # the same as 180° - 0.01 rad... from the other side
    tau = hold.torques(theta, np.zeros(6))
    assert tau[3] < 0 and abs(tau[3]) < hold.kp[3] * 0.03


def test_target_controller_modes(paper):
    from dataclasses import replace

    I = np.diag([290.0, 161.0, 288.0])
    R_des = rotation_from_euler_zyx_deg(paper.target.three_axis.attitude_deg).as_matrix()
    three = TargetController(paper.target, I)
    assert np.allclose(three.torque_body(R_des, np.zeros(3)), 0.0)
    tau = three.torque_body(R_des, np.array([0.01, 0, 0]))
    assert tau[0] < 0  # damps the rate
    tumbling = TargetController(replace(paper.target, mode=TargetMode.TUMBLING), I)
    assert np.allclose(tumbling.torque_body(np.eye(3), np.array([0.1, 0.2, 0.3])), 0.0)
    spin = TargetController(replace(paper.target, mode=TargetMode.SPIN), I)
    w = np.radians(paper.target.spin.rate_deg_s) * np.array([1.0, 0, 0])
    assert np.allclose(spin.torque_body(np.eye(3), w), np.cross(w, I @ w))
