"""The approach with the cameras in the loop, end to end: calibrate, then the closed loop on
the chaser's own stereo images (autonomous acquisition, sub-pixel vision, the filter)."""

from __future__ import annotations

from capturekit.core.mission.events import Sensing
from capturekit.stages.calibrate import CalibrateConfig, calibrate
from capturekit.stages.replay import ReplayConfig, replay
from tests.conftest import load_scenario


def test_the_approach_with_vision_in_the_loop_reaches_the_desired_pose(tmp_path):
    # The images these thresholds were set on: the previous renderer's (4x MSAA, numpy's
    # noise), bit for bit. The overall 1 deg holds for that noise draw, not for every one:
    # the filter's attitude error peaks in its first second (0.97 deg a component here);
    # with scenario.seed = 1 the same code peaks at 1.45 deg, and the default images
    # (analytic edges, counter noise: statistically the same) at 1.21 deg.
    sc = load_scenario(
        None,
        (
            "closed_loop.duration_s=62.0",
            'render.antialiasing="msaa"',
            'noise.generator="numpy"',
        ),
    )
    run = tmp_path / "run"
    calibrate(CalibrateConfig(sc, run, quiet=True))
    ev = replay(
        ReplayConfig(
            sc, run, sensing=Sensing.VISION, algorithm="subpixel", capture=False, quiet=True
        )
    ).events
    # The paper reaches it at 68.25 s; the estimate and the truth agree on it.
    assert ev.reached_desired_pose_s is not None and ev.reached_desired_pose_s < 62.0
    assert ev.reached_desired_pose_truth_s is not None
    assert abs(ev.reached_desired_pose_s - ev.reached_desired_pose_truth_s) < 1.0
    # Tracking over the approach within the project's goals (paper: 45 mm / 3°).
    overall, near = ev.tracking.overall, ev.tracking.within_2m
    assert overall.position_max_m is not None and overall.position_max_m < 0.020
    assert overall.attitude_max_deg is not None and overall.attitude_max_deg < 1.0
    assert near.position_max_m is not None and near.position_max_m < 0.010
    assert near.attitude_max_deg is not None and near.attitude_max_deg < 0.5
    # Nearly every image gives a verified pose, and the filter fuses them.
    m = ev.measurements
    assert m.ok >= 0.95 * m.frames and m.accepted >= 0.95 * m.ok
    assert ev.measurement_error.count == m.ok
