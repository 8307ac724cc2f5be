"""The arm servo's own dynamics model on DART: a second chaser skeleton, never simulated.

``core.arm.servo.ArmServo`` evaluates, at each control step, the chaser's mass-matrix
blocks and the Coriolis term at the measured joints, joint rates and base rate
(``core.arm.dynamics``). ``ArmModel`` does it with DART's algorithms on a skeleton of its
own, built from the scenario (Table I) like the simulated one but in no world and holding
no state but what the servo sets: the base at the origin (so that DART's world axes are the
base's axes), the sensed joints, the base rate [ω_b; 0] (the base's linear velocity adds
nothing: docs of ``core.arm.dynamics``). A model library inside the controller, as a flight
computer's; the simulated world's skeletons are never read. It gives the numbers of
``joint_space_dynamics`` (``tests/sim/test_chaser_sensors.py``) in a few µs, where numpy's
~40 small-array calls on six links cost ~0.5 ms a step.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.arm.momentum import ChaserInertia
from capturekit.core.config.scenario import Scenario
from capturekit.core.spatial.frames import FloatArray
from capturekit.sim.models import build_chaser


class ArmModel:
    """``core.arm.dynamics.JointSpaceDynamics`` on a private DART skeleton (module doc)."""

    def __init__(self, scenario: Scenario):
        self.skeleton, _ = build_chaser(scenario)
        self._q = np.zeros(12)
        self._dq = np.zeros(12)

    def __call__(
        self,
        joint_angles_rad: ArrayLike,
        joint_rates_rad_s: ArrayLike,
        base_rate_body_rad_s: ArrayLike,
    ) -> tuple[ChaserInertia, FloatArray]:
        self._q[6:] = joint_angles_rad
        self._dq[:3] = base_rate_body_rad_s
        self._dq[6:] = joint_rates_rad_s
        skel = self.skeleton
        skel.setPositions(self._q)
        skel.setVelocities(self._dq)
        M = skel.getMassMatrix()
        c_m: FloatArray = np.asarray(skel.getCoriolisForces()[6:], dtype=float)
        return ChaserInertia(H_b=M[:6, :6], H_bm=M[:6, 6:], H_m=M[6:, 6:]), c_m
