"""The closed loop's GNC with a far-range backup: the bus's poses are fused with their own R
(no matched scale), and a change of source forgets the scale matched on the other one."""

import numpy as np

from capturekit.core.gnc.closed_loop import ClosedLoopGNC, Phase
from capturekit.core.gnc.noise_scale import MeasurementNoiseScale


class _Filter:
    def __init__(self) -> None:
        self.noise_scale = MeasurementNoiseScale(3, (0.1, 10.0))
        self.match_noise_scale = True


def _gnc(phase: Phase = Phase.APPROACH) -> ClosedLoopGNC:
    gnc = ClosedLoopGNC.__new__(ClosedLoopGNC)  # the source switch alone: no models needed
    gnc.filter = _Filter()  # type: ignore[assignment]
    gnc.phase = phase
    gnc._meas_source = ""
    return gnc


def _fill(scale: MeasurementNoiseScale, k: float) -> None:
    for _ in range(3):  # innovations k × larger than R: the scale goes up
        scale.add(np.full(6, k), np.zeros((6, 6)), np.eye(6))


def test_noise_scale_reset_forgets_the_innovations():
    s = MeasurementNoiseScale(3, (0.1, 10.0))
    _fill(s, 2.0)
    assert s.scale > 1.5
    s.reset()
    assert s.scale == 1.0
    s.add(np.ones(6), np.zeros((6, 6)), np.eye(6))
    assert s.scale == 1.0  # the window is not full again yet


def test_body_poses_use_their_own_r_and_a_switch_resets_the_scale():
    gnc = _gnc()
    f = gnc.filter
    gnc._switch_source("body")
    assert f.match_noise_scale is False and f.noise_scale.scale == 1.0
    _fill(f.noise_scale, 0.2)  # (what a matched scale would have become)
    gnc._switch_source("support")
    assert f.match_noise_scale is True and f.noise_scale.scale == 1.0
    _fill(f.noise_scale, 2.0)
    gnc._switch_source("support")  # the same source: the scale stays
    assert f.noise_scale.scale > 1.5
    # During the capture the GNC's own choice (no matching) stands.
    cap = _gnc(Phase.CAPTURE)
    cap.filter.match_noise_scale = False
    cap._switch_source("support")
    assert cap.filter.match_noise_scale is False
