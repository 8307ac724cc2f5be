"""A run folder's artifacts as the report reads them (``load_run``).

What a stage did not produce is None (an empty mapping for the measurements' metadata):
the report says so instead of failing. The tables are checked (schema, columns, types)
when the run is loaded and their columns read when first used (``io.parquet.ColumnTable``):
a report holds only the columns it draws, not the whole truth of a long mission.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.events import MissionEvents
from capturekit.errors import ArtifactError
from capturekit.io import catalog
from capturekit.io.events import read_events
from capturekit.io.manifest import MANIFEST, read_manifest
from capturekit.io.parquet import TRUTH_SCHEMA, ColumnTable, open_columns
from capturekit.io.scenario_file import load_scenario

CLOSED_LOOP_PARQUET = catalog.CLOSED_LOOP_PARQUET.path
CLOSED_LOOP_SCHEMA = catalog.CLOSED_LOOP_PARQUET.schema_id
EVENTS_JSON = catalog.EVENTS_JSON.path
FRAMES_SCHEMA = catalog.FRAMES_PARQUET.schema_id
MEASUREMENTS_SCHEMA = catalog.MEASUREMENTS_PARQUET.schema_id
INPUTS = (
    catalog.SCENARIO_TOML,
    catalog.CLOSED_LOOP_SCENARIO_TOML,
    catalog.TRUTH_PARQUET,
    catalog.FRAMES_PARQUET,
    catalog.MEASUREMENTS_PARQUET,
    catalog.CLOSED_LOOP_PARQUET,
    catalog.EVENTS_JSON,
    catalog.FIGURES_DIR,
    catalog.BENCH_VISION_CSV,
    catalog.BENCH_INITIAL_CSV,
)
"""The artifacts of a run folder a report reads, where they are."""


@dataclass(frozen=True)
class RunData:
    """Everything a report reads from a run folder; None where a stage has not run."""

    run_dir: Path
    label: str
    manifest: dict[str, Any]
    scenario: Scenario | None
    truth: Mapping[str, np.ndarray] | None
    frames: Mapping[str, np.ndarray] | None
    measurements: Mapping[str, np.ndarray] | None
    measurements_meta: dict[str, Any]
    closed_loop: Mapping[str, np.ndarray] | None
    events: MissionEvents | None
    bench_vision: list[dict[str, str]] | None
    bench_initial: list[dict[str, str]] | None

    @property
    def events_dict(self) -> dict[str, Any] | None:
        """The events in events.json's layout, for the figures that read it so."""
        return None if self.events is None else self.events.to_dict()

    @property
    def algorithm(self) -> str:
        return str(self.measurements_meta.get("algorithm", ""))

    def states(self) -> Mapping[str, np.ndarray]:
        """The table the scene is drawn from: the closed loop if it ran, else the truth,
        else the images' frames (a run folder of an imported recording)."""
        if self.closed_loop is not None:
            return self.closed_loop
        if self.truth is not None:
            return self.truth
        if self.frames is not None:
            return self.frames
        raise ArtifactError(f"{catalog.TRUTH_PARQUET.under(self.run_dir)}: not found")


def check_run_folder(run_dir: Path) -> None:
    """ArtifactError unless ``run_dir`` is a run folder (a manifest or a truth table)."""
    if not run_dir.exists():
        raise ArtifactError(f"{run_dir}: run folder not found")
    if not run_dir.is_dir():
        raise ArtifactError(f"{run_dir}: not a folder")
    if not (run_dir / MANIFEST).exists() and not catalog.TRUTH_PARQUET.under(run_dir).exists():
        raise ArtifactError(
            f"{run_dir}: not a run folder (no {MANIFEST}, no truth.parquet); "
            "make one with `capturekit run --run DIR`"
        )


def _table(path: Path, schema: str) -> tuple[ColumnTable, dict[str, Any]] | None:
    return open_columns(path, schema) if path.exists() else None


def _csv_rows(path: Path) -> list[dict[str, str]] | None:
    if not path.exists():
        return None
    try:
        with path.open(newline="") as fh:
            return list(csv.DictReader(fh))
    except (OSError, csv.Error) as exc:
        raise ArtifactError(f"{path}: unreadable CSV ({exc})") from None


def load_run(run_dir: Path, scenario: Scenario | None = None, label: str | None = None) -> RunData:
    """Read a run folder's artifacts (the missing ones as None)."""
    check_run_folder(run_dir)
    if scenario is None:
        # simulate's scenario (it matches truth.parquet); a folder replay alone wrote into
        # (a campaign run) has only the closed loop's
        for art in (catalog.SCENARIO_TOML, catalog.CLOSED_LOOP_SCENARIO_TOML):
            if art.under(run_dir).exists():
                scenario = load_scenario(art.under(run_dir))
                break
    truth = _table(catalog.TRUTH_PARQUET.under(run_dir), TRUTH_SCHEMA)
    frames = _table(catalog.FRAMES_PARQUET.under(run_dir), FRAMES_SCHEMA)
    meas = _table(catalog.MEASUREMENTS_PARQUET.under(run_dir), MEASUREMENTS_SCHEMA)
    cl = _table(run_dir / CLOSED_LOOP_PARQUET, CLOSED_LOOP_SCHEMA)
    return RunData(
        run_dir,
        label or run_dir.name,
        read_manifest(run_dir),
        scenario,
        truth[0] if truth else None,
        frames[0] if frames else None,
        meas[0] if meas else None,
        meas[1] if meas else {},
        cl[0] if cl else None,
        read_events(run_dir / EVENTS_JSON) if (run_dir / EVENTS_JSON).exists() else None,
        _csv_rows(catalog.BENCH_VISION_CSV.under(run_dir)),
        _csv_rows(catalog.BENCH_INITIAL_CSV.under(run_dir)),
    )


def desired_pose(scenario: Scenario | None) -> tuple[Sequence[float], Sequence[float]] | None:
    """The desired rendezvous pose of Eq. 49: position (m) and attitude (°); None without
    a scenario."""
    if scenario is None:
        return None
    a = scenario.approach
    return tuple(a.desired_position), tuple(a.desired_attitude_deg)
