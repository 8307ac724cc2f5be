"""Seeded viewpoints of one target feature, and the per-range scores of a feature algorithm on
them (``capturekit bench features``; the stage renders, this module holds the geometry and
the statistics, so that both are tested without OpenGL).

A viewpoint puts the feature's frame Σ_F at a range from Σ_R1 along a line of sight within
``field_fraction`` of the stereo rig's half field of view, its axis z_F turned from the line
of sight back to the cameras by up to ``tilt_deg`` (any azimuth), any roll about it; the
target follows the feature (the chaser stays at the scenario's initial pose), the Sun lights
the feature's face (within ~70° of z_F), the image noise σ is 1–2 × the scenario's. A
boom is seen broadside: z_F across the line of sight, turned towards the rig by up to
``tilt_deg``, the line of sight through it between 55 % and 90 % of its length from the
root (its free end mostly in view, the bus it stands on beside).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.camera.feature_measurement import FeatureMeasurement
from capturekit.core.camera.pinhole import PinholeCamera, project, projection_matrix
from capturekit.core.config.features import FeatureConfig
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.scene import SceneState, T_r1_from_camera, initial_state
from capturekit.core.spatial.frames import FloatArray, invert_transform, transform
from capturekit.vision.interface import FrameInfo

STEREO = ("base_left", "base_right")
WRONG_POSITION_M = 0.02
WRONG_AXIS_DEG = 2.0
BOOM_AIM_FRACTION = (0.55, 0.9)  # of a boom's length from its root, on the line of sight
# Far-range kinds: wrong beyond this share of the range (or WRONG_AXIS_DEG), not 2 cm.
WRONG_RANGE_FRACTION = {"body_contour": 0.02}


@dataclass(frozen=True)
class FeatureViewConfig:
    range_bins_m: tuple[float, ...] = (1.5, 2.0, 3.0, 4.0, 5.0, 6.0)
    per_bin: int = 20
    seed: int = 2010
    field_fraction: float = 0.4
    tilt_deg: float = 40.0
    min_sun_incidence_cos: float = 0.35
    noise_scale: tuple[float, float] = (1.0, 2.0)
    body_turn_deg: float = 20.0  # body_contour: the body turned from the expected attitude


@dataclass(frozen=True)
class FeatureViewpoint:
    index: int
    T_r1_from_feature: FloatArray
    T_o2_from_target: FloatArray
    sun_direction_o2: FloatArray
    noise_scale: float
    visible_fraction: float  # of the feature's outline points inside both images
    aim_m: float = math.nan  # a boom's: the range of its point on the line of sight

    @property
    def range_m(self) -> float:
        """Σ_F's range, or a boom's point on the line of sight's (its root is 55-90 % of
        its length away from it): the range bins'."""
        if math.isfinite(self.aim_m):
            return self.aim_m
        return float(np.linalg.norm(self.T_r1_from_feature[:3, 3]))


def _T_o2_from_r1(scenario: Scenario, scene: SceneState) -> FloatArray:
    return np.asarray(
        scene.cameras["base_left"] @ invert_transform(T_r1_from_camera(scenario, "base_left"))
    )


def outline_points(feature: FeatureConfig, count: int = 72) -> FloatArray:
    """Points (Σ_F) whose visibility stands for the feature's: a ring's or a nozzle's rim,
    a boom's axis; the origin for other kinds."""
    d = feature.dimensions
    phi = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    if feature.kind == "paf_ring":
        r, z = d.outer_radius, d.lip_height
    elif feature.kind == "nozzle":
        r, z = d.exit_radius, d.length
    elif feature.kind == "boom":
        return np.column_stack([np.zeros(count), np.zeros(count), np.linspace(0, d.length, count)])
    else:
        return np.zeros((1, 3))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), np.full(count, z)])


def visible_fraction(scenario: Scenario, T_r1_from_feature: FloatArray, pts: FloatArray) -> float:
    cam = PinholeCamera.from_config(scenario.cameras)
    P = pts @ T_r1_from_feature[:3, :3].T + T_r1_from_feature[:3, 3]
    inside = np.ones(len(P), bool)
    for name in STEREO:
        T = T_r1_from_camera(scenario, name)
        depth = (P - T[:3, 3]) @ T[:3, 2]
        uv = project(projection_matrix(cam.K, T), P)
        inside &= (depth > 0) & np.all((uv > 2) & (uv < [cam.width_px - 3, cam.height_px - 3]), 1)
    return float(inside.mean())


def sample_views(
    scenario: Scenario, feature: FeatureConfig, config: FeatureViewConfig
) -> tuple[SceneState, list[FeatureViewpoint]]:
    """The scene the viewpoints move the target in, and ``per_bin`` viewpoints per range bin
    (seeded)."""
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 17]))
    first = initial_state(scenario)
    T_o2_from_r1 = _T_o2_from_r1(scenario, first)
    T_feature_from_body = invert_transform(feature.T_body_from_feature(scenario.target.body_size))
    T_cams = [T_r1_from_camera(scenario, name) for name in STEREO]
    rig = 0.5 * (T_cams[0][:3, 3] + T_cams[1][:3, 3])
    R_rig = T_cams[0][:3, :3]
    cams = scenario.cameras
    tan_u = math.tan(math.radians(cams.fov_deg) / 2.0)
    tan_v = tan_u * cams.height_px / cams.width_px
    pts = outline_points(feature) if feature.kind != "body_contour" else _box(scenario)
    out: list[FeatureViewpoint] = []
    for lo, hi in itertools.pairwise(config.range_bins_m):
        for _ in range(config.per_bin):
            r = rng.uniform(lo, hi)
            a, b = rng.uniform(-config.field_fraction, config.field_fraction, 2)
            d = R_rig @ np.array([a * tan_u, b * tan_v, 1.0])
            d /= np.linalg.norm(d)
            p = rig + r * d
            # z_F back towards the rig, tilted by up to tilt_deg, any roll (a boom: across
            # the line of sight, tilted towards the rig by up to tilt_deg).
            tilt = math.radians(config.tilt_deg) * math.sqrt(rng.uniform())
            az, roll = rng.uniform(0.0, 2.0 * np.pi, 2)
            if feature.kind == "boom":
                tilt = 0.5 * math.pi - tilt
            R0 = Rotation.align_vectors([-d], [[0.0, 0.0, 1.0]])[0]
            turn = Rotation.from_rotvec(tilt * np.array([math.cos(az), math.sin(az), 0.0]))
            R = (R0 * turn * Rotation.from_rotvec([0.0, 0.0, roll])).as_matrix()
            aim = math.nan
            if feature.kind == "boom":  # the line of sight meets it towards its free end
                aim = float(np.linalg.norm(p))
                p = p - rng.uniform(*BOOM_AIM_FRACTION) * feature.dimensions.length * R[:, 2]
            z_o2 = T_o2_from_r1[:3, :3] @ R[:, 2]
            if feature.kind == "body_contour":  # the expected attitude, turned; lit side seen
                R = _turned(scenario, rng, config.body_turn_deg)
                z_o2 = -(T_o2_from_r1[:3, :3] @ d)
            T_r1_from_feature = transform(R, p)
            while True:
                s = rng.normal(size=3)
                s /= np.linalg.norm(s)
                if float(s @ z_o2) >= config.min_sun_incidence_cos:
                    break
            out.append(
                FeatureViewpoint(
                    len(out),
                    T_r1_from_feature,
                    T_o2_from_r1 @ T_r1_from_feature @ T_feature_from_body,
                    s,
                    float(rng.uniform(*config.noise_scale)),
                    visible_fraction(scenario, T_r1_from_feature, pts),
                    aim,
                )
            )
    return first, out


def _box(scenario: Scenario) -> FloatArray:
    from capturekit.core.target.features import contour_vertices

    return contour_vertices(scenario.target)


def _turned(scenario: Scenario, rng: np.random.Generator, turn_deg: float) -> FloatArray:
    """The expected attitude of the body in Σ_R1 turned by up to ±``turn_deg`` per axis."""
    from capturekit.vision.features.interface import expected_body_attitude

    turn = Rotation.from_euler("zyx", rng.uniform(-turn_deg, turn_deg, 3), degrees=True)
    return np.asarray(expected_body_attitude(scenario) @ turn.as_matrix())


def wrong_position_m(kind: str, range_m: float) -> float:
    """The position error beyond which a recognised pose is wrong."""
    frac = WRONG_RANGE_FRACTION.get(kind)
    return WRONG_POSITION_M if frac is None else max(WRONG_POSITION_M, frac * range_m)


def view_scene(first: SceneState, vp: FeatureViewpoint) -> SceneState:
    return SceneState({**first.bodies, "target": vp.T_o2_from_target}, first.cameras)


def view_info(scenario: Scenario, first: SceneState, vp: FeatureViewpoint) -> FrameInfo:
    """What the chaser knows at the viewpoint besides the images: the Sun in Σ_R1."""
    R_o2_from_r1 = _T_o2_from_r1(scenario, first)[:3, :3]
    s = np.asarray(vp.sun_direction_o2, float)
    return FrameInfo(R_o2_from_r1.T @ (s / np.linalg.norm(s)))


def view_scenario(scenario: Scenario, vp: FeatureViewpoint) -> Scenario:
    noise = replace(scenario.noise, variance=scenario.noise.variance * vp.noise_scale**2)
    render = replace(scenario.render, sun_direction=tuple(vp.sun_direction_o2))
    return replace(scenario, noise=noise, render=render)


def feature_error(m: FeatureMeasurement, T_true: FloatArray) -> FloatArray:
    """(6,): position error of Σ_F's origin (Σ_R1, m), then the rotation vector of
    R_trueᵀ R_meas (Σ_F, rad) with the unobserved axes' components set to 0 — for an axis
    of symmetry, the rotation that takes the true axis onto the measured one."""
    e = np.zeros(6)
    e[:3] = m.T_r1_from_feature[:3, 3] - T_true[:3, 3]
    if m.unobserved == (False, False, True):
        z_meas = T_true[:3, :3].T @ m.T_r1_from_feature[:3, 2]  # in the true Σ_F
        axis = np.cross([0.0, 0.0, 1.0], z_meas)
        s = float(np.linalg.norm(axis))
        angle = math.atan2(s, float(z_meas[2]))
        e[3:] = axis / s * angle if s > 1e-15 else 0.0
    else:
        e[3:] = Rotation.from_matrix(T_true[:3, :3].T @ m.T_r1_from_feature[:3, :3]).as_rotvec()
        e[3:][np.asarray(m.unobserved, bool)] = 0.0
    return e


@dataclass(frozen=True)
class FeatureBinScore:
    """One algorithm on the viewpoints of one range bin."""

    algorithm: str
    range_lo_m: float
    range_hi_m: float
    viewpoints: int
    in_view: int  # the outline wholly inside both images
    ok: int  # of all the bin's viewpoints
    ok_in_view: int
    wrong: int  # ok, but more than 2 cm or 2° (of the observed axes) off
    depth_rms_mm: float
    lateral_rms_mm: float
    axis_rms_deg: float  # the observed rotation (for a ring: its axis's direction)
    position_p99_mm: float
    axis_p99_deg: float
    nees: float  # mean, over the observed degrees of freedom
    nees_dof: int
    ms_median: float  # per stereo pair, from scratch (detection included)

    @property
    def recognition(self) -> float:
        return self.ok / self.viewpoints if self.viewpoints else float("nan")

    @property
    def recognition_in_view(self) -> float:
        return self.ok_in_view / self.in_view if self.in_view else float("nan")

    @property
    def wrong_rate(self) -> float:
        return self.wrong / self.ok if self.ok else float("nan")


def _rms(x: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def score_views(
    algorithm: str,
    views: list[FeatureViewpoint],
    results: list[FeatureMeasurement],
    ms: list[float],
    bins_m: tuple[float, ...],
    kind: str = "",
) -> list[FeatureBinScore]:
    """Per range bin: recognition, wrong poses, errors, NEES and the time per pair."""
    out = []
    for lo, hi in itertools.pairwise(bins_m):
        idx = [i for i, v in enumerate(views) if lo <= v.range_m < hi or v.range_m == hi]
        errs, nees, wrong, dof = [], [], 0, 0
        for i in idx:
            m = results[i]
            if not m.ok:
                continue
            e = feature_error(m, views[i].T_r1_from_feature)
            keep = m.observed_axes
            dof = int(keep.sum())
            bad = bool(
                np.linalg.norm(e[:3]) > wrong_position_m(kind, views[i].range_m)
                or math.degrees(float(np.linalg.norm(e[3:]))) > WRONG_AXIS_DEG
            )
            wrong += bad
            C = np.asarray(m.covariance)[np.ix_(keep, keep)]
            nees.append(float(e[keep] @ np.linalg.solve(C, e[keep])))
            errs.append((e, views[i].T_r1_from_feature[:3, 3]))
        ok_in = sum(1 for i in idx if results[i].ok and views[i].visible_fraction >= 1.0)
        n_in = sum(1 for i in idx if views[i].visible_fraction >= 1.0)
        out.append(_bin(algorithm, lo, hi, idx, n_in, ok_in, errs, nees, wrong, dof, ms))
    return out


def _bin(
    algorithm: str, lo: float, hi: float, idx: list[int], n_in: int, ok_in: int,
    errs: list[tuple[FloatArray, FloatArray]], nees: list[float], wrong: int, dof: int,
    ms: list[float],
) -> FeatureBinScore:  # fmt: skip
    nan = float("nan")
    t = float(np.median([ms[i] for i in idx])) if idx else nan
    if not errs:
        return FeatureBinScore(
            algorithm, lo, hi, len(idx), n_in, 0, ok_in, 0, nan, nan, nan, nan, nan, nan, dof, t
        )
    e = np.stack([x[0] for x in errs])
    los = np.stack([x[1] / np.linalg.norm(x[1]) for x in errs])
    depth = np.sum(e[:, :3] * los, axis=1)
    lateral = np.linalg.norm(e[:, :3] - depth[:, None] * los, axis=1)
    pos = np.linalg.norm(e[:, :3], axis=1) * 1e3
    ang = np.degrees(np.linalg.norm(e[:, 3:], axis=1))
    return FeatureBinScore(
        algorithm,
        lo,
        hi,
        len(idx),
        n_in,
        len(errs),
        ok_in,
        wrong,
        _rms(depth) * 1e3,
        _rms(lateral) * 1e3,
        _rms(ang),
        float(np.percentile(pos, 99)),
        float(np.percentile(ang, 99)),
        float(np.mean(nees)),
        dof,
        t,
    )
