"""Reading a run folder for the report: what is missing is None, what is broken is one
clear error."""

import json

import pytest

from capturekit.errors import ArtifactError
from capturekit.io.events import write_events
from capturekit.report.compare import run_labels
from capturekit.report.run_data import desired_pose, load_run
from tests.report.synthetic import typed_events


def _bare_run(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "manifest.json").write_text(json.dumps({"scenario": "s", "stages": {}}))
    return run


def test_a_run_with_only_a_manifest_reads_as_missing_artifacts(tmp_path):
    run = load_run(_bare_run(tmp_path))
    assert run.label == "run" and run.manifest["scenario"] == "s"
    assert run.scenario is None and run.truth is None and run.closed_loop is None
    assert run.events is None and run.bench_vision is None and run.measurements_meta == {}
    assert run.algorithm == ""
    with pytest.raises(ArtifactError, match="truth.parquet: not found"):
        run.states()


def test_events_and_bench_are_read(tmp_path):
    folder = _bare_run(tmp_path)
    write_events(folder / "events.json", typed_events(captured_s=19.0))
    (folder / "bench").mkdir()
    (folder / "bench" / "vision.csv").write_text("algorithm,frames\npaper,3\n")
    run = load_run(folder, label="A")
    assert run.label == "A" and run.events == typed_events(captured_s=19.0)
    assert run.events_dict is not None and run.events_dict["captured_s"] == 19.0
    assert run.bench_vision == [{"algorithm": "paper", "frames": "3"}]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{not json", "not JSON"),
        ("[1, 2]", "events: expected a table"),
        ('{"schema": 1}', "schema"),
    ],
)
def test_a_broken_events_file_is_one_clear_error(tmp_path, text, message):
    folder = _bare_run(tmp_path)
    (folder / "events.json").write_text(text)
    with pytest.raises(ArtifactError, match=f"events.json: {message}"):
        load_run(folder)


def test_not_a_run_folder(tmp_path):
    with pytest.raises(ArtifactError, match="run folder not found"):
        load_run(tmp_path / "nope")
    (tmp_path / "file").write_text("")
    with pytest.raises(ArtifactError, match="not a folder"):
        load_run(tmp_path / "file")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ArtifactError, match="not a run folder"):
        load_run(tmp_path / "empty")


def test_desired_pose_needs_a_scenario():
    assert desired_pose(None) is None


def test_run_labels(tmp_path):
    assert run_labels(tmp_path / "cpc", tmp_path / "separated") == ("cpc", "separated")
    assert run_labels(tmp_path / "a" / "run", tmp_path / "b" / "run") == ("a/run", "b/run")
    assert run_labels(tmp_path / "run", tmp_path / "run") == ("A", "B")
