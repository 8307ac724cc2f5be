"""What every stage does the same way: check its inputs, stage its outputs, record itself
in the manifest together with them, show its progress."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from capturekit.core.config.scenario import Scenario
from capturekit.errors import ArtifactError
from capturekit.io import manifest
from capturekit.io.atomic import Staging, staging
from capturekit.io.catalog import undeclared
from capturekit.io.verify import verify_inputs

__all__ = ["Staging", "check_inputs", "progress", "record_stage", "staging"]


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
    names = list(artifacts)
    stray = undeclared(stage, names)
    if stray:
        raise ArtifactError(
            f"stage {stage!r} recorded {', '.join(stray)}: not among its outputs in io.catalog"
        )
    return manifest.record_stage(
        run_dir,
        stage,
        scenario_name=scenario.scenario.name,
        scenario_sha256=scenario.digest(),
        seed=scenario.seed,
        wall_time_s=wall_time_s,
        artifacts=names,
        extra=extra,
        staging=staged,
    )


def progress(total: int, desc: str, unit: str, quiet: bool) -> Any:
    """A tqdm progress bar on stderr (rate and ETA), cleared when done; none with
    ``--quiet``."""
    from tqdm import tqdm  # imported when a stage runs, not with the CLI's --help

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=quiet, leave=False)
