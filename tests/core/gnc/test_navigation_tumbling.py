"""The filter on a torque-free tumbling target (``navigation.target_rotation_model``): with
Euler's equations of the target's inertia the prediction through a long loss of poses (the
support unlit for a minute) stays within a few degrees, where the constant-rate model's
drifts by tens; its NEES stays consistent while poses come."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from capturekit.core.config.records import inertia_matrix
from capturekit.core.config.scenario import TargetRotationModel
from capturekit.core.gnc.navigation import PoseMeasurement, RelativeNavigationFilter
from tests.core.gnc.test_navigation import _T, GNC_DT, LATENCY, VISION_DT, _noisy
from tests.core.gnc.test_navigation import Truth as _Frames

TRACK_S, LOST_S = 20.0, 60.0  # poses for 20 s, then none for 60 s


class TumblingTruth:
    """A base at rest and a target tumbling torque-free (Euler's equations integrated to
    1e-10), drifting at constant relative velocity."""

    def __init__(self, paper, rng, rate_deg_s):
        frames = _Frames(paper, rng)
        self.T_base_from_r1, self.T_target_from_r2 = frames.T_base_from_r1, frames.T_target_from_r2
        J = inertia_matrix(paper.target.moments, paper.target.products)
        w0 = np.radians(rate_deg_s) * rng.normal(size=3) / np.sqrt(3.0)
        q0 = Rotation.from_euler("ZYX", rng.uniform(-10, 10, 3), degrees=True).as_quat()

        def f(_t, y):
            q, w = y[:4], y[4:]
            x, yq, z, s = q
            # q̇ = ½ q ⊗ (0, ω), scipy's (x, y, z, w) order.
            dq = 0.5 * np.array(
                [
                    s * w[0] + yq * w[2] - z * w[1],
                    s * w[1] + z * w[0] - x * w[2],
                    s * w[2] + x * w[1] - yq * w[0],
                    -x * w[0] - yq * w[1] - z * w[2],
                ]
            )
            return np.concatenate([dq, np.linalg.solve(J, -np.cross(w, J @ w))])

        T_end = TRACK_S + LOST_S + 1.0
        self._sol = solve_ivp(
            f, (0.0, T_end), np.concatenate([q0, w0]), rtol=1e-10, atol=1e-12, dense_output=True
        )
        self.p0 = np.array([4.5, 0.2, -0.1]) + rng.normal(0, 0.1, 3)
        self.v = rng.normal(size=3) * 0.01

    def T_r1_from_r2(self, t):
        y = self._sol.sol(t)
        T_nt = _T(
            Rotation.from_quat(y[:4] / np.linalg.norm(y[:4])).as_matrix(), self.p0 + self.v * t
        )
        return np.linalg.inv(self.T_base_from_r1) @ T_nt @ self.T_target_from_r2


def _fly(paper, seed, model):
    """(attitude error at the end of the loss, deg; NEES while tracking)."""
    rng = np.random.default_rng(seed)
    truth = TumblingTruth(paper, rng, rate_deg_s=1.5)
    nav = replace(paper.navigation, target_rotation_model=model, target_rate_noise=1e-4)
    J = inertia_matrix(paper.target.moments, paper.target.products)
    f = RelativeNavigationFilter(
        nav, truth.T_base_from_r1, truth.T_target_from_r2, LATENCY, GNC_DT, target_inertia=J
    )
    images, nees, n_img = [], [], 0
    for k in range(round((TRACK_S + LOST_S) / GNC_DT) + 1):
        t = k * GNC_DT
        while n_img * VISION_DT <= min(t, TRACK_S) + 1e-9:
            t_img = n_img * VISION_DT
            images.append((t_img, _noisy(f, truth.T_r1_from_r2(t_img), rng)))
            n_img += 1
        f.advance(t, np.zeros(3), np.zeros(3))
        while images and images[0][0] + LATENCY <= t + 1e-9:
            t_img, T = images.pop(0)
            f.fuse(PoseMeasurement(t_img, T), t, np.zeros(3), np.zeros(3))
        if f.initialised and 8.0 < t <= TRACK_S:
            T_est, T_true = f.T_r1_from_r2(), truth.T_r1_from_r2(t)
            e = np.concatenate(
                [
                    T_est[:3, 3] - T_true[:3, 3],
                    Rotation.from_matrix(T_true[:3, :3].T @ T_est[:3, :3]).as_rotvec(),
                ]
            )
            nees.append(float(e @ np.linalg.solve(f.pose_covariance(), e)))
    T_est, T_true = f.T_r1_from_r2(), truth.T_r1_from_r2(TRACK_S + LOST_S)
    err = np.degrees(
        np.linalg.norm(Rotation.from_matrix(T_true[:3, :3].T @ T_est[:3, :3]).as_rotvec())
    )
    return float(err), np.array(nees)


@pytest.mark.parametrize("seed", [1, 3, 5])
def test_the_torque_free_model_predicts_a_tumble_through_a_minute_without_poses(paper, seed):
    free, nees = _fly(paper, seed, TargetRotationModel.TORQUE_FREE)
    constant, _ = _fly(paper, seed, TargetRotationModel.CONSTANT_RATE)
    assert free < 3.0, free
    assert constant > 3.0 * free, (constant, free)
    # Consistent while tracking (6 dof): the mean within [0.5, 2] × dof.
    assert 3.0 <= nees.mean() <= 12.0, nees.mean()


def test_the_torque_free_model_needs_the_inertia(paper):
    nav = replace(paper.navigation, target_rotation_model=TargetRotationModel.TORQUE_FREE)
    with pytest.raises(ValueError, match="inertia"):
        RelativeNavigationFilter(nav, np.eye(4), np.eye(4), LATENCY, GNC_DT)


def test_the_constant_rate_model_is_unchanged_by_an_inertia(paper):
    """The paper's default ignores the inertia it is given: the same state, bit for bit."""
    rng = np.random.default_rng(4)
    truth = _Frames(paper, rng)
    J = inertia_matrix(paper.target.moments, paper.target.products)
    out = []
    for inertia in (None, J):
        f = RelativeNavigationFilter(
            paper.navigation,
            truth.T_base_from_r1,
            truth.T_target_from_r2,
            LATENCY,
            GNC_DT,
            target_inertia=inertia,
        )
        f.advance(0.0, np.zeros(3), np.zeros(3))
        f.fuse(PoseMeasurement(0.0, truth.T_r1_from_r2(0.0)), 0.5, np.zeros(3), np.zeros(3))
        for k in range(1, 50):
            f.advance(0.5 + k * GNC_DT, np.full(3, 1e-3), np.zeros(3))
        out.append(f.T_r1_from_r2())
    assert np.array_equal(out[0], out[1])
