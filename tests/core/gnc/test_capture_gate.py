"""The capture starts only on a fresh estimate (``capture.max_measurement_age_s``): at the
desired pose with the support lost (unlit, hidden) the arm waits, and goes once poses are
fused again."""

from __future__ import annotations

import numpy as np

from capturekit.core.gnc.closed_loop import Arrival, ClosedLoopGNC, Phase
from capturekit.core.gnc.readings import GyroReading
from capturekit.core.spatial.frames import rotation_from_euler_zyx_deg

LOST = (20.0, 30.0)  # s of image time without a pose


class _Source:
    """Exact poses at the desired pose, at the vision rate, after its latency; none in LOST."""

    def __init__(self, sc, T):
        self.sc, self.T, self.next = sc, T, 0

    def arrivals(self, time_s):
        v = self.sc.vision
        out = []
        while (self.next / v.rate_hz) + v.latency_s <= time_s + 1e-9:
            t_img = self.next / v.rate_hz
            lost = LOST[0] <= t_img < LOST[1]
            status, T = ("not_recognised", None) if lost else ("ok", self.T.copy())
            out.append(Arrival(self.next, t_img, status, T))
            self.next += 1
        return out

    def stop_imaging(self, time_s):
        pass


class _Arm:
    """An arm whose reach cannot be planned before ``plannable_s``; records its starts."""

    def __init__(self, plannable_s):
        self.plannable_s, self.starts, self._t = plannable_s, [], 0.0

    def start(self, time_s, estimate):
        self.starts.append(time_s)
        self._t = time_s

    def base_feedforward(self):
        return np.zeros(3), np.zeros(3)

    @property
    def joint_command(self):
        return np.zeros(6)

    @property
    def planning_failed(self):
        return self._t < self.plannable_s

    @property
    def captured(self):
        return False

    @property
    def failed(self):
        return False


def test_the_arm_waits_for_a_fresh_pose(paper):
    a = paper.approach
    T = np.eye(4)
    T[:3, :3] = rotation_from_euler_zyx_deg(a.desired_attitude_deg).as_matrix()
    T[:3, 3] = a.desired_position
    gnc = ClosedLoopGNC(paper, _Source(paper, T), np.eye(4), np.eye(4), 1500.0, np.eye(3) * 500)
    arm = _Arm(plannable_s=22.0)  # the plan would succeed from 22 s: during the loss
    gnc.arm = arm
    for k in range(round(40.0 / gnc.period_s) + 1):
        t = round(k * gnc.period_s, 9)
        gnc.command(gnc.update(GyroReading(t, np.zeros(3))))
    age = paper.capture.max_measurement_age_s
    last_fused = LOST[0] - 1.0 / paper.vision.rate_hz + paper.vision.latency_s
    assert gnc.reached_s is not None and gnc.reached_s < LOST[0]
    assert arm.starts and arm.starts[0] < LOST[0]  # tried (and failed to plan) before
    waiting = [t for t in arm.starts if last_fused + age + 0.05 < t < LOST[1]]
    assert not waiting, waiting  # no try on the coasting estimate
    assert gnc.phase is Phase.CAPTURE
    assert LOST[1] + paper.vision.latency_s - 0.05 <= gnc.capture_started_s <= LOST[1] + 1.0
