"""replay writes its resolved scenario to its own artifact and leaves simulate's alone."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from capturekit.cli import main
from capturekit.io import catalog
from capturekit.io.scenario_file import load_scenario, write_scenario
from tests.conftest import short

pytest.importorskip("dartpy")


def test_replay_with_set_leaves_scenario_toml_unchanged(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    simulate_scenario = catalog.SCENARIO_TOML.under(run)
    write_scenario(simulate_scenario, short(1.0))  # as simulate writes it beside truth.parquet
    before = simulate_scenario.read_bytes()

    args = ["replay", "--run", str(run), "--sensing", "truth", "--no-capture", "-q"]
    args += ["--set", "simulation.duration_s=1.0", "--set", "closed_loop.duration_s=0.5"]
    args += ["--set", "scenario.seed=7"]
    result = CliRunner().invoke(main, args)

    assert result.exit_code == 0, result.output
    assert simulate_scenario.read_bytes() == before
    replayed = load_scenario(catalog.CLOSED_LOOP_SCENARIO_TOML.under(run))
    assert replayed.seed == 7 and replayed.closed_loop.duration_s == 0.5
    assert load_scenario(simulate_scenario).seed != 7
