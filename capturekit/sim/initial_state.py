"""The chaser's and the target's state at the start of a run, from the scenario."""

from __future__ import annotations

import numpy as np

from capturekit.core.config.scenario import Scenario
from capturekit.core.spatial.frames import cross3, rotation_from_euler_zyx_deg, transform
from capturekit.sim.models import Models, free_joint_positions


def set_initial_state(scenario: Scenario, models: Models) -> None:
    """Set both skeletons' positions and velocities to the scenario's initial state."""
    sc, m = scenario, models
    ci, ti = sc.chaser.initial, sc.target.initial
    q = np.zeros(12)
    q[:6] = free_joint_positions(
        transform(rotation_from_euler_zyx_deg(ci.attitude_deg).as_matrix(), ci.position)
    )
    q[6:] = np.radians(sc.chaser.arm.initial_joint_angles_deg)
    m.chaser.setPositions(q)
    omega = np.radians(ci.rate_deg_s)
    # Eq. 45 gives the velocity of the chaser's CM: the base moves so that, with the arm
    # rigid and the base turning at ω, the system CM has that velocity.
    com_offset = m.chaser.getCOM() - np.asarray(ci.position, dtype=float)
    dq = np.zeros(12)
    dq[:3] = omega
    dq[3:6] = np.asarray(ci.velocity, dtype=float) - cross3(omega, com_offset)
    m.chaser.setVelocities(dq)
    m.target.setPositions(
        free_joint_positions(
            transform(rotation_from_euler_zyx_deg(ti.attitude_deg).as_matrix(), ti.position)
        )
    )
    m.target.setVelocities(np.concatenate([np.radians(ti.rate_deg_s), ti.velocity]))
