"""The bars' visible side walls: where a measured edge lies between front and back edges.

A camera looking at a bar of thickness t from the side sees, beside its front face, the
side wall facing it: a strip from the front face's edge to the back face's. When the strip
is narrower than a pixel (0.1–0.7 px at 4.6 m), the two steps of brightness — space to wall,
wall to face — blur into one, and the gradient peak lies at their brightness-weighted mean:
a fraction f = b_wall / b_face of the way from the front edge's image to the back edge's.
With Lambertian bars lit by the Sun, b = ambient + irradiance · max(0, n · s), known once the
Sun's direction in Σ_R1 is (the chaser's attitude and ephemeris give it).
``front_face_offsets`` moves each measured line back onto its front edge, so that the
corners are the front face's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from capturekit.core.camera.pinhole import project
from capturekit.core.spatial.frames import FloatArray
from capturekit.vision.refine import peak_offsets
from capturekit.vision.steps import LINE_NAMES, SEGMENTS


@dataclass(frozen=True)
class Illumination:
    """What the chaser knows of the lighting: the Sun's direction in Σ_R1, and the
    Lambertian model's ambient and Sun terms (relative units; only their ratio matters)."""

    sun_direction_r1: FloatArray
    ambient: float
    sun_irradiance: float
    # The camera's grey levels of the support: per unit of the model's brightness (its
    # exposure times the bars' albedo), the dark level beneath (the mean of the noise) and
    # where the sensor saturates. 0 grey per unit: unknown (only the brightness ratios used).
    grey_per_unit: float = 0.0
    dark_grey: float = 0.0
    full_scale_grey: float = 255.0
    # The same for the bus (its albedo's share): how bright it is behind a bar's edge.
    bus_grey_per_unit: float = 0.0
    # The chaser's own lamp (render.lamp), in Σ_R1: a point source with a cone, 1/r²; 0: off.
    lamp_irradiance: float = 0.0
    lamp_position_r1: FloatArray = field(default_factory=lambda: np.zeros(3))
    lamp_direction_r1: FloatArray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    lamp_cone: tuple[float, float] = (1.0, 0.0)  # cosines: full within, none beyond

    def brightness(self, normal: FloatArray) -> float:
        s = self.sun_direction_r1 / np.linalg.norm(self.sun_direction_r1)
        return self.ambient + self.sun_irradiance * max(0.0, float(normal @ s))

    def lamp(self, normals_r1: FloatArray, points_r1: FloatArray) -> FloatArray:
        """The lamp's term of the brightness of surfaces (…, 3) at points (…, 3), Σ_R1: as
        the renderer's (render.shaders, ``lamp_light``); zeros with the lamp off."""
        n = np.asarray(normals_r1, float)
        x = np.asarray(points_r1, float)
        shape = np.broadcast_shapes(n.shape, x.shape)[:-1]
        if self.lamp_irradiance <= 0.0:
            return np.zeros(shape)
        d = self.lamp_position_r1 - x
        r2 = np.einsum("...i,...i->...", d, d)
        ell = d / np.sqrt(r2)[..., None]
        a = self.lamp_direction_r1 / np.linalg.norm(self.lamp_direction_r1)
        full, none = self.lamp_cone
        t = np.clip((np.einsum("...i,i->...", -ell, a) - none) / (full - none), 0.0, 1.0)
        beam = t * t * (3.0 - 2.0 * t)
        facing = np.maximum(np.einsum("...i,...i->...", n, ell), 0.0)
        return np.asarray(self.lamp_irradiance * beam * facing / r2)


_ENDS = np.array([SEGMENTS[name] for name in LINE_NAMES])  # (6, 2) corner indices
_OUTER = np.array([name.endswith("outer") for name in LINE_NAMES])


def wall_fractions(
    corners_front_xyz: FloatArray,
    normal_away: FloatArray,
    camera_centre_r1: FloatArray,
    light: Illumination,
) -> FloatArray:
    """Per line (in ``LINE_NAMES`` order): 0 if its side wall is hidden from the camera, else
    the fraction f of the way from the front edge to the back edge at which the blurred edge
    is seen."""
    a, b = corners_front_xyz[_ENDS[:, 0]], corners_front_xyz[_ENDS[:, 1]]
    mid = 0.5 * (a + b)
    edge = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    w = np.cross(normal_away[None, :], edge)
    # A wall faces away from its bar: outer walls away from the frame's centre, inner walls
    # towards it.
    towards_centre = np.einsum("ij,ij->i", w, corners_front_xyz.mean(axis=0) - mid) > 0
    w[towards_centre == _OUTER] *= -1.0
    visible = np.einsum("ij,ij->i", w, camera_centre_r1[None, :] - mid) > 0
    face, wall = _face_and_walls(light, normal_away, corners_front_xyz, w, mid)
    if face <= 0:
        return np.zeros(len(LINE_NAMES))
    return np.where(visible, np.minimum(1.0, wall / face), 0.0)


def wall_fractions_batch(
    corners_front_xyz: FloatArray,
    normal_away: FloatArray,
    camera_centres_r1: FloatArray,
    light: Illumination,
) -> FloatArray:
    """``wall_fractions`` for several cameras (C, 3) at once: (C, 6)."""
    a, b = corners_front_xyz[_ENDS[:, 0]], corners_front_xyz[_ENDS[:, 1]]
    mid = 0.5 * (a + b)
    edge = b - a
    edge /= np.linalg.norm(edge, axis=1, keepdims=True)
    w = np.cross(normal_away[None, :], edge)
    towards_centre = np.einsum("ij,ij->i", w, corners_front_xyz.mean(axis=0) - mid) > 0
    w[towards_centre == _OUTER] *= -1.0
    visible = np.einsum("ij,cij->ci", w, camera_centres_r1[:, None, :] - mid[None]) > 0
    face, wall = _face_and_walls(light, normal_away, corners_front_xyz, w, mid)
    if face <= 0:
        return np.zeros((len(camera_centres_r1), len(LINE_NAMES)))
    return np.where(visible, np.minimum(1.0, wall / face)[None, :], 0.0)


def _face_and_walls(
    light: Illumination,
    normal_away: FloatArray,
    corners_front_xyz: FloatArray,
    walls: FloatArray,
    mids: FloatArray,
) -> tuple[float, FloatArray]:
    """The front face's brightness (at its centre) and each wall's (at its line's middle),
    Σ_R1: the Sun's Lambertian model plus the lamp's term (zero when it is off)."""
    s = light.sun_direction_r1 / np.linalg.norm(light.sun_direction_r1)
    face = light.ambient + light.sun_irradiance * max(0.0, float(-normal_away @ s))
    wall = light.ambient + light.sun_irradiance * np.maximum(0.0, walls @ s)
    if light.lamp_irradiance > 0.0:
        face += float(light.lamp(-normal_away, corners_front_xyz.mean(axis=0)))
        wall = wall + light.lamp(walls, mids)
    return face, wall


def front_face_offsets(
    normals: FloatArray,
    offsets: FloatArray,
    C: FloatArray,
    corners_front_xyz: FloatArray,
    normal_away: FloatArray,
    thickness_m: float,
    camera_centre_r1: FloatArray,
    light: Illumination,
) -> FloatArray:
    """The offsets c of the measured lines n · p = c (arrays in ``LINE_NAMES`` order) moved
    onto the images of the front face's edges."""
    f = wall_fractions(corners_front_xyz, normal_away, camera_centre_r1, light)
    front = project(C, corners_front_xyz)
    back = project(C, corners_front_xyz + thickness_m * normal_away[None, :])
    # Signed distances of each line's two end corners, back minus front, averaged.
    ends_front, ends_back = front[_ENDS], back[_ENDS]  # (6, 2 ends, 2)
    delta = np.einsum("ik,ijk->i", normals, ends_back - ends_front) / 2.0
    return np.asarray(offsets - f * delta)


# ---- Where the gradient peak of a wall's two steps lies, for walls of any width -------------
#
# Across an edge with a visible wall the image rises twice: by h1 = b_wall at the back edge
# (from the dark beyond) and by h2 = b_face − b_wall at the front edge, w pixels apart (h2 < 0
# where the wall is lit more than the face). ``refine`` reads the pixels (each the integral
# of the radiance over its area) bilinearly at 0.5 px steps and locates the largest rise
# (``refine.peak_offsets``, smoothed). Narrower than a pixel, the two steps blur into
# one and the peak lies at the fraction h1 / (h1 + h2) = b_wall / b_face of the way from the
# front edge to the back edge (the weighted mean of ``wall_fractions``), or beyond the back
# edge where the wall outshines the face; wider than about 3 px the steps separate and
# the peak jumps to the larger one. ``edge_shift_px`` is that chain computed once on a grid
# of w (up to ``SEPARATED_PX``) and of the steps' ratio θ = atan2(h2, h1) from −45° (a dark
# face) to 90° (no wall), averaged over the edge's sub-pixel phase. Beyond ``SEPARATED_PX``
# the two steps are two edges, and the model chooses which one refine measures
# (``model_fit``).

_TABLE_W = np.linspace(0.0, 3.0, 61)
_TABLE_THETA = np.linspace(-0.25 * np.pi, 0.5 * np.pi, 46)
SEPARATED_PX = 3.0


def wall_normals(corners_xyz: FloatArray, normal: FloatArray) -> FloatArray:
    """(6, 3) each line's side wall's outward normal (``LINE_NAMES`` order): in the plane,
    across the line, away from its bar: outer walls away from the frame's centre, inner
    walls towards it. The same for either face of the frame."""
    a, b = corners_xyz[_ENDS[:, 0]], corners_xyz[_ENDS[:, 1]]
    mid = 0.5 * (a + b)
    edge = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    w = np.cross(normal[None, :], edge)
    towards_centre = np.einsum("ij,ij->i", w, corners_xyz.mean(axis=0) - mid) > 0
    w[towards_centre == _OUTER] *= -1.0
    return np.asarray(w)


def wall_steps(
    corners_r2: FloatArray,
    walls_r2: FloatArray,
    camera_centres_r1: FloatArray,
    pose: tuple[FloatArray, FloatArray],
    away_r2: FloatArray,
    light: Illumination,
) -> FloatArray:
    """θ = atan2(h2, h1) of each line's two steps (2 cameras, 6 lines) with the support at
    ``pose`` = (R, p) of Σ_R2 in Σ_R1 (P1–P6 and the walls' outward normals ``walls_r2``
    given in Σ_R2), from the Lambertian model of ``wall_fractions`` and, where the camera's
    grey levels are known, their saturation: 90° where the wall is hidden (one step)."""
    R, p = pose
    P = corners_r2
    mid_r1 = 0.5 * (P[_ENDS[:, 0]] + P[_ENDS[:, 1]]) @ R.T + p  # (6, 3)
    walls_r1 = walls_r2 @ R.T
    to_cam = camera_centres_r1[:, None, :] - mid_r1[None]  # (2, 6, 3)
    visible = np.einsum("cij,ij->ci", to_cam, walls_r1) > 0
    s = light.sun_direction_r1 / np.linalg.norm(light.sun_direction_r1)
    s_r2 = R.T @ s
    face = light.ambient + light.sun_irradiance * max(0.0, float(-away_r2 @ s_r2))
    wall = light.ambient + light.sun_irradiance * np.maximum(0.0, walls_r2 @ s_r2)
    if light.lamp_irradiance > 0.0:
        face += float(light.lamp(R @ -away_r2, mid_r1.mean(axis=0)))
        wall = wall + light.lamp(walls_r1, mid_r1)
    if light.grey_per_unit > 0.0:
        # The steps the camera sees: the levels saturate (a bright face's step shrinks).
        top = light.full_scale_grey - light.dark_grey
        face = min(light.grey_per_unit * face, top)
        wall = np.minimum(light.grey_per_unit * wall, top)
    theta = np.arctan2(face - wall, wall)
    return np.where(visible, theta[None, :], 0.5 * np.pi)


def _simulated_shift(w: np.ndarray, theta: np.ndarray, phases: int = 16) -> np.ndarray:
    """Where refine's peak lies, px from the front edge towards the back edge (h1 = cos θ
    at the back edge, h2 = sin θ at the front edge), on the grid w × θ."""
    pix = np.arange(-16, 17, dtype=float)
    offsets = np.arange(-4.0, 4.0001, 0.5)
    W, TH, PH = np.meshgrid(w, theta, np.arange(phases) / phases, indexing="ij")
    xb = PH[..., None] - 0.5  # the back edge, the bar towards +x
    xf = xb + W[..., None]
    h1, h2 = np.cos(TH)[..., None], np.sin(TH)[..., None]
    p = h1 * np.clip(pix + 0.5 - xb, 0.0, 1.0) + h2 * np.clip(pix + 0.5 - xf, 0.0, 1.0)
    s = xf + offsets  # the samples about the front edge
    fl = np.floor(s).astype(int)
    fr = s - fl
    idx = fl + 16
    v = (
        np.take_along_axis(p, idx, axis=-1) * (1.0 - fr)
        + np.take_along_axis(p, idx + 1, axis=-1) * fr
    )
    offset, _ = peak_offsets(v.reshape(-1, offsets.size), smooth=True, centroid=True)
    shift = -offset.reshape(v.shape[:-1]).mean(axis=-1)  # towards the back edge, px
    # No width: one step, at the edge (the sampling's own bias is the same for every edge).
    return np.asarray(np.where(w[:, None] > 0.0, shift - shift[:1], 0.0))


@lru_cache(maxsize=1)
def _fraction_table() -> np.ndarray:
    table = _simulated_shift(_TABLE_W, _TABLE_THETA)
    table.flags.writeable = False
    return table


def edge_shift_px(width_px: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Refine's peak from the front edge towards the back edge (px), bilinear in the table,
    for walls w px wide up to ``SEPARATED_PX`` (clipped there)."""
    t = _fraction_table()
    # A line projected to a point (a start far off) has no width: none (NaN) is taken as 0.
    w = np.nan_to_num(np.asarray(width_px, float), nan=0.0)
    th = np.nan_to_num(np.asarray(theta, float), nan=0.5 * np.pi)
    x = np.clip(w, 0.0, _TABLE_W[-1]) / (_TABLE_W[1] - _TABLE_W[0])
    y = (np.clip(th, _TABLE_THETA[0], _TABLE_THETA[-1]) - _TABLE_THETA[0]) / (
        _TABLE_THETA[1] - _TABLE_THETA[0]
    )
    i = np.minimum(x.astype(int), len(_TABLE_W) - 2)
    j = np.minimum(y.astype(int), len(_TABLE_THETA) - 2)
    fx, fy = x - i, y - j
    return np.asarray(
        (t[i, j] * (1 - fx) + t[i + 1, j] * fx) * (1 - fy)
        + (t[i, j + 1] * (1 - fx) + t[i + 1, j + 1] * fx) * fy
    )
