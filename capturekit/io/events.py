"""events.json: the one writer and the one reader of the mission's events
(``core.mission.events.MissionEvents``, docs/closed-loop-schema.md)."""

from __future__ import annotations

import json
from pathlib import Path

from capturekit.core.mission.events import MissionEvents
from capturekit.errors import EventsError
from capturekit.io.atomic import atomic_write_bytes


def write_events(path: Path, events: MissionEvents) -> None:
    """Write ``events`` as indented JSON, atomically (no NaN: JSON has none)."""
    text = json.dumps(events.to_dict(), indent=2, allow_nan=False) + "\n"
    atomic_write_bytes(path, text.encode("utf-8"))


def read_events(path: Path) -> MissionEvents:
    """Read and validate events.json; one-line ``EventsError`` naming the file otherwise."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise EventsError(f"{path}: not found (run `capturekit replay` first)") from None
    except OSError as exc:
        raise EventsError(f"{path}: unreadable ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise EventsError(f"{path}: not UTF-8 (byte {exc.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise EventsError(
            f"{path}: not JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None
    try:
        return MissionEvents.from_dict(data)
    except EventsError as exc:
        raise EventsError(f"{path}: {exc}") from None
