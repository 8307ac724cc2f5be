"""Occlusion by the chaser's own arm (issue 13, item 4): the arm's silhouette, from the
encoders' joint angles and the chaser's own kinematics, masks the stations it hides, and
``subpixel`` keeps measuring the support with the rest during the capture."""

from __future__ import annotations

import numpy as np
import pytest

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.noise import add_noise, frame_rng
from capturekit.core.mission.scene import initial_state, scene_state
from capturekit.core.spatial.frames import invert_transform, transform
from capturekit.core.spatial.geometry import target_support_frames
from capturekit.io.scenario_file import load_scenario
from capturekit.sim.sensors import encoder_angles
from capturekit.vision.sweep import pose_error_vector

pytest.importorskip("moderngl")
pytest.importorskip("cv2")

# Two instants of the paper run's capture (capturekit run, closed_loop.parquet): at 80 s the
# arm reaches out beside the support, at 90 s its gripper is in front of the lower bar and
# the right bar's lower end in both images. Base position, quaternion (w, x, y, z), joint
# angles; the target at the origin of Σ_O2.
CAPTURE = {
    80.0: (
        [-2.413759, 0.494601, -0.113527],
        [0.995668, 0.063321, -0.040247, 0.054915],
        [0.044281, -2.595543, 1.172222, 0.389168, -1.681429, 2.304452],
        [0.995671, 0.063335, -0.040141, 0.054925],
    ),
    90.0: (
        [-2.413494, 0.495682, -0.113277],
        [0.995717, 0.063171, -0.039642, 0.054637],
        [0.050781, -2.912582, 1.417279, -0.050954, -1.495234, 2.299655],
        [0.995676, 0.063248, -0.040226, 0.05488],
    ),
}


def _T_r1_from_r2(sc, state):
    T_o2_from_r1 = state.bodies["base"] @ transform(np.eye(3), sc.chaser.base.r1_offset)
    support = target_support_frames(sc.target).T_points_from_r2
    return invert_transform(T_o2_from_r1) @ state.bodies["target"] @ support


@pytest.fixture(scope="module")
def capture_views():
    """The scenario and, per instant: its scene, encoder angles, noisy pair, true pose."""
    from capturekit.render.renderer import Renderer

    sc = load_scenario()
    renderer = Renderer(sc)
    out = {}
    try:
        for t, (base_xyz, base_q, joints, target_q) in CAPTURE.items():
            state = scene_state(sc, base_xyz, base_q, joints, np.zeros(3), target_q)
            pair = tuple(
                add_noise(renderer.render_state(state, cam), sc.noise, frame_rng(3, int(t), c))
                for c, cam in enumerate(("base_left", "base_right"))
            )
            angles = encoder_angles(sc.chaser.encoders, joints)
            out[t] = (state, angles, pair, _T_r1_from_r2(sc, state))
    finally:
        renderer.release()
    return sc, out


def _tracked(sc, views, with_angles):
    """``subpixel`` acquiring at 80 s and tracking into 90 s; the 90 s measurement."""
    from capturekit.vision.algorithms import get_algorithm
    from capturekit.vision.context import frame_info, vision_context

    alg = get_algorithm("subpixel")(vision_context(sc, true_calibration(sc), views[80.0][0]))
    for t in (80.0, 90.0):
        state, angles, (left, right), T_true = views[t]
        m = alg.measure(left, right, frame_info(sc, state, angles if with_angles else None))
        if t == 80.0:
            assert m.ok, m.detail
    return m, T_true


def test_with_the_arm_masked_the_support_is_measured_behind_it(capture_views):
    sc, views = capture_views
    m, T_true = _tracked(sc, views, with_angles=True)
    assert m.ok, m.detail
    e = pose_error_vector(m.T_r1_from_r2, T_true)
    assert np.linalg.norm(e[:3]) < 1e-3 and np.degrees(np.linalg.norm(e[3:])) < 0.2
    assert float(e @ np.linalg.solve(m.covariance, e)) < 30.0


def test_without_the_mask_the_arm_spoils_the_frame(capture_views):
    """The same frames without the encoders' angles: the arm's edges fail the verification
    (no pose, never a wrong one)."""
    sc, views = capture_views
    m, T_true = _tracked(sc, views, with_angles=False)
    if m.ok:  # a pose is reported only if it is right
        e = pose_error_vector(m.T_r1_from_r2, T_true)
        assert np.linalg.norm(e[:3]) < 0.02 and np.degrees(np.linalg.norm(e[3:])) < 2.0
    assert not m.ok


def test_the_mask_covers_the_arm_and_only_near_it(capture_views):
    """At 90 s the mask takes stations of the lower bar and the right bar's lower end and
    leaves the upper bar's; at 80 s and at the initial state (the arm at Θ0, out of view)
    it takes none."""
    from capturekit.vision.context import vision_context
    from capturekit.vision.model_fit import SupportModel, model_lines
    from capturekit.vision.subpixel import GROUP, STATIONS, TRIM

    sc, views = capture_views
    cal = true_calibration(sc)
    state, angles, _, T_true = views[90.0]
    ctx = vision_context(sc, cal, state)
    assert ctx.arm is not None
    model = SupportModel.of(ctx.corners_r2_xyz, ctx.bar_thickness_m, cal)
    fractions = np.linspace(TRIM, 1.0 - TRIM, STATIONS)
    f = float(cal.K_left[0, 0])

    def hidden(T, q):
        lines = model_lines(model, T, None)
        caps = ctx.arm.capsules_r1(q)
        h, gap = ctx.arm.hidden_stations(caps, model.centres_r1, f, T, lines, fractions, GROUP)
        assert (h is None) == (gap > 0.0)
        return h

    h = hidden(T_true, angles)
    assert h is not None and h.shape == (2, 6, STATIONS // GROUP)
    # Lines (steps.LINE_NAMES): right outer, inner (P1 → P3, P2 → P4: top down), upper
    # outer, inner, lower outer, inner (P3 → P5, P4 → P6: from the right bar to the apex).
    assert not h[:, 2:4].any()  # the upper bar is clear
    assert h[:, 4:6].any(axis=(1, 2)).all()  # the lower bar is hidden in part in both images
    assert h[:, 4:6].sum() < 0.6 * h[:, 4:6].size  # … not all of it
    assert h[0, 0:2, -1].all() and not h[:, 0:2, :8].any()  # the right bar: its lower end
    assert hidden(views[80.0][3], views[80.0][1]) is None  # at 80 s: beside the bar
    first = initial_state(sc)
    q0 = np.radians(np.asarray(sc.chaser.arm.initial_joint_angles_deg, float))
    assert hidden(_T_r1_from_r2(sc, first), encoder_angles(sc.chaser.encoders, q0)) is None


def test_the_motion_bound_holds():
    """``motion_bound_rad``: no point within the reach of Σ_R2 turns by more, seen from
    any point within 0.5 m of Σ_R1's origin (what lets a held arm's clear view be kept)."""
    from scipy.spatial.transform import Rotation

    from capturekit.vision.arm_mask import motion_bound_rad

    rng = np.random.default_rng(13)
    reach = 0.6
    for _ in range(200):
        T0 = transform(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-1, 1, 3))
        T0[:3, 3] *= rng.uniform(1.5, 8.0) / np.linalg.norm(T0[:3, 3])
        dR = Rotation.from_rotvec(rng.normal(0.0, 0.02, 3)).as_matrix()
        T = transform(T0[:3, :3] @ dR, T0[:3, 3] + rng.normal(0.0, 0.02, 3))
        bound = motion_bound_rad(T0, T, reach)
        p = rng.normal(size=(50, 3))
        p *= reach * rng.uniform(0, 1, (50, 1)) ** (1 / 3) / np.linalg.norm(p, axis=1)[:, None]
        eye = rng.normal(size=(50, 3))
        eye *= 0.5 * rng.uniform(0, 1, (50, 1)) / np.linalg.norm(eye, axis=1)[:, None]
        a = p @ T0[:3, :3].T + T0[:3, 3] - eye
        b = p @ T[:3, :3].T + T[:3, 3] - eye
        cos = np.sum(a * b, axis=1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
        assert np.arccos(np.clip(cos, -1.0, 1.0)).max() <= bound + 1e-12
