"""What the algorithms know besides the images, from the scene the chaser believes in.

``vision_context`` is built once per image sequence (calibration, the operator's reference
points, the support's geometry, the lighting at the first frame), ``frame_info`` once per
stereo pair (the Sun's direction in Σ_R1). Both read a ``SceneState``: the offline stage
``measure`` builds it from a row of frames.parquet, the closed loop (``stages.sensors``)
from the simulator's state at the image time, so that both hand the algorithms the same
knowledge.
"""

from __future__ import annotations

import numpy as np

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.camera.pinhole import PinholeCamera, project, projection_matrix
from capturekit.core.config.scenario import Scenario
from capturekit.core.config.sensing import Acquisition
from capturekit.core.mission.scene import SceneState
from capturekit.core.spatial.frames import FloatArray, invert_transform
from capturekit.core.spatial.geometry import (
    panel_root_y,
    support_centre_triangle,
    support_corners_r2,
    target_corner_points,
    target_support_frames,
)
from capturekit.vision.arm_mask import ArmSilhouette
from capturekit.vision.interface import FrameInfo, VisionContext
from capturekit.vision.undistort import Undistorter
from capturekit.vision.walls import Illumination

ReferencePoints = tuple[FloatArray, FloatArray, FloatArray, FloatArray]
"""Pr1 left, Pr2 left, Pr1 right, Pr2 right: pixel (u, v) each."""


def reference_points(scenario: Scenario, first: SceneState) -> ReferencePoints:
    """Pr1/Pr2 in the left and right images: from the scenario, else from the first frame's
    truth (the centre triangle's centroid, and a point on the panel 0.15 m from its root
    edge, projected), standing in for the operator's click."""
    v = scenario.vision
    given = (v.pr1_left, v.pr2_left, v.pr1_right, v.pr2_right)
    if all(p is not None for p in given):
        pr1_l, pr2_l, pr1_r, pr2_r = (np.asarray(p, float) for p in given)
        return pr1_l, pr2_l, pr1_r, pr2_r
    T_o2_from_target = first.bodies["target"]
    tgt = scenario.target
    Q = support_centre_triangle(tgt)
    root = panel_root_y(tgt)
    # Near the root: the panel's far parts leave the image at close range.
    on_panel = np.array([0.0, root + min(0.15, 0.5 * tgt.panel.length), 0.0])
    pts_body = np.vstack([Q.mean(axis=0), on_panel])
    pts_o2 = pts_body @ T_o2_from_target[:3, :3].T + T_o2_from_target[:3, 3]
    K = PinholeCamera.from_config(scenario.cameras).K
    uv = {
        cam: project(projection_matrix(K, first.cameras[cam]), pts_o2)
        for cam in ("base_left", "base_right")
    }
    derived = (uv["base_left"][0], uv["base_left"][1], uv["base_right"][0], uv["base_right"][1])
    pr1_l, pr2_l, pr1_r, pr2_r = (
        np.asarray(g, float) if g is not None else d for g, d in zip(given, derived, strict=True)
    )
    return pr1_l, pr2_l, pr1_r, pr2_r


def sun_direction_r1(scenario: Scenario, scene: SceneState) -> FloatArray:
    """The Sun's direction in Σ_R1 at a frame: the Sun in Σ_O2 seen from the base's attitude
    (Σ_R1 is parallel to the base), as the chaser's attitude determination knows it."""
    s = np.asarray(scenario.render.sun_direction, float)
    R_o2_from_base = scene.bodies["base"][:3, :3]
    return np.asarray(R_o2_from_base.T @ (s / np.linalg.norm(s)))


def vision_context(
    scenario: Scenario, calibration: StereoCalibration, first: SceneState
) -> VisionContext:
    """The algorithms' context: calibration, reference points, support geometry, and the
    lighting the chaser knows at the first frame (``first``).

    With ``vision.acquisition = "auto"`` no reference points are derived from the truth
    (NaN): the algorithms find the support in the images."""
    cams, render = scenario.cameras, scenario.render
    P = target_corner_points(scenario.target)
    T_r2_from_target = invert_transform(target_support_frames(scenario.target).T_points_from_r2)
    acquisition = scenario.vision.acquisition
    refs: ReferencePoints = (
        reference_points(scenario, first)
        if acquisition is Acquisition.OPERATOR
        else (np.full(2, np.nan),) * 4
    )
    return VisionContext(
        calibration,
        cams.width_px,
        cams.height_px,
        *refs,
        scenario.target.support.bar_thickness,
        support_centre_triangle(scenario.target),
        np.linalg.norm(P[0::2] - P[1::2], axis=1),
        Illumination(
            sun_direction_r1(scenario, first),
            render.ambient,
            render.sun_irradiance,
            255.0 * render.exposure * render.albedo.support,
            scenario.noise.mean,
            255.0,
            255.0 * render.exposure * render.albedo.bus,
            render.lamp.irradiance,
            np.asarray(render.lamp.position, float),
            np.asarray(render.lamp.direction, float),
            render.lamp.cone_cosines(),
        ),
        acquisition,
        support_corners_r2(scenario.target),
        scenario.vision.verify,
        scenario.target.panel.gap,
        np.asarray(scenario.target.body_size, float),
        invert_transform(T_r2_from_target),  # the bus is the box about the body frame
        ArmSilhouette.of(scenario.chaser),
    )


def frame_info(
    scenario: Scenario, scene: SceneState, arm_joint_angles_rad: FloatArray | None = None
) -> FrameInfo:
    """The per-frame knowledge passed to the algorithms, at the scene of the image time;
    ``arm_joint_angles_rad``: the arm's encoders at the image time, where the caller has
    them (the closed loop: ``sim.sensors.VisionSample.encoder_angles_rad``)."""
    angles = None if arm_joint_angles_rad is None else np.asarray(arm_joint_angles_rad, float)
    return FrameInfo(sun_direction_r1(scenario, scene), angles)


def undistorter(scenario: Scenario, calibration: StereoCalibration) -> Undistorter:
    """The images' undistortion with the calibrated lens model (a pass-through when the
    calibration has none); measure, bench vision and the closed loop use it."""
    cams = scenario.cameras
    return Undistorter(calibration, cams.width_px, cams.height_px)
