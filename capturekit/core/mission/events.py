"""The closed-loop mission's events (``events.json``, docs/closed-loop-schema.md) as typed
records.

``MissionEvents`` is the whole file; ``to_dict`` gives the JSON layout and ``from_dict``
validates one (a missing key, an unknown key or a value of the wrong type raises
``EventsError`` naming the dotted key). The campaign's summary columns are derived from
these fields (``summary_fields``): a scalar leaf is a column named by its dotted path, a
tuple of records a ``NAME.count`` column; a field whose metadata says ``summary=False``
is not one.
"""

from __future__ import annotations

import enum
import math
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from typing import Any, Union, get_args, get_origin, get_type_hints

from capturekit.core.config.scenario import PlannerKind
from capturekit.errors import EventsError

EVENTS_SCHEMA = "capturekit.events/2"
"""Schema id of events.json; /2: ``measurement_error`` has one shape (``MeasurementError``)."""


class Sensing(enum.Enum):
    """Where the navigation's pose measurements come from."""

    VISION = "vision"  # rendered and measured in the loop
    TRUTH = "truth"  # ideal measurements
    RECORDED = "recorded"  # a recorded run's measurement errors (measurements.parquet)


def _f(unit: str = "", doc: str = "", *, summary: bool = True, omit_none: bool = False) -> Any:
    """A field's unit and description (the summary column's), whether it is a summary
    column, and whether ``to_dict`` leaves it out when None (keys a run may not have)."""
    meta = {"unit": unit, "doc": doc, "summary": summary, "omit_none": omit_none}
    return field(default=None, metadata=meta) if omit_none else field(metadata=meta)


# ---- the records -----------------------------------------------------------------------


@dataclass(frozen=True)
class TrackingError:
    """Navigation estimate − truth of the R1→R2 pose over a span of the mission."""

    samples: int = _f("1", "GNC steps in the span")
    position_max_m: float | None = _f("m", "largest position error")
    attitude_max_deg: float | None = _f("deg", "largest attitude error")
    position_rms_m: float | None = _f("m", "RMS position error")
    attitude_rms_deg: float | None = _f("deg", "RMS attitude error")


@dataclass(frozen=True)
class Tracking:
    overall: TrackingError = _f(doc="the approach (Fig. 17's span)")
    within_2m: TrackingError = _f(doc="the approach, closer than 2 m")
    acquisition: TrackingError = _f(doc="the filter's convergence before the approach")
    capture: TrackingError = _f(doc="the capture (the arm in front of the cameras)")


@dataclass(frozen=True)
class MeasurementErrorStats:
    """Vision pose − truth at the image time, over the measured poses: the norms' RMS and
    max, and the per-axis RMS (position in Σ_R1; attitude the rotation vector of
    R_trueᵀ R_meas)."""

    count: int = _f("1", "measured poses")
    position_rms_m: float | None = _f("m", "RMS of |position error|")
    position_max_m: float | None = _f("m", "largest |position error|")
    attitude_rms_deg: float | None = _f("deg", "RMS of the attitude error angle")
    attitude_max_deg: float | None = _f("deg", "largest attitude error angle")
    position_rms_xyz_m: tuple[float, float, float] | None = _f("m", "RMS per axis")
    attitude_rms_xyz_deg: tuple[float, float, float] | None = _f("deg", "RMS per axis")


@dataclass(frozen=True)
class MeasurementError(MeasurementErrorStats):
    """``MeasurementErrorStats`` over all measured poses and over those closer than 2 m."""

    within_2m: MeasurementErrorStats = _f(doc="the poses closer than 2 m")


@dataclass(frozen=True)
class Nees:
    """Mean NEES of the R1→R2 pose, the 95 % bounds of its χ²(dof·n)/n, and the fraction of
    samples within the per-sample 95 % bound."""

    mean: float | None = _f("1", "mean NEES")
    lower: float | None = _f("1", "NEES consistency bound, lower")
    upper: float | None = _f("1", "NEES consistency bound, upper")
    dof: int = _f("1", "NEES degrees of freedom")
    samples: int = _f("1", "NEES samples")
    fraction_within_95: float | None = _f("1", "samples within the per-sample 95 % bound")


@dataclass(frozen=True)
class MeasurementCounts:
    frames: int = _f("1", "vision frames")
    ok: int = _f("1", "frames with a pose")
    accepted: int = _f("1", "poses fused")
    rejected: int = _f("1", "poses rejected by the filter's gate")


@dataclass(frozen=True)
class Collision:
    """One contact episode (``sim.contacts.ContactRecord``)."""

    time_s: float = _f("s")
    body_a: str = _f()
    body_b: str = _f()
    shape_a: str = _f()
    shape_b: str = _f()
    depth_m: float = _f("m", "deepest penetration")
    duration_s: float = _f("s")
    point_xyz: tuple[float, float, float] = _f("m", "first contact point, Σ_O2")


@dataclass(frozen=True)
class CaptureRecord:
    """The arm's part of the events (``sim.arm_control.CaptureEvents``)."""

    planner: PlannerKind = _f(doc="arm planner")
    capture_started_s: float | None = _f("s", "arm motion started")
    reach_end_s: float | None = _f("s", "reach phase ended")
    approach_end_s: float | None = _f("s", "approach phase ended")
    captured_s: float | None = _f("s", "target grasped")
    success: bool = _f(doc="the arm's verdict")
    failure_reason: str | None = _f(doc="why not, when not")
    ee_error_at_grasp_m: float | None = _f("m", "end-effector error at the grasp, truth")
    ee_error_at_grasp_deg: float | None = _f("deg", "end-effector error at the grasp, truth")
    ee_error_estimate_m: float | None = _f("m", "the error the chaser believed")
    ee_error_estimate_deg: float | None = _f("deg", "the error the chaser believed")
    capture_duration_s: float | None = _f("s", "capture start to grasp")


@dataclass(frozen=True)
class Contacts:
    """The contact monitor's summary (collisions are ``MissionEvents.collisions``)."""

    min_clearance_m: float | None = _f("m", "smallest chaser-target clearance", summary=False)
    min_clearance_time_s: float | None = _f("s", "when")
    min_clearance_pair: tuple[str, str] | None = _f(doc="chaser shape, target shape")
    min_clearance_by_target_shape_m: dict[str, float] = _f("m", "per target shape")


@dataclass(frozen=True)
class MissionEvents:
    """The whole of events.json, in its key order."""

    schema: str = _f(doc="events schema (capturekit.events/2)")
    scenario: str = _f(doc="scenario name", summary=False)
    seed: int = _f("1", "scenario seed", summary=False)  # the summary's own ``seed``
    sensing: Sensing = _f(doc="vision, truth or recorded")
    algorithm: str | None = _f(doc="vision algorithm")
    latency_compensation: bool = _f(doc="latency compensation on")
    planner: PlannerKind | None = _f(doc="arm planner (none without the capture)")
    duration_s: float = _f("s", "simulated duration")
    reached_desired_pose_s: float | None = _f("s", "estimate within the thresholds")
    reached_desired_pose_truth_s: float | None = _f("s", "truth within the thresholds")
    paper_reached_desired_pose_s: float = _f("s", "the paper's", summary=False)
    capture_started_s: float | None = _f("s", "arm motion started")
    captured_s: float | None = _f("s", "target grasped")
    success: bool = _f(doc="the mission's own verdict")
    failure_reason: str | None = _f(doc="why not, when not")
    min_clearance_m: float | None = _f("m", "smallest chaser-target clearance")
    collisions: tuple[Collision, ...] = _f("1", "contacts reported")
    propellant_kg: float = _f("kg", "propellant used")
    approach_started_s: float | None = _f("s", "the approach started (filter converged)")
    tracking: Tracking = _f(doc="tracking error")
    measurement_error: MeasurementError = _f(doc="vision pose − truth at image time")
    nees: Nees = _f(doc="NEES over the approach")
    nees_capture: Nees = _f(doc="NEES over the capture")
    measurements: MeasurementCounts = _f(doc="vision results")
    wall_time_s: float = _f("s", "the mission's own wall time")
    realtime_factor: float | None = _f("1", "simulated s per wall s")
    capture: CaptureRecord | None = _f(doc="the arm's events", omit_none=True)
    paper_captured_s: float | None = _f("s", "the paper's", summary=False, omit_none=True)
    contacts: Contacts | None = _f(doc="the contact monitor's", omit_none=True)
    capture_attempts: int = field(
        default=0, metadata={"unit": "1", "doc": "capture starts", "summary": True}
    )
    holds: int = field(
        default=0, metadata={"unit": "1", "doc": "station holds without poses", "summary": True}
    )
    hold_s: float = field(
        default=0.0, metadata={"unit": "s", "doc": "time spent holding", "summary": True}
    )

    def to_dict(self) -> dict[str, Any]:
        """The JSON layout of events.json."""
        return _encode_record(self)

    @classmethod
    def from_dict(cls, data: Any) -> MissionEvents:
        """Validate parsed events.json; ``EventsError`` names the first bad key."""
        if isinstance(data, Mapping) and data.get("schema") not in (None, EVENTS_SCHEMA):
            raise EventsError(
                f"schema: expected {EVENTS_SCHEMA!r}, got {data.get('schema')!r} "
                "(written by another capturekit: run replay again)"
            )
        return _decode_record(cls, data, "")


# ---- encoding and validation -----------------------------------------------------------


def _encode(value: Any) -> Any:
    if is_dataclass(value) and not isinstance(value, type):
        return _encode_record(value)
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple):
        return [_encode(v) for v in value]
    if isinstance(value, dict):
        return {k: _encode(v) for k, v in value.items()}
    return value


def _encode_record(record: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields(record):
        value = getattr(record, f.name)
        if value is None and f.metadata.get("omit_none"):
            continue
        out[f.name] = _encode(value)
    return out


def _where(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


def _optional(tp: Any) -> tuple[Any, bool]:
    """(X, True) for ``X | None``, (tp, False) otherwise."""
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        return args[0], len(args) < len(get_args(tp))
    return tp, False


def _bad(where: str, expected: str, value: Any) -> EventsError:
    return EventsError(f"{where}: expected {expected}, got {value!r}")


def _decode(tp: Any, value: Any, where: str) -> Any:
    tp, nullable = _optional(tp)
    if value is None:
        if nullable:
            return None
        raise _bad(where, "a value", None)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _bad(where, "a number", value)
        if not math.isfinite(value):
            raise _bad(where, "a finite number", value)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _bad(where, "an integer", value)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise _bad(where, "true or false", value)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise _bad(where, "a string", value)
        return value
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        allowed = [m.value for m in tp]
        if value not in allowed:
            raise _bad(where, f"one of {allowed}", value)
        return tp(value)
    if isinstance(tp, type) and is_dataclass(tp):
        return _decode_record(tp, value, where)
    origin, args = get_origin(tp), get_args(tp)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise _bad(where, "a list", value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_decode(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise _bad(where, f"a list of {len(args)}", value)
        return tuple(
            _decode(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is dict:
        if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
            raise _bad(where, "a table", value)
        return {k: _decode(args[1], v, _where(where, k)) for k, v in value.items()}
    raise TypeError(f"{where}: no decoder for {tp!r}")  # a field type this module lacks


def _decode_record(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, Mapping):
        raise _bad(where or "events", "a table", data)
    hints = _hints(cls)
    known = {f.name for f in fields(cls)}
    unknown = sorted(k for k in data if k not in known)
    if unknown:
        raise EventsError(f"{_where(where, str(unknown[0]))}: unknown key")
    kwargs = {}
    for f in fields(cls):
        key = _where(where, f.name)
        if f.name not in data:
            if f.default is MISSING:
                raise EventsError(f"{key}: missing key")
            continue
        kwargs[f.name] = _decode(hints[f.name], data[f.name], key)
    return cls(**kwargs)


_R = typing.TypeVar("_R")


def record_from_dict(cls: type[_R], data: Any, where: str = "") -> _R:
    """One of this module's records from plain data, validated like ``from_dict``
    (``where``: the record's dotted key in events.json, for the messages)."""
    return typing.cast(_R, _decode_record(cls, data, where))


# ---- the summary's columns -------------------------------------------------------------


@dataclass(frozen=True)
class SummaryField:
    """One summary column from the events: dotted path, Arrow-ish type, unit, text."""

    name: str
    dtype: str  # float64, int64, bool, str
    unit: str
    description: str


_DTYPES = {float: "float64", int: "int64", bool: "bool", str: "str"}


def _dtype(tp: Any) -> str | None:
    tp, _ = _optional(tp)
    if tp in _DTYPES:
        return _DTYPES[tp]
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "str"
    return None


def _walk(cls: type, prefix: str) -> Iterator[tuple[SummaryField, tuple[str, ...], bool]]:
    """(column, attribute path, whether it counts a tuple) of ``cls``'s scalar leaves."""
    hints = _hints(cls)
    for f in fields(cls):
        if not f.metadata.get("summary", True):
            continue
        name = _where(prefix, f.name)
        tp, _ = _optional(hints[f.name])
        unit, doc = f.metadata.get("unit", ""), f.metadata.get("doc", "")
        dtype = _dtype(tp)
        if dtype is not None:
            yield SummaryField(name, dtype, unit, doc), (f.name,), False
        elif isinstance(tp, type) and is_dataclass(tp):
            for col, path, count in _walk(tp, name):
                yield col, (f.name, *path), count
        elif get_origin(tp) is tuple and is_dataclass(get_args(tp)[0]):
            yield SummaryField(f"{name}.count", "int64", "1", doc), (f.name,), True


_COLUMNS = tuple(_walk(MissionEvents, ""))


def summary_fields() -> tuple[SummaryField, ...]:
    """The events' summary columns, in field order (see the module docstring)."""
    return tuple(col for col, _, _ in _COLUMNS)


def flatten_events(events: MissionEvents) -> dict[str, Any]:
    """The events' summary columns (None where a record is absent), ``summary_fields`` order."""
    out: dict[str, Any] = {}
    for col, path, count in _COLUMNS:
        node: Any = events
        for part in path:
            node = getattr(node, part) if node is not None else None
        if count:
            node = None if node is None else len(node)
        elif isinstance(node, enum.Enum):
            node = node.value
        out[col.name] = node
    return out


VOLATILE_EVENTS = frozenset({"wall_time_s", "realtime_factor"})
"""Event keys that measure the machine, not the mission: left out of comparisons."""


def comparable_events(events: Mapping[str, Any]) -> dict[str, Any]:
    """The events' dict without the machine-dependent keys, for run-to-run comparisons."""
    return {k: v for k, v in events.items() if k not in VOLATILE_EVENTS}


__all__ = [
    "EVENTS_SCHEMA",
    "VOLATILE_EVENTS",
    "CaptureRecord",
    "Collision",
    "Contacts",
    "MeasurementCounts",
    "MeasurementError",
    "MeasurementErrorStats",
    "MissionEvents",
    "Nees",
    "Sensing",
    "SummaryField",
    "Tracking",
    "TrackingError",
    "comparable_events",
    "flatten_events",
    "record_from_dict",
    "summary_fields",
]
