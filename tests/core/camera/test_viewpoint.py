"""The external camera of the report's snapshots."""

import numpy as np
import pytest

from capturekit.core.camera.pinhole import PinholeCamera, project, projection_matrix
from capturekit.core.camera.viewpoint import external_viewpoint, look_at


def test_look_at_is_a_right_handed_optical_frame():
    rng = np.random.default_rng(3)
    for _ in range(50):
        eye, target = rng.normal(size=3) * 5, rng.normal(size=3)
        T = look_at(eye, target)
        R = T[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(
            1.0
        )
        assert np.allclose(T[:3, 3], eye)
        z = (target - eye) / np.linalg.norm(target - eye)
        assert np.allclose(R[:, 2], z)
        assert R[2, 1] >= -1e-12  # image down has no upward (−z) part
    # Looking along +x of Σ_O2 with down = +z: image right is +y, as the base cameras.
    T = look_at([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert np.allclose(T[:3, :3], [[0, 0, 1], [1, 0, 0], [0, 1, 0]])
    T = look_at([0.0, 0.0, -5.0], [0.0, 0.0, 0.0])  # straight down: still a rotation
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


@pytest.mark.parametrize("size", [(800, 600), (480, 360), (300, 600)])
def test_external_viewpoint_frames_every_point_centred(size):
    rng = np.random.default_rng(5)
    pts = rng.uniform([-6, -1, -1], [0.5, 3, 1.5], size=(200, 3))
    w, h = size
    cam = PinholeCamera(w, h, 40.0)
    T = external_viewpoint(pts, 40.0, w, h, (0.3, -0.9, 0.2), padding_m=0.5)
    uv = project(projection_matrix(cam.K, T), pts)
    assert np.all(uv >= 0) and np.all(uv[:, 0] <= w - 1) and np.all(uv[:, 1] <= h - 1)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    centre = 0.5 * (lo + hi)
    assert np.allclose(centre, [(w - 1) / 2, (h - 1) / 2], atol=0.03 * max(w, h))
    # Tight: the points fill the limiting side of the image (up to the padding).
    fill = np.max((hi - lo) / np.array([w, h]))
    assert 0.6 < fill <= 1.0
    R = T[:3, :3]
    d = np.array([0.3, -0.9, 0.2])
    assert np.allclose(R[:, 2], d / np.linalg.norm(d))


def test_external_viewpoint_rejects_bad_points():
    with pytest.raises(ValueError):
        external_viewpoint(np.array([[np.nan, 0, 0]]), 40.0, 100, 100)
