"""The arm's axis choice (docs/arm.md): stowed out of view at Θ0, capture frame reachable."""

import itertools

import numpy as np
import pytest

from capturekit.core.arm.kinematics import ArmGeometry, solve_ik
from capturekit.core.camera.pinhole import PinholeCamera, T_parent_from_camera
from capturekit.core.spatial.frames import invert_transform, transform_from_pose
from capturekit.core.spatial.geometry import target_support_frames


def arm_samples(arm, theta, per_segment=20):
    pts = arm.chain_points(theta)
    t = np.linspace(0.0, 1.0, per_segment)[:, None]
    return np.vstack([a + t * (b - a) for a, b in itertools.pairwise(pts)])


def inside_base(points, size, margin):
    return np.all(np.abs(points) < np.asarray(size) / 2 + margin, axis=1)


def test_stowed_arm_is_out_of_both_base_cameras_view(paper):
    arm = ArmGeometry.from_config(paper.chaser)
    cam = PinholeCamera.from_config(paper.cameras)
    theta0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    radius = max(link.radius for link in paper.chaser.arm.links)
    pts_base = arm_samples(arm, theta0)
    pts_r1 = pts_base - arm.T_base_from_r1[:3, 3]
    for mount in (paper.cameras.base_left, paper.cameras.base_right):
        T_cam_from_r1 = invert_transform(T_parent_from_camera(mount))
        pts_cam = (T_cam_from_r1[:3, :3] @ pts_r1.T).T + T_cam_from_r1[:3, 3]
        assert not cam.in_view(pts_cam, margin_m=radius).any()
    # Stowed over the base, not through it.
    assert not inside_base(pts_base, paper.chaser.base.size, 0.0).any()


def test_frustum_check_sees_a_point_ahead(paper):
    cam = PinholeCamera.from_config(paper.cameras)
    assert cam.in_view([[0.0, 0.0, 3.0], [0.9, 0.0, 3.0]]).tolist() == [True, True]
    assert cam.in_view([[1.2, 0.0, 3.0], [0.0, 0.0, -1.0]]).tolist() == [False, False]


def test_capture_frame_reachable_from_desired_rendezvous_pose(paper):
    arm = ArmGeometry.from_config(paper.chaser)
    frames = target_support_frames(paper.target)
    ap, cap = paper.approach, paper.capture
    T_r1_from_r2 = transform_from_pose(ap.desired_position, ap.desired_attitude_deg)
    T_r2_from_cap = invert_transform(frames.T_points_from_r2) @ frames.T_points_from_cap
    T_cap_from_ee = transform_from_pose(cap.ee_in_cap_position, cap.ee_in_cap_attitude_deg)
    goal = arm.T_base_from_r1 @ T_r1_from_r2 @ T_r2_from_cap @ T_cap_from_ee
    theta0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    theta, dp, dr = solve_ik(arm, goal, theta0)
    assert dp < 1e-8 and dr < 1e-8
    # The reaching arm stays clear of the base.
    radius = max(link.radius for link in paper.chaser.arm.links)
    pts = arm_samples(arm, theta)[20:]  # past the shoulder module
    assert not inside_base(pts, paper.chaser.base.size, radius).any()


def test_chain_matches_table_i_lengths(paper):
    arm = ArmGeometry.from_config(paper.chaser)
    rng = np.random.default_rng(3)
    for _ in range(20):
        pts = arm.chain_points(rng.uniform(-np.pi, np.pi, 6))
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        expected = [np.linalg.norm(paper.chaser.arm.links[0].a)]
        for i, link in enumerate(paper.chaser.arm.links):
            if i:
                expected.append(np.linalg.norm(link.a))
            expected.append(np.linalg.norm(link.b))
        # Joint i -> CM_i -> joint i+1 alternate; the first point is joint 1.
        np.testing.assert_allclose(seg, expected, atol=1e-12)


def test_batch_and_single_transforms_agree(paper):
    arm = ArmGeometry.from_config(paper.chaser)
    rng = np.random.default_rng(4)
    thetas = rng.uniform(-3, 3, (7, 6))
    batch = arm.link_transforms_batch(thetas)
    for k in range(7):
        for i, T in enumerate(arm.link_transforms(thetas[k])):
            np.testing.assert_allclose(batch[k, i], T, atol=1e-12)
    assert batch.shape == (7, 6, 4, 4)
    assert pytest.approx(1.0) == np.linalg.det(batch[0, 5, :3, :3])
