"""Thruster management: allocation, PWM with the minimum impulse bit, propellant."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from capturekit.core.config.scenario import ThrusterUnit
from capturekit.core.gnc.thrusters import G0_M_S2, ThrusterSet
from capturekit.errors import ScenarioError

PERIOD_STEPS, STEP_S = 20, 0.005


@pytest.fixture
def thrusters(paper):
    return ThrusterSet(paper.chaser.thrusters, PERIOD_STEPS, STEP_S)


def test_feasible_wrenches_are_allocated_exactly(thrusters):
    rng = np.random.default_rng(1)
    for _ in range(200):
        w = rng.uniform(-1, 1, 6) * np.array([15, 15, 15, 8, 8, 8])
        u = thrusters.allocate(w[:3], w[3:])
        assert np.all(u >= 0) and np.all(u <= thrusters.force_n + 1e-9)
        np.testing.assert_allclose(thrusters.wrench_per_n @ u, w, atol=1e-9)
        # Never an opposing pair on one axis: at most six thrusters fire.
        assert np.count_nonzero(u > 1e-9) <= 6


def test_saturation_keeps_the_wrench_direction(thrusters):
    w = np.array([400.0, -100.0, 50.0, 30.0, 0.0, -20.0])
    u = thrusters.allocate(w[:3], w[3:])
    assert u.max() == pytest.approx(thrusters.force_n)
    got = thrusters.wrench_per_n @ u
    assert np.dot(got, w) / (np.linalg.norm(got) * np.linalg.norm(w)) > 0.999


def test_pwm_delivers_the_mean_wrench_over_periods(thrusters):
    """Sigma-delta PWM: pulses below the minimum impulse are owed, not lost."""
    rng = np.random.default_rng(2)
    for _ in range(5):
        w = rng.uniform(-1, 1, 6) * np.array([3, 3, 3, 1, 1, 1])  # mostly below one MIB
        total = np.zeros(6)
        n = 200
        for _ in range(n):
            c = thrusters.command(w[:3], w[3:])
            assert all(s == 0 or s >= thrusters.min_on_steps for s in c.on_steps)
            total += np.concatenate([c.mean_force_xyz, c.mean_torque_xyz])
        # Within one period's quantum of each thruster, spread over n periods.
        assert np.abs(total / n - w).max() < 0.05


def test_segments_and_propellant_match_the_on_times(thrusters):
    c = thrusters.command([10.0, -5.0, 2.0], [3.0, 1.0, -2.0])
    steps = sum(n for n, _, _ in c.segments)
    assert steps == max(c.on_steps) <= PERIOD_STEPS
    impulse = sum(n * np.array(f) for n, f, _ in c.segments) * STEP_S
    np.testing.assert_allclose(impulse / (PERIOD_STEPS * STEP_S), c.mean_force_xyz, atol=1e-12)
    on_s = np.array(c.on_steps) * STEP_S
    assert c.propellant_kg == pytest.approx(
        thrusters.force_n * on_s.sum() / (thrusters.config.isp_s * G0_M_S2)
    )


def test_a_layout_that_cannot_turn_about_z_is_refused(paper):
    units = tuple(
        replace(u, position=(0.0, 0.0, 0.0)) if abs(u.direction[0]) > 0.5 else u
        for u in paper.chaser.thrusters.units
    )
    bad = replace(paper.chaser.thrusters, units=units)
    with pytest.raises(ScenarioError, match="chaser.thrusters.units.*tz"):
        ThrusterSet(bad, PERIOD_STEPS, STEP_S)


def test_zero_direction_is_a_scenario_error():
    from capturekit.core.config.records import build

    with pytest.raises(ScenarioError, match="direction"):
        build(ThrusterUnit, {"position": [0, 0, 0], "direction": [0, 0, 0]}, "u")
