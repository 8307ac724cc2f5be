"""One run of a campaign as a task (``stages.campaign``): ``RunTask``, run in a worker.

``run_task`` builds the run's scenario, flies the mission (``_mission``, the one adapter)
into ``DIR/runs/run-NNNNN`` and writes its one-row summary part atomically, in the worker;
a run that raises is recorded with its error, a hung one by its watchdog (``timeout``), and
``lost_run`` records the run whose worker died every time it was tried.
"""

from __future__ import annotations

import contextlib
import fnmatch
import gc
import json
import logging
import os
import shutil
import socket
import threading
import time
import traceback
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from capturekit.campaign.commands import rerun_command
from capturekit.core.campaign.spec import CalibrationSource, MissionOptions
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.events import MissionEvents, flatten_events
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder, hang_point
from capturekit.io.campaign import read_summary_row, series_digest, write_summary_row
from capturekit.io.scenario_file import load_scenario

log = logging.getLogger("capturekit.stages.campaign")  # the campaign's log lines, as before

Columns = tuple[tuple[str, str, str, str], ...]


@dataclass(frozen=True)
class RunTask:
    """One run as a task: small, picklable, and the whole recipe of the run."""

    out_dir: str
    index: int
    seed: int
    scenario_path: str
    overrides: tuple[str, ...]
    drift_overrides: tuple[str, ...]
    params: Mapping[str, Any]
    mission: MissionOptions
    drop: tuple[str, ...]
    run_dir: str
    part: str
    columns: Columns
    digest: str
    run_timeout_s: float | None = None  # None: ``default_run_timeout`` of the mission; 0: none


def default_run_timeout(duration_s: float) -> float:
    """Wall-clock limit of one run: 120 s plus 20 s per simulated second (a run of the
    paper's mission takes ~1 s per simulated second on one core: ample headroom)."""
    return 120.0 + 20.0 * duration_s


# ---- the mission adapter ----------------------------------------------------------


def _mission(
    scenario: Scenario, run_dir: Path, options: MissionOptions, write_bag: bool = True
) -> MissionEvents:
    """Fly one mission into ``run_dir`` (the closed loop, ``stages.replay``, with the
    calibration the campaign wrote there) and return its events (docs/closed-loop-schema.md).

    The cameras render in the worker's own process: Dask's worker processes are daemons and
    may not start rendering processes of their own, and the campaign's parallelism is the
    workers'.
    """
    from capturekit.core.config.scenario import PlannerKind
    from capturekit.stages.replay import ReplayConfig, parse_sensing, replay

    config = ReplayConfig(
        scenario,
        run_dir,
        sensing=parse_sensing(options.sensing),
        algorithm=options.algorithm,
        latency_compensation=options.latency_compensation,
        planner=PlannerKind(options.planner),
        render_in_process=True,
        write_bag=write_bag,
        quiet=True,
    )
    return replay(config).events


def _dropped(name: str, patterns: Sequence[str]) -> bool:
    """Whether the run folder's top-level ``name`` matches one of the drop patterns."""
    return any(fnmatch.fnmatchcase(name, p) for p in patterns)


# ---- one run, in a worker -------------------------------------------------------------

_RUNS_IN_PROCESS = 0


def _rss_mb() -> float:
    """Resident memory of this process now (Linux /proc; peak RSS elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _write_chaser_calibration(chaser: Scenario, run_dir: Path, source: CalibrationSource) -> None:
    """The calibration the chaser navigates with, from the undrifted cameras."""
    if source is CalibrationSource.STAGE:
        from capturekit.stages.calibrate import CalibrateConfig, calibrate

        calibrate(CalibrateConfig(chaser, run_dir, quiet=True))
        return
    from capturekit.core.camera.calibration import true_calibration
    from capturekit.io.calibration import write_calibration

    extra = {"source": "nominal: the exact model of the undrifted cameras (campaign)"}
    write_calibration(catalog.CALIBRATION_JSON.under(run_dir), true_calibration(chaser), extra)


def _drop(run_dir: Path, patterns: Sequence[str]) -> None:
    for pattern in patterns:
        for path in run_dir.glob(pattern):
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink()


def _base_row(task: RunTask) -> dict[str, Any]:
    return {
        "run_index": task.index,
        "seed": task.seed,
        "overrides": list(task.overrides),
        "drift_overrides": list(task.drift_overrides),
        "run_dir": os.path.relpath(task.run_dir, task.out_dir),
        **task.params,
    }


def _error_fields(exc: BaseException) -> dict[str, Any]:
    return {
        "status": "error",
        "error_type": type(exc).__name__,
        "error_message": str(exc),
        "error_traceback": "".join(traceback.format_exception(exc)),
    }


@contextlib.contextmanager
def _quiet_stages() -> Iterator[None]:
    """The stages' and the simulator's info lines (one set per run) are not logged."""
    names = ("capturekit.sim", "capturekit.render", "capturekit.vision", "capturekit.stages")
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(max(logging.WARNING, lg.getEffectiveLevel()))
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def _timeout_row(task: RunTask, limit_s: float) -> dict[str, Any]:
    return {
        **_base_row(task),
        "status": "timeout",
        "error_type": "RunTimeout",
        "error_message": f"the run took longer than --run-timeout {limit_s:g} s; "
        f"rerun: {rerun_command(Path(task.out_dir), task.index)}",
        "error_traceback": "",
    }


def _watchdog(task: RunTask, limit_s: float) -> threading.Timer | None:
    """In a worker process: after ``limit_s`` s, record the run as ``timeout`` and end
    the process (a hung run cannot be stopped otherwise); the executor then finds the
    part written and counts the run as finished. None in the campaign's own process."""
    import multiprocessing

    in_worker = multiprocessing.parent_process() is not None or (
        threading.current_thread() is not threading.main_thread()
    )
    if limit_s <= 0 or not in_worker:
        return None

    def expire() -> None:
        log.warning("run %d: timed out after %g s", task.index, limit_s)
        row = _timeout_row(task, limit_s)
        row["run_wall_time_s"] = limit_s
        row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
        write_summary_row(Path(task.part), row, task.columns, task.digest)
        os._exit(3)

    timer = threading.Timer(limit_s, expire)
    timer.daemon = True
    timer.start()
    return timer


def run_task(task: RunTask) -> dict[str, Any]:
    """Run one mission and write its summary part; never raises for the mission's errors.

    A task whose part already exists returns that row: a worker killed after writing the
    part but before the scheduler heard of it makes Dask run the task again, and a finished
    run is never flown (or rewritten) twice.
    """
    global _RUNS_IN_PROCESS
    part = Path(task.part)
    if part.exists():
        return read_summary_row(part)
    _RUNS_IN_PROCESS += 1
    t0 = time.perf_counter()
    run_dir = Path(task.run_dir)
    row = _base_row(task)
    timer: threading.Timer | None = None
    try:
        world = load_scenario(Path(task.scenario_path), (*task.overrides, *task.drift_overrides))
        limit = task.run_timeout_s
        timer = _watchdog(
            task, default_run_timeout(world.simulation.duration_s) if limit is None else limit
        )
        hang_point("campaign", f"run-{task.index}")
        chaser = load_scenario(Path(task.scenario_path), task.overrides)
        if run_dir.exists():  # what a killed earlier try left
            shutil.rmtree(run_dir)
        ensure_run_folder(run_dir)
        with _quiet_stages():
            _write_chaser_calibration(chaser, run_dir, task.mission.chaser_calibration)
            keep_bag = not _dropped(catalog.CLOSED_LOOP_BAG.path, task.drop)
            events = _mission(world, run_dir, task.mission, write_bag=keep_bag)
        _drop(run_dir, task.drop)
        row.update(flatten_events(events))
        row["events_json"] = json.dumps(events.to_dict(), sort_keys=True)
        row["series_sha256"] = series_digest(run_dir)
        row["status"] = "ok"
    except Exception as exc:
        log.warning("run %d: %s: %s", task.index, type(exc).__name__, exc)
        row.update(_error_fields(exc))
    if timer is not None:
        timer.cancel()
    gc.collect()
    row["run_wall_time_s"] = time.perf_counter() - t0
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["worker_pid"] = os.getpid()
    row["worker_run_number"] = _RUNS_IN_PROCESS
    row["worker_rss_mb"] = _rss_mb()
    write_summary_row(Path(task.part), row, task.columns, task.digest)
    return row


def lost_run(task: RunTask, exc: BaseException) -> dict[str, Any]:
    """The row of a run whose worker died every time it was tried; written by the client."""
    row = {**_base_row(task), **_error_fields(exc)}
    write_summary_row(Path(task.part), row, task.columns, task.digest)
    return row
