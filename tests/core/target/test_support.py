import numpy as np
import pytest
import tomllib
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from capturekit.core.spatial.frames import (
    invert_transform,
    pose_of_transform,
    transform,
    transform_from_pose,
)
from capturekit.core.spatial.geometry import (
    support_centre_triangle,
    target_corner_points,
    target_support_frames,
)
from capturekit.core.target.support import frames_from_corner_points, support_corner_points
from capturekit.errors import DegenerateGeometryError
from tests.conftest import REPO

_PUBLISHED_FILE = REPO / "data" / "paper2010-published.toml"
_PUBLISHED = tomllib.loads(_PUBLISHED_FILE.read_text())["initial_truth"]
EQ32 = (_PUBLISHED["r1_r2_position"], _PUBLISHED["r1_r2_attitude_deg"])
EQ33 = (_PUBLISHED["r1_cap_position"], _PUBLISHED["r1_cap_attitude_deg"])


def initial_T_r1_from_target(sc):
    """Σ_R1 → target body at t = 0 from Eqs. 12–14 and Eq. 44, independent of DART."""
    T_o2_from_base = transform_from_pose(sc.chaser.initial.position, sc.chaser.initial.attitude_deg)
    T_o2_from_target = transform_from_pose(
        sc.target.initial.position, sc.target.initial.attitude_deg
    )
    T_base_from_r1 = transform(np.eye(3), sc.chaser.base.r1_offset)
    return invert_transform(T_o2_from_base @ T_base_from_r1) @ T_o2_from_target


def test_eq32_eq33_from_true_corner_points(paper):
    T = initial_T_r1_from_target(paper)
    P_r1 = (T[:3, :3] @ target_corner_points(paper.target).T).T + T[:3, 3]
    frames = frames_from_corner_points(P_r1)
    p, psi = pose_of_transform(frames.T_points_from_r2)
    np.testing.assert_allclose(p, EQ32[0], atol=1e-4)
    np.testing.assert_allclose(psi, EQ32[1], atol=1e-3)
    p, psi = pose_of_transform(frames.T_points_from_cap)
    np.testing.assert_allclose(p, EQ33[0], atol=2e-4)
    np.testing.assert_allclose(psi, EQ33[1], atol=0.02)


def test_r2_parallel_to_body_frame(paper):
    frames = target_support_frames(paper.target)
    np.testing.assert_allclose(frames.T_points_from_r2[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(frames.T_points_from_r2[:3, 3], [0, 0.75, 0], atol=1e-12)
    np.testing.assert_allclose(frames.T_points_from_cap[:3, 3], [0, 0.75, 0.225], atol=1e-12)


@given(st.floats(0.005, 0.15))
def test_corner_pairs_are_symmetric_about_centre_line(width):
    Q = np.array([[0, 1.0, -0.45], [0, 1.0, 0.45], [0, 0.5, 0]])
    P = support_corner_points(Q, width)
    np.testing.assert_allclose(0.5 * (P[0::2] + P[1::2]), Q, atol=1e-12)
    # Each outer edge lies width/2 from its centre line, parallel to it.
    for (i, j), (a, b) in (((0, 2), (0, 1)), ((0, 4), (0, 2)), ((2, 4), (1, 2))):
        edge = (Q[b] - Q[a]) / np.linalg.norm(Q[b] - Q[a])
        for corner in (P[i], P[j]):
            d = corner - Q[a]
            assert np.linalg.norm(d - d.dot(edge) * edge) == pytest.approx(width / 2, rel=1e-9)


@settings(max_examples=50)
@given(
    st.tuples(*[st.floats(-180, 180)] * 3).filter(lambda a: abs(a[1]) < 89),
    st.tuples(*[st.floats(-10, 10)] * 3),
)
def test_frames_are_equivariant_under_rigid_motion(psi, p):
    """Eqs. 18–31 commute with rigid transforms: truth may be built once in the body frame."""
    P = target_corner_points_default()
    T = transform_from_pose(p, psi)
    moved = (T[:3, :3] @ P.T).T + T[:3, 3]
    a, b = frames_from_corner_points(P), frames_from_corner_points(moved)
    np.testing.assert_allclose(T @ a.T_points_from_r2, b.T_points_from_r2, atol=1e-9)
    np.testing.assert_allclose(T @ a.T_points_from_cap, b.T_points_from_cap, atol=1e-9)


def target_corner_points_default():
    Q = np.array([[0, 1.0, -0.45], [0, 1.0, 0.45], [0, 0.5, 0]])
    return support_corner_points(Q, 0.04)


def test_frames_are_rotations(paper):
    frames = target_support_frames(paper.target)
    for T in (frames.T_points_from_r2, frames.T_points_from_cap):
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    assert Rotation.from_matrix(frames.T_points_from_cap[:3, :3]).magnitude() > 0


def test_degenerate_points_raise():
    P = np.zeros((6, 3))
    with pytest.raises(DegenerateGeometryError):
        frames_from_corner_points(P)
    with pytest.raises(DegenerateGeometryError):
        frames_from_corner_points(np.zeros((5, 3)))


def test_centre_triangle_order(paper):
    Q = support_centre_triangle(paper.target)
    np.testing.assert_allclose(Q[2], paper.target.support.apex)
