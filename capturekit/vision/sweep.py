"""The viewpoint sweep of ``capturekit bench vision --sweep N``: seeded random viewpoints of
the support and the per-range-bin scores of an algorithm on them.

A viewpoint moves the target about the chaser's base (which stays at the scene it is given):
the support's frame Σ_R2 at a range from Σ_R1, its direction anywhere in the stereo rig's
field of view, its attitude turned from the nominal one by up to ±``attitude_deg`` per axis,
the Sun somewhere that lights the support's front faces, and the image noise's σ between the
scenario's and ``noise_scale[1]`` times it. Rendering happens in ``stages.bench_vision``;
this module holds the geometry and the statistics, so that both are tested without OpenGL.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.camera.measurement import SupportMeasurement
from capturekit.core.camera.pinhole import PinholeCamera, project, projection_matrix
from capturekit.core.config.scenario import NavigationConfig, Scenario
from capturekit.core.mission.scene import SceneState, T_r1_from_camera
from capturekit.core.spatial.frames import FloatArray, invert_transform, transform
from capturekit.core.spatial.geometry import target_corner_points, target_support_frames

WRONG_POSITION_M = 0.02
WRONG_ATTITUDE_DEG = 2.0
RANGE_BINS_M = (1.6, 2.5, 3.5, 4.5, 5.5, 6.5, 8.0)
STEREO = ("base_left", "base_right")


@dataclass(frozen=True)
class SweepConfig:
    """The sweep's dispersions; ``seed`` makes the viewpoints (and their noise) repeatable."""

    count: int = 500
    seed: int = 2010
    range_m: tuple[float, float] = (1.6, 8.0)
    field_fraction: float = 0.9  # of the half field of view, per image axis
    attitude_deg: float = 20.0
    min_sun_incidence_cos: float = 0.35  # the Sun within ~70° of the support's front normal
    noise_scale: tuple[float, float] = (1.0, 2.0)  # × the scenario's σ


@dataclass(frozen=True)
class Viewpoint:
    """One sampled viewpoint: the true support pose, the Sun (Σ_O2) and the noise factor."""

    index: int
    T_r1_from_r2: FloatArray
    T_r1_from_cap: FloatArray
    T_o2_from_target: FloatArray
    sun_direction_o2: FloatArray
    noise_scale: float
    in_view: bool  # P1–P6 all inside both images (2 px margin)

    @property
    def range_m(self) -> float:
        return float(np.linalg.norm(self.T_r1_from_r2[:3, 3]))


def _T_o2_from_r1(scenario: Scenario, scene: SceneState) -> FloatArray:
    return np.asarray(
        scene.cameras["base_left"] @ invert_transform(T_r1_from_camera(scenario, "base_left"))
    )


def _corners_in_view(
    scenario: Scenario, T_r1_from_target: FloatArray, margin_px: float = 2.0
) -> bool:
    cam = PinholeCamera.from_config(scenario.cameras)
    P_target = target_corner_points(scenario.target)
    P_r1 = P_target @ T_r1_from_target[:3, :3].T + T_r1_from_target[:3, 3]
    for name in STEREO:
        T_cam_from_r1 = invert_transform(T_r1_from_camera(scenario, name))
        depth = (P_r1 @ T_cam_from_r1[:3, :3].T + T_cam_from_r1[:3, 3])[:, 2]
        if np.any(depth <= 0.0):
            return False
        uv = project(projection_matrix(cam.K, T_r1_from_camera(scenario, name)), P_r1)
        w, h = cam.width_px, cam.height_px
        if not (
            np.all(uv[:, 0] > margin_px)
            and np.all(uv[:, 0] < w - 1 - margin_px)
            and np.all(uv[:, 1] > margin_px)
            and np.all(uv[:, 1] < h - 1 - margin_px)
        ):
            return False
    return True


def sample_viewpoints(
    scenario: Scenario, first: SceneState, config: SweepConfig
) -> list[Viewpoint]:
    """``config.count`` viewpoints about the chaser's pose in ``first`` (seeded)."""
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 13]))
    frames = target_support_frames(scenario.target)
    T_target_from_r2 = frames.T_points_from_r2
    T_r2_from_cap = invert_transform(T_target_from_r2) @ frames.T_points_from_cap
    T_o2_from_r1 = _T_o2_from_r1(scenario, first)
    T_r1_from_target0 = invert_transform(T_o2_from_r1) @ first.bodies["target"]
    R_nominal = (T_r1_from_target0 @ T_target_from_r2)[:3, :3]
    T_cams = [T_r1_from_camera(scenario, name) for name in STEREO]
    rig_centre = 0.5 * (T_cams[0][:3, 3] + T_cams[1][:3, 3])
    R_rig = T_cams[0][:3, :3]  # the pair is parallel: the left camera's axes
    cams = scenario.cameras
    tan_u = math.tan(math.radians(cams.fov_deg) / 2.0)
    tan_v = tan_u * cams.height_px / cams.width_px
    out = []
    for i in range(config.count):
        r = rng.uniform(*config.range_m)
        a, b = rng.uniform(-config.field_fraction, config.field_fraction, 2)
        d = R_rig @ np.array([a * tan_u, b * tan_v, 1.0])
        d /= np.linalg.norm(d)
        # The point along the line of sight from the rig's centre at range r from Σ_R1.
        cd = float(rig_centre @ d)
        t = -cd + math.sqrt(max(cd * cd - float(rig_centre @ rig_centre) + r * r, 0.0))
        p = rig_centre + t * d
        turn = Rotation.from_euler("ZYX", rng.uniform(-1, 1, 3) * config.attitude_deg, True)
        T_r1_from_r2 = transform(R_nominal @ turn.as_matrix(), p)
        normal = T_r1_from_r2[:3, 0] * np.sign(float(T_r1_from_r2[:3, 0] @ (rig_centre - p)))
        while True:  # a Sun that lights the front faces the cameras see
            s = rng.normal(size=3)
            s /= np.linalg.norm(s)
            if float(s @ normal) >= config.min_sun_incidence_cos:
                break
        T_r1_from_target = T_r1_from_r2 @ invert_transform(T_target_from_r2)
        out.append(
            Viewpoint(
                i,
                T_r1_from_r2,
                T_r1_from_r2 @ T_r2_from_cap,
                T_o2_from_r1 @ T_r1_from_target,
                T_o2_from_r1[:3, :3] @ s,
                float(rng.uniform(*config.noise_scale)),
                _corners_in_view(scenario, T_r1_from_target),
            )
        )
    return out


def viewpoint_scene(first: SceneState, viewpoint: Viewpoint) -> SceneState:
    """``first`` with the target moved to the viewpoint's pose."""
    return SceneState({**first.bodies, "target": viewpoint.T_o2_from_target}, first.cameras)


def viewpoint_scenario(scenario: Scenario, viewpoint: Viewpoint) -> Scenario:
    """The scenario with the viewpoint's Sun and noise (what the images and the chaser's
    lighting model see)."""
    noise = replace(scenario.noise, variance=scenario.noise.variance * viewpoint.noise_scale**2)
    render = replace(scenario.render, sun_direction=tuple(viewpoint.sun_direction_o2))
    return replace(scenario, noise=noise, render=render)


def pose_error_vector(T_meas: FloatArray, T_true: FloatArray) -> FloatArray:
    """(6,) measured − true: position in Σ_R1 (m), rotation vector of R_trueᵀ R_meas (rad,
    Σ_R2 axes): the navigation filter's residual."""
    e = np.empty(6)
    e[:3] = T_meas[:3, 3] - T_true[:3, 3]
    e[3:] = Rotation.from_matrix(T_true[:3, :3].T @ T_meas[:3, :3]).as_rotvec()
    return e


def model_covariance(config: NavigationConfig, T_meas: FloatArray) -> FloatArray:
    """The navigation filter's R of a stereo pose (``RelativeNavigationFilter``), for the
    NEES of measurements that carry no covariance of their own."""
    k = max(float(np.linalg.norm(T_meas[:3, 3])) / config.reference_range_m, config.min_std_scale)
    pos = np.asarray(config.position_std_m) * np.array([k * k, k, k])
    att = np.radians(config.attitude_std_deg) * k
    return np.diag(np.concatenate([pos, att]) ** 2)


@dataclass(frozen=True)
class BinScore:
    """One algorithm over the viewpoints of one range bin."""

    algorithm: str
    range_lo_m: float
    range_hi_m: float
    viewpoints: int
    in_view: int  # the support fully in both images
    ok: int  # of the in-view ones
    wrong: int  # of the in-view ones: ok, but > 2 cm or 2° off
    wrong_out_of_view: int  # ok and wrong among the others
    depth_rms_mm: float
    lateral_rms_mm: float
    attitude_rms_deg: tuple[float, float, float]  # per axis of Σ_R2
    position_p99_mm: float
    attitude_p99_deg: float
    position_rms_mm: float
    attitude_angle_rms_deg: float
    nees_mean: float  # 6 dof
    # The errors against issue 13's yardsticks, each viewpoint's by its own range R (m):
    # RMS of the depth error / R² (mm/m²; goal ≤ 0.1), of the attitude per axis / R (°/m;
    # goal ≤ 0.1), and the 99th percentiles over the RMS (goal ≤ 3).
    depth_rms_per_r2: float = float("nan")
    attitude_rms_per_r: tuple[float, float, float] = (float("nan"),) * 3
    position_p99_over_rms: float = float("nan")
    attitude_p99_over_rms: float = float("nan")
    ok_out_of_view: int = 0  # ok among the others (the support partly out of an image)

    @property
    def recognition(self) -> float:
        return self.ok / self.in_view if self.in_view else float("nan")

    @property
    def wrong_rate(self) -> float:
        return self.wrong / self.in_view if self.in_view else float("nan")


def score_bins(
    algorithm: str,
    viewpoints: list[Viewpoint],
    results: list[SupportMeasurement],
    navigation: NavigationConfig,
    bins_m: tuple[float, ...] = RANGE_BINS_M,
) -> list[BinScore]:
    """Per range bin: recognition and wrong-pose rates, errors and NEES of R1→R2."""
    ranges = np.array([v.range_m for v in viewpoints])
    out = []
    for lo, hi in itertools.pairwise(bins_m):
        idx = [i for i, r in enumerate(ranges) if lo <= r < hi or (hi == bins_m[-1] and r == hi)]
        in_view = [i for i in idx if viewpoints[i].in_view]
        errs, nees, wrong_out, ok_out = [], [], 0, 0
        for i in idx:
            m = results[i]
            if not m.ok:
                continue
            e = pose_error_vector(m.T_r1_from_r2, viewpoints[i].T_r1_from_r2)
            wrong = bool(
                np.linalg.norm(e[:3]) > WRONG_POSITION_M
                or math.degrees(float(np.linalg.norm(e[3:]))) > WRONG_ATTITUDE_DEG
            )
            if not viewpoints[i].in_view:
                wrong_out += wrong
                ok_out += 1
                continue
            cov = getattr(m, "covariance", None)
            C = (
                np.asarray(cov)
                if cov is not None and np.all(np.isfinite(cov))
                else model_covariance(navigation, m.T_r1_from_r2)
            )
            errs.append((e, wrong, viewpoints[i].T_r1_from_r2[:3, 3]))
            nees.append(float(e @ np.linalg.solve(C, e)))
        score = _bin(algorithm, lo, hi, len(idx), len(in_view), errs, nees, wrong_out)
        out.append(dataclasses.replace(score, ok_out_of_view=ok_out))
    return out


def _bin(
    algorithm: str,
    lo: float,
    hi: float,
    n: int,
    n_in_view: int,
    errs: list[tuple[FloatArray, bool, FloatArray]],
    nees: list[float],
    wrong_out: int,
) -> BinScore:
    nan = float("nan")
    if not errs:
        return BinScore(
            algorithm, lo, hi, n, n_in_view, 0, 0, wrong_out, nan, nan, (nan,) * 3, nan, nan,
            nan, nan, nan,
        )  # fmt: skip
    e = np.stack([x[0] for x in errs])
    ranges = np.array([float(np.linalg.norm(x[2])) for x in errs])
    los = np.stack([x[2] / np.linalg.norm(x[2]) for x in errs])
    depth = np.sum(e[:, :3] * los, axis=1)
    lateral = np.linalg.norm(e[:, :3] - depth[:, None] * los, axis=1)
    pos = np.linalg.norm(e[:, :3], axis=1) * 1e3
    att = np.degrees(e[:, 3:])
    angle = np.linalg.norm(att, axis=1)

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.square(x))))

    return BinScore(
        algorithm,
        lo,
        hi,
        n,
        n_in_view,
        len(errs),
        sum(x[1] for x in errs),
        wrong_out,
        rms(depth) * 1e3,
        rms(lateral) * 1e3,
        (rms(att[:, 0]), rms(att[:, 1]), rms(att[:, 2])),
        float(np.percentile(pos, 99)),
        float(np.percentile(angle, 99)),
        rms(pos),
        rms(angle),
        float(np.mean(nees)),
        rms(depth * 1e3 / ranges**2),
        tuple(rms(att[:, k] / ranges) for k in range(3)),  # type: ignore[arg-type]
        float(np.percentile(pos, 99)) / max(rms(pos), 1e-12),
        float(np.percentile(angle, 99)) / max(rms(angle), 1e-12),
    )
