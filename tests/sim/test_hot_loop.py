"""The inlined hot loop gives the truth of its straightforward form bit for bit
(``reference_loop``): ground truth, other targets and sub-steps, a servo other than
``JointHold``, the closed loop with thrusters and the arm, the capture with contacts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from capturekit.core.gnc.control import ChaserCommand, JointHold
from tests.conftest import short

pytest.importorskip("dartpy")

from capturekit.sim import momentum
from capturekit.sim.engine import Simulator
from capturekit.sim.models import build_models
from tests.sim import reference_loop


def assert_same_truth(got, ref):
    for name, value in ref.__dict__.items():
        a, b = np.asarray(getattr(got, name)), np.asarray(value)
        assert a.shape == b.shape, name
        same = np.array_equal(a.view(np.uint64), b.view(np.uint64))
        assert same, f"{name}: max |Δ| {np.abs(a - b).max():.3g}"


class SwingServo:
    """Joint torques from the state (not a ``JointHold``): the loop's array path."""

    def torques(self, angles, rates):
        return 2.0 * np.sin(3.0 * np.asarray(angles)) - 0.5 * np.asarray(rates)


class ConstantThrust:
    def __init__(self, force, torque):
        self.cmd = ChaserCommand(np.asarray(force, float), np.asarray(torque, float))

    def command(self, nav):
        return self.cmd


@pytest.mark.parametrize(
    "overrides",
    [
        (),  # the paper's ground truth: CW forces, the approach controller
        ('target.mode="spin"', "simulation.physics_substeps=2"),
        # The target off Σ_O2's origin and moving: its CW forces and linear momentum.
        ("target.initial.position=[0.5,-0.3,0.2]", "target.initial.velocity=[0.01,0.02,-0.01]"),
        ('orbit.model="none"', 'target.mode="tumbling"', "chaser.initial.rate_deg_s=[1,-2,3]"),
    ],
)
def test_ground_truth_loop_is_bit_identical_to_its_plain_form(overrides):
    sc = short(3.0, *overrides)
    got = Simulator(sc).run().truth
    ref = reference_loop.reference_truth(Simulator(sc))
    assert_same_truth(got, ref)


def test_other_servo_and_controller_are_bit_identical():
    sc = short(2.0, 'target.mode="three_axis"')
    sims = [Simulator(sc, controller=ConstantThrust([3.0, -1.0, 2.0], [0.2, 0.1, -0.3]))]
    sims.append(Simulator(sc, controller=ConstantThrust([3.0, -1.0, 2.0], [0.2, 0.1, -0.3])))
    for sim in sims:
        sim.joint_hold = SwingServo()
    got = sims[0].run().truth
    assert np.ptp(got.joint_angles_rad, axis=0).min() > 1e-4  # the servo moved the arm
    assert_same_truth(got, reference_loop.reference_truth(sims[1]))


def _closed_loop(sc):
    from capturekit.core.mission.events import Sensing
    from capturekit.stages.replay import ReplayConfig, _build_loop

    config = ReplayConfig(sc, Path("unused"), sensing=Sensing.TRUTH)
    return _build_loop(config, sc, sc.capture.planner)


def test_closed_loop_with_thrusters_and_arm_is_bit_identical():
    """The GNC's thruster segments, the arm controller in the loop, the contact monitor."""
    sc = short(7.0)
    got = _closed_loop(sc).sim.run().truth
    assert np.abs(got.base_force_xyz).max() > 1.0  # the thrusters fired (approach from 4.3 s)
    assert_same_truth(got, reference_loop.reference_truth(_closed_loop(sc).sim))


@pytest.mark.slow
def test_capture_with_contacts_and_weld_is_bit_identical(paper):
    """From the rendezvous pose to the grasp: the arm's servo, contacts and the weld (the
    constraint solver's branch of the loop)."""
    from capturekit.sim.arm_control import ArmController
    from capturekit.sim.capture_run import capture_scenario
    from capturekit.sim.contacts import ContactMonitor

    sc = capture_scenario(paper, "simulation.duration_s=42.0")

    def simulator():
        holder = {}

        def monitor(models):
            holder["m"] = ContactMonitor(models)
            return holder["m"]

        def arm(models):
            holder["a"] = ArmController(sc, models, auto_start=True, contact_monitor=holder["m"])
            return holder["a"]

        return Simulator(sc, contact_monitor=monitor, arm_controller=arm), holder

    sim, holder = simulator()
    got = sim.run().truth
    assert holder["a"].events.captured_s is not None  # the weld's steps are in the run
    ref_sim, _ = simulator()
    assert_same_truth(got, reference_loop.reference_truth(ref_sim))


def test_joint_hold_on_floats_is_numpys_bit_for_bit(paper):
    hold = JointHold(paper.chaser.arm, np.linspace(0.5, 3.0, 6))
    rng = np.random.default_rng(3)
    sp = hold.setpoint_rad
    # Random states, angles a multiple of 2π away and exactly at the wrap (±π from Θ0).
    cases = [rng.uniform(-10, 10, 6) for _ in range(500)]
    cases += [sp + 2.0 * np.pi * rng.integers(-3, 4, 6) for _ in range(20)]
    cases += [sp + np.pi, sp - np.pi, sp + np.nextafter(np.pi, 0.0), np.zeros(6)]
    cases += [np.where(np.arange(6) == 2, np.nan, sp), sp + 1e3]  # NaN kept; saturated
    for angles in cases:
        rates = rng.normal(0.0, 2.0, 6)
        want = reference_loop.hold_torques(hold, angles, rates)
        got = np.array(hold.torques_list(angles.tolist(), rates.tolist()))
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64))
        assert np.array_equal(hold.torques(angles, rates), want, equal_nan=True)
    assert np.abs(reference_loop.hold_torques(hold, cases[0] * 100, rates)).max() > 0


def test_root_twist_projection_is_its_plain_form_bit_for_bit(paper):
    chaser = build_models(paper).chaser
    rng = np.random.default_rng(5)
    for _ in range(300):
        q = np.concatenate([rng.normal(0, 1.0, 3), rng.normal(0, 5.0, 3), rng.uniform(-3, 3, 6)])
        chaser.setPositions(q)
        M, dq = chaser.getMassMatrix(), rng.normal(0.0, 0.2, 12)
        h = rng.normal(0.0, 50.0, 6).tolist()
        got = momentum.project_root_twist(M, dq, q[3:6].tolist(), h)
        want = reference_loop.project_root_twist(M, dq, q[3:6].tolist(), h)
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64))
        assert not np.array_equal(got, dq)
