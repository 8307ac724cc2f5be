"""A campaign with one run that hangs (``CAPTUREKIT_HANG_AT``) finishes: the hung run is
recorded as ``timeout`` with its parameters and the command that reruns it."""

from __future__ import annotations

import os

import pandas as pd
import pytest

from capturekit.core.campaign.spec import Executor
from capturekit.io.atomic import HANG_ENV
from capturekit.stages._campaign_run import default_run_timeout
from capturekit.stages.campaign import CampaignConfig, campaign
from tests.stages.test_campaign import write_campaign


def test_default_timeout_grows_with_the_mission() -> None:
    assert default_run_timeout(600.0) > default_run_timeout(75.0) >= 120.0


def test_hung_run_is_recorded_as_timeout(tmp_path, monkeypatch) -> None:
    pytest.importorskip("dartpy")
    path = write_campaign(tmp_path, runs=2)
    monkeypatch.setenv(HANG_ENV, "campaign:run-1")  # inherited by the spawned worker
    out = tmp_path / "out"
    result = campaign(
        CampaignConfig(path, out, executor=Executor.LOCAL, workers=1, run_timeout_s=8.0, quiet=True)
    )
    assert (result.ran, result.ok, result.errors) == (2, 1, 1)
    rows = pd.read_parquet(out / "summary").sort_values("run_index")
    assert list(rows["status"]) == ["ok", "timeout"]
    hung = rows.iloc[1]
    assert hung["error_type"] == "RunTimeout"
    assert "--rerun 1" in hung["error_message"]
    assert "seed" in rows.columns and hung["seed"] != rows.iloc[0]["seed"]
    report = (out / "report.md").read_text()
    assert "RunTimeout" in report
    assert os.environ[HANG_ENV] == "campaign:run-1"


@pytest.mark.slow
def test_hung_run_on_an_external_dask_cluster(tmp_path) -> None:
    """``dask scheduler`` and a ``dask worker`` started here: the hung run's worker ends
    after writing its ``timeout`` row, its nanny restarts it, the campaign finishes."""
    pytest.importorskip("distributed")
    import socket
    import subprocess
    import sys
    import time

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    env = {**os.environ, HANG_ENV: "campaign:run-0"}
    procs = [
        subprocess.Popen(
            [*dask, "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        time.sleep(3)
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1"],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        path = write_campaign(tmp_path, runs=2)
        out = tmp_path / "out"
        result = campaign(
            CampaignConfig(
                path,
                out,
                executor=Executor.DASK,
                scheduler=address,
                run_timeout_s=20.0,
                quiet=True,
            )
        )
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(timeout=30)
    rows = pd.read_parquet(out / "summary").sort_values("run_index")
    assert list(rows["status"]) == ["timeout", "ok"]
    assert (result.ok, result.errors) == (1, 1)
