"""The renderer draws the scene where the camera model says it is."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.ndimage import map_coordinates
from scipy.spatial.transform import Rotation

from capturekit.core.camera.noise import add_noise, frame_rng, noisy_float
from capturekit.core.camera.pinhole import PinholeCamera, project, projection_matrix
from capturekit.core.config.scenario import Antialiasing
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


@pytest.fixture(scope="module")
def msaa_renderer(thin):
    r = Renderer(replace(thin, render=replace(thin.render, antialiasing=Antialiasing.MSAA)))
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


# The support-line test (docs/rendering.md, geometry fidelity): analytic anti-aliasing, the
# default, to 0.05 px; 4× multisampling (the previous path) as before, to 0.5 px.
@pytest.mark.parametrize("camera", ["base_left", "base_right"])
@pytest.mark.parametrize("antialiasing,tolerance_px", [("analytic", 0.05), ("msaa", 0.5)])
def test_corners_in_the_image_match_the_projection(
    thin, renderer, msaa_renderer, camera, antialiasing, tolerance_px
):
    state = initial_state(thin)
    r = renderer if antialiasing == "analytic" else msaa_renderer
    assert r.config.antialiasing.value == antialiasing
    img = r.render_state(state, camera).astype(np.float64)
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
    assert err.max() < tolerance_px, err


def _pixel_coverage(quad, rows, cols):
    """Area of each pixel's unit square (centred on (cols, rows)) inside the convex polygon
    ``quad`` (counter-clockwise in (x, y)): Sutherland-Hodgman clipping, then the shoelace."""
    out = []
    for r, c in zip(rows, cols, strict=True):
        poly = [(c - 0.5, r - 0.5), (c + 0.5, r - 0.5), (c + 0.5, r + 0.5), (c - 0.5, r + 0.5)]
        for a, b in zip(quad, np.roll(quad, -1, axis=0), strict=True):
            side = [(b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) for p in poly]
            clipped = []
            for k in range(len(poly)):
                p, q, sp, sq = (
                    poly[k],
                    poly[(k + 1) % len(poly)],
                    side[k],
                    side[(k + 1) % len(poly)],
                )
                if sp >= 0:
                    clipped.append(p)
                if sp * sq < 0:
                    t = sp / (sp - sq)
                    clipped.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
            poly = clipped
            if not poly:
                break
        xy = np.asarray(poly).reshape(-1, 2)
        x, y = xy[:, 0], xy[:, 1]
        out.append(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    return np.asarray(out)


@pytest.mark.parametrize("antialiasing", ["analytic", "msaa"])
def test_edge_pixels_take_their_exact_coverage(antialiasing):
    """A uniformly lit board, tilted 17° in the image: each pixel along its edges is the
    board's grey level times the exact area of the pixel inside the board's projection
    (a box filter). Analytic to 1 % of the level; 4× multisampling, with 5 coverage levels,
    is off by more than 5 % on some pixels."""
    from capturekit.core.spatial.frames import transform
    from capturekit.render.renderer import RenderItem

    sc = load_scenario(None, ["render.stars=0", f'render.antialiasing="{antialiasing}"'])
    r = Renderer(sc)
    # Markers of 1 mm, 0.12 m inside the 0.4 m board, far from its edges.
    r.add_calibration_board(2, 2, 0.16, 0.001, 0.12)
    R = Rotation.from_euler("z", 17.0, degrees=True).as_matrix()
    T_board = transform(R, R @ np.array([-0.2, -0.2, 0.0]) + np.array([0.013, -0.021, 1.3]))
    img = r.render(np.eye(4), [RenderItem("board", T_board)]).astype(np.float64)
    r.release()
    K = PinholeCamera.from_config(sc.cameras).K
    corners = (
        np.array([[0, 0, 0], [0.4, 0, 0], [0.4, 0.4, 0], [0, 0.4, 0]]) @ T_board[:3, :3].T
    ) + T_board[:3, 3]
    quad = project(projection_matrix(K, np.eye(4)), corners)
    (ax, ay), (bx, by) = quad[1] - quad[0], quad[2] - quad[1]
    if ax * by - ay * bx < 0:
        quad = quad[::-1]
    level = float(np.median(img[img > 1.0]))
    rows, cols = np.mgrid[0:512, 0:512]
    # Pixels within 1 px of an edge and over 3 px from every corner.
    near, far_from_corners = np.zeros(img.shape, bool), np.ones(img.shape, bool)
    for a, b in zip(quad, np.roll(quad, -1, axis=0), strict=True):
        d = b - a
        t = ((cols - a[0]) * d[0] + (rows - a[1]) * d[1]) / (d @ d)
        dist = np.abs((cols - a[0]) * d[1] - (rows - a[1]) * d[0]) / np.linalg.norm(d)
        near |= (dist < 1.0) & (t > 0) & (t < 1)
        far_from_corners &= np.hypot(cols - a[0], rows - a[1]) > 3.0
    band = near & far_from_corners
    assert band.sum() > 500
    expected = level * _pixel_coverage(quad, rows[band], cols[band])
    err = np.abs(img[band] - expected) / level
    if antialiasing == "analytic":
        assert err.max() < 0.01, err.max()
    else:
        assert err.max() > 0.05, err.max()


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
