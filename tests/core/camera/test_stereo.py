import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from capturekit.core.camera.pinhole import (
    PinholeCamera,
    T_parent_from_camera,
    normalized_projection,
    project,
    projection_matrix,
)
from capturekit.core.camera.stereo import triangulate


@settings(max_examples=30)
@given(st.floats(1.0, 10.0), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5))
def test_triangulation_inverts_projection(paper, x, y, z):
    K = PinholeCamera.from_config(paper.cameras).K
    CL = normalized_projection(projection_matrix(K, T_parent_from_camera(paper.cameras.base_left)))
    CR = projection_matrix(K, T_parent_from_camera(paper.cameras.base_right))
    P = np.array([[x, y * x, z * x], [x + 0.3, -y, z]])
    np.testing.assert_allclose(triangulate(CL, CR, project(CL, P), project(CR, P)), P, atol=1e-9)


def test_one_pixel_of_disparity_is_the_expected_depth(paper):
    K = PinholeCamera.from_config(paper.cameras).K
    CL = projection_matrix(K, T_parent_from_camera(paper.cameras.base_left))
    CR = projection_matrix(K, T_parent_from_camera(paper.cameras.base_right))
    P = np.array([[4.6, 0.0, 0.0]])
    uvL, uvR = project(CL, P), project(CR, P)
    half_px = np.array([0.5, 0.0])
    moved = triangulate(CL, CR, uvL + half_px, uvR - half_px)
    # NOTES: one pixel of disparity at 4.6 m is 4.6² / (788 · 0.36) ≈ 0.075 m of depth.
    assert 0.07 < 4.6 - moved[0, 0] < 0.08
