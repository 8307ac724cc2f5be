"""Where the target's own bus spoils a line's edge: stations it hides, and stations it is
the bright background of (``clear_stations``).

The bus is a box the chaser knows (the target's main body, ``target.body_size``); it stands
beside the support's apex and in front of it from some views. A station (a point of a line,
where ``refine`` measures the edge) is no measurement

- where the bus is between the camera and the station, or nearly (``MARGIN_BARS``: the
  edge of what hides the bar runs there), and
- where the bus is what the camera sees just beyond the bar's edge and its lit face is
  nearly as bright as the bar's (less than ``MIN_CONTRAST`` of the bar's contrast against
  the dark sky is left): the edge is faint, or turned round;
- where the bus's outline runs across the search beyond the edge (the bus behind the
  station's edge but not ``SEARCH_BARS`` further out, or the other way round): its own edge
  competes with the bar's.

Both from the pose the station's line was predicted at, with the Lambertian model of
``walls.Illumination`` for the bus's faces.
"""

from __future__ import annotations

import numpy as np

from capturekit.core.spatial.frames import FloatArray, invert_transform
from capturekit.vision.model_fit import ModelLines, SupportModel
from capturekit.vision.walls import Illumination

MARGIN_BARS = 0.5  # bar widths beyond the bus's box that count as hidden
# The search for an edge reaches 4 px out, about a bar's width at the farthest ranges.
SEARCH_BARS = 1.5
MIN_CONTRAST = 0.5  # of the bar's step against the sky left against the bus behind it


def _slabs(
    O: FloatArray, X: FloatArray, half: FloatArray
) -> tuple[FloatArray, FloatArray, np.ndarray]:
    """The ray O + t (X − O) against the box |x| ≤ half: t where it enters and leaves, and
    the axis of the face it enters by (NaN-free; no hit where t_in > t_out)."""
    d = X - O
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - O) / d
        t2 = (half - O) / d
    near = np.nan_to_num(np.minimum(t1, t2), nan=-np.inf)
    far = np.nan_to_num(np.maximum(t1, t2), nan=np.inf)
    return near.max(axis=-1), far.min(axis=-1), np.argmax(near, axis=-1)


def clear_stations(
    model: SupportModel,
    T_r1_from_r2: FloatArray,
    lines: ModelLines,
    fractions: FloatArray,
    light: Illumination | None,
) -> np.ndarray | None:
    """(2, 6, S) the stations (at ``fractions`` of each line, between its end points) the
    bus spoils (the module doc) at the pose; None where no bus is known or it spoils none.
    Without the camera's grey levels (``light.grey_per_unit``) only hidden ones."""
    if not np.any(model.bus_size_m > 0):
        return None
    a, b = lines.ends_r2[:, :, 0], lines.ends_r2[:, :, 1]  # (2, 6, 3)
    X = a[:, :, None, :] + fractions[None, None, :, None] * (b - a)[:, :, None, :]
    T = model.T_bus_from_r2
    X_bus = X @ T[:3, :3].T + T[:3, 3]
    T_bus_from_r1 = T @ invert_transform(T_r1_from_r2)
    O_bus = (model.centres_r1 @ T_bus_from_r1[:3, :3].T + T_bus_from_r1[:3, 3])[:, None, None]
    half = 0.5 * model.bus_size_m
    t_in, t_out, _ = _slabs(O_bus, X_bus, half + MARGIN_BARS * model.bar_width_m)
    spoilt = (t_in <= t_out) & (t_out > 0.0) & (t_in < 1.0)  # hidden
    out_bus = (model.walls_r2 @ T[:3, :3].T)[:, None, :]  # outwards from each bar
    # Just beyond the edge and a search's width further: is the bus behind there?
    near = X_bus + (0.5 * model.bar_width_m) * out_bus
    t_in, t_out, axis = _slabs(O_bus, near, half)
    behind = (t_in <= t_out) & (t_in >= 1.0)
    far = X_bus + (SEARCH_BARS * model.bar_width_m) * out_bus
    t_in_far, t_out_far, _ = _slabs(O_bus, far, half)
    behind_far = (t_in_far <= t_out_far) & (t_in_far >= 1.0)
    spoilt |= behind != behind_far  # the bus's outline runs through the search
    lit = light is not None and light.grey_per_unit > 0.0 and light.bus_grey_per_unit > 0.0
    if lit and behind.any():
        assert light is not None
        spoilt |= behind & _bright_bus(model, T_bus_from_r1, O_bus, near, axis, light)
    return spoilt if spoilt.any() else None


def _bright_bus(
    model: SupportModel,
    T_bus_from_r1: FloatArray,
    O_bus: FloatArray,
    beyond: FloatArray,
    axis: np.ndarray,
    light: Illumination,
) -> np.ndarray:
    """Whether the bus's face each ray enters by (``axis``) is lit so that the bar's edge
    against it keeps less than ``MIN_CONTRAST`` of its contrast against the sky."""
    ray = beyond - O_bus
    normal_bus = np.zeros(ray.shape)
    np.put_along_axis(
        normal_bus, axis[..., None], -np.sign(np.take_along_axis(ray, axis[..., None], -1)), -1
    )  # the entered face faces the camera
    s = light.sun_direction_r1 / np.linalg.norm(light.sun_direction_r1)
    s_bus = T_bus_from_r1[:3, :3] @ s
    top = light.full_scale_grey - light.dark_grey
    radiance_bus = light.ambient + light.sun_irradiance * np.maximum(0.0, normal_bus @ s_bus)
    # The bar's face, as the camera sees it (its brightest: the contrast it can have).
    R_bus_from_r2 = model.T_bus_from_r2[:3, :3]
    face_normal = -(R_bus_from_r2 @ model.normal_r2)
    face_normal *= -np.sign(float(face_normal @ ray.reshape(-1, 3).mean(axis=0)))
    radiance_face = light.ambient + light.sun_irradiance * max(0.0, float(face_normal @ s_bus))
    if light.lamp_irradiance > 0.0:
        # The lamp's terms, in Σ_R1: the bus where each ray meets it, the bar at the edge.
        T_r1_from_bus = invert_transform(T_bus_from_r1)
        R_r1, p_r1 = T_r1_from_bus[:3, :3], T_r1_from_bus[:3, 3]
        radiance_bus = radiance_bus + light.lamp(normal_bus @ R_r1.T, beyond @ R_r1.T + p_r1)
        edge_r1 = beyond.reshape(-1, 3).mean(axis=0) @ R_r1.T + p_r1
        radiance_face += float(light.lamp(R_r1 @ face_normal, edge_r1))
    bus = np.minimum(light.bus_grey_per_unit * radiance_bus, top)
    face = min(light.grey_per_unit * radiance_face, top)
    return np.asarray(face - bus < MIN_CONTRAST * face)
