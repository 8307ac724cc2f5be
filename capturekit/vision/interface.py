"""The interface of a pose-extraction algorithm: what it knows before the first frame
(``VisionContext``), at each frame (``FrameInfo``), and the one method it implements."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.camera.measurement import SupportMeasurement
from capturekit.core.camera.pixel_box import PixelBox
from capturekit.core.config.sensing import Acquisition, VerifyConfig
from capturekit.core.spatial.frames import FloatArray
from capturekit.vision.arm_mask import ArmSilhouette
from capturekit.vision.walls import Illumination


@dataclass(frozen=True)
class VisionContext:
    """What an algorithm knows before the first frame."""

    calibration: StereoCalibration
    width_px: int
    height_px: int
    # Operator's reference points (Section 4.2.4), left and right image: Pr1 inside the
    # triangle, Pr2 on the panel.
    pr1_left: FloatArray
    pr2_left: FloatArray
    pr1_right: FloatArray
    pr2_right: FloatArray
    bar_thickness_m: float
    centre_triangle_xyz: FloatArray  # Q1, Q2, Q3 in the target body frame (size check)
    # |P1P2|, |P3P4|, |P5P6|: the outer-to-inner corner distances of the true frame (check).
    corner_pair_distances_m: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    # The lighting the chaser knows at the first frame (None: no side-wall correction).
    illumination: Illumination | None = None
    # "auto": the support is found in the images (vision.acquire), Pr1/Pr2 unused.
    acquisition: Acquisition = Acquisition.OPERATOR
    # The model check: P1–P6 of the support's model in Σ_R2 (NaN: no check).
    corners_r2_xyz: FloatArray = field(default_factory=lambda: np.full((6, 3), np.nan))
    # The thresholds of the verification of every pose (vision.verify).
    verify: VerifyConfig = field(default_factory=VerifyConfig)
    # The panel's clearance beyond the right bar (m; 0: unknown).
    panel_gap_m: float = 0.0
    # The target's bus (the box that may hide part of the support): its size (m; zeros:
    # unknown) and the frame its box is centred in, from Σ_R2.
    bus_size_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    T_bus_from_r2: FloatArray = field(default_factory=lambda: np.eye(4))
    # The chaser's own arm (its links and fingers, from its design), which may hide part of
    # the support during the capture; None: not masked.
    arm: ArmSilhouette | None = None


@dataclass(frozen=True)
class FrameInfo:
    """What the chaser knows at an image's time besides the images: the Sun's direction in
    Σ_R1 (from its attitude determination and the ephemeris) and its arm's joint angles as
    its encoders read them (None: not known, the arm is not masked)."""

    sun_direction_r1: FloatArray | None = None
    arm_joint_angles_rad: FloatArray | None = None  # (6,)


class Algorithm(Protocol):
    """One stereo pair in, one measurement out; may track state between frames."""

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> SupportMeasurement: ...


@runtime_checkable
class RegionTracker(Protocol):
    """An algorithm that can say which pixels its next frame reads while it tracks, so that
    the closed loop renders only those (docs/rendering.md, "Regions"). ``track`` reads no
    other pixel; where it returns None (the target lost, or more of the frame needed)
    ``measure`` on the whole images gives what ``measure`` alone would have."""

    def tracking_region(self) -> tuple[PixelBox, PixelBox] | None: ...

    def track(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> SupportMeasurement | None: ...
