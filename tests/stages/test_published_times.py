"""The paper's published times reach the CLI and the benchmarks only through io.published."""

from __future__ import annotations

import re

import pytest

from capturekit.io.published import read_published
from capturekit.stages.bench_replay import latency_table
from capturekit.stages.capture_study import paper_capture_s
from tests.conftest import REPO

PAPER = read_published()["closed_loop"]


def _events(reached_s: float | None) -> dict[str, object]:
    span = {"position_max_m": 0.01, "position_rms_m": 0.005}
    span |= {"attitude_max_deg": 0.5, "attitude_rms_deg": 0.2}
    return {
        "tracking": {"overall": span, "within_2m": span},
        "reached_desired_pose_s": reached_s,
        "nees": {"mean": 6.0},
        "propellant_kg": 0.1,
    }


def test_capture_time_is_the_published_difference():
    assert paper_capture_s() == pytest.approx(PAPER["captured_s"] - PAPER["reached_desired_pose_s"])
    assert paper_capture_s() == pytest.approx(48.25)


def test_latency_table_names_the_published_time():
    lines = latency_table(_events(60.0), _events(None))
    (row,) = [line for line in lines if line.startswith("| desired pose reached")]
    assert row == "| desired pose reached (s; paper 68.25) | 60.00 | — |"


@pytest.mark.parametrize(
    "path",
    [
        "cli/__init__.py",
        "cli/bench.py",
        "cli/campaign.py",
        "stages/capture_study.py",
        "stages/bench_replay.py",
    ],
)
def test_no_published_time_literal_left(path):
    text = (REPO / "capturekit" / path).read_text()
    for key in ("reached_desired_pose_s", "captured_s"):
        literal = f"{PAPER[key]:g}"
        assert not re.search(rf"(?<![\d.]){re.escape(literal)}(?![\d])", text), (path, literal)
