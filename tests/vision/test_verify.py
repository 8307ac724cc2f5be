"""The verification of every pose (``vision.verify``, ``vision.subpixel``) on rendered,
seeded viewpoints at several ranges and attitudes: right poses pass, wrong hypotheses do
not (a line off its edge, a wrong labelling, a stereo mismatch)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.noise import add_noise, frame_rng
from capturekit.core.config.scenario import Antialiasing
from capturekit.core.mission.scene import initial_state
from capturekit.io.scenario_file import load_scenario
from capturekit.vision.sweep import (
    SweepConfig,
    pose_error_vector,
    sample_viewpoints,
    viewpoint_scenario,
    viewpoint_scene,
)

pytest.importorskip("moderngl")
pytest.importorskip("cv2")

RANGES_M = ((2.0, 3.5), (4.0, 5.5), (6.5, 8.0))


def _wrong(T_meas, T_true):
    e = pose_error_vector(T_meas, T_true)
    return bool(np.linalg.norm(e[:3]) > 0.02 or np.degrees(np.linalg.norm(e[3:])) > 2.0)


@pytest.fixture(scope="module")
def views():
    """One seeded viewpoint per range band, fully in view, rendered with its Sun and the
    paper's noise: (viewpoint, context, frame info, left, right)."""
    from capturekit.render.renderer import Renderer
    from capturekit.vision.context import frame_info, vision_context

    sc = load_scenario()
    first = initial_state(sc)
    cal = true_calibration(sc)
    vps = sample_viewpoints(sc, first, SweepConfig(count=120, seed=31, noise_scale=(1.0, 1.0)))
    # The MSAA images this module's thresholds were set on (tests/vision/conftest.py): the
    # far band's viewpoint (index 4, 6.9 m) is its tail, NEES 21 on them and 31 on the
    # analytic anti-aliasing's (the other ten in-view viewpoints of this seed at 2-8 m: NEES
    # 0.4-7.4 on both).
    renderer = Renderer(replace(sc, render=replace(sc.render, antialiasing=Antialiasing.MSAA)))
    out = []
    try:
        for lo, hi in RANGES_M:
            vp = next(v for v in vps if v.in_view and lo <= v.range_m < hi)
            sc_vp, state = viewpoint_scenario(sc, vp), viewpoint_scene(first, vp)
            renderer.set_sun_direction(vp.sun_direction_o2)
            left, right = (
                add_noise(
                    renderer.render_state(state, cam), sc_vp.noise, frame_rng(31, vp.index, c)
                )
                for c, cam in enumerate(("base_left", "base_right"))
            )
            ctx = vision_context(sc_vp, cal, state)
            out.append((vp, ctx, frame_info(sc_vp, state), left, right))
    finally:
        renderer.release()
    return out


@pytest.mark.parametrize("band", range(len(RANGES_M)))
def test_the_support_is_found_and_its_pose_verified(views, band):
    from capturekit.vision.algorithms import get_algorithm

    vp, ctx, info, left, right = views[band]
    m = get_algorithm("subpixel")(ctx).measure(left, right, info)
    assert m.ok, (vp.range_m, m.detail)
    assert not _wrong(m.T_r1_from_r2, vp.T_r1_from_r2)
    # Its covariance is the pose's: the error within a few σ.
    e = pose_error_vector(m.T_r1_from_r2, vp.T_r1_from_r2)
    assert float(e @ np.linalg.solve(m.covariance, e)) < 30.0


def _fitted_at_truth(alg, vp, left, right, info):
    light = alg._light(info)
    from capturekit.vision.model_fit import model_lines
    from capturekit.vision.pose import Timer

    lines = model_lines(alg.model, vp.T_r1_from_r2, light)
    return alg._fit_round((left, right), vp.T_r1_from_r2, lines, Timer())


@pytest.mark.parametrize("band", range(len(RANGES_M)))
def test_a_line_on_a_wrong_edge_fails_the_model_check(views, band):
    """The lines measured about the true pose pass; one of them moved by a third of the
    bars' width (a wrong edge is a bar's width or the panel's gap away) does not."""
    from capturekit.vision.model_fit import fit_pose, line_errors
    from capturekit.vision.refine import LineSamples
    from capturekit.vision.subpixel import GROUP, STATIONS, SubpixelAlgorithm
    from capturekit.vision.verify import verify

    vp, ctx, info, left, right = views[band]
    alg = SubpixelAlgorithm(ctx)
    fitted = _fitted_at_truth(alg, vp, left, right, info)
    assert fitted is not None and fitted.verdict.ok, fitted.verdict.detail if fitted else None
    s, lines = fitted.samples, fitted.fit.lines
    bar_px = float(np.abs(lines.offsets[0, 0] - lines.offsets[0, 1]))  # ≈ the right bar
    for camera, line in ((0, 3), (1, 0)):
        offsets, centre = s.offsets.copy(), s.centre.copy()
        shift = bar_px / 3.0
        offsets[camera, line] += shift
        centre[camera, line] += shift * s.normals[camera, line]
        moved = replace(s, offsets=offsets, centre=centre)
        assert isinstance(moved, LineSamples)
        cfg = ctx.verify
        errors = line_errors(lines, cfg.model_error_px, cfg.locked_error_px)
        fit = fit_pose(alg.model, lines, moved, vp.T_r1_from_r2, 2, errors)
        assert fit is not None
        verdict = verify(fit, moved, STATIONS // GROUP, cfg)
        assert not verdict.ok, (vp.range_m, camera, line)
        assert "from the model's" in verdict.detail or "badly" in verdict.detail


@pytest.mark.parametrize("band", range(len(RANGES_M)))
def test_no_labelling_or_start_gives_a_wrong_pose(views, band):
    """Every start the acquisition tries (every labelling of every opening, both planar
    solutions) either fails its verification or is the right pose."""
    from capturekit.vision.pose import Timer
    from capturekit.vision.subpixel import SubpixelAlgorithm

    vp, ctx, info, left, right = views[band]
    alg = SubpixelAlgorithm(ctx)
    starts = alg._auto_starts((left, right), Timer())
    assert isinstance(starts, list) and len(starts) >= 3
    verified = 0
    for T0 in starts:
        fitted = alg._rounds((left, right), T0, alg._light(info), Timer())
        if fitted is not None and fitted.verdict.ok:
            verified += 1
            assert not _wrong(fitted.fit.T_r1_from_r2, vp.T_r1_from_r2), vp.range_m
    assert verified >= 1


@pytest.mark.parametrize("shift_px", [1, 3])
def test_a_stereo_mismatch_is_no_pose(views, shift_px):
    """The right image moved along the epipolar lines by a pixel or more: the disparity
    says one range, the support's size in each image another; no pose verifies."""
    from capturekit.vision.algorithms import get_algorithm

    vp, ctx, info, left, right = views[1]
    moved = np.roll(right, shift_px, axis=1)
    m = get_algorithm("subpixel")(ctx).measure(left, moved, info)
    assert not m.ok or not _wrong(m.T_r1_from_r2, vp.T_r1_from_r2)
    assert not m.ok, m.detail


def test_starts_far_off_are_no_pose_and_no_error(views):
    """A start the support would be edge-on at, or behind the cameras at, projects lines
    to points or nowhere: no fit, no exception."""
    from scipy.spatial.transform import Rotation

    from capturekit.core.spatial.frames import transform
    from capturekit.vision.pose import Timer
    from capturekit.vision.subpixel import SubpixelAlgorithm

    _, ctx, info, left, right = views[1]
    alg = SubpixelAlgorithm(ctx)
    edge_on = transform(Rotation.from_euler("Z", 90.0, degrees=True).as_matrix(), [4.0, 0, 0])
    behind = transform(np.eye(3), [-3.0, 0.0, 0.0])
    for T0 in (edge_on, behind):
        fitted = alg._rounds((left, right), T0, alg._light(info), Timer())
        assert fitted is None or not fitted.verdict.ok


@pytest.mark.parametrize("bad", ["nan", "negative"])
def test_a_fit_without_a_proper_covariance_is_no_pose(bad):
    """A degenerate fit (in a tumbling run's capture a pose ran off to 4e11 m) gives a
    covariance with NaN or negative variances; no precision test may let it through."""
    from types import SimpleNamespace

    from capturekit.core.config.sensing import VerifyConfig
    from capturekit.vision.verify import verify

    stations = 16
    samples = SimpleNamespace(
        inside=np.full((2, 6), stations),
        used=np.full((2, 6), stations),
        across_std=np.full((2, 6), 0.2),
    )
    good = np.diag(np.r_[[1e-6] * 3, [1e-5] * 3])
    fit = SimpleNamespace(
        used=np.ones((2, 6), bool),
        sigma_px=np.full((2, 6), 0.1),
        residual_px=np.full((2, 6), 0.05),
        chi2=12.0,
        dof=6,
        covariance=good,
    )
    assert verify(fit, samples, stations, VerifyConfig()).ok
    broken = good.copy()
    broken[1, 1] = np.nan if bad == "nan" else -1e-6
    v = verify(
        SimpleNamespace(**{**vars(fit), "covariance": broken}), samples, stations, VerifyConfig()
    )
    assert not v.ok and v.detail == "the lines do not determine the pose"
