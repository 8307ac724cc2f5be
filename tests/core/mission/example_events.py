"""A complete, plausible ``MissionEvents`` for tests (a captured vision run)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from capturekit.core.config.scenario import PlannerKind
from capturekit.core.mission.events import (
    EVENTS_SCHEMA,
    CaptureRecord,
    Collision,
    Contacts,
    MeasurementCounts,
    MeasurementError,
    MeasurementErrorStats,
    MissionEvents,
    Nees,
    Sensing,
    Tracking,
    TrackingError,
)


def tracking(scale: float = 1.0) -> TrackingError:
    return TrackingError(100, 0.04 * scale, 2.0 * scale, 0.02 * scale, 1.0 * scale)


def example_events(planner: str = "cpc", captured_s: float | None = 19.0, **changes: Any):
    """The events of a run that reaches the desired pose at 12 s and grasps at
    ``captured_s`` (None: not captured); ``changes`` replace fields."""
    stats = MeasurementErrorStats(
        80, 0.012, 0.03, 0.8, 2.1, (0.005, 0.008, 0.007), (0.4, 0.5, 0.45)
    )
    capture = CaptureRecord(
        planner=PlannerKind(planner),
        capture_started_s=15.0,
        reach_end_s=16.5,
        approach_end_s=18.0,
        captured_s=captured_s,
        success=captured_s is not None,
        failure_reason=None if captured_s is not None else "timeout",
        ee_error_at_grasp_m=0.004,
        ee_error_at_grasp_deg=0.3,
        ee_error_estimate_m=0.002,
        ee_error_estimate_deg=0.2,
        capture_duration_s=None if captured_s is None else captured_s - 15.0,
    )
    events = MissionEvents(
        schema=EVENTS_SCHEMA,
        scenario="paper2010",
        seed=7,
        sensing=Sensing.VISION,
        algorithm="subpixel",
        latency_compensation=True,
        planner=PlannerKind(planner),
        duration_s=20.0,
        reached_desired_pose_s=12.0,
        reached_desired_pose_truth_s=11.9,
        paper_reached_desired_pose_s=68.25,
        capture_started_s=15.0,
        captured_s=captured_s,
        success=captured_s is not None,
        failure_reason=None if captured_s is not None else "timeout",
        min_clearance_m=0.31,
        collisions=(),
        propellant_kg=0.2,
        approach_started_s=1.5,
        tracking=Tracking(tracking(), tracking(0.5), tracking(3.0), tracking(2.0)),
        measurement_error=MeasurementError(
            80, 0.012, 0.03, 0.8, 2.1, (0.005, 0.008, 0.007), (0.4, 0.5, 0.45), within_2m=stats
        ),
        nees=Nees(11.5, 10.0, 14.0, 6, 100, 0.93),
        nees_capture=Nees(None, None, None, 6, 0, None),
        measurements=MeasurementCounts(frames=80, ok=79, accepted=78, rejected=1),
        wall_time_s=1.0,
        realtime_factor=20.0,
        capture=capture,
        paper_captured_s=116.5,
        contacts=Contacts(0.31, 17.2, ("gripper", "support_bar"), {"support_bar": 0.31}),
        capture_attempts=1,
    )
    return replace(events, **changes)


def with_collision(events: MissionEvents) -> MissionEvents:
    hit = Collision(17.9, "link6", "target", "gripper", "bar", 0.002, 0.01, (1.0, 0.5, 0.2))
    return replace(events, collisions=(hit,))
