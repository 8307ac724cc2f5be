import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from capturekit.core.mission.metrics import ErrorSummary, pose_errors, speed_score
from capturekit.core.spatial.frames import transform_from_pose


@settings(max_examples=30)
@given(st.tuples(*[st.floats(-0.1, 0.1)] * 3), st.tuples(*[st.floats(-2.0, 2.0)] * 3))
def test_pose_errors_recover_the_offset(dp, dpsi):
    T_true = transform_from_pose([4.6, 0.7, 0.7], [6.5, -7.4, 11.6])
    T_meas = transform_from_pose(np.add([4.6, 0.7, 0.7], dp), np.add([6.5, -7.4, 11.6], dpsi))
    e = pose_errors(T_meas[None], T_true[None])[0]
    np.testing.assert_allclose(e, [*dp, *dpsi], atol=1e-9)


def test_euler_errors_wrap_at_180():
    a = transform_from_pose([1, 0, 0], [179.5, 0, 0])
    b = transform_from_pose([1, 0, 0], [-179.5, 0, 0])
    assert abs(pose_errors(a[None], b[None])[0, 3] + 1.0) < 1e-9


def test_speed_score_and_summary():
    T = transform_from_pose([10.0, 0, 0], [0, 0, 0])
    T2 = transform_from_pose([10.1, 0, 0], [0, 0, np.degrees(0.02)])
    np.testing.assert_allclose(speed_score(T2[None], T[None]), [0.02 + 0.01])
    s = ErrorSummary.of([[1.0, -2.0], [-1.0, 2.0], [3.0, 0.0]])
    np.testing.assert_allclose(s.mean, [1.0, 0.0])
    np.testing.assert_allclose(s.rms, [np.sqrt(11 / 3), np.sqrt(8 / 3)])
    assert s.n == 3 and ErrorSummary.of(np.zeros((0, 6))).n == 0


def test_nees_bounds_are_scipy_stats_chi2_quantiles():
    """nees_summary takes χ² quantiles from scipy.special (no scipy.stats import): the same
    numbers as scipy.stats.chi2.ppf, bit for bit."""
    from scipy.stats import chi2

    from capturekit.core.mission.metrics import nees_summary

    rng = np.random.default_rng(4)
    for n in (1, 7, 91, 568):
        x = rng.chisquare(6, n)
        s = nees_summary(x, np.ones(n, dtype=bool), 6)
        assert s.lower == float(chi2.ppf(0.025, 6 * n) / n)
        assert s.upper == float(chi2.ppf(0.975, 6 * n) / n)
        assert s.fraction_within_95 == float(np.mean(x <= chi2.ppf(0.95, 6)))
