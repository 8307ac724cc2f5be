"""Station hold without poses (``approach.hold_after_s``, phase ``hold``): the approach stops
at its reference of that instant and holds it on the predicted target; once poses are fused
again a new straight line starts from the estimate."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from capturekit.core.gnc.closed_loop import ClosedLoopGNC, Phase
from capturekit.core.gnc.readings import GyroReading
from capturekit.core.spatial.frames import rotation_from_euler_zyx_deg
from tests.core.gnc.test_capture_gate import LOST, _Source


def _far_pose(sc, metres):
    a = sc.approach
    T = np.eye(4)
    T[:3, :3] = rotation_from_euler_zyx_deg(a.desired_attitude_deg).as_matrix()
    T[:3, 3] = np.asarray(a.desired_position) + np.array([metres, 0.0, 0.0])
    return T


def _fly(sc, until_s=45.0):
    # The source's poses stand still whatever the chaser commands: a chaser too heavy for
    # its thrusters to move keeps the filter's prediction consistent with them.
    gnc = ClosedLoopGNC(
        sc, _Source(sc, _far_pose(sc, 2.0)), np.eye(4), np.eye(4), 1e12, np.eye(3) * 1e12
    )
    rows = []
    for k in range(round(until_s / gnc.period_s) + 1):
        t = round(k * gnc.period_s, 9)
        gnc.command(gnc.update(GyroReading(t, np.zeros(3))))
        rows.append((t, gnc.phase, gnc.records[-1].T_ref.copy(), gnc.records[-1].cmd_force))
    return gnc, rows


def _holding(sc, after_s=3.0):
    return replace(sc, approach=replace(sc.approach, hold_after_s=after_s))


def test_the_approach_holds_without_poses_and_goes_on_when_they_return(paper):
    paper = _holding(paper)
    gnc, rows = _fly(paper)
    v, hold_after = paper.vision, paper.approach.hold_after_s
    last_fused = LOST[0] - 1.0 / v.rate_hz + v.latency_s
    held = [r for r in rows if r[1] is Phase.HOLD]
    assert held, "never held"
    start, end = gnc.holds[0]
    assert len(gnc.holds) == 1 and end is not None
    # (fused at the first GNC instant after its arrival, held one instant after hold_after)
    assert last_fused + hold_after < start <= last_fused + hold_after + 2 * gnc.period_s + 1e-9
    assert LOST[1] + v.latency_s - 1e-9 <= end <= LOST[1] + v.latency_s + 5.0
    # The reference stops where it was: the same pose throughout the hold, at the line's
    # reference of the instant the hold began (the approach had not reached its end).
    refs = np.array([r[2] for r in held])
    assert np.all(np.isfinite(refs)) and np.all(refs == refs[0])
    before = next(r for r in reversed(rows) if r[0] < start - 1e-9)
    assert np.linalg.norm(refs[0][:3, 3] - before[2][:3, 3]) < 0.01
    assert np.linalg.norm(refs[0][:3, 3] - np.asarray(paper.approach.desired_position)) > 0.1
    # Resumed: a new line from the estimate at the hold's end.
    after = [r for r in rows if r[0] > end + 1e-9]
    assert after and all(r[1] is Phase.APPROACH for r in after)
    assert np.allclose(gnc.guidance.T_r1_from_r2(end), _far_pose(paper, 2.0), atol=1e-6)


def test_no_hold_when_it_is_off(paper):
    assert paper.approach.hold_after_s == 0.0  # off in the paper's scenario
    gnc, rows = _fly(_holding(paper, 0.0))
    assert not gnc.holds and all(r[1] is not Phase.HOLD for r in rows)
    # Without it the reference keeps moving along the line through the loss.
    refs = [r[2][:3, 3] for r in rows if LOST[0] + 4.0 < r[0] < LOST[1]]
    assert np.linalg.norm(refs[-1] - refs[0]) > 0.1
