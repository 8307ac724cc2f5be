"""The filter's attitude prediction with the base turned by its thrusters' torque: the gyro
reads the rate at each GNC instant, the torque changes it within the period (front-loaded
pulses, as the thrusters fire); ``set_input``'s angular acceleration, from
``thrusters.segment_turn``, keeps the prediction consistent where the held rate is not."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.gnc.navigation import PoseMeasurement, RelativeNavigationFilter
from capturekit.core.gnc.thrusters import base_angular_acceleration, segment_turn
from tests.core.gnc.test_navigation import GNC_DT, LATENCY, VISION_DT, Truth, _noisy

STEP_S, STEPS = 0.005, 20  # the control step and a GNC period of 20 of them
INERTIA = np.diag([500.0, 600.0, 700.0])


def _segments(k: int, rng: np.random.Generator) -> tuple:
    """Period k's torque: one pulse from the period's start, of 2-18 steps, its sign turned
    every second (the base slewing to and fro at up to about 1 °/s)."""
    n = int(rng.integers(2, 19))
    torque = (-1.0) ** (k // 10) * np.array([20.0, -15.0, 10.0]) * rng.uniform(0.5, 1.0)
    return ((n, (0.0, 0.0, 0.0), tuple(torque)), (STEPS - n, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))


def _fly(paper, seed: int, model_torque: bool) -> tuple[np.ndarray, np.ndarray]:
    """NEES and position errors over 30 s of a base turned by torque pulses."""
    rng = np.random.default_rng(seed)
    truth = Truth(paper, rng)
    # The vision's own precision (sub-mm across, hundredths of a degree about the normal),
    # against which an unmodelled turn of the base shows.
    nav = replace(
        paper.navigation, position_std_m=(0.001, 0.0003, 0.0003), attitude_std_deg=(0.02, 0.2, 0.2)
    )
    f = RelativeNavigationFilter(nav, truth.T_base_from_r1, truth.T_target_from_r2, LATENCY, GNC_DT)
    R_b, w_b = Rotation.identity(), np.radians([0.3, -0.2, 0.1])
    base = []  # (time, R_b) at every control step
    t, images, nees, err = 0.0, [], [], []
    for k in range(round(30.0 / GNC_DT)):
        segs = _segments(k, rng)
        gyro = w_b.copy()
        f.advance(t, gyro, np.zeros(3))
        # Pose measurements of the images that have arrived (the truth at the image time).
        while images and images[0][0] + LATENCY <= t + 1e-9:
            t_img, T = images.pop(0)
            f.fuse(PoseMeasurement(t_img, T), t, gyro, np.zeros(3))
        if f.initialised and t > 5.0:
            T_est, T_true = f.T_r1_from_r2(), _T_true(truth, t, R_b)
            e = np.concatenate(
                [
                    T_est[:3, 3] - T_true[:3, 3],
                    Rotation.from_matrix(T_true[:3, :3].T @ T_est[:3, :3]).as_rotvec(),
                ]
            )
            nees.append(float(e @ np.linalg.solve(f.pose_covariance(), e)))
            err.append(np.linalg.norm(e[:3]))
        alpha = (
            base_angular_acceleration(segs, STEP_S, GNC_DT, INERTIA, w_b) if model_torque else None
        )
        f.set_input(gyro, np.zeros(3), alpha)
        # The base through the period, its rate integrated per control step.
        for steps, _, torque in segs:
            for _ in range(steps):
                w_dot = np.linalg.solve(INERTIA, np.array(torque) - np.cross(w_b, INERTIA @ w_b))
                w_mid = w_b + 0.5 * STEP_S * w_dot
                R_b = R_b * Rotation.from_rotvec(w_mid * STEP_S)
                w_b = w_b + STEP_S * w_dot
                t += STEP_S
                base.append((t, R_b))
                if abs(t / VISION_DT - round(t / VISION_DT)) < 1e-6:
                    images.append((t, _noisy(f, _T_true(truth, t, R_b), rng)))
    return np.array(nees), np.array(err)


def _T_true(truth: Truth, t: float, R_b: Rotation) -> np.ndarray:
    """Truth's target, seen from the torque-driven base (truth's own base rate set aside)."""
    R_t = (truth.R_t0 * Rotation.from_rotvec(truth.w_t * t)).as_matrix()
    T_nb, T_nt = np.eye(4), np.eye(4)
    T_nb[:3, :3] = (truth.R_b0 * R_b).as_matrix()
    T_nt[:3, :3], T_nt[:3, 3] = R_t, truth.p_t0 + truth.v_rel * t
    return np.linalg.inv(T_nb @ truth.T_base_from_r1) @ T_nt @ truth.T_target_from_r2


@pytest.mark.parametrize("seed", [0, 1])
def test_the_thrusters_torque_keeps_the_prediction_consistent(paper, seed):
    nees, err = _fly(paper, seed, model_torque=True)
    held, err_held = _fly(paper, seed, model_torque=False)
    assert 3.0 < nees.mean() < 9.0, nees.mean()  # 6 dof
    assert held.mean() > 3.0 * nees.mean(), (held.mean(), nees.mean())
    assert np.sqrt(np.mean(err**2)) < 0.5 * np.sqrt(np.mean(err_held**2))


def test_segment_turn_is_the_double_integral():
    """A pulse from the period's start, then nothing: τ L (T − L/2); numerically the same."""
    segs = ((4, (0.0,) * 3, (2.0, 0.0, -1.0)), (16, (0.0,) * 3, (0.0, 0.0, 0.0)))
    turn = segment_turn(segs, STEP_S, GNC_DT)
    L = 4 * STEP_S
    assert turn == pytest.approx(np.array([2.0, 0.0, -1.0]) * L * (GNC_DT - L / 2))
    t = np.linspace(0.0, GNC_DT, 200_001)
    w = np.minimum(t, L)  # ∫ τ: the rate's change per unit torque
    assert turn[0] / 2.0 == pytest.approx(np.trapezoid(w, t), rel=1e-6)
