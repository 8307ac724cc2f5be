"""The base's translation the arm induces, predicted from the chaser's own model and its
joints (``core.arm.momentum.chaser_cm_offset``, the navigation's arm model), against
DART's free-floating dynamics."""

from __future__ import annotations

import numpy as np
import pytest

from capturekit.core.arm.momentum import MomentumModel, chaser_cm_offset
from capturekit.core.gnc.control import ChaserCommand
from capturekit.core.spatial.frames import rotation_from_quat_wxyz

pytest.importorskip("dartpy")

from capturekit.sim.arm_control import ArmController
from capturekit.sim.capture_run import capture_scenario
from capturekit.sim.engine import Simulator


class ZeroThrust:
    def command(self, nav):
        return ChaserCommand(np.zeros(3), np.zeros(3))


def test_arm_offset_predicts_the_free_floating_base_velocity(paper):
    """No thrust, the arm reaching (separated: no feed-forward): the base CM's velocity
    predicted as the chaser CM's (constant) less ċ + ω × c, from the joints and the base's
    rate alone, is DART's base velocity; without the arm's part the base would not move."""
    sc = capture_scenario(paper, 'orbit.model="none"', "simulation.duration_s=12.0")
    sim = Simulator(
        sc,
        controller=ZeroThrust(),
        arm_controller=lambda m: ArmController(sc, m, planner="separated", auto_start=True),
    )
    tr = sim.run().truth
    model = MomentumModel(sc.chaser)
    assert model.total_mass == pytest.approx(sim.chaser_mass_kg, rel=1e-9)
    R = rotation_from_quat_wxyz(tr.base_quat_wxyz).as_matrix()
    n = len(tr.time_s)
    induced_w = np.empty((n, 3))  # v_cm − v_base, world axes
    offset_w = np.empty((n, 3))  # r_cm − r_base, world axes
    for k in range(n):
        c, c_dot = chaser_cm_offset(model, tr.joint_angles_rad[k], tr.joint_rates_rad_s[k])
        w_body = R[k].T @ tr.base_omega_xyz[k]
        induced_w[k] = R[k] @ (c_dot + np.cross(w_body, c))
        offset_w[k] = R[k] @ c
    v_base = tr.base_velocity_xyz
    v_cm = v_base + induced_w
    # The chaser's CM moves uniformly: its velocity stays as it was to µm/s.
    drift = np.linalg.norm(v_cm - v_cm[0], axis=1).max()
    change = np.linalg.norm(v_base - v_base[0], axis=1).max()
    assert change > 1e-3  # the arm does push the base (mm/s)
    print(f"\nbase velocity change {change:.2e} m/s, CM drift {drift:.2e} m/s")
    assert drift < 0.01 * change, (drift, change)
    # The predicted base velocity and position against DART's.
    v_pred = v_cm[0] - induced_w
    assert np.linalg.norm(v_pred - v_base, axis=1).max() < 0.01 * change
    r_cm0 = tr.base_position_xyz[0] + offset_w[0]
    r_pred = r_cm0 + np.outer(tr.time_s - tr.time_s[0], v_cm[0]) - offset_w
    shift = np.linalg.norm(tr.base_position_xyz - tr.base_position_xyz[0], axis=1).max()
    err = np.linalg.norm(r_pred - tr.base_position_xyz, axis=1).max()
    print(f"base shift {shift:.2e} m, prediction error {err:.2e} m")
    assert shift > 5e-3 and err < 0.01 * shift, (err, shift)
