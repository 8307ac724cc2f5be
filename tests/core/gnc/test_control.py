from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from capturekit.core.config.scenario import TargetMode
from capturekit.core.gnc.control import (
    ApproachController,
    JointHold,
    NavState,
    RigidState,
    StraightLineGuidance,
    TargetController,
    TruthNavigator,
    relative_state,
)
from capturekit.core.spatial.frames import (
    invert_transform,
    rotation_from_euler_zyx_deg,
    transform,
    transform_from_pose,
)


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


# ---- the plain-float GNC against straightforward numpy/scipy versions of the same laws -----

unit = st.floats(-1.0, 1.0)
quats = st.tuples(unit, unit, unit, unit).filter(lambda q: np.linalg.norm(q) > 0.1)
positions = st.tuples(*[st.floats(-5.0, 5.0)] * 3)
small = st.tuples(*[st.floats(-0.2, 0.2)] * 3)
euler_deg = st.tuples(st.floats(-180.0, 180.0), st.floats(-90.0, 90.0), st.floats(-180.0, 180.0))


def rotation(q) -> Rotation:
    return Rotation.from_quat(np.asarray(q) / np.linalg.norm(q))


def pose(q, p) -> np.ndarray:
    return transform(rotation(q).as_matrix(), p)


class ScipyGuidance:
    """The guidance as first written: scipy Slerp, 4×4 inverses, Rotation logs."""

    def __init__(self, T_r1_from_r2_initial, config, t0_s=0.0):
        self.progress = StraightLineGuidance(T_r1_from_r2_initial, config, t0_s).progress
        T_r2_from_r1_initial = invert_transform(T_r1_from_r2_initial)
        T_r2_from_r1_final = invert_transform(
            transform(
                rotation_from_euler_zyx_deg(config.desired_attitude_deg).as_matrix(),
                config.desired_position,
            )
        )
        self.p0, self.p1 = T_r2_from_r1_initial[:3, 3], T_r2_from_r1_final[:3, 3]
        mats = np.stack([T_r2_from_r1_initial[:3, :3], T_r2_from_r1_final[:3, :3]])
        self.slerp = Slerp([0.0, 1.0], Rotation.from_matrix(mats))

    def T_r1_from_r2(self, t_s):
        s = self.progress(t_s)
        R = self.slerp([s]).as_matrix()[0]
        return invert_transform(transform(R, self.p0 + s * (self.p1 - self.p0)))

    def reference(self, t_s, dt_s=1e-3):
        T_a, T_b = self.T_r1_from_r2(t_s), self.T_r1_from_r2(t_s + dt_s)
        vel = (T_b[:3, 3] - T_a[:3, 3]) / dt_s
        omega = Rotation.from_matrix(T_b[:3, :3] @ T_a[:3, :3].T).as_rotvec() / dt_s
        return T_a, vel, omega


@settings(max_examples=200, deadline=None)
@given(
    q0=quats,
    p0=positions,
    psi1=euler_deg,
    p1=positions,
    frac=st.floats(0.0, 1.0),
    t0=st.floats(-1.0, 2.0),
)
def test_guidance_slerp_and_reference_equal_scipy(paper, q0, p0, psi1, p1, frac, t0):
    config = replace(paper.approach, desired_attitude_deg=psi1, desired_position=p1)
    T0 = pose(q0, p0)
    fast, slow = StraightLineGuidance(T0, config, t0), ScipyGuidance(T0, config, t0)
    # A half-turn between the two attitudes has two shortest paths (scipy and the guidance
    # may take either): no slerp is defined there.
    assume(abs(float(np.linalg.norm(fast._omega_total)) - np.pi) > 1e-6)
    t = t0 + frac * (fast.duration_s + 1.0)  # through the whole profile and past its end
    np.testing.assert_allclose(fast.T_r1_from_r2(t), slow.T_r1_from_r2(t), rtol=0, atol=1e-12)
    (T, vel, omega), (T_want, vel_want, omega_want) = fast.reference(t), slow.reference(t)
    np.testing.assert_allclose(T, T_want, rtol=0, atol=1e-12)
    tol = rate_atol(T_want)
    np.testing.assert_allclose(vel, vel_want, rtol=0, atol=tol)
    np.testing.assert_allclose(omega, omega_want, rtol=0, atol=tol)


def rate_atol(T: np.ndarray, dt_s: float = 1e-3) -> float:
    """What rounding allows between two forward-difference rates of the reference.

    Both sides difference two poses over dt = 1e-3; each pose carries a few ulps of |p| of
    rounding (scipy's quaternion products and ours differ there), so the quotients may
    differ by ~16 ε (1 + |p|) / dt ≈ 4e-12 (1 + |p|); poses themselves agree to ~4e-15.
    """
    return 16.0 * np.finfo(float).eps * (1.0 + float(np.linalg.norm(T[:3, 3]))) / dt_s


def scipy_relative_state(base, target, T_base_from_r1, T_target_from_r2):
    """relative_state as first written, with numpy and 4×4 transforms."""
    R_b, R_t = base.R_o2_from_body, target.R_o2_from_body
    r1_in_o2 = base.position_xyz + R_b @ T_base_from_r1[:3, 3]
    r2_in_o2 = target.position_xyz + R_t @ T_target_from_r2[:3, 3]
    v_r1 = base.velocity_xyz + np.cross(base.omega_xyz, r1_in_o2 - base.position_xyz)
    v_r2 = target.velocity_xyz + np.cross(target.omega_xyz, r2_in_o2 - target.position_xyz)
    R_o2_from_r1 = R_b @ T_base_from_r1[:3, :3]
    T_o2_from_r1 = transform(R_o2_from_r1, r1_in_o2)
    T_o2_from_r2 = transform(R_t @ T_target_from_r2[:3, :3], r2_in_o2)
    d_in_o2 = r2_in_o2 - r1_in_o2
    return (
        invert_transform(T_o2_from_r1) @ T_o2_from_r2,
        R_o2_from_r1.T @ (v_r2 - v_r1 - np.cross(base.omega_xyz, d_in_o2)),
        R_o2_from_r1.T @ (target.omega_xyz - base.omega_xyz),
        R_b.T @ base.omega_xyz,
    )


rigid_states = st.builds(
    lambda q, p, v, w: RigidState(rotation(q).as_matrix(), np.array(p), np.array(v), np.array(w)),
    quats,
    positions,
    small,
    small,
)


@settings(max_examples=100, deadline=None)
@given(
    base=rigid_states,
    target=rigid_states,
    qb=quats,
    pb=positions,
    qt=quats,
    pt=positions,
    time_s=st.floats(0.0, 100.0),
)
def test_truth_navigator_equals_numpy(base, target, qb, pb, qt, pt, time_s):
    T_base_from_r1, T_target_from_r2 = pose(qb, pb), pose(qt, pt)
    nav = TruthNavigator(T_base_from_r1, T_target_from_r2).update(time_s, base, target)
    assert nav.time_s == time_s and nav.valid
    want = scipy_relative_state(base, target, T_base_from_r1, T_target_from_r2)
    got = (nav.T_r1_from_r2, nav.velocity_in_r1, nav.omega_in_r1, nav.omega_base_in_base)
    for g, w in zip(got, want, strict=True):
        assert isinstance(g, np.ndarray) and g.shape == w.shape
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(
        relative_state(base, target, T_base_from_r1, T_target_from_r2).T_r1_from_r2,
        nav.T_r1_from_r2,
    )


def numpy_approach_command(guidance, config, mass_kg, inertia, nav):
    """ApproachController.command as first written, with numpy and scipy."""
    c = config
    T_ref, v_ref, w_ref = guidance.reference(nav.time_s)
    wp, wa, z = c.position_bandwidth_rad_s, c.attitude_bandwidth_rad_s, c.damping_ratio
    e_p = nav.T_r1_from_r2[:3, 3] - T_ref[:3, 3]
    e_v = nav.velocity_in_r1 - v_ref
    accel = wp * wp * e_p + 2.0 * z * wp * e_v
    force = np.clip(mass_kg * accel, -c.max_force, c.max_force)
    e_R = Rotation.from_matrix(nav.T_r1_from_r2[:3, :3] @ T_ref[:3, :3].T).as_rotvec()
    e_w = nav.omega_in_r1 - w_ref
    w_b = nav.omega_base_in_base
    torque = inertia @ (wa * wa * e_R + 2.0 * z * wa * e_w) + np.cross(w_b, inertia @ w_b)
    return force, np.clip(torque, -c.max_torque, c.max_torque)


@settings(max_examples=200, deadline=None)
@given(
    q0=quats,
    p0=positions,
    t=st.floats(0.0, 80.0),
    dq=small,
    dp=small,
    v=small,
    w=small,
    wb=small,
    off_axis=st.floats(0.0, 1.0),
)
def test_approach_command_equals_numpy(paper, q0, p0, t, dq, dp, v, w, wb, off_axis):
    T0 = pose(q0, p0)
    guidance = StraightLineGuidance(T0, paper.approach)
    # The navigated pose near the reference (unsaturated commands too), or anywhere.
    T_ref = ScipyGuidance(T0, paper.approach).T_r1_from_r2(t)
    T_nav = transform(
        Rotation.from_rotvec(np.array(dq) * (1.0 + 10.0 * off_axis)).as_matrix() @ T_ref[:3, :3],
        T_ref[:3, 3] + np.array(dp) * (1.0 + 20.0 * off_axis),
    )
    nav = NavState(t, T_nav, np.array(v), np.array(w), np.array(wb))
    mass = 1500.0 + 200.0 * off_axis
    inertia = np.diag([2400.0, 2100.0, 1900.0]) + 150.0 * off_axis * (np.ones((3, 3)) - np.eye(3))
    cmd = ApproachController(guidance, paper.approach, mass, inertia).command(nav)
    force, torque = numpy_approach_command(
        ScipyGuidance(T0, paper.approach), paper.approach, mass, inertia, nav
    )
    # The rate gains times what rounding allows between the two references' rates.
    c, tol = paper.approach, rate_atol(T_ref)
    kd_force = 2.0 * c.damping_ratio * c.position_bandwidth_rad_s * mass
    kd_torque = 2.0 * c.damping_ratio * c.attitude_bandwidth_rad_s * np.abs(inertia).sum(1).max()
    np.testing.assert_allclose(cmd.force_base_xyz, force, rtol=0, atol=kd_force * tol + 1e-12)
    np.testing.assert_allclose(cmd.torque_base_xyz, torque, rtol=0, atol=kd_torque * tol + 1e-12)
    assert cmd.force_base_xyz.shape == (3,) and cmd.torque_base_xyz.shape == (3,)


@pytest.mark.parametrize(
    "distort",
    [
        np.eye(3) * (1.0 + 1e-9),  # scipy takes it as it is
        np.eye(3) * (1.0 + 1e-4),  # scipy orthogonalises it...
        np.eye(3) + 1e-9 * np.triu(np.ones((3, 3)), 1),  # ... and this
    ],
)
def test_approach_command_on_a_matrix_that_is_not_quite_a_rotation(paper, distort):
    T0 = transform_from_pose([4.6256, 0.7285, 0.7390], [6.5, -7.4, 11.6])
    guidance = StraightLineGuidance(T0, paper.approach)
    T_nav = guidance.T_r1_from_r2(12.0) @ transform_from_pose([0.01, -0.02, 0.0], [0.3, -0.2, 0.1])
    T_nav[:3, :3] = distort @ T_nav[:3, :3]
    zero = np.zeros(3)
    nav = NavState(12.0, T_nav, zero, zero, zero)
    inertia = np.diag([2400.0, 2100.0, 1900.0])
    cmd = ApproachController(guidance, paper.approach, 1500.0, inertia).command(nav)
    force, torque = numpy_approach_command(
        ScipyGuidance(T0, paper.approach), paper.approach, 1500.0, inertia, nav
    )
    np.testing.assert_allclose(cmd.force_base_xyz, force, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cmd.torque_base_xyz, torque, rtol=0, atol=1e-9)
    T_nav[:3, :3] = np.diag([1.0, 1.0, -1.0]) @ T_nav[:3, :3]  # a reflection: scipy raises
    with pytest.raises(ValueError, match="determinant"):
        ApproachController(guidance, paper.approach, 1500.0, inertia).command(nav)
