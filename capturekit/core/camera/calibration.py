"""The base stereo pair's calibration: the marker board, its poses, the calibrated record.

The emulated calibration of Section 4.2.5: a planar board of rows × cols circular markers is
shown to both base cameras at known poses in Σ_R1 (a fixture measured in the chaser frame),
the markers are found in the images and the cameras calibrated (``stages.calibrate``). What
the vision stage uses is the calibrated :class:`StereoCalibration`, whose 3×4 matrices
C_L, C_R are in the paper's normalized form (Eqs. 7–8, C[0, 0] = 1) and map Σ_R1 (= Σ_W)
points to pixels (Eq. 6).

Board frame: the plane z = 0, x to the right and y downwards as seen by a camera looking
along +z, origin at the board's top-left corner; marker (r, c) is centred at
(margin + c·spacing, margin + r·spacing, 0). This module is pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.camera.pinhole import (
    PinholeCamera,
    distort_pixels,
    normalized_projection,
    projection_matrix,
)
from capturekit.core.config.scenario import CalibrationConfig, Scenario
from capturekit.core.mission.scene import T_r1_from_camera
from capturekit.core.spatial.frames import FloatArray, invert_transform, transform

BASE_CAMERAS = ("base_left", "base_right")


@dataclass(frozen=True)
class StereoCalibration:
    """The calibrated base stereo pair; C maps homogeneous Σ_R1 points to pixels.

    With lens distortion (``dist_left``/``dist_right``: k1, k2, p1, p2, k3, OpenCV's model,
    not all zero) C maps to the pixels of the *undistorted* image (``vision.undistort``).
    """

    C_left: FloatArray  # 3×4, normalized (C[0, 0] = 1, Eqs. 7–8)
    C_right: FloatArray
    K_left: FloatArray  # 3×3
    K_right: FloatArray
    T_r1_from_left: FloatArray  # 4×4 optical frame in Σ_R1
    T_r1_from_right: FloatArray
    left_rms_px: float
    right_rms_px: float
    stereo_rms_px: float
    dist_left: FloatArray = field(default_factory=lambda: np.zeros(5))  # k1, k2, p1, p2, k3
    dist_right: FloatArray = field(default_factory=lambda: np.zeros(5))

    @classmethod
    def from_parts(
        cls,
        K_left: ArrayLike,
        K_right: ArrayLike,
        T_r1_from_left: ArrayLike,
        T_r1_from_right: ArrayLike,
        rms_px: tuple[float, float, float] = (0.0, 0.0, 0.0),
        dist_left: ArrayLike = (0.0, 0.0, 0.0, 0.0, 0.0),
        dist_right: ArrayLike = (0.0, 0.0, 0.0, 0.0, 0.0),
    ) -> StereoCalibration:
        """A record whose C_L, C_R are built from intrinsics and poses."""
        K_l, K_r = np.asarray(K_left, float), np.asarray(K_right, float)
        T_l, T_r = np.asarray(T_r1_from_left, float), np.asarray(T_r1_from_right, float)
        return cls(
            normalized_projection(projection_matrix(K_l, T_l)),
            normalized_projection(projection_matrix(K_r, T_r)),
            K_l,
            K_r,
            T_l,
            T_r,
            float(rms_px[0]),
            float(rms_px[1]),
            float(rms_px[2]),
            np.asarray(dist_left, float).reshape(5),
            np.asarray(dist_right, float).reshape(5),
        )

    @property
    def distorted(self) -> bool:
        """Whether either camera has non-zero lens distortion."""
        return bool(np.any(self.dist_left != 0.0) or np.any(self.dist_right != 0.0))

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.T_r1_from_right[:3, 3] - self.T_r1_from_left[:3, 3]))


def true_calibration(scenario: Scenario) -> StereoCalibration:
    """The exact model of the base pair (what a perfect calibration would give)."""
    camera = PinholeCamera.from_config(scenario.cameras)
    K, dist = camera.K, camera.distortion
    left, right = (T_r1_from_camera(scenario, name) for name in BASE_CAMERAS)
    return StereoCalibration.from_parts(K, K, left, right, dist_left=dist, dist_right=dist)


def board_size_m(cal: CalibrationConfig) -> tuple[float, float]:
    """(width, height) of the board."""
    return (
        2 * cal.margin + (cal.cols - 1) * cal.spacing,
        2 * cal.margin + (cal.rows - 1) * cal.spacing,
    )


def marker_points_board(cal: CalibrationConfig) -> FloatArray:
    """Marker centres (rows·cols, 3) in the board frame, row by row, left to right
    (the order of ``cv2.findCirclesGrid`` with pattern size (cols, rows))."""
    r, c = np.mgrid[0 : cal.rows, 0 : cal.cols]
    xy = cal.margin + cal.spacing * np.column_stack([c.ravel(), r.ravel()]).astype(float)
    return np.column_stack([xy, np.zeros(len(xy))])


def _rotation_about(axis: FloatArray, angle_rad: float) -> FloatArray:
    """Rodrigues' rotation matrix about a unit axis."""
    k = axis / np.linalg.norm(axis)
    Kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * Kx + (1.0 - np.cos(angle_rad)) * (Kx @ Kx)


def board_poses(
    scenario: Scenario,
    rng: np.random.Generator,
    *,
    min_white_level: float = 110.0,
    edge_margin_px: float = 12.0,
    max_tries: int = 20_000,
) -> list[FloatArray]:
    """``calibration.views`` board poses T_r1_from_board, drawn from ``rng``.

    Each pose has its centre at a distance in [min_distance, max_distance] along +x of Σ_R1,
    is tilted by up to ``max_tilt_deg`` about an axis in the board plane, shows every
    marker (with ``edge_margin_px`` to spare) to both base cameras under the true
    projection, and faces the Sun enough that the white board is at least
    ``min_white_level`` grey levels (the renderer's Lambertian model): the cameras cannot
    find markers on a board in shadow (the scenario's Sun direction is taken in Σ_R1 axes).
    Lateral positions are drawn uniformly across the field of view and kept where both
    cameras see the whole array, so that the markers cover the common field of view.
    """
    cal, cams = scenario.calibration, scenario.cameras
    truth = true_calibration(scenario)
    camera = PinholeCamera.from_config(cams)
    w, h = board_size_m(cal)
    centre_board = np.array([w / 2.0, h / 2.0, 0.0])
    # Marker outlines: centre ± radius along the board axes, so that whole discs are seen.
    centres = marker_points_board(cal)
    rad = 0.5 * cal.diameter
    ring = np.array([[rad, 0, 0], [-rad, 0, 0], [0, rad, 0], [0, -rad, 0]])
    outline = (centres[:, None, :] + ring[None]).reshape(-1, 3)
    outline_h = np.column_stack([outline, np.ones(len(outline))])
    # The untilted board faces the rig: its axes are those of the cameras' optical frames.
    R_facing = truth.T_r1_from_left[:3, :3]
    sun = np.asarray(scenario.render.sun_direction, float)
    sun /= np.linalg.norm(sun)
    alb, rc = scenario.render.albedo, scenario.render
    half_fov = np.arctan(0.5 * camera.width_px / camera.focal_px)
    half_fov_v = np.arctan(0.5 * camera.height_px / camera.focal_px)
    poses: list[FloatArray] = []
    dark = hidden = 0
    for _ in range(max_tries):
        dist = rng.uniform(cal.min_distance, cal.max_distance)
        phi = rng.uniform(0.0, np.pi)
        # Uniform in solid angle up to max_tilt (more strongly tilted views than uniform in
        # angle: the tilt is what determines the focal length).
        cos_max = np.cos(np.radians(cal.max_tilt_deg))
        tilt = np.arccos(rng.uniform(cos_max, 1.0))
        R = R_facing @ _rotation_about(np.array([np.cos(phi), np.sin(phi), 0.0]), tilt)
        # The board's visible side faces −z_board, towards the rig.
        normal = -R[:, 2]
        white = (
            255.0
            * rc.exposure
            * alb.board_white
            * (rc.ambient + rc.sun_irradiance * max(float(normal @ sun), 0.0))
        )
        if white < min_white_level:
            dark += 1
            continue
        # Lateral offset (y, z of Σ_R1) within the union of the two frusta at this distance.
        y = rng.uniform(-1.0, 1.0) * dist * np.tan(half_fov)
        z = rng.uniform(-1.0, 1.0) * dist * np.tan(half_fov_v)
        centre_r1 = np.array([dist, y, z])
        T = transform(R, centre_r1 - R @ centre_board)
        if all(
            _fully_visible(C, T, outline_h, camera, edge_margin_px)
            for C in (truth.C_left, truth.C_right)
        ):
            poses.append(T)
            if len(poses) == cal.views:
                return poses
        else:
            hidden += 1
    raise ValueError(
        f"calibration: found only {len(poses)} of {cal.views} board poses in {max_tries} tries"
        f" ({hidden} not wholly seen by both cameras: check min_distance, max_distance;"
        f" {dark} too dark in the sunlight: check max_tilt_deg, render.*)"
    )


def _fully_visible(
    C: FloatArray,
    T_r1_from_board: FloatArray,
    outline_h: FloatArray,
    camera: PinholeCamera,
    edge_margin_px: float,
) -> bool:
    p = (C @ T_r1_from_board) @ outline_h.T
    if np.any(p[2] <= 0.0):
        return False
    u, v = p[0] / p[2], p[1] / p[2]
    if camera.distorted:  # where the lens puts them
        u, v = distort_pixels(camera.K, camera.distortion, np.column_stack([u, v])).T
    m = edge_margin_px
    return bool(
        u.min() >= m
        and v.min() >= m
        and u.max() <= camera.width_px - 1 - m
        and v.max() <= camera.height_px - 1 - m
    )


def circle_centre_shift_px(
    K: ArrayLike, T_cam_from_board: ArrayLike, centres_board: ArrayLike, radius_m: float
) -> FloatArray:
    """Image of each circle's centre minus the centre of its image ellipse, (n, 2) px.

    Under perspective a circle's image is an ellipse whose centre is not the image of the
    circle's centre (Heikkilä 2000); detectors measure the ellipse centre. Adding this
    shift to a measured centre gives the projection of the marker's centre.
    """
    M = np.asarray(K, float) @ np.asarray(T_cam_from_board, float)[:3, :]
    H = M[:, [0, 1, 3]]  # board plane z = 0 → image
    H_inv = np.linalg.inv(H)
    c = np.atleast_2d(np.asarray(centres_board, float))
    out = np.empty((len(c), 2))
    for i, (x0, y0) in enumerate(c[:, :2]):
        Q = np.array(
            [[1.0, 0.0, -x0], [0.0, 1.0, -y0], [-x0, -y0, x0 * x0 + y0 * y0 - radius_m**2]]
        )
        Qi = H_inv.T @ Q @ H_inv  # the image conic
        ellipse_centre = -np.linalg.solve(Qi[:2, :2], Qi[:2, 2])
        p = H @ np.array([x0, y0, 1.0])
        out[i] = p[:2] / p[2] - ellipse_centre
    return out


def reprojection_difference_px(C_a: ArrayLike, C_b: ArrayLike, points_xyz: ArrayLike) -> FloatArray:
    """Pixel distance (n,) between the images of points under two projection matrices."""
    P = np.atleast_2d(np.asarray(points_xyz, float))
    Ph = np.column_stack([P, np.ones(len(P))])
    a = Ph @ np.asarray(C_a, float).T
    b = Ph @ np.asarray(C_b, float).T
    return np.asarray(np.linalg.norm(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:], axis=1))


def T_camera_from_board(T_r1_from_cam: ArrayLike, T_r1_from_board: ArrayLike) -> FloatArray:
    """Board pose in a camera's optical frame."""
    return invert_transform(T_r1_from_cam) @ np.asarray(T_r1_from_board, float)


def canonical_grid_order(centres_px: ArrayLike, rows: int, cols: int) -> FloatArray:
    """Reorder a detected grid (rows·cols, 2) so that it runs row by row from the top-left
    marker, columns towards +u and rows towards +v.

    ``cv2.findCirclesGrid`` may return a symmetric grid rotated or transposed in index space;
    the board is shown upright (tilted about in-plane axes only), so the orientation whose
    column step points right and row step points down is the board's.
    """
    g = np.asarray(centres_px, float).reshape(rows, cols, 2)
    candidates = [g, g[::-1, ::-1]]
    if rows == cols:
        candidates += [np.rot90(g, k) for k in (1, 3)]
        candidates += [c.transpose(1, 0, 2) for c in list(candidates)]
    else:
        candidates += [g[::-1], g[:, ::-1]]

    def score(c: FloatArray) -> float:
        return float(np.mean(np.diff(c[..., 0], axis=1)) + np.mean(np.diff(c[..., 1], axis=0)))

    best = max(candidates, key=score)
    return np.ascontiguousarray(best).reshape(-1, 2)


def conic_centre(xy: FloatArray) -> FloatArray:
    """Centre of the least-squares conic through points (n, 2) (algebraic fit, normalized
    coordinates for conditioning)."""
    m = xy.mean(axis=0)
    s = float(xy.std()) or 1.0
    x, y = ((xy - m) / s).T
    D = np.column_stack([x * x, x * y, y * y, x, y, np.ones_like(x)])
    a, b, c, d, e, _ = np.linalg.svd(D, full_matrices=False)[2][-1]
    centre = np.linalg.solve(np.array([[2.0 * a, b], [b, 2.0 * c]]), [-d, -e])
    return np.asarray(m + s * centre)


def refine_marker_centres(
    image: ArrayLike,
    centres_px: ArrayLike,
    rows: int,
    cols: int,
    radius_over_spacing: float,
    *,
    rays: int = 64,
    iterations: int = 2,
    blur_px: float = 0.5,
    min_edge_fraction: float = 0.75,
    min_contrast: float = 10.0,
) -> FloatArray:
    """Sub-pixel centres (rows·cols, 2) of dark elliptical markers; NaN where not found.

    The blob centres of ``cv2.findCirclesGrid`` come from thresholded images and are noisy
    to ~0.1 px; here each marker's edge is located along ``rays`` rays as the crossing of
    the level halfway between the marker's and the board's grey, and an ellipse (a conic)
    is fitted to the edge points: the image of a circle is an ellipse, and the mid-level
    contour of a blurred, centrally symmetric shape is centred on it. The ray lengths come
    from the local grid steps, so tilted, foreshortened markers are sampled alike. A marker
    is not found where fewer than ``min_edge_fraction`` of the rays cross an edge or the
    board is less than ``min_contrast`` grey levels brighter than the marker.
    """
    from scipy import ndimage  # imported here: reading a calibration does not need it

    # A slight blur, then cubic splines: interpolating a sharp antialiased edge linearly
    # between pixel centres shifts its crossing with the sub-pixel phase.
    coeffs = ndimage.spline_filter(ndimage.gaussian_filter(np.asarray(image, float), blur_px))
    g = np.asarray(centres_px, float).reshape(rows, cols, 2)
    # Local image of the board's unit vectors × radius: the marker outline's affine shape.
    step_c = np.gradient(g, axis=1).reshape(-1, 2)
    step_r = np.gradient(g, axis=0).reshape(-1, 2)
    ang = np.linspace(0.0, 2.0 * np.pi, rays, endpoint=False)
    unit = np.vstack([np.cos(ang), np.sin(ang)])  # (2, rays)
    dirs = radius_over_spacing * (
        step_c[:, None, :] * unit[0][None, :, None] + step_r[:, None, :] * unit[1][None, :, None]
    )  # (n, rays, 2): centre → expected edge
    # Out to 1.9 radii: the gap to the next marker is one diameter along the grid.
    lam = np.arange(0.0, 1.9001, 0.05)
    inner, outer = lam < 0.5, lam > 1.4
    centres = g.reshape(-1, 2).copy()
    ok = np.ones(len(centres), bool)
    for _ in range(iterations):
        P = centres[:, None, None, :] + lam[None, None, :, None] * dirs[:, :, None, :]
        prof = ndimage.map_coordinates(
            coeffs,
            [P[..., 1].ravel(), P[..., 0].ravel()],
            order=3,
            mode="nearest",
            prefilter=False,
        ).reshape(P.shape[:3])  # (n, rays, L)
        fg = np.median(prof[:, :, inner].reshape(len(centres), -1), axis=1)
        bg = np.median(prof[:, :, outer].reshape(len(centres), -1), axis=1)
        mid = 0.5 * (fg + bg)[:, None, None]
        up = (prof[..., :-1] < mid) & (prof[..., 1:] >= mid)  # dark → bright, outwards
        dist = np.where(up, np.abs(lam[:-1] - 1.0), np.inf)
        k = np.argmin(dist, axis=2)  # the crossing nearest the expected edge
        found = np.isfinite(np.take_along_axis(dist, k[..., None], axis=2)[..., 0])
        p0 = np.take_along_axis(prof, k[..., None], axis=2)[..., 0]
        p1 = np.take_along_axis(prof, (k + 1)[..., None], axis=2)[..., 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = lam[k] + (mid[..., 0] - p0) / (p1 - p0) * (lam[1] - lam[0])
        for i in range(len(centres)):
            sel = found[i]
            if sel.mean() < min_edge_fraction or bg[i] - fg[i] < min_contrast:
                ok[i] = False
                continue
            centres[i] = conic_centre(centres[i] + t[i, sel, None] * dirs[i, sel])
    centres[~ok] = np.nan
    return centres
