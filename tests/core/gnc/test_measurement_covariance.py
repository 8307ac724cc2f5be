"""The navigation filter with each measurement's own 6×6 covariance: used in the update and
in the χ² gate, the configured model where a measurement has none, and a consistent NEES
over an approach on a synthetic truth whatever the measurements' noise level."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from capturekit.core.camera.measurement import PoseNoise
from capturekit.core.config.scenario import MeasurementNoise
from capturekit.core.gnc.navigation import (
    PoseMeasurement,
    RelativeNavigationFilter,
    vision_measurement_covariance,
)
from tests.core.gnc.test_navigation import GNC_DT, LATENCY, VISION_DT, Truth

# The subpixel algorithm's fitted 1σ (``vision.algorithms``): its range and line-of-sight
# structure differs from the configured diagonal model.
SUBPIXEL = PoseNoise(8e-4, 1e-4, 4e-4, 5e-5, (0.06, 0.2, 0.2))


def _filter(paper, mode=MeasurementNoise.MEASUREMENT):
    nav = replace(paper.navigation, measurement_noise=mode)
    truth = Truth(paper, np.random.default_rng(0))
    return RelativeNavigationFilter(
        nav, truth.T_base_from_r1, truth.T_target_from_r2, LATENCY, GNC_DT
    ), truth


def test_the_measurements_covariance_is_used_where_it_has_one(paper):
    f, truth = _filter(paper)
    T = truth.T_r1_from_r2(0.0)
    C = SUBPIXEL.covariance(T)
    model = vision_measurement_covariance(paper.navigation, T)
    np.testing.assert_array_equal(f.measurement_covariance(T, C), C)
    np.testing.assert_array_equal(f.measurement_covariance(T, None), model)
    for bad in (np.full((6, 6), np.nan), np.zeros((6, 6)), np.eye(3), -np.eye(6)):
        np.testing.assert_array_equal(f.measurement_covariance(T, bad), model)
    f_model, _ = _filter(paper, MeasurementNoise.MODEL)
    np.testing.assert_array_equal(f_model.measurement_covariance(T, C), model)


def _one_update(f, truth, offset_m, covariance):
    """Initialise on the truth, then fuse a pose ``offset_m`` off along Σ_R1's y: the
    estimate's move and the fusion's verdict."""
    T0 = truth.T_r1_from_r2(0.0)
    f.advance(0.0, np.zeros(3), np.zeros(3))
    f.fuse(PoseMeasurement(0.0, T0), 0.0, np.zeros(3), np.zeros(3))
    f.advance(GNC_DT, np.zeros(3), np.zeros(3))
    T1 = T0.copy()
    T1[1, 3] += offset_m
    res = f.fuse(PoseMeasurement(GNC_DT, T1, covariance), GNC_DT, np.zeros(3), np.zeros(3))
    return f.T_r1_from_r2()[1, 3] - T0[1, 3], res


def test_the_update_and_the_gate_weigh_by_the_measurements_covariance(paper):
    T = Truth(paper, np.random.default_rng(0)).T_r1_from_r2(0.0)
    model = vision_measurement_covariance(paper.navigation, T)
    sigma_model = np.sqrt(model[1, 1])
    offset = 3.0 * sigma_model
    moves = {}
    for name, scale in (("tight", 0.05), ("loose", 20.0)):
        f, truth = _filter(paper)
        moves[name], res = _one_update(f, truth, offset, model * scale**2)
        assert res.accepted
    # A tight measurement pulls the estimate (whose position has grown uncertain with its
    # velocity's over the step) nearly all the way, a loose one hardly.
    assert moves["tight"] > 0.95 * offset and abs(moves["loose"]) < 0.1 * offset
    # The gate, on a 6 cm jump: an outlier by the model's covariance, not for a measurement
    # whose own σ is 20 times the model's; the distance orders as the covariances do.
    d2 = {}
    for name, C in (("tight", model / 400.0), ("model", None), ("loose", model * 400.0)):
        f, truth = _filter(paper)
        _, res = _one_update(f, truth, 0.06, C)
        d2[name] = res.mahalanobis2
        assert res.accepted is (name == "loose"), (name, res)
    assert d2["tight"] > d2["model"] > 5.0 * d2["loose"]


def approach(
    paper,
    seed,
    noise_scale,
    mode=MeasurementNoise.MEASUREMENT,
    duration=40.0,
    handed_scale=None,
    window=None,
):
    """NEES (n,) of the filter over an approach from ~5 m to ~2 m: poses drawn from
    ``noise_scale`` × the subpixel covariance (1σ) at their range, handed with
    ``handed_scale`` × it (default: the same, their true covariance); ``window``: the
    filter's ``noise_scale_window`` (default: the scenario's)."""
    rng = np.random.default_rng(seed)
    truth = Truth(paper, rng)
    truth.p_t0 = np.array([5.0, 0.2, -0.1]) + rng.normal(0, 0.1, 3)
    truth.v_rel = np.array([-0.08, 0.004, 0.002])  # closing at 8 cm/s
    handed = noise_scale if handed_scale is None else handed_scale
    cfg = replace(paper.navigation, measurement_noise=mode)
    if window is not None:
        cfg = replace(cfg, noise_scale_window=window)
    f = RelativeNavigationFilter(cfg, truth.T_base_from_r1, truth.T_target_from_r2, LATENCY, GNC_DT)
    bias = np.radians(cfg.gyro.bias_initial_deg_s) * rng.normal(size=3)
    sigma_g = np.radians(cfg.gyro.noise_density_deg_sqrt_s) / np.sqrt(GNC_DT)
    images, nees, n_img = [], [], 0
    for k in range(round(duration / GNC_DT) + 1):
        t = k * GNC_DT
        while n_img * VISION_DT <= t + 1e-9:
            T = truth.T_r1_from_r2(n_img * VISION_DT)
            C = SUBPIXEL.covariance(T) * noise_scale**2
            e = np.linalg.cholesky(C) @ rng.normal(size=6)
            meas = T.copy()
            meas[:3, 3] += e[:3]
            meas[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(e[3:]).as_matrix()
            images.append(PoseMeasurement(n_img * VISION_DT, meas, C * (handed / noise_scale) ** 2))
            n_img += 1
        gyro = truth.w_b + bias + rng.normal(0, sigma_g, 3)
        f.advance(t, gyro, np.zeros(3))
        while images and images[0].image_time_s + LATENCY <= t + 1e-9:
            f.fuse(images.pop(0), t, gyro, np.zeros(3))
        if f.initialised and t > 5.0:
            T_est, T_true = f.T_r1_from_r2(), truth.T_r1_from_r2(t)
            err = np.concatenate(
                [
                    T_est[:3, 3] - T_true[:3, 3],
                    Rotation.from_matrix(T_true[:3, :3].T @ T_est[:3, :3]).as_rotvec(),
                ]
            )
            nees.append(float(err @ np.linalg.solve(f.pose_covariance(), err)))
    return np.array(nees)


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10_000), noise_scale=st.floats(0.3, 3.0))
def test_nees_is_consistent_over_the_approach_whatever_the_noise(paper, seed, noise_scale):
    """Mean NEES within [0.5, 2] × 6 dof (two runs), measurements 0.3–3 × the subpixel
    algorithm's covariance, each handed its own."""
    nees = np.concatenate([approach(paper, seed + i, noise_scale) for i in range(2)])
    assert 3.0 <= nees.mean() <= 12.0, nees.mean()


@pytest.mark.parametrize("noise_scale", [0.3, 3.0])
def test_the_configured_model_alone_is_not_consistent_there(paper, noise_scale):
    """The same approaches fused with the configured model instead, R as given (no scale
    matched): the NEES leaves the band, below for quiet measurements, above for noisy ones
    (what each measurement's covariance fixes)."""
    nees = np.concatenate(
        [approach(paper, 100 + i, noise_scale, MeasurementNoise.MODEL, window=0) for i in range(2)]
    )
    if noise_scale < 1.0:
        assert nees.mean() < 3.0, nees.mean()
    else:
        assert nees.mean() > 12.0, nees.mean()


def test_a_too_large_covariance_is_matched_by_the_innovations(paper):
    """Poses handed a covariance 2.5 times (σ) too large — the vision's fitted model is
    about that in the paper's case (docs/closed-loop.md): as given, the NEES falls below the
    band; with the scale matched to the innovations it is back in it. (Too small a
    covariance gates good poses out before the window fills; the scale's own test covers
    that direction.)"""
    as_given, matched = (
        np.concatenate(
            [approach(paper, 200 + i, 1.0, handed_scale=2.5, window=w) for i in range(2)]
        ).mean()
        for w in (0, 40)
    )
    assert as_given < 3.0, as_given
    assert 3.0 <= matched <= 12.0, matched


def test_the_scale_is_the_ratio_of_the_innovations_to_the_given_covariance():
    from capturekit.core.gnc.noise_scale import MeasurementNoiseScale

    rng = np.random.default_rng(4)
    for k in (0.2, 1.0, 5.0):
        ns = MeasurementNoiseScale(400, (0.1, 10.0))
        for _ in range(400):
            A = rng.normal(size=(6, 6))
            R = A @ A.T + 0.5 * np.eye(6)
            B = rng.normal(size=(6, 6)) * 0.3
            HPHt = B @ B.T
            r = np.linalg.cholesky(HPHt + k * R) @ rng.normal(size=6)
            ns.add(r, HPHt, R)
        assert ns.scale == pytest.approx(k, rel=0.15)
    ns = MeasurementNoiseScale(40, (0.5, 2.0))
    for _ in range(40):
        ns.add(rng.normal(size=6) * 10.0, np.zeros((6, 6)), np.eye(6))
    assert ns.scale == 2.0  # clipped at its bound
    off = MeasurementNoiseScale(0, (0.1, 10.0))
    off.add(np.ones(6) * 100, np.zeros((6, 6)), np.eye(6))
    assert off.scale == 1.0
