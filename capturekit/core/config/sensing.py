"""The sensing records: cameras and their mounts, vision, noise, rendering and calibration."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from capturekit.core.config.records import Vec3, param
from capturekit.errors import ScenarioError


class MountFrame(enum.Enum):
    """Frame a camera is mounted on."""

    R1 = "r1"  # chaser rendezvous frame (base stereo cameras)
    E = "e"  # end-effector frame (end-effector binocular cameras)


@dataclass(frozen=True, kw_only=True)
class CameraMount:
    parent: MountFrame = param()
    position: Vec3 = param(shape=(3,), doc="optical centre in the parent frame, m")
    attitude_deg: Vec3 = param(
        shape=(3,), doc="Z-Y-X Euler angles of the optical frame (x right, y down, z forward)"
    )


@dataclass(frozen=True, kw_only=True)
class CamerasConfig:
    width_px: int = param(512, ge=16, le=8192)
    height_px: int = param(512, ge=16, le=8192)
    fov_deg: float = param(36.0, gt=1.0, lt=170.0, doc="horizontal field of view")
    distortion: Vec3 = param(
        (0.0, 0.0, 0.0, 0.0, 0.0),
        shape=(5,),
        ge=-1.0,
        le=1.0,
        doc="lens distortion k1, k2, p1, p2, k3 (OpenCV's model), all four cameras; 0 = none",
    )
    base_left: CameraMount = param()
    base_right: CameraMount = param()
    ee_left: CameraMount = param()
    ee_right: CameraMount = param()

    @property
    def distorted(self) -> bool:
        """Whether the lens has any distortion (every distortion step is skipped if not)."""
        return any(k != 0.0 for k in self.distortion)


@dataclass(frozen=True, kw_only=True)
class OutageConfig:
    """A stretch of image times during which the support is out of the cameras' view."""

    start_s: float = param(ge=0.0)
    end_s: float = param(gt=0.0)

    def validate(self, prefix: str) -> None:
        if self.end_s <= self.start_s:
            raise ScenarioError(
                f"{prefix}.end_s: expected more than start_s ({self.start_s}), got {self.end_s}"
            )


class Acquisition(enum.Enum):
    """How the first detection (and a restart after a loss) finds the support."""

    AUTO = "auto"  # anywhere in both images, hypotheses verified against the model
    OPERATOR = "operator"  # the paper's click: Pr1/Pr2 (given, else from the first truth)


@dataclass(frozen=True, kw_only=True)
class VerifyConfig:
    """The verification of every pose against the support's model (docs/vision.md)."""

    model_error_px: float = param(
        0.04, ge=0.0, le=5.0, doc="1σ of a line's edge model (rendering, side walls), px"
    )
    locked_error_px: float = param(
        0.07, ge=0.0, le=5.0, doc="1σ more of a line along the pixel rows or columns, px"
    )
    residual_sigmas: float = param(
        4.0, gt=0.0, le=100.0, doc="a line may lie this many σ from the model's line"
    )
    max_edge_scatter_px: float = param(
        1.0, gt=0.0, le=10.0, doc="RMS scatter of a line's edge points beyond which it is none"
    )
    min_edge_fraction: float = param(
        0.5, ge=0.0, le=1.0, doc="of a line's stations in the image that must give its edge"
    )
    min_lines: int = param(8, ge=6, le=12, doc="lines in the images (of 12) for a pose")
    max_chi2_dof: float = param(
        1e9, gt=0.0, doc="χ² per degree of freedom of all lines' distances from the model's"
    )
    max_position_std_m: float = param(
        0.006, gt=0.0, le=10.0, doc="a pose less certain than this (1σ per axis) is no pose"
    )
    max_attitude_std_deg: float = param(
        0.5, gt=0.0, le=180.0, doc="a pose less certain than this (1σ per axis) is no pose"
    )


@dataclass(frozen=True, kw_only=True)
class VisionConfig:
    rate_hz: float = param(4.0, gt=0.0, le=200.0)
    latency_s: float = param(0.5, ge=0.0, le=10.0, doc="image time to result (Section 6.2.2)")
    outages: tuple[OutageConfig, ...] = param((), doc="closed loop: support out of view")
    acquisition: Acquisition = param(
        Acquisition.AUTO, doc='"auto": found in the images; "operator": Pr1/Pr2'
    )
    # The operator's reference points (Section 4.2.4) in pixels of the first frame; when
    # absent they are derived from the first frame's truth (the operator's click).
    pr1_left: Vec3 | None = param(None, shape=(2,), doc="inside the triangle, left image")
    pr2_left: Vec3 | None = param(None, shape=(2,), doc="on the panel, left image")
    pr1_right: Vec3 | None = param(None, shape=(2,), doc="inside the triangle, right image")
    pr2_right: Vec3 | None = param(None, shape=(2,), doc="on the panel, right image")
    verify: VerifyConfig = param(VerifyConfig(), doc="the model check of every pose")
    # The closed loop's far-range backup (Section 4.2): a feature algorithm measuring the bus
    # (e.g. "body_contour") while the support cannot be measured, handed over to the support
    # once it is verified (stages._vision_pipeline); "": the support's algorithm alone.
    backup_algorithm: str = param("", doc="feature algorithm of the far-range backup, or empty")


class NoiseGenerator(enum.Enum):
    """Where each image's noise comes from (``core.camera.noise``)."""

    COUNTER = "counter"  # Philox4x32-10 per pixel: any region equals the full frame's
    NUMPY = "numpy"  # numpy's PCG64 stream per frame and camera (capturekit ≤ 2026-12)


@dataclass(frozen=True, kw_only=True)
class NoiseConfig:
    """Image noise: Eqs. 16–17's additive Gaussian plus dark current and read noise."""

    mean: float = param(20.0, ge=0.0, le=255.0, doc="grey levels (Eq. 17)")
    variance: float = param(400.0, ge=0.0, le=65025.0, doc="grey levels² (Eq. 17)")
    dark_current_dn_s: float = param(0.0, ge=0.0, le=1e5, doc="mean dark signal rate, DN/s")
    integration_time_s: float = param(0.01, gt=0.0, le=10.0, doc="exposure time")
    read_noise_dn: float = param(0.0, ge=0.0, le=255.0, doc="σ of the read-out noise, DN")
    generator: NoiseGenerator = param(
        NoiseGenerator.COUNTER,
        doc='"counter": per pixel, in the renderer\'s shader; "numpy": a stream per image',
    )


@dataclass(frozen=True, kw_only=True)
class AlbedoConfig:
    bus: float = param(0.45, ge=0.0, le=1.0, doc="gold-foil multilayer insulation")
    panel: float = param(0.10, ge=0.0, le=1.0, doc="solar cells")
    panel_grid: float = param(0.55, ge=0.0, le=1.0, doc="metal grid between the cells")
    support: float = param(0.85, ge=0.0, le=1.0, doc="white-painted booms")
    arm: float = param(0.75, ge=0.0, le=1.0)
    base: float = param(0.55, ge=0.0, le=1.0)
    board_white: float = param(0.90, ge=0.0, le=1.0, doc="calibration board")
    board_marker: float = param(0.04, ge=0.0, le=1.0, doc="calibration markers")


class Antialiasing(enum.Enum):
    """How triangle edges are anti-aliased (docs/rendering.md)."""

    ANALYTIC = "analytic"  # each edge pixel's exact coverage, from the geometry
    MSAA = "msaa"  # render.msaa_samples× multisampling and its resolve


@dataclass(frozen=True, kw_only=True)
class LampConfig:
    """The chaser's floodlight by its base cameras (docs/rendering.md): a point source in
    Σ_R1 whose beam lights a surface facing it at 1 m with ``irradiance`` (the Sun's units),
    falling off as 1/r² and outside its cone. Off (0) in the paper."""

    irradiance: float = param(0.0, ge=0.0, le=1000.0, doc="at 1 m on the beam's axis; 0: off")
    position: Vec3 = param((0.0, 0.0, 0.0), shape=(3,), doc="in Σ_R1, m (between the cameras)")
    direction: Vec3 = param((1.0, 0.0, 0.0), shape=(3,), doc="beam axis in Σ_R1 (the boresight)")
    half_angle_deg: float = param(30.0, gt=0.0, le=89.0, doc="full intensity within this")
    edge_deg: float = param(5.0, gt=0.0, le=45.0, doc="the beam fades to 0 over this beyond")

    def validate(self, prefix: str) -> None:
        if float(np.linalg.norm(self.direction)) < 1e-9:
            raise ScenarioError(
                f"{prefix}.direction: expected a non-zero vector, got {list(self.direction)}"
            )
        if self.half_angle_deg + self.edge_deg > 90.0:
            raise ScenarioError(
                f"{prefix}.edge_deg: half_angle_deg + edge_deg must be <= 90, "
                f"got {self.half_angle_deg} + {self.edge_deg}"
            )

    @property
    def on(self) -> bool:
        return self.irradiance > 0.0

    def cone_cosines(self) -> tuple[float, float]:
        """(cos of the half-angle, cos of the half-angle plus the edge): full and none."""
        full = math.radians(self.half_angle_deg)
        return math.cos(full), math.cos(full + math.radians(self.edge_deg))


@dataclass(frozen=True, kw_only=True)
class RenderConfig:
    """Illumination and rendering (docs/rendering.md)."""

    sun_direction: Vec3 = param((-0.6, 0.35, -0.72), shape=(3,), doc="towards the Sun, Σ_O2")
    sun_irradiance: float = param(1.3, ge=0.0, le=100.0, doc="relative units")
    ambient: float = param(0.03, ge=0.0, le=10.0, doc="diffuse fill (Earthshine), relative")
    exposure: float = param(1.0, gt=0.0, le=100.0, doc="grey levels per unit radiance / 255")
    antialiasing: Antialiasing = param(
        Antialiasing.ANALYTIC, doc='"analytic": exact edge coverage; "msaa": multisampling'
    )
    msaa_samples: int = param(4, ge=0, le=16, doc='samples per pixel of "msaa"')
    panel_cell: float = param(0.10, gt=0.0, le=1.0, doc="solar-cell pitch, m")
    panel_grid_line_width_m: float = param(0.008, ge=0.0, le=0.1, doc="grid line width, m")
    stars: int = param(400, ge=0, le=100000, doc="stars on the sky")
    star_brightness: float = param(120.0, ge=0.0, le=255.0, doc="grey level of the brightest")
    earth: bool = param(False, doc="draw the Earth (nadir, +z of Σ_O2) in the background")
    earth_albedo: float = param(0.3, ge=0.0, le=1.0)
    near: float = param(0.05, gt=0.0, doc="near clipping distance, m")
    far: float = param(500.0, gt=0.0, doc="far clipping distance, m")
    albedo: AlbedoConfig = param(AlbedoConfig())
    lamp: LampConfig = param(LampConfig())

    def validate(self, prefix: str) -> None:
        if float(np.linalg.norm(self.sun_direction)) < 1e-9:
            raise ScenarioError(
                f"{prefix}.sun_direction: expected a non-zero vector, "
                f"got {list(self.sun_direction)}"
            )
        if self.far <= self.near:
            raise ScenarioError(
                f"{prefix}.far: expected a value > near ({self.near}), got {self.far}"
            )


@dataclass(frozen=True, kw_only=True)
class CalibrationConfig:
    """The emulated calibration of the base stereo pair (Section 4.2.5)."""

    rows: int = param(7, ge=3, le=30, doc="markers per column of the array")
    cols: int = param(7, ge=3, le=30, doc="markers per row of the array")
    spacing: float = param(0.06, gt=0.0, le=1.0, doc="marker pitch, m")
    diameter: float = param(0.03, gt=0.0, le=1.0, doc="marker diameter, m")
    margin: float = param(0.04, ge=0.0, le=1.0, doc="white border around the array, m")
    views: int = param(24, ge=3, le=500, doc="board poses")
    min_distance: float = param(1.0, gt=0.0, doc="closest board distance from Σ_R1, m")
    max_distance: float = param(2.5, gt=0.0, doc="farthest board distance, m")
    max_tilt_deg: float = param(35.0, ge=0.0, le=80.0, doc="board tilt from facing the rig")
    noisy: bool = param(True, doc="add the camera noise model to the calibration images")

    def validate(self, prefix: str) -> None:
        if self.max_distance < self.min_distance:
            raise ScenarioError(
                f"{prefix}.max_distance: expected a value >= min_distance ({self.min_distance}),"
                f" got {self.max_distance}"
            )
        if self.diameter >= self.spacing:
            raise ScenarioError(
                f"{prefix}.diameter: expected a value < spacing ({self.spacing}), "
                f"got {self.diameter}"
            )
