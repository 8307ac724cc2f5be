"""Circles and their images: the conic of a projected circle, the ellipse fit, and the
circle's two poses from one image."""

import numpy as np
import pytest

from capturekit.core.camera.conics import (
    circle_conic,
    circle_poses,
    ellipse_axes,
    ellipse_centre,
    fit_conic,
    plane_basis,
    sampson_distance,
)
from capturekit.errors import DegenerateGeometryError

K = np.array([[788.0, 0.0, 255.5], [0.0, 788.0, 255.5], [0.0, 0.0, 1.0]])
C = K @ np.hstack([np.eye(3), np.zeros((3, 1))])


def circle_pixels(centre, normal, radius, n=64):
    u, v = plane_basis(normal)
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    X = centre + radius * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)
    p = X @ C[:, :3].T + C[:, 3]
    return p[:, :2] / p[:, 2:]


def random_circles(count, seed=3):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        c = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(1.5, 8.0)])
        tilt = np.radians(rng.uniform(0.0, 60.0))
        az = rng.uniform(0.0, 2.0 * np.pi)
        to_cam = -c / np.linalg.norm(c)
        u, v = plane_basis(to_cam)
        n = np.cos(tilt) * to_cam + np.sin(tilt) * (np.cos(az) * u + np.sin(az) * v)
        yield c, n / np.linalg.norm(n), rng.uniform(0.3, 0.7)


def test_the_conic_of_a_circle_passes_through_its_image():
    for c, n, r in random_circles(20):
        Q = circle_conic(C, c, n, r)
        assert np.abs(sampson_distance(Q, circle_pixels(c, n, r))).max() < 1e-9


def test_the_ellipse_fit_recovers_a_noisy_ellipse():
    rng = np.random.default_rng(5)
    for c, n, r in random_circles(10):
        Q = circle_conic(C, c, n, r)
        uv = circle_pixels(c, n, r, 200)
        Qf = fit_conic(uv + rng.normal(0.0, 0.1, uv.shape))
        np.testing.assert_allclose(ellipse_centre(Qf), ellipse_centre(Q), atol=0.05)
        np.testing.assert_allclose(ellipse_axes(Qf), ellipse_axes(Q), atol=0.05)
        assert np.abs(sampson_distance(Qf, uv)).max() < 0.15


def test_one_of_the_two_circle_poses_is_the_circle():
    for c, n, r in random_circles(50):
        poses = circle_poses(circle_conic(C, c, n, r), K, r)
        errs = [
            (np.linalg.norm(pc - c), np.degrees(np.arccos(min(1.0, pn @ n)))) for pc, pn in poses
        ]
        best = min(errs)
        assert best[0] < 1e-6 * np.linalg.norm(c) and best[1] < 1e-5
        for pc, pn in poses:
            assert pc[2] > 0 and pn @ pc < 0  # in front of the camera, facing it


def test_the_two_poses_merge_when_the_circle_faces_the_camera():
    c = np.array([0.0, 0.0, 3.0])
    poses = circle_poses(circle_conic(C, c, np.array([0.0, 0.0, -1.0]), 0.5), K, 0.5)
    for pc, pn in poses:
        np.testing.assert_allclose(pc, c, atol=1e-6)
        np.testing.assert_allclose(pn, [0.0, 0.0, -1.0], atol=1e-6)


def test_ellipse_axes_and_centre():
    a, b, t, cx, cy = 120.0, 60.0, 0.3, 200.0, 300.0
    phi = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    uv = np.column_stack([a * np.cos(phi), b * np.sin(phi)]) @ R.T + [cx, cy]
    Q = fit_conic(uv)
    np.testing.assert_allclose(ellipse_centre(Q), [cx, cy], atol=1e-8)
    np.testing.assert_allclose(ellipse_axes(Q), [a, b], atol=1e-8)


def test_degenerate_points_raise():
    with pytest.raises(DegenerateGeometryError, match="at least 6"):
        fit_conic(np.zeros((5, 2)))
    with pytest.raises(DegenerateGeometryError):
        fit_conic(np.column_stack([np.arange(10.0), 2.0 * np.arange(10.0)]))
    with pytest.raises(DegenerateGeometryError, match="not an ellipse"):
        circle_poses(np.diag([1.0, -1.0, -1.0]), K, 1.0)  # a hyperbola's cone
