"""The command lines that fly a campaign's run again."""

from __future__ import annotations

import shlex
from collections.abc import Sequence
from pathlib import Path

from capturekit.io.campaign import BASE_SCENARIO, CAMPAIGN_TOML


def replay_command(out_dir: Path, overrides: Sequence[str], run_dir: Path) -> str:
    """The capturekit replay command line that flies a run with these (world) overrides
    (see docs/campaign.md on drift: drifted cameras also need the undrifted calibration
    in the run folder, which the campaign writes there)."""
    parts = [
        "capturekit",
        "replay",
        "--run",
        str(run_dir),
        "--scenario",
        str(out_dir / BASE_SCENARIO),
    ]
    for o in overrides:
        parts += ["--set", o]
    return " ".join(shlex.quote(p) for p in parts)


def rerun_command(out_dir: Path, index: int, campaign_file: str | None = None) -> str:
    """The capturekit campaign command line that reruns run ``index`` into ``reruns/``."""
    file = campaign_file or str(out_dir / CAMPAIGN_TOML)
    return " ".join(
        shlex.quote(p)
        for p in ("capturekit", "campaign", file, "--out", str(out_dir), "--rerun", str(index))
    )
