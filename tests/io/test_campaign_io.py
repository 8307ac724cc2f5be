"""Campaign files and tables: errors name the file, tables round-trip, parts read as one."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pyarrow.dataset as ds
import pytest

from capturekit.core.campaign.plan import plan_run
from capturekit.core.mission.truth import ColumnSpec
from capturekit.errors import ArtifactError, ScenarioError
from capturekit.io.campaign import (
    default_campaign_path,
    finished_runs,
    part_path,
    plan_row,
    read_campaign,
    read_plan,
    read_summary,
    read_summary_row,
    series_digest,
    summary_columns,
    write_plan,
    write_summary_row,
)
from capturekit.io.parquet import write_table


@pytest.fixture(scope="module")
def spec_and_base(paper):
    spec, base_path = read_campaign(default_campaign_path())
    return spec, paper.to_dict(), base_path


def test_the_paper_campaign_names_the_paper_scenario(spec_and_base, paper_path):
    _, _, base_path = spec_and_base
    assert base_path.resolve() == paper_path.resolve()


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("[campaign\n", "malformed TOML"),
        ("[campaign]\nname = 'x'\n", "campaign.scenario: missing required key"),
        ("[campaign]\nname='x'\nscenario='s.toml'\nseed=-1\n", "campaign.seed: expected a value"),
        (
            "[campaign]\nname='x'\nscenario='s.toml'\n[[dispersions]]\nkey='a'\n",
            "dispersions[0].distribution",
        ),
        ("[campaign]\nname='x'\nscenario='s.toml'\n[mission]\nplanner=3\n", "mission.planner"),
        ("[campaign]\nname='x'\nscenario='s.toml'\n[extra]\n", "extra: unknown key"),
    ],
)
def test_a_bad_campaign_file_is_one_error_naming_it(tmp_path, text, fragment):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        read_campaign(path)
    assert str(err.value).startswith(str(path))
    assert fragment in str(err.value)
    with pytest.raises(ScenarioError, match="campaign file not found"):
        read_campaign(tmp_path / "missing.toml")


def test_the_plan_round_trips(tmp_path, spec_and_base):
    spec, base, _ = spec_and_base
    plans = [plan_run(spec, base, i) for i in range(6)]
    write_plan(tmp_path / "plan.parquet", spec, plans, "abc")
    rows, meta = read_plan(tmp_path / "plan.parquet")
    assert meta == {"campaign_digest": "abc"}
    assert rows == [plan_row(spec, p) for p in plans]
    assert rows[2]["overrides"] == list(plans[2].overrides)


def _row(spec, base, index, **extra):
    from dataclasses import replace

    from capturekit.core.campaign.columns import flatten_values
    from capturekit.core.mission.events import flatten_events
    from tests.core.mission.example_events import example_events

    plan = plan_run(spec, base, index)
    return {
        "run_index": index,
        "seed": plan.seed,
        "status": "ok",
        "overrides": list(plan.overrides),
        "drift_overrides": list(plan.drift_overrides),
        **flatten_values(spec, plan),
        **flatten_events(
            replace(
                example_events(captured_s=None),
                success=index % 2 == 0,
                reached_desired_pose_s=60.0 + index,
            )
        ),
        **extra,
    }


def test_summary_parts_read_back_as_one_table(tmp_path, spec_and_base):
    spec, base, _ = spec_and_base
    cols = summary_columns(spec)
    for i in (3, 0, 1):
        write_summary_row(part_path(tmp_path, i), _row(spec, base, i), cols, "d")
    error = _row(spec, base, 2, status="error", error_type="ValueError", error_message="boom")
    error["success"] = None
    write_summary_row(part_path(tmp_path, 2), error, cols, "d")
    assert sorted(finished_runs(tmp_path)) == [0, 1, 2, 3]
    # A part being written (the atomic write's temporary) is not a finished run.
    (tmp_path / "summary" / ".part-00004.summary.parquet.tmp-1234").write_bytes(b"partial")
    assert sorted(finished_runs(tmp_path)) == [0, 1, 2, 3]
    frame = read_summary(tmp_path)
    assert list(frame["run_index"]) == [0, 1, 2, 3]
    assert list(frame.columns) == [c[0] for c in cols]
    assert frame.loc[2, "error_message"] == "boom" and frame.loc[2, "status"] == "error"
    assert frame.loc[1, "reached_desired_pose_s"] == 61.0
    assert math.isnan(frame.loc[0, "captured_s"])
    # pandas and pyarrow read the folder directly, as a dataset.
    assert len(pd.read_parquet(tmp_path / "summary")) == 4
    assert ds.dataset(tmp_path / "summary", format="parquet").count_rows() == 4
    row = read_summary_row(part_path(tmp_path, 1))
    assert row["overrides"] == _row(spec, base, 1)["overrides"]


def test_reading_a_folder_without_parts_is_an_error(tmp_path):
    with pytest.raises(ArtifactError, match="no summary parts"):
        read_summary(tmp_path)


def test_series_digest_follows_the_values_only(tmp_path):
    specs = [ColumnSpec("time", "s", "t"), ColumnSpec("x", "m", "x")]
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        d.mkdir()
    write_table(a / "t.parquet", {"time": np.arange(5.0), "x": np.ones(5)}, specs, "s/1", {"k": 1})
    write_table(b / "t.parquet", {"time": np.arange(5.0), "x": np.ones(5)}, specs, "s/1", {"k": 2})
    assert series_digest(a) == series_digest(b)
    write_table(
        b / "t.parquet", {"time": np.arange(5.0), "x": np.full(5, 1.0 + 1e-15)}, specs, "s/1"
    )
    assert series_digest(a) != series_digest(b)
