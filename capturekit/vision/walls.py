"""The bars' visible side walls: where a measured edge lies between front and back edges.

A camera looking at a bar of thickness t from the side sees, beside its front face, the
side wall facing it: a strip from the front face's edge to the back face's. When the strip
is narrower than a pixel (0.1–0.7 px at 4.6 m), the two steps of brightness — space to wall,
wall to face — blur into one, and the gradient peak lies at their brightness-weighted mean:
a fraction f = b_wall / b_face of the way from the front edge's image to the back edge's.
With Lambertian bars lit by the Sun, b = ambient + irradiance · max(0, n · s), known once the
Sun's direction in Σ_R1 is (the chaser's attitude and ephemeris give it). ``front_face_lines``
moves each measured line back onto its front edge, so that the corners are the front face's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capturekit.core.camera import project
from capturekit.core.frames import FloatArray
from capturekit.vision.steps import LINE_NAMES, SEGMENTS, Line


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


def wall_fractions(
    corners_front_xyz: FloatArray,
    normal_away: FloatArray,
    camera_centre_r1: FloatArray,
    light: Illumination,
) -> dict[str, float]:
    """Per line: 0 if its side wall is hidden from the camera, else the fraction f of the way
    from the front edge to the back edge at which the blurred edge is seen."""
    cen = corners_front_xyz.mean(axis=0)
    face = light.brightness(-normal_away)
    out = {}
    for name in LINE_NAMES:
        i, j = SEGMENTS[name]
        a, b = corners_front_xyz[i], corners_front_xyz[j]
        mid = 0.5 * (a + b)
        w = np.cross(normal_away, (b - a) / np.linalg.norm(b - a))
        # A wall faces away from the bar: outer walls away from the frame's centre, inner
        # walls towards it.
        towards_centre = float(w @ (cen - mid)) > 0
        if name.endswith("outer") == towards_centre:
            w = -w
        if float(w @ (camera_centre_r1 - mid)) <= 0 or face <= 0:
            out[name] = 0.0
            continue
        out[name] = min(1.0, light.brightness(w) / face)
    return out


def front_face_lines(
    lines: dict[str, Line],
    C: FloatArray,
    corners_front_xyz: FloatArray,
    normal_away: FloatArray,
    thickness_m: float,
    camera_centre_r1: FloatArray,
    light: Illumination,
) -> dict[str, Line]:
    """The measured lines moved onto the images of the front face's edges."""
    fractions = wall_fractions(corners_front_xyz, normal_away, camera_centre_r1, light)
    out = {}
    for name, line in lines.items():
        f = fractions[name]
        if f == 0.0:
            out[name] = line
            continue
        i, j = SEGMENTS[name]
        front = corners_front_xyz[[i, j]]
        back = front + thickness_m * normal_away[None, :]
        delta = float(
            np.mean(
                line.signed_distance(project(C, back)) - line.signed_distance(project(C, front))
            )
        )
        out[name] = Line(line.n, line.c - f * delta)
    return out
