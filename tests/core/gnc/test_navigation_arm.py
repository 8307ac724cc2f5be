"""The navigation filter with the arm moving and the base left free (the separated
capture): the base's translation the arm induces predicted from the chaser's own model and
joint readings (``advance``'s ``arm_offset``) keeps the filter consistent; without it the
filter's motion model is wrong by centimetres."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.arm.momentum import MomentumModel, chaser_cm_offset
from capturekit.core.gnc.navigation import PoseMeasurement, RelativeNavigationFilter
from capturekit.core.spatial.geometry import target_support_frames

GNC_DT, VISION_DT, LATENCY, REACH_S = 0.1, 0.25, 0.5, 8.0


def _T(R, p):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


class FreeBaseTruth:
    """The chaser's CM drifting uniformly, its base turning at a constant rate, the arm
    swinging through tens of degrees over ``REACH_S`` (a smooth rest-to-rest profile): the
    base CM is where momentum conservation puts it, r_cm − R_b c(Θ)."""

    def __init__(self, paper, rng):
        self.model = MomentumModel(paper.chaser)
        self.T_base_from_r1 = ArmGeometry.from_config(paper.chaser).T_base_from_r1
        self.T_target_from_r2 = target_support_frames(paper.target).T_points_from_r2
        self.q0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
        self.dq = np.radians([50.0, -40.0, 45.0, 30.0, -30.0, 40.0]) * rng.uniform(0.8, 1.2, 6)
        self.w_b = np.radians(rng.uniform(-0.3, 0.3, 3))
        self.R_b0 = Rotation.from_euler("ZYX", rng.uniform(-5, 5, 3), degrees=True)
        self.R_t0 = Rotation.from_euler("ZYX", rng.uniform(-10, 10, 3), degrees=True)
        self.w_t = np.radians(0.3) * rng.normal(size=3)
        self.p_t0 = np.array([2.2, 0.1, -0.1]) + rng.normal(0, 0.05, 3)
        self.v_cm = rng.normal(size=3) * 0.005

    def joints(self, t):
        s = min(max(t / REACH_S, 0.0), 1.0)
        q = self.q0 + self.dq * 0.5 * (1.0 - np.cos(np.pi * s))
        qd = self.dq * 0.5 * np.pi / REACH_S * np.sin(np.pi * s) if 0.0 < s < 1.0 else 0 * q
        return q, qd

    def offset(self, t):
        return chaser_cm_offset(self.model, *self.joints(t))

    def T_nb(self, t):
        R_b = (self.R_b0 * Rotation.from_rotvec(self.w_b * t)).as_matrix()
        c, _ = self.offset(t)
        return _T(R_b, self.v_cm * t - R_b @ c)

    def T_r1_from_r2(self, t):
        R_t = (self.R_t0 * Rotation.from_rotvec(self.w_t * t)).as_matrix()
        T_nt = _T(R_t, self.p_t0)
        return np.linalg.inv(self.T_nb(t) @ self.T_base_from_r1) @ T_nt @ self.T_target_from_r2


def fly(paper, seed, arm_model, duration=14.0):
    """NEES (n,) of the 6-dof pose after the first 3 s, and the base's largest shift from
    where a uniformly drifting base would be."""
    rng = np.random.default_rng(seed)
    truth = FreeBaseTruth(paper, rng)
    cfg = paper.navigation
    f = RelativeNavigationFilter(cfg, truth.T_base_from_r1, truth.T_target_from_r2, LATENCY, GNC_DT)
    bias = np.radians(cfg.gyro.bias_initial_deg_s) * rng.normal(size=3)
    sigma_g = np.radians(cfg.gyro.noise_density_deg_sqrt_s) / np.sqrt(GNC_DT)
    images, nees, n_img = [], [], 0
    for k in range(round(duration / GNC_DT) + 1):
        t = k * GNC_DT
        while n_img * VISION_DT <= t + 1e-9:
            t_img = n_img * VISION_DT
            T = truth.T_r1_from_r2(t_img)
            e = np.linalg.cholesky(f.measurement_covariance(T)) @ rng.normal(size=6)
            T[:3, 3] += e[:3]
            T[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(e[3:]).as_matrix()
            images.append((t_img, T))
            n_img += 1
        gyro = truth.w_b + bias + rng.normal(0, sigma_g, 3)
        f.advance(t, gyro, np.zeros(3), truth.offset(t) if arm_model else None)
        while images and images[0][0] + LATENCY <= t + 1e-9:
            t_img, T = images.pop(0)
            f.fuse(PoseMeasurement(t_img, T), t, gyro, np.zeros(3))
        if not f.initialised or t < 3.0:
            continue
        T_est, T_true = f.T_r1_from_r2(), truth.T_r1_from_r2(t)
        err = np.concatenate(
            [
                T_est[:3, 3] - T_true[:3, 3],
                Rotation.from_matrix(T_true[:3, :3].T @ T_est[:3, :3]).as_rotvec(),
            ]
        )
        nees.append(float(err @ np.linalg.solve(f.pose_covariance(), err)))
    c0, _ = truth.offset(0.0)
    shift = max(np.linalg.norm(truth.offset(t)[0] - c0) for t in np.linspace(0, duration, 61))
    return np.array(nees), shift


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_arm_model_keeps_the_filter_consistent_with_a_free_base(paper, seed):
    nees, shift = fly(paper, seed, arm_model=True)
    assert shift > 0.02  # the arm moves the base by centimetres
    assert 0.5 * 6 < nees.mean() < 2.0 * 6, nees.mean()
    assert np.mean(nees < 16.8) > 0.9  # χ²(6) 99 % point
    without, _ = fly(paper, seed, arm_model=False)
    assert without.mean() > 3.0 * nees.mean(), (without.mean(), nees.mean())


def test_a_constant_arm_offset_changes_nothing_of_the_estimate(paper):
    """The arm held still: the state is about the chaser's CM, the output pose the base's;
    with a constant offset the outputs match those without one (to the ω × c transport
    term of a slowly turning base)."""
    rng = np.random.default_rng(5)
    truth = FreeBaseTruth(paper, rng)
    cfg = paper.navigation
    out = []
    for offset in (None, truth.offset(0.0)):
        f = RelativeNavigationFilter(
            cfg, truth.T_base_from_r1, truth.T_target_from_r2, LATENCY, GNC_DT
        )
        f.advance(0.0, np.zeros(3), np.zeros(3), offset)
        f.fuse(PoseMeasurement(0.0, truth.T_r1_from_r2(0.0)), 0.0, np.zeros(3), np.zeros(3))
        for k in range(1, 11):
            f.advance(k * GNC_DT, np.zeros(3), np.zeros(3), offset)
        out.append(f.T_r1_from_r2())
    np.testing.assert_allclose(out[0], out[1], atol=1e-12)


def test_the_gnc_hands_the_filter_the_arm_offset_of_its_encoders(paper):
    """``ClosedLoopGNC.update`` with the encoders' reading: the filter's offset is the
    chaser's CM from that reading; without a reading (or with the model off) none."""
    from dataclasses import replace

    from capturekit.core.gnc.closed_loop import ClosedLoopGNC
    from capturekit.core.gnc.readings import ArmReadings, GyroReading

    class NoImages:
        def arrivals(self, time_s):
            return []

    T1 = ArmGeometry.from_config(paper.chaser).T_base_from_r1
    T2 = target_support_frames(paper.target).T_points_from_r2
    q = np.radians(paper.chaser.arm.initial_joint_angles_deg) + 0.3
    qd = np.full(6, 0.05)
    want = chaser_cm_offset(MomentumModel(paper.chaser), q, qd)
    for enabled in (True, False):
        sc = replace(paper, navigation=replace(paper.navigation, arm_motion_model=enabled))
        gnc = ClosedLoopGNC(sc, NoImages(), T1, T2, 1000.0, np.eye(3))
        gnc.update(GyroReading(0.0, np.zeros(3)))
        assert not np.any(gnc.filter.arm_offset_at(0.0)[0])
        gnc.update(GyroReading(0.1, np.zeros(3)), ArmReadings(0.1, q, qd))
        got = gnc.filter.arm_offset_at(0.1)
        if enabled:
            np.testing.assert_allclose(got[0], want[0], atol=1e-15)
            np.testing.assert_allclose(got[1], want[1], atol=1e-15)
            assert np.linalg.norm(want[1]) > 1e-4
        else:
            assert not np.any(got[0]) and not np.any(got[1])
