"""External viewpoints: a camera placed beside the scene, looking at it (Figs. 20–22)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.spatial.frames import FloatArray, transform

DOWN_O2 = (0.0, 0.0, 1.0)
"""+z of Σ_O2 points to the Earth's centre: "down" in a picture of the scene."""

SIDE_VIEW_DIRECTION = (0.35, -0.75, 0.55)
"""Default line of sight of the external camera in Σ_O2: from the Sun's side (−x, +y of the
target's orbital frame), above the orbital plane (−z), looking across the approach
corridor, so that the lit faces of both spacecraft are seen."""


def look_at(eye_xyz: ArrayLike, target_xyz: ArrayLike, down_xyz: ArrayLike = DOWN_O2) -> FloatArray:
    """``T_world_from_camera`` of an optical frame (x right, y down, z forward) at ``eye``
    looking at ``target``, with the image's down direction as close to ``down`` as the line
    of sight allows."""
    eye, tgt = np.asarray(eye_xyz, float), np.asarray(target_xyz, float)
    z = tgt - eye
    dist = float(np.linalg.norm(z))
    if dist == 0.0:
        raise ValueError("look_at: the eye is at the target")
    z /= dist
    down = np.asarray(down_xyz, float)
    x = np.cross(down, z)
    if float(np.linalg.norm(x)) < 1e-9:  # looking straight down or up: any right will do
        x = np.cross((1.0, 0.0, 0.0), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return transform(np.column_stack([x, y, z]), eye)


def external_viewpoint(
    points_xyz: ArrayLike,
    fov_h_deg: float,
    width_px: int,
    height_px: int,
    direction_xyz: ArrayLike = SIDE_VIEW_DIRECTION,
    padding_m: float = 0.0,
) -> FloatArray:
    """A fixed camera along the line of sight ``direction`` that sees every point (n, 3)
    of the scene, each at least ``padding_m`` inside the image's edges, with the points'
    image centred: the nearest such camera (pinhole, horizontal field of view
    ``fov_h_deg``, square pixels)."""
    p = np.atleast_2d(np.asarray(points_xyz, float))
    if p.size == 0 or not np.all(np.isfinite(p)):
        raise ValueError("external_viewpoint: expected finite points")
    centre = 0.5 * (p.min(axis=0) + p.max(axis=0))
    d = np.asarray(direction_xyz, float)
    R = look_at(centre - d, centre)[:3, :3]
    q = (p - centre) @ R  # camera axes: x right, y down, z along the line of sight
    tan_w = float(np.tan(np.radians(fov_h_deg) / 2.0))
    tans = np.array([tan_w, tan_w * height_px / width_px])
    offset = 0.5 * (q[:, :2].min(axis=0) + q[:, :2].max(axis=0))
    distance = 0.0
    for _ in range(4):  # centre the perspective image of the points, then fit it
        lateral = np.abs(q[:, :2] - offset) + padding_m
        distance = float(np.max(lateral / tans - q[:, 2:3]))
        depth = q[:, 2] + distance
        u = (q[:, :2] - offset) / depth[:, None]
        mid = 0.5 * (u.min(axis=0) + u.max(axis=0))
        offset = offset + mid * float(np.median(depth))
    lateral = np.abs(q[:, :2] - offset) + padding_m
    distance = max(float(np.max(lateral / tans - q[:, 2:3])), 1e-3)
    eye = centre + R @ np.array([offset[0], offset[1], -distance])
    return transform(R, eye)
