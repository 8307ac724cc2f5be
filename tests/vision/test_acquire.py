"""Automatic acquisition (``vision.acquisition = "auto"``): the support found anywhere in
the images, hypotheses verified against the model."""

from __future__ import annotations

import numpy as np
import pytest

from capturekit.core.camera.pinhole import PinholeCamera, project, projection_matrix
from capturekit.core.spatial.geometry import target_corner_points
from capturekit.vision.acquire import MAX_HOLES, find_openings, hypotheses
from capturekit.vision.algorithms import get_algorithm
from tests.vision.conftest import context_for, noisy_pair, pose_error, truth_r1_r2


def _true_inner_uv(scene, cam):
    sc, state = scene["scenario"], scene["state"]
    P = target_corner_points(sc.target)[1::2]
    T = scene["T_target"]
    K = PinholeCamera.from_config(sc.cameras).K
    return project(projection_matrix(K, state.cameras[cam]), P @ T[:3, :3].T + T[:3, 3])


def test_the_opening_is_found_without_reference_points(scene):
    left = noisy_pair(scene, 21)[0]
    openings = find_openings(left)
    # At most MAX_HOLES holes (the panel's cells are holes too), each one triangle or a few
    # (three sides of an outline cut by the bus).
    assert 1 <= len({o.area_px for o in openings}) <= MAX_HOLES
    assert len(openings) <= 4 * MAX_HOLES
    truth = _true_inner_uv(scene, "base_left")
    # The largest opening is the support's: its vertices near the inner corners.
    d = np.linalg.norm(openings[0].vertices_uv[:, None] - truth[None], axis=2).min(axis=0)
    assert d.max() < 6.0
    # Three labellings, each with the six named lines.
    hyps = hypotheses(openings[0])
    assert len(hyps) == 3 and all(len(h) == 6 for h in hyps)


@pytest.mark.parametrize(
    ("name", "pos_tol", "att_tol"), [("paper", 0.06, 6.0), ("subpixel", 0.01, 1.5)]
)
def test_auto_acquisition_matches_the_operators(scene, name, pos_tol, att_tol):
    T_true = truth_r1_r2(scene)
    for seed in range(3):
        pair = noisy_pair(scene, 30 + seed)
        m = get_algorithm(name)(context_for(scene, "ctx_auto", name)).measure(*pair)
        assert m.ok, m.detail
        dp, da = pose_error(m.T_r1_from_r2, T_true)
        assert np.abs(dp).max() < pos_tol and np.abs(da).max() < att_tol, (seed, dp, da)
        assert np.isfinite(m.residual_px)
    alg = get_algorithm(name)(context_for(scene, "ctx_auto", name))
    first = alg.measure(*noisy_pair(scene, 40))
    second = alg.measure(*noisy_pair(scene, 41))
    assert first.ok and second.ok
    if name == "subpixel":  # no Hough transform: the openings' lines refined, then tracked
        assert "acquire" in first.timings_ms and "hough" not in first.timings_ms
        assert "acquire" not in second.timings_ms


@pytest.mark.parametrize("name", ["paper", "subpixel"])
@pytest.mark.parametrize("shift_px", [0, 12])
def test_inconsistent_stereo_is_never_a_pose(scene, name, shift_px):
    """The left image twice (no disparity), or the right image moved across the epipolar
    lines: every hypothesis fails the model's checks."""
    left, right = noisy_pair(scene, 50)
    other = left if shift_px == 0 else np.roll(right, shift_px, axis=0)
    m = get_algorithm(name)(scene["ctx_auto"]).measure(left, other)
    assert not m.ok
    assert np.isnan(m.T_r1_from_r2).all()


def test_the_corner_model_check_rejects_a_corner_off_the_model(scene):
    """The paper's method checks its corners against the model (``pose_from_corners``):
    one corner moved by a bar width (a line on a wrong edge) makes the pose degenerate.
    (``subpixel`` verifies its model fit instead: tests/vision/test_verify.py.)"""
    from capturekit.vision.algorithms import PaperAlgorithm
    from capturekit.vision.pose import Timer, pose_from_corners

    ctx = scene["ctx_auto"]
    m = get_algorithm("subpixel")(ctx).measure(*noisy_pair(scene, 60))
    assert m.ok and m.residual_px < 1.0
    uv_l, uv_r = m.corners_left_uv.copy(), m.corners_right_uv.copy()
    limit = PaperAlgorithm.MAX_RESIDUAL
    again = pose_from_corners(ctx, uv_l, uv_r, True, Timer(), max_residual=limit)
    assert again.ok, again.detail
    bar_px = float(np.linalg.norm(uv_l[0] - uv_l[1]))
    uv_l[0] += (uv_l[0] - uv_l[1]) / bar_px * bar_px  # P1 outward
    moved = pose_from_corners(ctx, uv_l, uv_r, True, Timer(), max_residual=limit)
    assert not moved.ok and "from the model" in moved.detail, moved.detail
    assert np.isnan(moved.T_r1_from_r2).all()
    assert again.residual_px < moved.residual_px


@pytest.mark.parametrize("z_m", [-0.65, -0.70])
def test_a_support_cut_by_the_image_edge_is_acquired(scene, z_m):
    """A dispersed start (the chaser 0.35–0.4 m lower than the paper's; in the paper
    campaign 0.14 m with the attitudes dispersed too): the support's lower corners are out
    of both images, the opening open to the image's edge. The opening
    is still found (the mask framed by a bright border), and the pose verifies."""
    from dataclasses import replace

    from capturekit.core.camera.calibration import true_calibration
    from capturekit.core.camera.noise import add_noise, frame_rng
    from capturekit.core.mission.scene import initial_state
    from capturekit.vision.context import vision_context
    from tests.vision.conftest import truth_r1_r2

    sc = scene["scenario"]
    x, y, _ = sc.chaser.initial.position
    initial = replace(sc.chaser.initial, position=(x, y, z_m))
    sc = replace(sc, chaser=replace(sc.chaser, initial=initial))
    state = initial_state(sc)
    renderer = scene["renderer"]
    clean = [renderer.render_state(state, cam) for cam in ("base_left", "base_right")]
    pair = [add_noise(c, sc.noise, frame_rng(60, 0, i)) for i, c in enumerate(clean)]
    cut = {"scene": {"scenario": sc, "state": state, "T_target": state.bodies["target"]}}
    h, w = pair[0].shape
    for cam in ("base_left", "base_right"):
        uv = _true_inner_uv(cut["scene"], cam)
        assert ((uv < 0) | (uv >= [w, h])).any(), cam  # an inner corner is out of view
    ctx = vision_context(sc, true_calibration(sc), state)
    m = get_algorithm("subpixel")(ctx).measure(*pair)
    assert m.ok, m.detail
    dp, da = pose_error(m.T_r1_from_r2, truth_r1_r2(cut["scene"]))
    assert np.abs(dp).max() < 0.01 and np.abs(da).max() < 1.5, (dp, da)
