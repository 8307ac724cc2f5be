"""Stage ``export``: capturekit's models in other tools' formats (``export urdf``).

The run folders get the same URDFs from ``simulate``; this writes them for a scenario
alone, into any folder, for Pinocchio, MuJoCo, RViz or Foxglove.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from capturekit.core.config.scenario import Scenario
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder
from capturekit.io.urdf import chaser_urdf, target_urdf, write_urdf

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExportUrdfConfig:
    """Inputs of ``export_urdf``: the scenario and the folder to write into."""

    scenario: Scenario
    out_dir: Path


@dataclass(frozen=True)
class ExportUrdfResult:
    chaser: Path
    target: Path


def export_urdf(config: ExportUrdfConfig) -> ExportUrdfResult:
    """Write ``chaser.urdf`` and ``target.urdf`` of the scenario into ``out_dir``."""
    out = ensure_run_folder(config.out_dir)
    chaser = catalog.CHASER_URDF.under(out)
    target = catalog.TARGET_URDF.under(out)
    write_urdf(chaser, chaser_urdf(config.scenario))
    write_urdf(target, target_urdf(config.scenario))
    log.info("wrote %s and %s", chaser, target)
    return ExportUrdfResult(chaser, target)
