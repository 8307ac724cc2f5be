"""The far-range backup in the closed loop: the bus's pose (``body_contour``) while the
support cannot be measured, handed over to the support's algorithm once it is verified.

``HandOverPolicy`` is the decision alone (no images): per frame it says which algorithms
run and which result the navigation gets.

- **body** (the start): the backup algorithm measures the bus; its pose is converted to
  Σ_R2 with the known target model (Σ_R2 in the body frame, ``target_support_frames``) and
  its covariance carried over. The support's algorithm is tried as well once the support
  is predicted, from that pose, wholly inside both images with its bars at least
  ``min_bar_px`` wide (or whenever the backup has no pose). The first support pose that is
  ``ok`` and agrees with the backup's (within ``agree_sigma`` of their covariances) hands
  over; on a frame without the backup's pose, one that itself puts the support as well in
  view.
- **support**: the support's algorithm alone. After ``lost_frames`` frames in a row without
  a support pose while the last one was farther than ``fallback_range_m`` (where the bus
  still fits the images), the backup takes over again.

``HandOver`` applies the policy to the two algorithms and gives the support algorithms'
contract (``measure(left, right, info) -> SupportMeasurement``), so that the vision pipeline
runs it like any support algorithm.
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass, field

import numpy as np

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.camera.feature_measurement import FeatureMeasurement
from capturekit.core.camera.measurement import MeasurementStatus, SupportMeasurement
from capturekit.core.config.scenario import Scenario
from capturekit.core.spatial.frames import FloatArray
from capturekit.errors import ScenarioError
from capturekit.vision.interface import FrameInfo

log = logging.getLogger(__name__)


class Source(enum.Enum):
    BODY = "body"
    SUPPORT = "support"


@dataclass(frozen=True)
class HandOverConfig:
    min_bar_px: float = 5.0  # the support's bars in the images before it is tried
    margin_px: float = 8.0  # the support's corners inside both images
    agree_sigma: float = 5.0  # the support's pose against the backup's, Mahalanobis (6 dof)
    lost_frames: int = 8  # support frames without a pose before the backup takes over
    fallback_range_m: float = 3.5  # ... if the support was last farther than this


@dataclass
class HandOverPolicy:
    """Which source the navigation gets (module doc); the state of one image sequence."""

    config: HandOverConfig = field(default_factory=HandOverConfig)
    source: Source = Source.BODY
    misses: int = 0
    last_range_m: float = float("inf")
    handed_over_frames: list[int] = field(default_factory=list)

    def try_support(self, body_ok: bool, support_predicted_visible: bool) -> bool:
        """In ``body``: whether the support's algorithm runs on this frame too."""
        return not body_ok or support_predicted_visible

    def agrees(
        self, support: SupportMeasurement, body_T_r2: FloatArray, body_cov: FloatArray
    ) -> bool:
        """The support's pose within ``agree_sigma`` of the backup's (their covariances)."""
        from scipy.spatial.transform import Rotation

        e = np.zeros(6)
        e[:3] = support.T_r1_from_r2[:3, 3] - body_T_r2[:3, 3]
        e[3:] = Rotation.from_matrix(body_T_r2[:3, :3].T @ support.T_r1_from_r2[:3, :3]).as_rotvec()
        S = np.asarray(body_cov, float)
        if np.all(np.isfinite(support.covariance)):
            S = S + support.covariance
        try:
            d2 = float(e @ np.linalg.solve(S, e))
        except np.linalg.LinAlgError:
            return False
        return d2 <= self.config.agree_sigma**2

    def support_result(self, frame: int, ok: bool, range_m: float, agrees: bool) -> bool:
        """Record the support's result of this frame; whether the navigation gets it."""
        if self.source is Source.BODY:
            if ok and agrees:
                self.source = Source.SUPPORT
                self.misses = 0
                self.last_range_m = range_m
                self.handed_over_frames.append(frame)
                log.info("hand-over to the support at frame %d (%.2f m)", frame, range_m)
                return True
            return False
        if ok:
            self.misses = 0
            self.last_range_m = range_m
            return True
        self.misses += 1
        if self.misses >= self.config.lost_frames and (
            self.last_range_m > self.config.fallback_range_m
        ):
            log.info("support lost at frame %d: back to the backup", frame)
            self.source = Source.BODY
            self.misses = 0
        return False


def body_to_r2(m: FeatureMeasurement, T_body_from_r2: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The backup's pose of the body as Σ_R2's (T_r1_from_r2), its covariance carried over:
    position of Σ_R2's origin in Σ_R1, then the rotation error in Σ_R2."""
    T_b = np.asarray(m.T_r1_from_feature, float)
    T = T_b @ T_body_from_r2
    R_b, r = T_b[:3, :3], T_body_from_r2[:3, 3]
    skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    J = np.zeros((6, 6))
    J[:3, :3] = np.eye(3)
    J[:3, 3:] = -R_b @ skew  # δp2 = δp_b + R_b (δθ_b × r)
    J[3:, 3:] = T_body_from_r2[:3, :3].T  # δθ_2 = R_b2ᵀ δθ_b
    return T, J @ np.asarray(m.covariance, float) @ J.T


class HandOver:
    """The support's algorithm with the backup's (module doc), as one support algorithm."""

    def __init__(
        self,
        support: object,
        backup: object,
        T_body_from_r2: FloatArray,
        T_body_from_cap: FloatArray,
        support_points_r2: FloatArray,
        cameras: tuple[FloatArray, FloatArray],
        image_size: tuple[int, int],
        bar_width_m: float,
        focal_px: float,
        config: HandOverConfig | None = None,
    ):
        self.support, self.backup = support, backup
        self.T_body_from_r2, self.T_body_from_cap = T_body_from_r2, T_body_from_cap
        self.points_r2 = np.asarray(support_points_r2, float)
        self.cameras = cameras
        self.size = image_size
        self.bar_width_m, self.focal_px = bar_width_m, focal_px
        self.policy = HandOverPolicy(config or HandOverConfig())
        self.frame = 0
        self.sources: list[str] = []  # the source of each frame's result (or "")

    @property
    def last_source(self) -> str:
        """The source of the last frame's result: "body", "support" or "" (no pose)."""
        return self.sources[-1] if self.sources else ""

    def support_visible(self, T_r1_from_r2: FloatArray) -> bool:
        """The support predicted wholly in both images, its bars wide enough."""
        from capturekit.vision.features.contour_model import project

        cfg = self.policy.config
        P = self.points_r2 @ T_r1_from_r2[:3, :3].T + T_r1_from_r2[:3, 3]
        w, h = self.size
        for C in self.cameras:
            uv = project(np.asarray(C, float), P)
            m = cfg.margin_px
            if not np.all((uv > m) & (uv < [w - 1 - m, h - 1 - m])):
                return False
        bar_px = self.focal_px * self.bar_width_m / float(np.linalg.norm(T_r1_from_r2[:3, 3]))
        return bar_px >= cfg.min_bar_px

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> SupportMeasurement:
        frame, self.frame = self.frame, self.frame + 1
        policy = self.policy
        if policy.source is Source.SUPPORT:
            m = self.support.measure(left, right, info)  # type: ignore[attr-defined]
            rng = float(np.linalg.norm(m.T_r1_from_r2[:3, 3])) if m.ok else float("nan")
            used = policy.support_result(frame, m.ok, rng, True)
            if used or policy.source is Source.SUPPORT:
                self.sources.append("support" if used else "")
                return m
        b = self.backup.measure(left, right, info)  # type: ignore[attr-defined]
        body = body_to_r2(b, self.T_body_from_r2) if b.ok else None
        visible = body is not None and self.support_visible(body[0])
        if policy.try_support(body is not None, visible):
            m = self.support.measure(left, right, info)  # type: ignore[attr-defined]
            # Without the bus's pose, the support's own must put it well in view.
            check = body is None and m.ok and self.support_visible(m.T_r1_from_r2)
            agrees = check or (body is not None and m.ok and policy.agrees(m, body[0], body[1]))
            rng = float(np.linalg.norm(m.T_r1_from_r2[:3, 3])) if m.ok else float("nan")
            if policy.support_result(frame, m.ok, rng, agrees):
                self.sources.append("support")
                return m
        if body is None:
            self.sources.append("")
            return SupportMeasurement(b.status, timings_ms=b.timings_ms, detail=b.detail)
        self.sources.append("body")
        T_r2, cov = body
        return SupportMeasurement(
            MeasurementStatus.OK,
            T_r2,
            np.asarray(b.T_r1_from_feature, float) @ self.T_body_from_cap,
            timings_ms=b.timings_ms,
            detail=f"body_contour: {b.detail}",
            residual_px=b.residual_px,
            covariance=cov,
        )


def backup_feature(scenario: Scenario) -> str | None:
    """The name of the target's feature that ``vision.backup_algorithm`` measures (None
    when there is no backup); ScenarioError naming the key otherwise."""
    from capturekit.vision.features.interface import (
        FEATURE_ALGORITHMS,
        get_feature_algorithm,
        kinds_of,
    )

    name = scenario.vision.backup_algorithm
    if not name:
        return None
    try:
        factory = get_feature_algorithm(name)
    except ScenarioError:
        known = ", ".join(sorted(FEATURE_ALGORITHMS))
        raise ScenarioError(
            f"vision.backup_algorithm: expected a feature algorithm ({known}), got {name!r}"
        ) from None
    kinds = kinds_of(factory)
    for f in scenario.target.features:
        if f.kind in kinds:
            return f.name
    have = sorted({f.kind for f in scenario.target.features})
    raise ScenarioError(
        f"vision.backup_algorithm: {name!r} measures {list(kinds)}, the target has none of "
        f'them (its features: {have}); add e.g. [[target.features]] kind = "body_contour"'
    )


def with_backup(scenario: Scenario, calibration: StereoCalibration, support: object) -> object:
    """The support's algorithm, with the scenario's far-range backup if it has one."""
    from capturekit.core.spatial.geometry import target_support_frames
    from capturekit.vision.features.interface import feature_context, get_feature_algorithm

    feature = backup_feature(scenario)
    if feature is None:
        return support
    ctx = feature_context(scenario, calibration, feature)
    backup = get_feature_algorithm(scenario.vision.backup_algorithm)(ctx)
    frames = target_support_frames(scenario.target)
    corners_r2 = getattr(getattr(support, "ctx", None), "corners_r2_xyz", None)
    if corners_r2 is None or not np.all(np.isfinite(corners_r2)):
        from capturekit.core.spatial.geometry import support_corners_r2

        corners_r2 = support_corners_r2(scenario.target)
    cams = scenario.cameras
    return HandOver(
        support,
        backup,
        np.asarray(frames.T_points_from_r2, float),
        np.asarray(frames.T_points_from_cap, float),
        np.asarray(corners_r2, float),
        (np.asarray(calibration.C_left, float), np.asarray(calibration.C_right, float)),
        (cams.width_px, cams.height_px),
        scenario.target.support.bar_width,
        float(calibration.K_left[0, 0]),
    )
