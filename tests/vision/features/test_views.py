"""The viewpoints of a feature and the scores of a feature algorithm on them (no OpenGL)."""

import math

import numpy as np
import pytest

from capturekit.core.camera.feature_measurement import UNOBSERVED_VARIANCE_RAD2, FeatureMeasurement
from capturekit.core.camera.measurement import MeasurementStatus
from capturekit.core.spatial.frames import invert_transform, transform
from capturekit.core.target.features import feature_named
from capturekit.io.scenario_file import load_scenario
from capturekit.vision.features.views import (
    FeatureViewConfig,
    feature_error,
    sample_views,
    score_views,
)
from tests.conftest import REPO

CONFIG = FeatureViewConfig(per_bin=8, seed=7)


@pytest.fixture(scope="module")
def ring_views():
    sc = load_scenario(REPO / "pipelines" / "paf-ring.toml")
    f = feature_named(sc.target, "paf")
    first, views = sample_views(sc, f, CONFIG)
    return sc, f, first, views


def test_views_are_seeded_and_in_their_bins(ring_views):
    sc, f, _first, views = ring_views
    again = sample_views(sc, f, CONFIG)[1]
    assert all(
        np.array_equal(a.T_r1_from_feature, b.T_r1_from_feature)
        for a, b in zip(views, again, strict=True)
    )
    assert len(views) == 8 * (len(CONFIG.range_bins_m) - 1)
    ranges = np.array([v.range_m for v in views]).reshape(-1, 8)
    for k, (lo, hi) in enumerate(
        zip(CONFIG.range_bins_m[:-1], CONFIG.range_bins_m[1:], strict=True)
    ):
        assert np.all((ranges[k] >= lo - 0.2) & (ranges[k] <= hi + 0.2))  # from the rig's centre
    T_bf = f.T_body_from_feature(sc.target.body_size)
    T_o2_from_r1 = views[0].T_o2_from_target @ T_bf @ invert_transform(views[0].T_r1_from_feature)
    for v in views:
        los = v.T_r1_from_feature[:3, 3] / v.range_m
        tilt = math.degrees(math.acos(-los @ v.T_r1_from_feature[:3, 2]))
        assert tilt <= CONFIG.tilt_deg + 5.0  # from the rig's centre, not Σ_R1's origin
        # The target carries the feature: its pose follows the feature's placement.
        np.testing.assert_allclose(
            v.T_o2_from_target @ T_bf, T_o2_from_r1 @ v.T_r1_from_feature, atol=1e-9
        )
        z_o2 = T_o2_from_r1[:3, :3] @ v.T_r1_from_feature[:3, 2]
        assert v.sun_direction_o2 @ z_o2 >= CONFIG.min_sun_incidence_cos - 1e-12
    near, far = views[0], views[-1]
    assert near.visible_fraction < 1.0 and far.visible_fraction == 1.0  # 1.2 m ring at 1.5 m


def measurement(T, unobserved=(False, False, True)):
    cov = np.diag([1e-6, 1e-6, 1e-6, 1e-6, 1e-6, UNOBSERVED_VARIANCE_RAD2])
    return FeatureMeasurement(MeasurementStatus.OK, "paf", T, T, cov, unobserved)


def test_the_error_ignores_the_roll_about_an_unobserved_axis(ring_views):
    T = ring_views[3][0].T_r1_from_feature
    roll = transform(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), [0, 0, 0])
    np.testing.assert_allclose(feature_error(measurement(T @ roll), T), 0.0, atol=1e-12)
    tilt = transform(
        np.array(
            [
                [1.0, 0.0, 0.0],
                [0.0, math.cos(0.01), -math.sin(0.01)],
                [0.0, math.sin(0.01), math.cos(0.01)],
            ]
        ),
        [0.001, 0.0, 0.0],
    )
    e = feature_error(measurement(T @ tilt @ roll), T)
    assert np.linalg.norm(e[3:]) == pytest.approx(0.01, rel=1e-9)
    assert np.linalg.norm(e[:3]) == pytest.approx(0.001, rel=1e-9)
    # Fully observed: the roll counts.
    assert np.linalg.norm(feature_error(measurement(T @ roll, (False,) * 3), T)[3:]) > 1.5


def test_scores_count_recognition_and_wrong_poses(ring_views):
    views = ring_views[3]
    off = transform(np.eye(3), [0.03, 0.0, 0.0])
    results = []
    for k, v in enumerate(views):
        if k % 4 == 0:
            results.append(FeatureMeasurement(MeasurementStatus.NOT_RECOGNISED))
        elif k % 4 == 1:
            results.append(measurement(v.T_r1_from_feature @ off))  # 3 cm off: wrong
        else:
            results.append(measurement(v.T_r1_from_feature))
    bins = score_views("ring", views, results, [2.0] * len(views), CONFIG.range_bins_m)
    for b in bins:
        assert (b.viewpoints, b.ok, b.wrong) == (8, 6, 2)
        assert b.recognition == pytest.approx(0.75) and b.wrong_rate == pytest.approx(1 / 3)
        assert b.nees_dof == 5 and b.ms_median == 2.0
        assert b.position_p99_mm == pytest.approx(30.0, rel=1e-6)


def test_a_booms_views_are_broadside_and_binned_by_their_aim():
    """A boom is seen across the line of sight (turned towards the rig by up to tilt_deg),
    the line of sight through it 55-90 % of its length from the root, the bin that point's
    range; the other kinds' views are those of before (the same draws)."""
    from capturekit.vision.features.views import BOOM_AIM_FRACTION

    sc = load_scenario(REPO / "pipelines" / "boom.toml")
    f = feature_named(sc.target, "antenna_boom")
    _first, views = sample_views(sc, f, CONFIG)
    length = f.dimensions.length
    for v in views:
        T = v.T_r1_from_feature
        z = T[:3, 2]
        # The aim point on the axis: its range is the bin's; Σ_F (the root) behind it.
        s = np.linspace(0.0, length, 2001)
        pts = T[:3, 3][None] + s[:, None] * z[None]
        k = int(np.argmin(np.abs(np.linalg.norm(pts, axis=1) - v.range_m)))
        assert BOOM_AIM_FRACTION[0] - 0.05 <= s[k] / length <= BOOM_AIM_FRACTION[1] + 0.05
        los = pts[k] / np.linalg.norm(pts[k])
        across = math.degrees(math.asin(min(1.0, abs(float(los @ z)))))
        assert across <= CONFIG.tilt_deg + 5.0
    ranges = np.array([v.range_m for v in views]).reshape(-1, 8)
    for k, (lo, hi) in enumerate(
        zip(CONFIG.range_bins_m[:-1], CONFIG.range_bins_m[1:], strict=True)
    ):
        assert np.all((ranges[k] >= lo) & (ranges[k] <= hi))
