"""events.json: written atomically, read back as the same record, bad files one line."""

from __future__ import annotations

import json

import pytest

from capturekit.errors import EventsError
from capturekit.io.events import read_events, write_events
from tests.core.mission.example_events import example_events, with_collision


def test_write_then_read_gives_the_same_events(tmp_path):
    ev = with_collision(example_events())
    path = tmp_path / "events.json"
    write_events(path, ev)
    assert read_events(path) == ev
    assert json.loads(path.read_text())["measurement_error"]["count"] == 80
    assert [p.name for p in tmp_path.iterdir()] == ["events.json"]  # no temporary left


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "not found"),
        (b"\xff\xfe{}", "not UTF-8"),
        (b'{"schema": ', "not JSON"),
        (b"[1, 2]", "events: expected a table"),
        (b'{"schema": "capturekit.events/2"}', "scenario: missing key"),
    ],
)
def test_bad_events_json_is_one_line_naming_the_file(tmp_path, content, message):
    path = tmp_path / "events.json"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(EventsError) as info:
        read_events(path)
    text = str(info.value)
    assert text.startswith(f"{path}: ") and message in text and "\n" not in text


def test_a_wrong_type_names_file_and_key(tmp_path):
    plain = example_events().to_dict()
    plain["measurement_error"]["position_rms_m"] = "big"
    path = tmp_path / "events.json"
    path.write_text(json.dumps(plain))
    with pytest.raises(EventsError, match=r"events\.json: measurement_error\.position_rms_m"):
        read_events(path)
