"""The mission's events as typed records: round trips, validation, summary columns, and
the one measurement-error metric."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.campaign.columns import EVENT_COLUMNS
from capturekit.core.mission.events import (
    EVENTS_SCHEMA,
    MissionEvents,
    Sensing,
    comparable_events,
    flatten_events,
    summary_fields,
)
from capturekit.core.mission.metrics import measurement_error
from capturekit.errors import CaptureKitError, EventsError
from tests.core.mission.example_events import example_events, with_collision


def test_to_dict_and_from_dict_round_trip_through_json():
    for ev in (example_events(), with_collision(example_events("separated", None))):
        plain = json.loads(json.dumps(ev.to_dict(), allow_nan=False))
        assert MissionEvents.from_dict(plain) == ev


def test_the_layout_keeps_the_keys_and_their_order():
    plain = example_events().to_dict()
    keys = list(plain)
    assert keys[:4] == ["schema", "scenario", "seed", "sensing"]
    assert keys[-6:] == [
        "capture",
        "paper_captured_s",
        "contacts",
        "capture_attempts",
        "holds",
        "hold_s",
    ]
    assert plain["schema"] == EVENTS_SCHEMA == "capturekit.events/2"
    assert plain["sensing"] == "vision" and plain["planner"] == "cpc"
    assert set(plain["measurement_error"]) == {
        "count", "position_rms_m", "position_max_m", "attitude_rms_deg", "attitude_max_deg",
        "position_rms_xyz_m", "attitude_rms_xyz_deg", "within_2m",
    }  # fmt: skip


def test_a_run_without_the_capture_has_no_capture_keys():
    ev = replace(example_events(), capture=None, contacts=None, paper_captured_s=None)
    plain = ev.to_dict()
    assert "capture" not in plain and "contacts" not in plain and "paper_captured_s" not in plain
    assert MissionEvents.from_dict(plain) == ev


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("propellant_kg"), "propellant_kg: missing key"),
        (lambda d: d["tracking"]["overall"].pop("samples"), "tracking.overall.samples: missing"),
        (lambda d: d.update(success="yes"), "success: expected true or false, got 'yes'"),
        (lambda d: d.update(seed=1.5), "seed: expected an integer"),
        (lambda d: d.update(sensing="sonar"), "sensing: expected one of"),
        (lambda d: d["measurement_error"].update(count=None), "measurement_error.count"),
        (lambda d: d["nees"].update(mean="x"), "nees.mean: expected a number, got 'x'"),
        (lambda d: d.update(extra=1), "extra: unknown key"),
        (lambda d: d.update(collisions=[{"time_s": 1.0}]), "collisions[0].body_a: missing key"),
        (lambda d: d.update(schema="capturekit.events/1"), "schema: expected"),
    ],
)
def test_bad_events_name_the_key(edit, message):
    plain = with_collision(example_events()).to_dict()
    edit(plain)
    with pytest.raises(EventsError, match=message.replace("[", r"\[").replace("]", r"\]")):
        MissionEvents.from_dict(plain)
    assert issubclass(EventsError, CaptureKitError)


def test_summary_columns_are_the_scalar_leaves_of_the_fields():
    names = [c.name for c in summary_fields()]
    assert summary_fields() == EVENT_COLUMNS
    for name in (
        "measurement_error.count",
        "measurement_error.position_rms_m",
        "measurement_error.attitude_rms_deg",
        "measurement_error.within_2m.count",
        "tracking.overall.position_max_m",
        "collisions.count",
        "capture.ee_error_at_grasp_m",
        "nees.dof",
    ):
        assert name in names
    # vectors, tables and the run's own seed are not columns
    assert "measurement_error.position_rms_xyz_m" not in names and "seed" not in names
    assert "contacts.min_clearance_by_target_shape_m" not in names
    by_name = {c.name: c for c in summary_fields()}
    assert by_name["measurement_error.count"].dtype == "int64"
    assert by_name["sensing"].dtype == "str" and by_name["success"].dtype == "bool"


def test_flatten_events_gives_every_column():
    ev = with_collision(example_events())
    flat = flatten_events(ev)
    assert list(flat) == [c.name for c in summary_fields()]
    assert flat["collisions.count"] == 1 and flat["planner"] == "cpc"
    assert flat["measurement_error.count"] == 80
    assert flat["measurement_error.position_rms_m"] == 0.012
    no_capture = flatten_events(replace(ev, capture=None))
    assert no_capture["capture.captured_s"] is None
    assert "wall_time_s" not in comparable_events(ev.to_dict())


def test_measurement_error_of_known_offsets():
    n = 20
    T_true = np.tile(np.eye(4), (n, 1, 1))
    T_true[:, 0, 3] = np.linspace(5.0, 1.0, n)  # range 5 m to 1 m
    R = Rotation.from_rotvec([0.0, 0.0, np.radians(0.5)]).as_matrix()
    T_meas = T_true.copy()
    T_meas[:, :3, 3] += [0.0, 0.03, 0.04]  # |dp| = 5 cm
    T_meas[:, :3, :3] = T_true[:, :3, :3] @ R
    e = measurement_error(T_meas, T_true, 2.0)
    assert e.count == n
    assert e.position_rms_m == pytest.approx(0.05) and e.position_max_m == pytest.approx(0.05)
    assert e.attitude_rms_deg == pytest.approx(0.5) and e.attitude_max_deg == pytest.approx(0.5)
    assert e.position_rms_xyz_m == pytest.approx((0.0, 0.03, 0.04))
    assert e.attitude_rms_xyz_deg == pytest.approx((0.0, 0.0, 0.5))
    assert 0 < e.within_2m.count < n
    empty = measurement_error(np.zeros((0, 4, 4)), np.zeros((0, 4, 4)), 2.0)
    assert empty.count == 0 and empty.position_rms_m is None and empty.within_2m.count == 0


def test_sensing_is_a_closed_set():
    assert {s.value for s in Sensing} == {"vision", "truth", "recorded"}
