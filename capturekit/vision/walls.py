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

from dataclasses import dataclass

import numpy as np

from capturekit.core.camera.pinhole import project
from capturekit.core.spatial.frames import FloatArray
from capturekit.vision.steps import LINE_NAMES, SEGMENTS


@dataclass(frozen=True)
class Illumination:
    """What the chaser knows of the lighting: the Sun's direction in Σ_R1, and the
    Lambertian model's ambient and Sun terms (relative units; only their ratio matters)."""

    sun_direction_r1: FloatArray
    ambient: float
    sun_irradiance: float

    def brightness(self, normal: FloatArray) -> float:
        s = self.sun_direction_r1 / np.linalg.norm(self.sun_direction_r1)
        return self.ambient + self.sun_irradiance * max(0.0, float(normal @ s))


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
    s = light.sun_direction_r1 / np.linalg.norm(light.sun_direction_r1)
    face = light.ambient + light.sun_irradiance * max(0.0, float(-normal_away @ s))
    if face <= 0:
        return np.zeros(len(LINE_NAMES))
    wall = light.ambient + light.sun_irradiance * np.maximum(0.0, w @ s)
    return np.where(visible, np.minimum(1.0, wall / face), 0.0)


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
