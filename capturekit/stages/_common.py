"""What every stage does the same way: check its inputs, stage its outputs, record itself
in the manifest together with them, show its progress."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from capturekit.core.config.scenario import Scenario
from capturekit.errors import ArtifactError, RunFolderError
from capturekit.io import manifest
from capturekit.io.atomic import Staging, staging
from capturekit.io.catalog import undeclared
from capturekit.io.manifest import StageEntry
from capturekit.io.verify import verify_inputs

__all__ = [
    "IMPORTED_KEY",
    "StageEntry",
    "Staging",
    "check_inputs",
    "imported_from",
    "progress",
    "record_stage",
    "record_stages",
    "refuse_imported",
    "staging",
]

IMPORTED_KEY = "imported_from"
"""The manifest key of the entries ``capturekit import`` records (render, calibrate,
simulate): the recording their artifacts came from."""


def check_inputs(run_dir: Path, stage: str, inputs: Iterable[str]) -> None:
    """Before any work: the manifest is readable and each input exists with the SHA-256
    its stage recorded (``io.verify.verify_inputs``)."""
    verify_inputs(run_dir, inputs, stage)


def record_stage(
    run_dir: Path,
    stage: str,
    scenario: Scenario,
    *,
    wall_time_s: float,
    artifacts: Iterable[str],
    extra: Mapping[str, Any] | None = None,
    staged: Staging | None = None,
) -> dict[str, Any]:
    """Record a finished stage in the run's manifest (``io.manifest.record_stage``); with
    ``staged``, commit its staged outputs together with the entry.

    Every recorded artifact must be one of the stage's outputs in the artifact catalog
    (``io.catalog``): a stage writes only what it declares, so that ``capturekit run``'s
    up-to-date checks see everything it wrote.
    """
    entry = StageEntry(stage, tuple(artifacts), wall_time_s, extra)
    return record_stages(run_dir, scenario, [entry], staged=staged)


def record_stages(
    run_dir: Path,
    scenario: Scenario,
    entries: Sequence[StageEntry],
    *,
    staged: Staging | None = None,
) -> dict[str, Any]:
    """``record_stage`` for several entries, committed with ``staged``'s outputs in one
    step (``io.manifest.record_stages``)."""
    for e in entries:
        stray = undeclared(e.stage, list(e.artifacts))
        if stray:
            raise ArtifactError(
                f"stage {e.stage!r} recorded {', '.join(stray)}: not among its outputs in "
                "io.catalog"
            )
    return manifest.record_stages(
        run_dir,
        entries,
        scenario_name=scenario.scenario.name,
        scenario_sha256=scenario.digest(),
        seed=scenario.seed,
        staging=staged,
    )


def imported_from(run_dir: Path) -> str | None:
    """The recording a run folder was imported from (``capturekit import``), from its
    manifest; None for a simulated run."""
    stages = manifest.read_manifest(run_dir)["stages"]
    for name in ("simulate", "render"):
        entry = stages.get(name)
        if isinstance(entry, dict) and entry.get(IMPORTED_KEY) is not None:
            return str(entry[IMPORTED_KEY])
    return None


def refuse_imported(run_dir: Path, stage: str) -> None:
    """RunFolderError, before any work, where ``stage`` would simulate over a recording
    brought in by ``capturekit import`` (its images, frames and calibration)."""
    recording = imported_from(run_dir)
    if recording is not None:
        raise RunFolderError(
            f"{run_dir}: imported from {recording} (capturekit import); `capturekit "
            f"{stage}` would replace the recording's artifacts with simulated ones: "
            "use another run folder"
        )


def progress(total: int, desc: str, unit: str, quiet: bool) -> Any:
    """A tqdm progress bar on stderr (rate and ETA), cleared when done; none with
    ``--quiet``."""
    from tqdm import tqdm  # imported when a stage runs, not with the CLI's --help

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=quiet, leave=False)
