from __future__ import annotations

from pathlib import Path

import pytest

from capturekit.core.config.scenario import Scenario
from capturekit.io.scenario_file import default_scenario_path, load_scenario

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def paper() -> Scenario:
    return load_scenario()


@pytest.fixture(scope="session")
def paper_path() -> Path:
    return default_scenario_path()


def short(duration_s: float = 1.0, *extra: str) -> Scenario:
    """The paper scenario cut to a short run."""
    return load_scenario(None, (f"simulation.duration_s={duration_s}", *extra))
