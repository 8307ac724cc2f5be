"""The algorithms on rendered stereo pairs of the paper's initial state."""

import numpy as np
import pytest

from capturekit.core.camera.measurement import MeasurementStatus
from capturekit.errors import ScenarioError
from capturekit.vision.algorithms import REGISTRY, get_algorithm, register
from tests.vision.conftest import clean_pair, context_for, noisy_pair, pose_error, truth_r1_r2


class ConstantGuess:
    """A user's own algorithm, loaded by import path without editing capturekit."""

    def __init__(self, ctx):
        self.ctx = ctx

    def measure(self, left, right, info=None):
        from capturekit.core.camera.measurement import SupportMeasurement

        return SupportMeasurement(MeasurementStatus.NOT_RECOGNISED, detail="constant")


def test_registry_and_user_algorithms(scene):
    assert {"paper", "subpixel"} <= set(REGISTRY)
    user = get_algorithm("tests.vision.test_algorithms:ConstantGuess")(scene["ctx"])
    assert user.measure(*clean_pair(scene)).detail == "constant"
    with pytest.raises(ScenarioError, match="unknown"):
        get_algorithm("nope")
    with pytest.raises(ScenarioError, match="cannot import"):
        get_algorithm("not_a_module_xyz:Thing")

    @register("test-only")
    class Mine(ConstantGuess):
        pass

    try:
        assert get_algorithm("test-only") is Mine
    finally:
        REGISTRY.pop("test-only")


# Largest pose error of each algorithm at the initial state: position (m), attitude (deg).
ACCURACY = [("paper", 0.06, 10.0), ("subpixel", 0.012, 1.5)]


@pytest.mark.parametrize(("name", "pos_tol", "att_tol"), ACCURACY)
def test_pose_at_the_initial_state(scene, name, pos_tol, att_tol):
    T_true = truth_r1_r2(scene)
    for seed in range(3):
        m = get_algorithm(name)(context_for(scene, "ctx", name)).measure(*noisy_pair(scene, seed))
        assert m.ok, m.detail
        dp, da = pose_error(m.T_r1_from_r2, T_true)
        assert np.abs(dp).max() < pos_tol, (seed, dp)
        assert np.abs(da).max() < att_tol, (seed, da)
        assert np.isfinite(m.corners_xyz).all() and m.timings_ms["triangulate"] >= 0


def test_the_papers_poses_are_too_uncertain_for_the_precision_gate(scene):
    """The paper's Hough corners lie pixels from the model: its pose at the initial state
    has a 1σ of about 2 cm in depth and several degrees (its fitted ``POSE_NOISE``), more
    than the 2 cm and 2° of a wrong pose allow, so the default verification refuses it;
    ``subpixel``'s passes."""
    pair = noisy_pair(scene, 0)
    m = get_algorithm("paper")(scene["ctx"]).measure(*pair)
    assert not m.ok and m.detail.startswith("too uncertain"), m.detail
    assert np.isnan(m.T_r1_from_r2).all()
    assert get_algorithm("subpixel")(scene["ctx"]).measure(*pair).ok


def test_subpixel_tracks_from_frame_to_frame(scene):
    alg = get_algorithm("subpixel")(scene["ctx"])
    first = alg.measure(*noisy_pair(scene, 10))
    second = alg.measure(*noisy_pair(scene, 11))
    assert first.ok and second.ok
    assert "hough" in first.timings_ms and "hough" not in second.timings_ms


@pytest.mark.parametrize("name", ["paper", "subpixel"])
def test_hidden_support_is_never_a_pose(scene, name):
    left, right = noisy_pair(scene, 3)
    u, v = scene["ctx"].pr1_left
    hidden = left.copy()
    hidden[int(v) - 90 : int(v) + 90, int(u) - 120 : int(u) + 120] = 20  # occluded
    m = get_algorithm(name)(scene["ctx"]).measure(hidden, right)
    assert m.status is not MeasurementStatus.OK
    blank = np.full_like(left, 20)  # out of view: nothing in the image
    m = get_algorithm(name)(scene["ctx"]).measure(blank, blank)
    assert m.status is not MeasurementStatus.OK


def _pair_with_noise(scene, sigma, seed):
    """The initial state's clean pair with image noise of standard deviation ``sigma``."""
    from dataclasses import replace

    from capturekit.core.camera.noise import add_noise, frame_rng

    loud = replace(scene["scenario"].noise, variance=sigma**2)
    return [
        add_noise(scene["clean"][cam], loud, frame_rng(seed, 0, i))
        for i, cam in enumerate(("base_left", "base_right"))
    ]


@pytest.mark.parametrize("name", ["paper", "subpixel"])
def test_drowned_in_noise_is_no_pose(scene, name):
    for seed in range(3):
        m = get_algorithm(name)(scene["ctx"]).measure(*_pair_with_noise(scene, 140.0, seed))
        assert m.status is not MeasurementStatus.OK, seed
        assert np.isnan(m.T_r1_from_r2).all(), seed  # no pose to use by mistake


@pytest.mark.parametrize(("name", "pos_tol", "att_tol"), ACCURACY)
def test_at_the_edge_of_the_noise_a_pose_is_right_or_refused(scene, name, pos_tol, att_tol):
    """At σ = 28 grey levels (the paper's 20 is 400 of variance) some of these pairs are
    recognised and some are not: every recognised one is as accurate as at the paper's
    noise, none is a wrong pose."""
    T_true = truth_r1_r2(scene)
    recognised = 0
    seeds = range(10)
    for seed in seeds:
        ctx = context_for(scene, "ctx", name)
        m = get_algorithm(name)(ctx).measure(*_pair_with_noise(scene, 28.0, seed))
        if not m.ok:
            continue
        recognised += 1
        dp, da = pose_error(m.T_r1_from_r2, T_true)
        assert np.abs(dp).max() < pos_tol, (seed, dp)
        assert np.abs(da).max() < att_tol, (seed, da)
    assert 0 < recognised < len(seeds)


def test_side_wall_correction_removes_the_thickness_bias(scene):
    """On the clean image of the initial state the side walls the cameras see move the
    bars' edges (vision/walls.py): with the wall model the subpixel pose is within 1 mm and
    0.1° in x and ψ1; the same lines fitted to the front faces' edges alone are 5 mm and 1°
    off, and the model check refuses them."""
    from dataclasses import replace

    from capturekit.vision.model_fit import model_lines
    from capturekit.vision.pose import Timer
    from capturekit.vision.subpixel import SubpixelAlgorithm

    pair = clean_pair(scene)
    T_true = truth_r1_r2(scene)
    with_walls = get_algorithm("subpixel")(scene["ctx"]).measure(*pair)
    assert with_walls.ok, with_walls.detail
    dp, da = pose_error(with_walls.T_r1_from_r2, T_true)
    assert abs(dp[0]) < 1e-3 and abs(da[0]) < 0.1
    alg = SubpixelAlgorithm(replace(scene["ctx"], illumination=None))
    lines = model_lines(alg.model, T_true, None)
    fitted = alg._fit_round(tuple(pair), T_true, lines, Timer(), iterations=3)
    assert fitted is not None
    dp0, da0 = pose_error(fitted.fit.T_r1_from_r2, T_true)
    assert abs(dp0[0]) > 5e-3 and abs(da0[0]) > 1.0
    assert not fitted.verdict.ok and "from the model's" in fitted.verdict.detail


def test_outer_corners_rebuilt_from_the_inner_triangle(scene):
    from capturekit.core.spatial.frames import transform_from_pose
    from capturekit.core.spatial.geometry import target_corner_points
    from capturekit.vision.pose import outer_from_inner

    P = target_corner_points(scene["scenario"].target)
    T = transform_from_pose([1.0, -2.0, 3.0], [30.0, -20.0, 70.0])
    P = P @ T[:3, :3].T + T[:3, 3]
    garbage = P.copy()
    garbage[0::2] = 0.0
    rebuilt = outer_from_inner(garbage, scene["ctx"].corner_pair_distances_m)
    np.testing.assert_allclose(rebuilt, P, atol=1e-12)


def test_close_range_measured_from_the_inner_triangle():
    """Approaching the desired rendezvous pose, the outer corners leave the images; the
    tracked pose still comes, from the inner triangle and the known bar width."""
    from capturekit.core.camera.calibration import true_calibration
    from capturekit.core.camera.noise import add_noise, frame_rng
    from capturekit.core.mission.scene import initial_state
    from capturekit.io.scenario_file import load_scenario
    from capturekit.render.renderer import Renderer
    from capturekit.vision.context import vision_context

    def at(distance):
        # R1 `distance` in front of R2, attitudes aligned (Eq. 49 at 1.6 m).
        return load_scenario(
            None,
            [
                f"chaser.initial.position=[{-distance - 0.75}, 0.75, 0.0]",
                "chaser.initial.attitude_deg=[0.0, 0.0, 0.0]",
                "target.initial.attitude_deg=[0.0, 0.0, 0.0]",
            ],
        )

    renderer, alg = None, None
    # 2 cm per frame, as the approach moves between 4 Hz images near the end, on to 1.5 m
    # (the paper run overshoots to 1.56 m with the support off-centre).
    for k, distance in enumerate(np.round(np.arange(3.0, 1.4999, -0.02), 3)):
        sc = at(distance)
        state = initial_state(sc)
        renderer = renderer or Renderer(sc)
        pair = [
            add_noise(renderer.render_state(state, cam), sc.noise, frame_rng(5, k, i))
            for i, cam in enumerate(("base_left", "base_right"))
        ]
        if alg is None:
            alg = get_algorithm("subpixel")(vision_context(sc, true_calibration(sc), state))
        m = alg.measure(*pair)
        assert m.ok, (distance, m.detail)
    renderer.release()
    outside = (m.corners_left_uv < 0) | (m.corners_left_uv > 511)
    outside |= (m.corners_right_uv < 0) | (m.corners_right_uv > 511)
    assert outside[0::2].any() and not outside[1::2].any()  # outer corners out, inner in
    scene = {"scenario": sc, "state": state, "T_target": state.bodies["target"]}
    dp, da = pose_error(m.T_r1_from_r2, truth_r1_r2(scene))
    assert np.abs(dp).max() < 0.005 and np.abs(da).max() < 0.5
