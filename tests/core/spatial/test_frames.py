import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from capturekit.core.spatial.frames import (
    cross3,
    euler_zyx_deg,
    invert_transform,
    pose_of_transform,
    quat_wxyz_from_rotation,
    rotation_from_euler_zyx_deg,
    rotation_from_quat_wxyz,
    skew,
    transform,
    transform_from_pose,
)

angles = st.tuples(st.floats(-179.0, 179.0), st.floats(-89.0, 89.0), st.floats(-179.0, 179.0))
vec = st.tuples(*[st.floats(-100.0, 100.0)] * 3)


@given(angles)
def test_euler_zyx_round_trip(psi):
    np.testing.assert_allclose(euler_zyx_deg(rotation_from_euler_zyx_deg(psi)), psi, atol=1e-8)


@given(angles)
def test_euler_zyx_is_intrinsic_z_then_y_then_x(psi):
    a, b, c = np.radians(psi)

    def rz(t):
        return np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])

    def ry(t):
        return np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])

    def rx(t):
        return np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])

    np.testing.assert_allclose(
        rotation_from_euler_zyx_deg(psi).as_matrix(), rz(a) @ ry(b) @ rx(c), atol=1e-12
    )


@given(angles)
def test_quaternion_is_scalar_first_and_canonical(psi):
    rot = rotation_from_euler_zyx_deg(psi)
    q = quat_wxyz_from_rotation(rot)
    assert q[0] >= 0.0
    np.testing.assert_allclose(np.linalg.norm(q), 1.0)
    np.testing.assert_allclose(rotation_from_quat_wxyz(q).as_matrix(), rot.as_matrix(), atol=1e-12)
    xyzw = rot.as_quat(canonical=True)
    np.testing.assert_allclose(q, [xyzw[3], *xyzw[:3]])


@given(angles, vec)
def test_transform_inverse_and_pose(psi, p):
    T = transform_from_pose(p, psi)
    np.testing.assert_allclose(T @ invert_transform(T), np.eye(4), atol=1e-9)
    pos, ang = pose_of_transform(T)
    np.testing.assert_allclose(pos, p)
    np.testing.assert_allclose(ang, psi, atol=1e-8)


@settings(max_examples=50)
@given(vec, vec)
def test_cross3_and_skew_match_numpy(a, b):
    a, b = np.array(a), np.array(b)
    np.testing.assert_allclose(cross3(a, b), np.cross(a, b), atol=1e-9)
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), atol=1e-9)


def test_stacked_inverse():
    rng = np.random.default_rng(1)
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3] = Rotation.random(5, random_state=rng).as_matrix()
    T[:, :3, 3] = rng.normal(size=(5, 3))
    np.testing.assert_allclose(T @ invert_transform(T), np.tile(np.eye(4), (5, 1, 1)), atol=1e-12)


def test_transform_from_columns_reads_back_a_pose_written_as_columns():
    from capturekit.core.mission.truth import transform_from_columns

    rng = np.random.default_rng(4)
    for _ in range(50):
        R = Rotation.random(random_state=rng)
        p = rng.normal(size=3)
        q = quat_wxyz_from_rotation(R)
        cols = {f"x_quat_{c}": np.array([0.0, v]) for c, v in zip("wxyz", q, strict=True)}
        cols |= {f"x_position_{c}": np.array([0.0, v]) for c, v in zip("xyz", p, strict=True)}
        np.testing.assert_allclose(
            transform_from_columns(cols, "x", 1), transform(R.as_matrix(), p), atol=1e-12
        )


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 5))
def test_quaternion_reorder_round_trips_and_matches_scipy(seed, n):
    from capturekit.core.spatial.frames import quat_wxyz_from_xyzw, quat_xyzw_from_wxyz

    rot = Rotation.random(n, random_state=seed)
    xyzw = rot.as_quat()
    wxyz = quat_wxyz_from_xyzw(xyzw)
    np.testing.assert_array_equal(wxyz[:, 0], xyzw[:, 3])
    np.testing.assert_array_equal(quat_xyzw_from_wxyz(wxyz), xyzw)
    np.testing.assert_array_equal(quat_wxyz_from_xyzw(quat_xyzw_from_wxyz(wxyz)), wxyz)
    np.testing.assert_array_equal(rot.as_quat(scalar_first=True), wxyz)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 2))
def test_quaternion_rotation_angle_agrees_with_the_matrix_one(seed):
    from capturekit.core.spatial.frames import (
        quat_wxyz_from_rotation,
        rotation_angle_deg,
        rotation_angle_deg_from_quats,
    )

    rot, ref = Rotation.random(6, random_state=seed), Rotation.random(random_state=seed + 1)
    by_quat = rotation_angle_deg_from_quats(
        quat_wxyz_from_rotation(rot), quat_wxyz_from_rotation(ref)
    )
    by_matrix = rotation_angle_deg(ref.as_matrix(), rot.as_matrix())
    np.testing.assert_allclose(by_quat, by_matrix, atol=1e-5)
