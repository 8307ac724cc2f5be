"""Free-floating arm planning: Jacobians, prediction, time scaling, clearance, the plan."""

import copy
import math

import numpy as np
import pytest
import tomllib
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from capturekit.core.arm.clearance import ClearanceModel
from capturekit.core.arm.jacobians import (
    arm_jacobian,
    base_jacobian,
    dls_solve,
    generalized_jacobian,
    ik_newton,
)
from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.arm.momentum import ChaserInertia
from capturekit.core.arm.planner import CapturePhase, CapturePlanner
from capturekit.core.arm.profiles import SmoothProfile
from capturekit.core.arm.reach import ArmLimits, reach_profile
from capturekit.core.arm.target_motion import TargetEstimate
from capturekit.core.config.scenario import PlannerKind, apply_override, scenario_from_dict
from capturekit.core.spatial.frames import invert_transform, transform, transform_from_pose
from capturekit.core.spatial.geometry import target_support_frames
from capturekit.errors import ScenarioError


@pytest.fixture(scope="module")
def arm(paper):
    return ArmGeometry.from_config(paper.chaser)


def random_spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


# ---- Jacobians -----------------------------------------------------------------------


def test_arm_jacobian_matches_finite_differences(arm):
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        T, J = arm_jacobian(arm, q)
        np.testing.assert_allclose(T, arm.T_base_from_ee(q), atol=1e-12)
        h = 1e-7
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            Tp, Tm = arm.T_base_from_ee(q + dq), arm.T_base_from_ee(q - dq)
            v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            w = Rotation.from_matrix(Tp[:3, :3] @ Tm[:3, :3].T).as_rotvec() / (2 * h)
            np.testing.assert_allclose(J[:3, i], w, atol=1e-6)
            np.testing.assert_allclose(J[3:, i], v, atol=1e-6)


def test_generalized_jacobian_is_the_momentum_conserving_motion():
    """With the base's momentum rows held at zero, the base twist is −H_b⁻¹ H_bm Θ̇ and
    Σ_E moves by J* Θ̇; with no coupling J* is J_m."""
    rng = np.random.default_rng(2)
    for _ in range(20):
        M = random_spd(rng, 12)
        inertia = ChaserInertia(M[:6, :6], M[:6, 6:], M[6:, 6:])
        J_b, J_m = base_jacobian(rng.normal(size=3)), rng.normal(size=(6, 6))
        qd = rng.normal(size=6)
        V_b = -inertia.base_reaction() @ qd
        np.testing.assert_allclose(inertia.H_b @ V_b + inertia.H_bm @ qd, 0.0, atol=1e-10)
        J_star = generalized_jacobian(inertia, J_b, J_m)
        np.testing.assert_allclose(J_star @ qd, J_b @ V_b + J_m @ qd, atol=1e-10)
        uncoupled = ChaserInertia(M[:6, :6], np.zeros((6, 6)), M[6:, 6:])
        np.testing.assert_allclose(generalized_jacobian(uncoupled, J_b, J_m), J_m)


def test_base_jacobian_moves_a_point_rigidly():
    rng = np.random.default_rng(3)
    p = rng.normal(size=3)
    w, v = rng.normal(size=3), rng.normal(size=3)
    tw = base_jacobian(p) @ np.concatenate([w, v])
    np.testing.assert_allclose(tw, np.concatenate([w, v + np.cross(w, p)]), atol=1e-14)


def test_inertia_in_base_axes_keeps_the_kinetic_energy():
    rng = np.random.default_rng(4)
    for _ in range(10):
        M = random_spd(rng, 12)
        R = Rotation.random(random_state=rng).as_matrix()
        body = ChaserInertia.from_world(M, R)
        qd_body = rng.normal(size=12)
        qd_world = qd_body.copy()
        qd_world[:3], qd_world[3:6] = R @ qd_body[:3], R @ qd_body[3:6]
        Mb = np.block([[body.H_b, body.H_bm], [body.H_bm.T, body.H_m]])
        assert qd_body @ Mb @ qd_body == pytest.approx(qd_world @ M @ qd_world, rel=1e-12)


def test_dls_is_exact_when_well_conditioned_and_bounded_at_a_singularity():
    rng = np.random.default_rng(5)
    J = rng.normal(size=(6, 6)) + 3 * np.eye(6)
    v = rng.normal(size=6)
    x, s_min = dls_solve(J, v, 0.05, 0.05)
    assert s_min > 0.05
    np.testing.assert_allclose(J @ x, v, atol=1e-12)
    U, s, Vt = np.linalg.svd(J)
    s[-1] = 1e-9  # singular
    J_sing = U @ np.diag(s) @ Vt
    x, s_min = dls_solve(J_sing, v, 0.05, 0.05)
    assert s_min < 1e-8
    assert np.linalg.norm(x) < np.linalg.norm(v) / (2 * 0.05 * 0.99) + np.linalg.norm(
        np.linalg.pinv(J) @ v
    )
    # Away from the singular direction it still solves the task, up to the damping's
    # factor σ²/(σ² + λ²) on each direction.
    got, want = U[:, :5].T @ (J_sing @ x), U[:, :5].T @ v
    np.testing.assert_allclose(got, want * s[:5] ** 2 / (s[:5] ** 2 + 0.05**2), atol=1e-12)


def test_ik_newton_converges_from_nearby(arm):
    rng = np.random.default_rng(6)
    for _ in range(20):
        q = rng.uniform(-2, 2, 6)
        goal = arm.T_base_from_ee(q)
        _q, dp, dr = ik_newton(arm, goal, q + rng.normal(size=6) * 0.02, iterations=8)
        assert dp < 1e-10 and dr < 1e-10


# ---- prediction ----------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    w=st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3),
    v=st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3),
    tau=st.floats(0.0, 60.0),
)
def test_prediction_is_the_exact_screw_motion_about_the_centre(w, v, tau):
    """A body turning at constant ω about its CM, the CM moving at constant velocity."""
    w, v_cm = np.array(w), np.array(v)
    R0 = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    T0 = transform(R0, [2.0, 0.3, -0.1])
    centre_in_cap = np.array([0.1, -0.75, 0.2])
    c0 = R0 @ centre_in_cap + T0[:3, 3]
    v_cap = v_cm + np.cross(w, T0[:3, 3] - c0)
    est = TargetEstimate(3.0, T0, v_cap, w, centre_in_cap)
    T, v_pred, w_pred = est.predict(3.0 + tau)
    dR = Rotation.from_rotvec(w * tau).as_matrix()
    c = c0 + v_cm * tau
    np.testing.assert_allclose(T[:3, :3], dR @ R0, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], c + dR @ (T0[:3, 3] - c0), atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ centre_in_cap + T[:3, 3], c, atol=1e-12)
    # Its rates are the derivative of its poses.
    h = 1e-5
    Tp, _, _ = est.predict(3.0 + tau + h)
    Tm, _, _ = est.predict(3.0 + tau - h)
    np.testing.assert_allclose(v_pred, (Tp[:3, 3] - Tm[:3, 3]) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(w_pred, w)
    np.testing.assert_allclose(est.predict_poses([3.0 + tau])[0], T, atol=1e-12)


def test_estimate_from_r2_carries_the_rates_to_cap(paper):
    frames = target_support_frames(paper.target)
    T_r2_from_cap = invert_transform(frames.T_points_from_r2) @ frames.T_points_from_cap
    T_r1_from_r2 = transform_from_pose([1.6, 0.1, -0.05], [3.0, -2.0, 1.0])
    w, v = np.array([0.01, -0.02, 0.03]), np.array([0.004, 0.0, -0.002])
    est = TargetEstimate.from_r2(0.0, T_r1_from_r2, v, w, T_r2_from_cap, np.zeros(3))
    # Σ_Cap rides on Σ_R2: its origin's velocity is that of a point of the rigid target.
    p_r2, p_cap = T_r1_from_r2[:3, 3], est.T_r1_from_cap[:3, 3]
    np.testing.assert_allclose(est.velocity_in_r1, v + np.cross(w, p_cap - p_r2), atol=1e-15)


# ---- time scaling --------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(d=st.floats(1e-3, 5.0), v_max=st.floats(0.01, 1.0), a_max=st.floats(0.005, 1.0))
def test_smooth_profile_is_rest_to_rest_within_limits(d, v_max, a_max):
    p = SmoothProfile.fit(d, v_max, a_max)
    T = p.duration_s
    ts = np.linspace(0.0, T, 2001)
    x = np.array([p.at(t) for t in ts])
    assert x[0].tolist() == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(x[-1], [d, 0.0, 0.0], atol=1e-12)
    assert x[:, 1].max() <= v_max * (1 + 1e-12)
    assert np.abs(x[:, 2]).max() <= a_max * (1 + 1e-9)
    assert np.all(np.diff(x[:, 0]) >= -1e-15)
    # Speed and acceleration are the derivatives of position and speed.
    h = 1e-6 * T
    for t in np.linspace(1e-3 * T, (1 - 1e-3) * T, 97):
        (pm, vm, _), (_p, v0, a0), (pp, vp, _) = p.at(t - h), p.at(t), p.at(t + h)
        assert (pp - pm) / (2 * h) == pytest.approx(v0, abs=1e-6 * v_max)
        assert (vp - vm) / (2 * h) == pytest.approx(a0, abs=1e-4 * a_max)
    assert d / v_max <= T


def test_reach_profile_respects_joint_rate_and_acceleration_limits(paper):
    limits = ArmLimits.from_config(paper.capture.arm)
    rng = np.random.default_rng(7)
    from capturekit.core.arm.reach import ReachPlan

    for _ in range(10):
        delta = rng.uniform(-np.pi, np.pi, 6)
        bias = np.radians(rng.uniform(-30, 30, 6))
        prof = reach_profile(delta, bias, limits)
        plan = ReachPlan(0.0, np.zeros(6), delta, bias, prof, None)
        ts = np.linspace(0.0, prof.duration_s, 1500)
        sp = [plan.at(t) for t in ts]
        qd = np.array([s[1] for s in sp])
        qdd = np.array([s[2] for s in sp])
        assert np.all(np.abs(qd) <= limits.qd_max * (1 + 1e-9))
        assert np.all(np.abs(qdd) <= limits.qdd_max * (1 + 1e-9))
        np.testing.assert_allclose(sp[-1][0], delta, atol=1e-12)
        h = ts[1] - ts[0]
        q = np.array([s[0] for s in sp])
        np.testing.assert_allclose(np.gradient(q, h, axis=0)[1:-1], qd[1:-1], atol=1e-3)


# ---- clearance -----------------------------------------------------------------------


def test_clearance_of_the_gripper_around_the_bar(paper, arm):
    """The bar across the tool axis between the open fingers, its near face ``gap`` in
    front of the palm: the clearance is the palm's gap or the fingers' 30 mm."""
    model = ClearanceModel(paper)
    g = paper.chaser.gripper
    q = np.radians([3.0, -167.0, 79.0, -3.0, -88.0, 132.0])
    T_e = arm.T_base_from_ee(q)
    bar = model.target_boxes[model.grasped_index]
    lateral = g.finger_gap - bar.half[1]  # finger's inner face to the bar's edge
    for gap in (0.005, 0.015, 0.02, 0.04):
        # Bar frame in Σ_E: thickness (its x) along z_E, width (y) along y_E, length (z)
        # along x_E.
        T_ee_from_bar = transform(
            np.column_stack([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]]), [0, 0, 0]
        )
        T_ee_from_bar[:3, 3] = [0.0, 0.0, -g.palm_offset + gap + bar.half[0]]
        T_base_from_target = T_e @ T_ee_from_bar @ invert_transform(bar.T_parent_from_box)
        c = model.clearance(q, T_base_from_target)[0]
        assert c.grasped_bar_m == pytest.approx(min(gap, lateral), abs=1e-9)


def test_stowed_arm_clearance_from_base_and_target(paper):
    model = ClearanceModel(paper)
    theta0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    far = transform(np.eye(3), [10.0, 0.0, 0.0])
    c = model.clearance(theta0, far)[0]
    assert c.target_m > 5.0
    assert 0.05 < c.base_m < 0.5  # stowed over the top face, clear of it


# ---- the plan ------------------------------------------------------------------------


def rendezvous_estimate(scenario, planner, omega=(0.0, 0.0, 0.0), offset=(0.0, 0.0, 0.0)):
    frames = target_support_frames(scenario.target)
    ap = scenario.approach
    T_r1_from_r2 = transform_from_pose(np.add(ap.desired_position, offset), ap.desired_attitude_deg)
    T_r2_from_cap = invert_transform(frames.T_points_from_r2) @ frames.T_points_from_cap
    return TargetEstimate.from_r2(
        0.0, T_r1_from_r2, np.zeros(3), np.array(omega), T_r2_from_cap, planner.centre_in_cap
    )


def fly_kinematic(planner, q0, t_max=90.0):
    """Run the plan on a perfect servo: the measured joints are the set point."""
    dt = planner.dt
    q, qd = q0.copy(), np.zeros(6)
    t = 0.0
    out = []
    while t < t_max and planner.phase not in (CapturePhase.READY, CapturePhase.FAILED):
        q, qd, qdd = planner.step(t, q, qd)
        out.append((t, q, qd, qdd))
        t += dt
    return out


def test_plan_reaches_the_grasp_of_a_still_target(paper):
    planner = CapturePlanner(paper, PlannerKind.SEPARATED, 0.005)
    q0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    planner.start(0.0, q0, rendezvous_estimate(paper, planner))
    assert planner.phase is CapturePhase.REACH
    clear = planner.events.reach_clearance
    assert clear.target_m >= paper.capture.arm.reach_clearance
    assert clear.base_m >= paper.capture.arm.base_clearance
    traj = fly_kinematic(planner, q0)
    assert planner.phase is CapturePhase.READY
    lim = planner.limits
    qd = np.array([s[2] for s in traj])
    qdd = np.array([s[3] for s in traj])
    assert np.all(np.abs(qd) <= lim.qd_max * (1 + 1e-9))
    assert np.all(np.abs(qdd) <= lim.qdd_max * (1 + 1e-6))
    ev = planner.events
    assert ev.approach_end_s - ev.reach_end_s == pytest.approx(
        planner.approach.duration_s, abs=0.01
    )
    err = planner.estimated_grasp_error(traj[-1][0], traj[-1][1])
    assert np.linalg.norm(err[:3]) < 1e-4 and np.linalg.norm(err[3:]) < 1e-4


def test_plan_tracks_a_target_turning_relative_to_the_base(paper):
    """The target spins at 1°/s about its CM relative to the base: the reach aims at the
    predicted pre-grasp pose and the approach tracks the moving grasp pose."""
    planner = CapturePlanner(paper, PlannerKind.SEPARATED, 0.005)
    q0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    # Spin about the target's x axis (the support's normal, towards the chaser).
    omega = np.radians([1.0, 0.0, 0.0])
    est = rendezvous_estimate(paper, planner, omega=omega)
    planner.start(0.0, q0, est)
    assert planner.phase is CapturePhase.REACH
    traj = fly_kinematic(planner, q0)
    assert planner.phase is CapturePhase.READY, planner.events.failure_reason
    t, q = traj[-1][0], traj[-1][1]
    T_base_from_cap, _, _ = planner.T_base_from_cap(t)
    assert (
        math.degrees(np.linalg.norm(Rotation.from_matrix(T_base_from_cap[:3, :3]).as_rotvec())) > 30
    )
    err = planner.estimated_grasp_error(t, q)
    assert np.linalg.norm(err[:3]) < paper.capture.grasp.position_tolerance
    # Without the prediction (the start pose held) the reach would end far off.
    still = rendezvous_estimate(paper, planner)
    T_still = planner.arm.T_base_from_r1 @ still.T_r1_from_cap
    assert np.linalg.norm(T_still[:3, 3] - T_base_from_cap[:3, 3]) > 0.2


def test_plan_fails_clearly_when_the_target_is_out_of_reach(paper):
    planner = CapturePlanner(paper, PlannerKind.CPC, 0.005)
    q0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    planner.start(0.0, q0, rendezvous_estimate(paper, planner, offset=(2.0, 0.0, 0.0)))
    assert planner.phase is CapturePhase.FAILED
    assert "unreachable" in planner.events.failure_reason


def test_cpc_feedforward_is_the_rate_of_the_arm_momentum(paper):
    """With constant inertia blocks the feed-forward is H_bm Θ̈ (the wrench that keeps the
    base still), clipped per axis keeping its direction."""
    rng = np.random.default_rng(8)
    M = random_spd(rng, 12)
    inertia = ChaserInertia(M[:6, :6], 0.01 * M[:6, 6:], M[6:, 6:])
    planner = CapturePlanner(paper, PlannerKind.CPC, 0.005)
    q0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    planner.start(0.0, q0, rendezvous_estimate(paper, planner))
    q, qd = q0.copy(), np.zeros(6)
    for k in range(400):
        q, qd_new, _qdd = planner.step(k * 0.005, q, qd, inertia)
        ff = planner.feedforward_wrench()
        if k > 0:
            np.testing.assert_allclose(ff, inertia.H_bm @ (qd_new - qd) / 0.005, atol=1e-9)
        qd = qd_new
    assert np.abs(ff).max() > 0
    sep = CapturePlanner(paper, PlannerKind.SEPARATED, 0.005)
    sep.start(0.0, q0, rendezvous_estimate(paper, sep))
    sep.step(0.0, q0, np.zeros(6), inertia)
    assert not sep.feedforward_wrench().any()


# ---- scenario keys -------------------------------------------------------------------


@pytest.fixture(scope="module")
def raw(paper_path):
    return tomllib.loads(paper_path.read_text())


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("capture.arm.max_rate_deg_s", [8.0, -1.0, 8.0, 10.0, 10.0, 10.0],
         "capture.arm.max_rate_deg_s: expected a value > 0.0"),
        ("capture.arm.joint_max_deg", [-300.0, 190.0, 170.0, 270.0, 170.0, 270.0],
         "capture.arm.joint_max_deg: expected joint 1's maximum > its minimum"),
        ("capture.arm.pregrasp_standoff", 0.0,
         "capture.arm.pregrasp_standoff: expected a value > 0.0"),
        ("capture.grasp.position_tolerance", -0.01,
         "capture.grasp.position_tolerance: expected a value > 0.0"),
        ("capture.planner", "joint",
         "capture.planner: expected one of ['cpc', 'separated', 'free_floating']"),
        ("chaser.gripper.palm_offset", 0.2, "chaser.gripper.palm_offset: expected a value < 0.14"),
        ("chaser.arm.initial_joint_angles_deg", [0.0, -36.0, 39.0, 180.0, -175.0, 133.0],
         "chaser.arm.initial_joint_angles_deg: expected joint 5 within capture.arm's limits"),
    ],
)  # fmt: skip
def test_capture_keys_are_validated_by_name(raw, key, value, message):
    data = copy.deepcopy(raw)
    apply_override(data, key, value)
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data)
    assert str(info.value).startswith(message)


def test_the_gripper_closes_only_on_a_confident_estimate(paper):
    """At the grasp pose on an estimate whose σ (capture.grasp.confidence_sigmas of it
    beside the grasp tolerance) leaves the fingers' envelope (a coasting estimate, the
    support unlit or hidden), the gripper waits; it closes once the estimate is certain
    again, and the capture fails with the reason if it never is."""
    from dataclasses import replace

    capture = replace(paper.capture, grasp=replace(paper.capture.grasp, confidence_sigmas=3.0))
    paper = replace(paper, capture=capture)
    g = paper.capture.grasp
    q0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    # Just within the envelope (3σ + tolerance), and just outside it.
    sure = ((g.envelope_position - g.position_tolerance) / 3.1, 0.001)
    unsure = ((g.envelope_position - g.position_tolerance) / 2.9, 0.001)
    vague = (0.001, math.radians((g.envelope_attitude_deg - g.attitude_tolerance_deg) / 2.9))
    fresh = CapturePlanner(paper, PlannerKind.SEPARATED, 0.005)
    fresh.start(0.0, q0, rendezvous_estimate(paper, fresh))
    fresh.estimate_std = sure
    fly_kinematic(fresh, q0)
    ready_s = fresh.events.ready_s
    assert fresh.phase is CapturePhase.READY and ready_s is not None

    for std in (unsure, vague):
        stale = CapturePlanner(paper, PlannerKind.SEPARATED, 0.005)
        stale.start(0.0, q0, rendezvous_estimate(paper, stale))
        stale.estimate_std = std
        traj = fly_kinematic(stale, q0, t_max=ready_s + 5.0)
        assert stale.phase is CapturePhase.SETTLE  # at the grasp pose, waiting
        stale.estimate_std = sure  # poses again
        t, q = traj[-1][0] + stale.dt, traj[-1][1]
        stale.step(t, q, np.zeros(6))
        assert stale.phase is CapturePhase.READY and stale.events.ready_s == pytest.approx(t)

    never = CapturePlanner(paper, PlannerKind.SEPARATED, 0.005)
    never.start(0.0, q0, rendezvous_estimate(paper, never))
    never.estimate_std = (0.02, 0.001)
    fly_kinematic(never, q0, t_max=ready_s + g.settle_timeout_s + 5.0)
    assert never.phase is CapturePhase.FAILED
    assert "1σ 20.0 mm, 0.06° (too uncertain)" in (never.events.failure_reason or "")
    # Off (the default, 0): the estimate is taken as exact.
    off = CapturePlanner(
        replace(paper, capture=replace(capture, grasp=replace(g, confidence_sigmas=0.0))),
        PlannerKind.SEPARATED,
        0.005,
    )
    off.start(0.0, q0, rendezvous_estimate(paper, off))
    off.estimate_std = (0.02, 0.001)
    fly_kinematic(off, q0)
    assert off.phase is CapturePhase.READY
