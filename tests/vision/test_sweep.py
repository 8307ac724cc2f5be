"""The viewpoint sweep's sampling and statistics (no rendering: bench_vision renders)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.camera.measurement import MeasurementStatus, SupportMeasurement
from capturekit.core.mission.scene import initial_state
from capturekit.core.spatial.frames import transform
from capturekit.io.scenario_file import load_scenario
from capturekit.vision.sweep import (
    SweepConfig,
    model_covariance,
    pose_error_vector,
    sample_viewpoints,
    score_bins,
    viewpoint_scenario,
)


@pytest.fixture(scope="module")
def sampled():
    sc = load_scenario()
    first = initial_state(sc)
    return sc, first, sample_viewpoints(sc, first, SweepConfig(count=200, seed=7))


def test_viewpoints_cover_the_dispersions(sampled):
    sc, first, vps = sampled
    ranges = np.array([v.range_m for v in vps])
    assert ranges.min() >= 1.6 - 1e-9 and ranges.max() <= 8.0 + 1e-9
    assert ranges.max() - ranges.min() > 5.5  # spread over the interval
    noise = np.array([v.noise_scale for v in vps])
    assert noise.min() >= 1.0 and noise.max() <= 2.0
    # The Sun lights the support's front (the face towards the cameras).
    for v in vps:
        s_r1 = np.linalg.inv(first.cameras["base_left"][:3, :3]) @ v.sun_direction_o2
        assert abs(np.linalg.norm(v.sun_direction_o2) - 1.0) < 1e-9 and np.isfinite(s_r1).all()
    # Some viewpoints see the whole support, some do not (lateral offsets to the edges).
    in_view = np.array([v.in_view for v in vps])
    assert 0.2 < in_view.mean() < 0.95
    # Same seed, same viewpoints; another seed, others.
    again = sample_viewpoints(sc, first, SweepConfig(count=5, seed=7))
    pairs = zip(again, vps[:5], strict=True)
    assert all(np.array_equal(a.T_r1_from_r2, b.T_r1_from_r2) for a, b in pairs)
    other = sample_viewpoints(sc, first, SweepConfig(count=5, seed=8))
    assert not np.array_equal(other[0].T_r1_from_r2, vps[0].T_r1_from_r2)


def test_attitudes_within_twenty_degrees_of_nominal(sampled):
    _, _, vps = sampled
    R0 = vps[0].T_r1_from_r2[:3, :3]
    # Each is R_nominal · turn with |turn| per axis ≤ 20°: pairwise within 2 × √3 × 20°.
    angles = [
        math.degrees(Rotation.from_matrix(R0.T @ v.T_r1_from_r2[:3, :3]).magnitude()) for v in vps
    ]
    assert max(angles) < 2 * math.sqrt(3) * 20.0 and max(angles) > 15.0


def test_viewpoint_scenario_scales_the_noise(sampled):
    sc, _, vps = sampled
    v = vps[0]
    sc_v = viewpoint_scenario(sc, v)
    assert sc_v.noise.variance == pytest.approx(sc.noise.variance * v.noise_scale**2)
    assert np.allclose(sc_v.render.sun_direction, v.sun_direction_o2)


def _measured(T_r1_from_r2):
    return SupportMeasurement(MeasurementStatus.OK, T_r1_from_r2, T_r1_from_r2)


def test_score_bins_counts_wrong_poses_and_nees(sampled):
    sc, _, vps = sampled
    nav = sc.navigation
    results = []
    for k, v in enumerate(vps):
        T = v.T_r1_from_r2.copy()
        if k % 10 == 0:  # 10 % wrong by 5 cm
            T[:3, 3] += [0.05, 0.0, 0.0]
        elif k % 10 == 1:
            results.append(SupportMeasurement(MeasurementStatus.NOT_RECOGNISED))
            continue
        results.append(_measured(T))
    bins = score_bins("x", vps, results, nav)
    in_view = sum(b.in_view for b in bins)
    assert in_view == sum(v.in_view for v in vps)
    assert sum(b.viewpoints for b in bins) == len(vps)
    want_wrong = sum(1 for k, v in enumerate(vps) if v.in_view and k % 10 == 0)
    want_lost = sum(1 for k, v in enumerate(vps) if v.in_view and k % 10 == 1)
    assert sum(b.wrong for b in bins) == want_wrong
    assert sum(b.ok for b in bins) == in_view - want_lost
    # Exact poses but the wrong ones: NEES from those alone, depth along the line of sight.
    exact = score_bins("x", vps, [_measured(v.T_r1_from_r2) for v in vps], nav)
    assert all(b.nees_mean == 0.0 and b.depth_rms_mm == 0.0 for b in exact if b.ok)


def test_score_bins_scale_the_errors_by_each_viewpoints_range(sampled):
    """Issue 13's yardsticks: a depth error of 0.1 mm × R² and an attitude error of
    0.1° × R about one axis score 0.1 in every bin, whatever the ranges in it."""
    sc, _, vps = sampled
    results = []
    for v in vps:
        T = v.T_r1_from_r2.copy()
        r = v.range_m
        T[:3, 3] += 1e-4 * r * r * (T[:3, 3] / r)  # along the line of sight
        T[:3, :3] = T[:3, :3] @ Rotation.from_rotvec([0.0, np.radians(0.1 * r), 0.0]).as_matrix()
        results.append(_measured(T))
    for b in score_bins("x", vps, results, sc.navigation):
        if b.ok:
            assert b.depth_rms_per_r2 == pytest.approx(0.1, rel=1e-6)
            assert b.attitude_rms_per_r == pytest.approx((0.0, 0.1, 0.0), abs=1e-9)
            assert 1.0 <= b.position_p99_over_rms < 3.0


def test_pose_error_and_model_covariance():
    sc = load_scenario()
    T_true = transform(np.eye(3), [4.6, 0.0, 0.0])
    turn = Rotation.from_rotvec([0.0, 0.01, 0.0]).as_matrix()
    T_meas = transform(turn, [4.61, 0.0, 0.0])
    e = pose_error_vector(T_meas, T_true)
    assert np.allclose(e, [0.01, 0, 0, 0, 0.01, 0])
    C = model_covariance(sc.navigation, T_true)
    # At the reference range: the configured σ.
    assert np.allclose(np.sqrt(np.diag(C))[:3], sc.navigation.position_std_m)
    C2 = model_covariance(sc.navigation, transform(np.eye(3), [9.2, 0.0, 0.0]))
    assert np.sqrt(C2[0, 0]) == pytest.approx(4 * np.sqrt(C[0, 0]))  # depth as r²


def test_pose_noise_covariance_along_the_line_of_sight():
    from capturekit.core.camera.measurement import PoseNoise

    noise = PoseNoise(1e-3, 1e-4, 3e-4, 2e-4, (0.1, 0.2, 0.3))
    p = np.array([3.0, 4.0, 0.0])  # range 5 m
    C = noise.covariance(transform(np.eye(3), p))
    los = p / 5.0
    assert float(los @ C[:3, :3] @ los) == pytest.approx((1e-3 * 5) ** 2 + (1e-4 * 25) ** 2)
    across = np.array([-0.8, 0.6, 0.0])
    assert float(across @ C[:3, :3] @ across) == pytest.approx(3e-4**2 + (2e-4 * 5) ** 2)
    assert np.allclose(np.degrees(np.sqrt(np.diag(C)[3:])), [0.5, 1.0, 1.5])
    assert np.allclose(C, C.T) and np.all(np.linalg.eigvalsh(C) > 0)
