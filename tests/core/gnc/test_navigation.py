"""The relative-navigation filter on a synthetic truth with the filter's own noise model."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.gnc.navigation import PoseMeasurement, RelativeNavigationFilter
from capturekit.core.spatial.geometry import target_support_frames

GNC_DT, VISION_DT, LATENCY = 0.1, 0.25, 0.5


def _T(R, p):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


class Truth:
    """Base and target drifting and turning at constant rates in an inertial frame."""

    def __init__(self, paper, rng, speed=0.03, rate_deg_s=1.0):
        self.T_base_from_r1 = ArmGeometry.from_config(paper.chaser).T_base_from_r1
        self.T_target_from_r2 = target_support_frames(paper.target).T_points_from_r2
        self.w_b = np.radians(rng.uniform(-0.5, 0.5, 3))
        self.w_t = np.radians(rate_deg_s) * rng.normal(size=3) / np.sqrt(3)
        self.R_b0 = Rotation.from_euler("ZYX", rng.uniform(-5, 5, 3), degrees=True)
        self.R_t0 = Rotation.from_euler("ZYX", rng.uniform(-10, 10, 3), degrees=True)
        self.p_t0 = np.array([4.5, 0.2, -0.1]) + rng.normal(0, 0.1, 3)
        self.v_rel = rng.normal(size=3) * speed / np.sqrt(3)

    def T_r1_from_r2(self, t):
        R_b = (self.R_b0 * Rotation.from_rotvec(self.w_b * t)).as_matrix()
        R_t = (self.R_t0 * Rotation.from_rotvec(self.w_t * t)).as_matrix()
        T_nb = _T(R_b, np.zeros(3))
        T_nt = _T(R_t, self.p_t0 + self.v_rel * t)
        return np.linalg.inv(T_nb @ self.T_base_from_r1) @ T_nt @ self.T_target_from_r2


def _noisy(f, T, rng):
    L = np.linalg.cholesky(f.measurement_covariance(T))
    e = L @ rng.normal(size=6)
    out = T.copy()
    out[:3, 3] += e[:3]
    out[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(e[3:]).as_matrix()
    return out


def fly(paper, seed, duration=30.0, compensate=True, outage=(), outliers=(), nav=None):
    """Run the filter; returns times, pose errors (n, 6), NEES (n,), position 1σ (n, 3)."""
    rng = np.random.default_rng(seed)
    truth = Truth(paper, rng)
    cfg = replace(nav or paper.navigation, latency_compensation=compensate)
    f = RelativeNavigationFilter(cfg, truth.T_base_from_r1, truth.T_target_from_r2, LATENCY, GNC_DT)
    bias = np.radians(cfg.gyro.bias_initial_deg_s) * rng.normal(size=3)
    sigma_g = np.radians(cfg.gyro.noise_density_deg_sqrt_s) / np.sqrt(GNC_DT)
    images = []
    out_t, out_e, out_n, out_s, results = [], [], [], [], []
    n_img = 0
    for k in range(round(duration / GNC_DT) + 1):
        t = k * GNC_DT
        while n_img * VISION_DT <= t + 1e-9:
            t_img = n_img * VISION_DT
            if not any(a <= t_img < b for a, b in outage):
                T = _noisy(f, truth.T_r1_from_r2(t_img), rng)
                if any(a <= t_img < b for a, b in outliers):
                    T[:3, 3] += [0.0, 0.5, 0.0]
                images.append((t_img, T))
            n_img += 1
        gyro = truth.w_b + bias + rng.normal(0, sigma_g, 3)
        f.advance(t, gyro, np.zeros(3))
        while images and images[0][0] + LATENCY <= t + 1e-9:
            t_img, T = images.pop(0)
            results.append((t, f.fuse(PoseMeasurement(t_img, T), t, gyro, np.zeros(3))))
        if not f.initialised:
            continue
        T_est, T_true = f.T_r1_from_r2(), truth.T_r1_from_r2(t)
        e = np.concatenate(
            [
                T_est[:3, 3] - T_true[:3, 3],
                Rotation.from_matrix(T_true[:3, :3].T @ T_est[:3, :3]).as_rotvec(),
            ]
        )
        C = f.pose_covariance()
        out_t.append(t)
        out_e.append(e)
        out_n.append(float(e @ np.linalg.solve(C, e)))
        out_s.append(np.sqrt(np.diag(C)[:3]))
    return np.array(out_t), np.array(out_e), np.array(out_n), np.array(out_s), results


def test_the_covariance_is_consistent_nees(paper):
    """Average NEES over runs and times, after the initial transient, near its 6 dof."""
    nees = np.concatenate([fly(paper, seed)[2][50:] for seed in range(6)])
    assert 3.0 < nees.mean() < 9.0, nees.mean()
    assert np.mean(nees < 16.8) > 0.95  # χ²(6) 99 % point


def test_the_estimate_tracks_below_the_measurement_noise(paper):
    """Filtering 4 Hz poses: the estimate's RMS error well under one measurement's."""
    t, e, _, _, _ = fly(paper, 11)
    late = t > 5.0
    nav = paper.navigation
    # One measurement's 1σ (norm over the axes) at the run's ~4.5 m.
    pos_sigma = np.linalg.norm(nav.position_std_m)
    att_sigma = np.linalg.norm(np.radians(nav.attitude_std_deg))
    pos_rms = np.sqrt(np.mean(np.sum(e[late, :3] ** 2, axis=1)))
    att_rms = np.sqrt(np.mean(np.sum(e[late, 3:] ** 2, axis=1)))
    assert pos_rms < 0.5 * pos_sigma and att_rms < 0.5 * att_sigma, (pos_rms, att_rms)


def test_latency_compensation_removes_the_lag(paper):
    """A target drifting at 3 cm/s: 0.5 s of latency is 15 mm of lag uncompensated."""
    errs = {}
    for comp in (True, False):
        t, e, _, _, _ = fly(paper, 5, compensate=comp)
        errs[comp] = np.sqrt(np.mean(np.sum(e[t > 5, :3] ** 2, axis=1)))
    assert errs[True] < 0.5 * errs[False], errs


def test_coasting_through_an_outage_grows_and_recovers(paper):
    t, e, _, std, _ = fly(paper, 3, outage=[(10.0, 15.0)])
    i_before = np.searchsorted(t, 10.4)
    i_end = np.searchsorted(t, 15.4)
    assert std[i_end].max() > 3 * std[i_before].max()  # uncertainty grew while coasting
    after = t > 20.0
    assert np.linalg.norm(e[after, :3], axis=1).max() < 0.006


def test_outliers_are_gated_and_a_persistent_jump_reinitialises(paper):
    _, e, _, _, results = fly(paper, 4, outliers=[(10.0, 10.3)])
    rejected = [r for _, r in results if not r.accepted]
    assert len(rejected) == 2 and all(r.mahalanobis2 > 100 for r in rejected)
    assert np.abs(e[:, 1]).max() < 0.05  # the 0.5 m outliers never entered the estimate
    # The same jump for longer than max_rejections frames: the filter starts again.
    n = paper.navigation.max_rejections
    _, _, _, _, results = fly(paper, 4, duration=20.0, outliers=[(10.0, 10.0 + 0.25 * (n + 2))])
    assert any(r.reinitialised for t, r in results if t > 10.0)


def test_gate_is_scipy_stats_chi2_quantile(paper):
    from scipy.stats import chi2

    for p in (0.9, 0.99, 0.9999):
        cfg = replace(paper.navigation, gate_probability=p)
        f = RelativeNavigationFilter(cfg, np.eye(4), np.eye(4), LATENCY, GNC_DT)
        assert f._gate == float(chi2.ppf(p, 6))
