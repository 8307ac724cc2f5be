"""The capture point in the end-effector frame (Eqs. 38–44) and the grasp pose."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from capturekit.core.arm.capture import (
    T_cap_from_grasp,
    T_cap_from_pregrasp,
    T_ee_from_cap,
    chaser_com_in_base,
    desired_ee_in_base,
    grasp_error,
)
from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.spatial.frames import invert_transform, transform, transform_from_pose

angles = st.lists(st.floats(-np.pi, np.pi), min_size=6, max_size=6)
poses = st.tuples(
    st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3),
    st.lists(st.floats(-179.0, 179.0), min_size=3, max_size=3),
)


@pytest.fixture(scope="module")
def arm(paper):
    return ArmGeometry.from_config(paper.chaser)


def test_eq44_is_the_constant_offset_of_r1(arm):
    np.testing.assert_array_equal(arm.T_base_from_r1, transform(np.eye(3), [0.75, 0.0, 0.0]))


@settings(max_examples=60, deadline=None)
@given(theta=angles, pose=poses)
def test_capture_point_in_ee_frame_closes_the_chain(arm, theta, pose):
    """ᴱT_Cap chains back to the measurement: ᴿ¹T_E · ᴱT_Cap = ᴿ¹T_Cap, for any joints."""
    T_r1_from_cap = transform_from_pose(*pose)
    T_ee_from_cap_theta = T_ee_from_cap(arm, theta, T_r1_from_cap)
    np.testing.assert_allclose(
        arm.T_r1_from_ee(theta) @ T_ee_from_cap_theta, T_r1_from_cap, atol=1e-12
    )
    # Eq. 42 written out with Eq. 43 and the chain's ⁰T_E.
    T0e = arm.T_base_from_ee(theta)
    np.testing.assert_allclose(
        T_ee_from_cap_theta, np.linalg.inv(T0e) @ arm.T_base_from_r1 @ T_r1_from_cap, atol=1e-12
    )


@settings(max_examples=40, deadline=None)
@given(theta=angles)
def test_capture_point_at_the_grasp_pose_gives_zero_error(paper, arm, theta):
    G = T_cap_from_grasp(paper.capture)
    # A capture frame placed so that Σ_E is exactly at the grasp pose.
    T_r1_from_cap = arm.T_r1_from_ee(theta) @ invert_transform(G)
    T_cap_from_ee = invert_transform(T_ee_from_cap(arm, theta, T_r1_from_cap))
    np.testing.assert_allclose(grasp_error(T_cap_from_ee, G), 0.0, atol=1e-12)
    # And the desired end-effector pose is where Σ_E is.
    np.testing.assert_allclose(
        desired_ee_in_base(arm, T_r1_from_cap, G), arm.T_base_from_ee(theta), atol=1e-12
    )


def test_grasp_error_returns_the_offset_in_cap_axes(paper):
    rng = np.random.default_rng(5)
    G = T_cap_from_grasp(paper.capture)
    for _ in range(30):
        dp = rng.normal(size=3) * 0.05
        rv = rng.normal(size=3) * 0.1
        T = transform(Rotation.from_rotvec(rv).as_matrix() @ G[:3, :3], G[:3, 3] + dp)
        np.testing.assert_allclose(grasp_error(T, G), np.concatenate([dp, rv]), atol=1e-12)


def test_paper_grasp_pose_puts_the_tool_along_o_cap(paper):
    G = T_cap_from_grasp(paper.capture)
    np.testing.assert_allclose(G[:3, 2], [0.0, 1.0, 0.0], atol=1e-12)  # z_E = o_Cap
    np.testing.assert_allclose(G[:3, 0], [1.0, 0.0, 0.0], atol=1e-12)  # x_E = n_Cap (the bar)


def test_pregrasp_is_the_grasp_pose_backed_off_along_the_tool(paper):
    G = T_cap_from_grasp(paper.capture)
    P = T_cap_from_pregrasp(G, 0.15)
    np.testing.assert_allclose(P[:3, :3], G[:3, :3])
    np.testing.assert_allclose(P[:3, 3], G[:3, 3] - 0.15 * G[:3, 2], atol=1e-15)


def test_chaser_com_is_near_the_base_cm_and_moves_with_the_arm(paper):
    theta0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    com = chaser_com_in_base(paper.chaser, theta0)
    arm_mass = sum(link.mass for link in paper.chaser.arm.links)
    total = paper.chaser.base.mass + arm_mass
    # The arm's CM (over the base top face) shifted by its mass fraction.
    arm = ArmGeometry.from_config(paper.chaser)
    pts = [
        T[:3, :3] @ c + T[:3, 3]
        for T, c in zip(arm.link_transforms(theta0), arm.com_in_link, strict=True)
    ]
    arm_com = (
        sum(link.mass * p for link, p in zip(paper.chaser.arm.links, pts, strict=True)) / arm_mass
    )
    np.testing.assert_allclose(com, arm_com * arm_mass / total, atol=1e-12)
