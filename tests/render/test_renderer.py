"""The renderer draws the scene where the camera model says it is."""

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from capturekit.core.camera.noise import add_noise, frame_rng, noisy_float
from capturekit.core.camera.pinhole import PinholeCamera, project, projection_matrix
from capturekit.core.mission.scene import initial_state
from capturekit.core.spatial.geometry import target_corner_points
from capturekit.io.scenario_file import load_scenario

moderngl = pytest.importorskip("moderngl")

from capturekit.render.renderer import Renderer  # noqa: E402

# Centre-line pairs of P1..P6 (0-based) that bound each of the six image lines.
LINES = {
    "right_outer": (0, 2),
    "right_inner": (1, 3),
    "upper_outer": (0, 4),
    "upper_inner": (1, 5),
    "lower_outer": (2, 4),
    "lower_inner": (3, 5),
}
CORNERS = [
    ("right_outer", "upper_outer"),
    ("right_inner", "upper_inner"),
    ("right_outer", "lower_outer"),
    ("right_inner", "lower_inner"),
    ("upper_outer", "lower_outer"),
    ("upper_inner", "lower_inner"),
]


@pytest.fixture(scope="module")
def thin():
    # 1 mm bars: the side walls vanish, so every edge in the image is the projection of an
    # edge of the centre-plane frame, to 0.01 px.
    return load_scenario(None, ["target.support.bar_thickness=0.001", "render.stars=0"])


@pytest.fixture(scope="module")
def renderer(thin):
    r = Renderer(thin)
    yield r
    r.release()


def edge_points(img, a, b, visible):
    """Sub-pixel edge points along the segment a→b: the gradient peak across it."""
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([-d[1], d[0]])
    pts = []
    for s in np.linspace(0.15, 0.85, 60):
        p = a + s * (b - a)
        if not visible(s):
            continue
        offs = np.arange(-4.0, 4.01, 0.25)
        samples = p[None, :] + offs[:, None] * n[None, :]
        prof = map_coordinates(img, [samples[:, 1], samples[:, 0]], order=3)
        g = np.abs(np.gradient(prof))
        k = int(np.argmax(g))
        if 0 < k < len(g) - 1:
            denom = g[k - 1] - 2 * g[k] + g[k + 1]
            shift = 0.5 * (g[k - 1] - g[k + 1]) / denom if denom != 0 else 0.0
            pts.append(p + (offs[k] + shift * 0.25) * n)
    return np.asarray(pts)


def fit_line(pts):
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c)
    d = vt[0]
    return c, np.array([-d[1], d[0]])  # point, unit normal


def intersect(l1, l2):
    (c1, n1), (c2, n2) = l1, l2
    A = np.vstack([n1, n2])
    return np.linalg.solve(A, [n1 @ c1, n2 @ c2])


@pytest.mark.parametrize("camera", ["base_left", "base_right"])
def test_corners_in_the_image_match_the_projection(thin, renderer, camera):
    state = initial_state(thin)
    img = renderer.render_state(state, camera).astype(np.float64)
    K = PinholeCamera.from_config(thin.cameras).K
    C = projection_matrix(K, state.cameras[camera])
    T_t = state.bodies["target"]
    P_body = target_corner_points(thin.target)
    P_o2 = P_body @ T_t[:3, :3].T + T_t[:3, 3]
    uv_true = project(C, P_o2)
    lines = {}
    for name, (i, j) in LINES.items():
        a, b = uv_true[i], uv_true[j]
        # The cube hides the support near its apex (y < 0.5 in the body frame).
        y_a, y_b = P_body[i, 1], P_body[j, 1]

        def visible(s, y_a=y_a, y_b=y_b):
            return (1 - s) * y_a + s * y_b > 0.56

        pts = edge_points(img, a, b, visible)
        assert len(pts) > 15, name
        lines[name] = fit_line(pts)
    measured = np.array([intersect(lines[a], lines[b]) for a, b in CORNERS])
    err = np.linalg.norm(measured - uv_true, axis=1)
    assert err.max() < 0.5, err


def test_flat_field_noise_statistics(thin):
    flat = np.full((512, 512), 0.0, np.float32)
    rng = frame_rng(thin.seed, 0, 0)
    noisy = noisy_float(flat, thin.noise, rng)
    assert abs(noisy.mean() - 20.0) < 0.5
    assert abs(noisy.std() - 20.0) < 0.5
    img = add_noise(flat, thin.noise, frame_rng(thin.seed, 0, 0))
    assert img.dtype == np.uint8 and img.min() == 0  # clipped at 0
    again = add_noise(flat, thin.noise, frame_rng(thin.seed, 0, 0))
    np.testing.assert_array_equal(img, again)
    other = add_noise(flat, thin.noise, frame_rng(thin.seed, 1, 0))
    assert (img != other).mean() > 0.5


def test_rendered_scene_content(thin, renderer):
    img = renderer.render_state(initial_state(thin), "base_left")
    assert img.shape == (512, 512) and img.dtype == np.float32
    assert img.max() > 100  # the lit support
    assert (img == 0).mean() > 0.3  # black space


def test_optional_earth_at_nadir_with_its_angular_size():
    from capturekit.core.spatial.frames import transform

    sc = load_scenario(None, ["render.earth=true", "render.stars=0"])
    r = Renderer(sc)
    K = PinholeCamera.from_config(sc.cameras).K
    # A camera at the origin of Σ_O2 looking at nadir (+z): optical z = +z, x = +x, y = +y.
    img = r.render(transform(np.eye(3), [0.0, 0.0, 0.0]), [])
    r.release()
    lit = img > 1.0
    assert lit.mean() > 0.1
    # GEO: the Earth's disc has a radius of asin(R / (R + h)) = 8.7°, about 121 px.
    radius_px = np.sqrt(lit.sum() / np.pi)
    expected = K[0, 0] * np.tan(np.arcsin(6378.137 / (6378.137 + 35786.0)))
    assert abs(radius_px - expected) / expected < 0.08  # the unlit part of the disc is dark
