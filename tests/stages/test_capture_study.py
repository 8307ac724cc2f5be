"""The capture study: every case captured or failing with a reason; CP&C against separated."""

import json

import pytest

pytest.importorskip("dartpy")

from capturekit.stages.capture_study import (
    DEFAULT_CASES,
    CaptureCase,
    CaptureStudyConfig,
    capture_study,
)


@pytest.mark.slow
def test_capture_study(paper, tmp_path):
    out = tmp_path / "capture.json"
    result = capture_study(CaptureStudyConfig(paper, out))
    print("\n" + result.markdown())
    rows = {(r["case"], r["planner"], r["base_hold"]): r for r in result.rows}
    assert len(rows) == len(DEFAULT_CASES)
    cpc, sep = (
        rows[("three-axis", "cpc", "relative")],
        rows[("three-axis", "separated", "relative")],
    )
    assert cpc["success"] and sep["success"]
    # CP&C keeps the base far stiller than the separated method.
    assert cpc["base_attitude_disturbance_deg"] < 0.1 * sep["base_attitude_disturbance_deg"]
    assert cpc["base_position_disturbance_mm"] < 0.1 * sep["base_position_disturbance_mm"]
    for r in result.rows:
        assert r["success"] or r["failure_reason"], r
        if r["success"]:
            assert r["ee_error_at_grasp_mm"] < 2.0
            assert r["collisions"] == 0
    # With the base following the target every case is captured; holding the base still,
    # the arm alone follows 1 and 2 °/s and gives up on 5 °/s with its reason.
    assert all(r["success"] for r in result.rows if r["base_hold"] == "relative")
    fast = rows[("spin 5°/s", "cpc", "inertial")]
    assert not fast["success"] and "unreachable" in fast["failure_reason"]
    saved = json.loads(out.read_text())
    assert saved["benchmark"] == "capture" and len(saved["rows"]) == len(rows)


def test_capture_study_writes_failures_with_reasons(paper, tmp_path):
    """One quick case that cannot start (the target beyond reach): the row says why."""
    case = CaptureCase("far", "cpc", ("approach.desired_position=[3.6, 0.0, 0.0]",))
    result = capture_study(CaptureStudyConfig(paper, tmp_path / "c.json", (case,)))
    (row,) = result.rows
    assert not row["success"] and "unreachable" in row["failure_reason"]
    assert "| far | cpc | relative | no |" in result.markdown()
