"""Stage ``campaign``: Monte Carlo runs of the mission, locally or on Dask.

``campaign(CampaignConfig(...))`` plans the runs of a campaign file (core.campaign.spec: each
run is the base scenario plus ``--set`` overrides), skips the runs whose summary part
exists, and runs the rest as independent tasks:

- ``Executor.LOCAL``: in this process one after the other (``workers=1``), or on a pool
  of spawned processes (``workers>1``; DART is not fork-safe, so never forked);
- ``Executor.DASK``: ``dask.distributed`` — a ``LocalCluster`` of ``workers`` nanny
  processes with one thread each (``processes=True``, spawned), or an existing scheduler
  by address (its workers must see ``out_dir`` and have capturekit installed).

Each task (``run_task``) builds its scenario, runs the mission into ``DIR/runs/run-NNNNN``
and writes its one-row summary part ``DIR/summary/part-NNNNN.summary.parquet``
atomically, *in the worker*: a run is finished once its part exists, whatever happens to
the client or the other workers afterwards. A run that raises is recorded with its error
(``status = "error"``, type, message, traceback) and never stops the others; a run whose
worker dies is retried (Dask: on another worker, up to ``allowed-failures``; the local
pool: up to ``MAX_ATTEMPTS``) and then recorded as an error.

The mission itself is behind one adapter, ``_mission``: see its docstring.
"""

from __future__ import annotations

import contextlib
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from capturekit.campaign.commands import replay_command, rerun_command
from capturekit.campaign.executors import ExecutorInfo, Runner, run_dask, run_local
from capturekit.core.campaign.columns import flatten_values
from capturekit.core.campaign.plan import check_against, plan_run
from capturekit.core.campaign.spec import (
    CalibrationSource,
    CampaignSpec,
    Executor,
    MissionOptions,
    RunPlan,
)
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.events import MissionEvents, comparable_events, flatten_events
from capturekit.errors import CaptureKitError, ScenarioError
from capturekit.io import catalog
from capturekit.io.atomic import atomic_write_bytes, ensure_run_folder, hang_point
from capturekit.io.campaign import (
    BASE_SCENARIO,
    CAMPAIGN_JSON,
    CAMPAIGN_TOML,
    RERUNS_DIR,
    SUMMARY_DIR,
    finished_runs,
    part_path,
    read_campaign,
    read_plan,
    read_summary_row,
    series_digest,
    summary_columns,
    write_plan,
    write_summary_row,
)
from capturekit.io.manifest import sha256_file, versions
from capturekit.io.scenario_file import load_scenario
from capturekit.stages._common import progress

log = logging.getLogger(__name__)

PLAN_PARQUET = catalog.PLAN_PARQUET.path
RUNS_DIR = catalog.RUNS_DIR.path
_WARM = ("capturekit.stages.simulate",)
"""Modules a worker imports before its first run (the mission's imports, warmed up)."""

Columns = tuple[tuple[str, str, str, str], ...]


# ---- configs and results ------------------------------------------------------------


@dataclass(frozen=True)
class CampaignConfig:
    """Inputs of ``campaign``."""

    campaign_path: Path
    out_dir: Path
    runs: int | None = None  # None: the campaign file's
    executor: Executor = Executor.LOCAL
    workers: int = 1
    scheduler: str | None = None  # Dask scheduler address; None: a LocalCluster
    overrides: tuple[str, ...] = ()  # extra --set for every run (part of the campaign)
    retry_errors: bool = False  # run again the runs recorded with an error
    report: bool = True
    quiet: bool = False
    run_timeout_s: float | None = None  # None: from the mission length; 0: none


@dataclass(frozen=True)
class CampaignResult:
    out_dir: Path
    planned: int
    skipped: int  # finished before this call
    ran: int
    ok: int
    errors: int
    runs_wall_s: float  # first task submitted to last result
    executor: ExecutorInfo
    report: Any = None  # stages.campaign_report.CampaignReportResult, when written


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


def _mission(scenario: Scenario, run_dir: Path, options: MissionOptions) -> MissionEvents:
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
        quiet=True,
    )
    return replay(config).events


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
            events = _mission(world, run_dir, task.mission)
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


def _lost_run(task: RunTask, exc: BaseException) -> dict[str, Any]:
    """The row of a run whose worker died every time it was tried; written by the client."""
    row = {**_base_row(task), **_error_fields(exc)}
    write_summary_row(Path(task.part), row, task.columns, task.digest)
    return row


# ---- planning -----------------------------------------------------------------------


@dataclass(frozen=True)
class Prepared:
    """A campaign folder made ready: spec, plans, the schema of its summary rows."""

    spec: CampaignSpec
    digest: str
    out_dir: Path
    scenario_path: Path  # DIR/base_scenario.toml
    plans: tuple[RunPlan, ...]
    columns: Columns
    meta: dict[str, Any] = field(default_factory=dict)


def _with_overrides(spec: CampaignSpec, extra: Sequence[str]) -> CampaignSpec:
    from dataclasses import replace

    if not extra:
        return spec
    return replace(spec, meta=replace(spec.meta, overrides=(*spec.meta.overrides, *extra)))


def prepare(
    campaign_path: Path, out_dir: Path, runs: int | None, overrides: Sequence[str] = ()
) -> Prepared:
    """Read the campaign, create or check ``out_dir`` and write or extend its plan."""
    from capturekit.core.campaign.spec import campaign_to_plain
    from capturekit.io.campaign import plan_row

    spec, base_path = read_campaign(campaign_path)
    spec = _with_overrides(spec, overrides)
    if not base_path.is_file():
        raise ScenarioError(f"{campaign_path}: campaign.scenario: {base_path}: file not found")
    base_bytes = base_path.read_bytes()
    ensure_run_folder(out_dir)
    digest = _digest(spec.digest(), base_bytes)
    record_path = out_dir / CAMPAIGN_JSON
    if record_path.exists():
        try:
            record = json.loads(record_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise CaptureKitError(f"{record_path}: unreadable ({exc})") from None
        if record.get("digest") != digest:
            raise CaptureKitError(
                f"{out_dir}: holds campaign {record.get('name')!r} with other settings "
                f"(digest {str(record.get('digest'))[:12]}…, this one {digest[:12]}…); "
                "use another --out, or the same file and --set options"
            )
    else:
        atomic_write_bytes(out_dir / CAMPAIGN_TOML, campaign_path.read_bytes())
        atomic_write_bytes(out_dir / BASE_SCENARIO, base_bytes)
        record = {
            "format": "capturekit.campaign/1",
            "name": spec.meta.name,
            "digest": digest,
            "campaign_file": str(campaign_path.resolve()),
            "base_scenario_file": str(base_path.resolve()),
            "base_scenario_sha256": sha256_file(base_path),
            "extra_overrides": list(overrides),
            "spec": campaign_to_plain(spec),
            "versions": campaign_versions(),
        }
        atomic_write_bytes(record_path, (json.dumps(record, indent=2) + "\n").encode())
    scenario_path = out_dir / BASE_SCENARIO
    base = load_scenario(scenario_path, spec.meta.overrides).to_dict()
    check_against(spec, base)
    n = runs if runs is not None else spec.meta.runs
    plan_path = out_dir / PLAN_PARQUET
    recorded: list[dict[str, Any]] = []
    if plan_path.exists():
        recorded, _meta = read_plan(plan_path)
    total = max(n, len(recorded))
    plans = tuple(plan_run(spec, base, i) for i in range(total))
    for row in recorded:
        fresh = plan_row(spec, plans[row["run_index"]])
        if _normalise(fresh) != _normalise(row):
            raise CaptureKitError(
                f"{plan_path}: run {row['run_index']} was planned with other parameters than "
                "this capturekit draws (a different version?); use another --out"
            )
    if total > len(recorded):
        write_plan(plan_path, spec, plans, digest)
    return Prepared(
        spec,
        digest,
        out_dir,
        scenario_path,
        plans[:n],
        tuple(summary_columns(spec)),
        record,
    )


def campaign_versions() -> dict[str, str]:
    """``io.manifest.versions()`` with Dask's."""
    from importlib import metadata

    out = versions()
    for dist in ("dask", "distributed"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _digest(spec_digest: str, base_bytes: bytes) -> str:
    import hashlib

    return hashlib.sha256(spec_digest.encode() + b"\0" + base_bytes).hexdigest()


def _normalise(row: Mapping[str, Any]) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple | list) else v) for k, v in row.items()}


def make_task(
    prep: Prepared, plan: RunPlan, run_dir: Path, part: Path, run_timeout_s: float | None = None
) -> RunTask:
    return RunTask(
        out_dir=str(prep.out_dir),
        index=plan.index,
        seed=plan.seed,
        scenario_path=str(prep.scenario_path),
        overrides=plan.overrides,
        drift_overrides=plan.drift_overrides,
        params=flatten_values(prep.spec, plan),
        mission=prep.spec.mission,
        drop=prep.spec.output.drop,
        run_dir=str(run_dir),
        part=str(part),
        columns=prep.columns,
        digest=prep.digest,
        run_timeout_s=run_timeout_s,
    )


def run_folder(out_dir: Path, index: int) -> Path:
    return out_dir / RUNS_DIR / f"run-{index:05d}"


# ---- the stage ----------------------------------------------------------------------


def campaign(config: CampaignConfig) -> CampaignResult:
    """Plan, run what is not finished, and write the report."""

    if config.workers < 1:
        raise CaptureKitError(f"campaign: --workers: expected >= 1, got {config.workers}")
    if config.scheduler and config.executor is not Executor.DASK:
        raise CaptureKitError("campaign: --scheduler needs --executor dask")
    prep = prepare(config.campaign_path, config.out_dir, config.runs, config.overrides)
    done = finished_runs(prep.out_dir)
    if config.retry_errors:
        failed = {i: p for i, p in done.items() if read_summary_row(p)["status"] != "ok"}
        for p in failed.values():
            p.unlink()  # a task with its part written returns that part (``run_task``)
        done = {i: p for i, p in done.items() if i not in failed}
    todo = [p for p in prep.plans if p.index not in done]
    skipped = len(prep.plans) - len(todo)
    tasks = [
        make_task(
            prep,
            p,
            run_folder(prep.out_dir, p.index),
            part_path(prep.out_dir, p.index),
            config.run_timeout_s,
        )
        for p in todo
    ]
    log.info(
        "campaign %s: %d runs planned, %d finished before, %d to run on %s",
        prep.spec.meta.name,
        len(prep.plans),
        skipped,
        len(tasks),
        config.executor.value,
    )
    counts = {"ok": 0, "error": 0, "timeout": 0}
    t0 = time.perf_counter()
    with progress(len(tasks), "campaign", "run", config.quiet) as bar:

        def on_row(row: dict[str, Any]) -> None:
            status = str(row.get("status"))
            status = status if status in counts else "error"
            counts[status] += 1
            bar.update(1)
            bar.set_postfix(refresh=False, **counts)

        runner = Runner(run_task, _lost_run, _WARM)
        if not tasks:
            info = ExecutorInfo(config.executor.value, 0, 0.0)
        elif config.executor is Executor.DASK:
            info = run_dask(tasks, config.workers, config.scheduler, runner, on_row)
        else:
            # a run can time out only in a worker process: a pool even for one worker
            isolate = config.run_timeout_s != 0
            info = run_local(tasks, config.workers, runner, on_row, isolate=isolate)
    wall = time.perf_counter() - t0 - info.startup_s
    report = None
    if config.report and finished_runs(prep.out_dir):
        from capturekit.stages.campaign_report import CampaignReportConfig, campaign_report

        report = campaign_report(CampaignReportConfig(prep.out_dir))
    return CampaignResult(
        prep.out_dir,
        len(prep.plans),
        skipped,
        len(tasks),
        counts["ok"],
        counts["error"] + counts["timeout"],
        wall,
        info,
        report,
    )


# ---- rerunning one run --------------------------------------------------------------


@dataclass(frozen=True)
class RerunConfig:
    campaign_path: Path
    out_dir: Path
    index: int
    overrides: tuple[str, ...] = ()
    quiet: bool = False


@dataclass(frozen=True)
class RerunResult:
    index: int
    run_dir: Path
    row: dict[str, Any]
    recorded: dict[str, Any] | None  # the campaign's row of this run, if it has one
    differences: tuple[str, ...]  # columns that differ from it (machine timings excluded)
    command: str  # the equivalent capturekit replay command

    @property
    def identical(self) -> bool | None:
        return None if self.recorded is None else not self.differences


MACHINE_COLUMNS = frozenset(
    {
        "run_wall_time_s",
        "worker",
        "worker_pid",
        "worker_run_number",
        "worker_rss_mb",
        "run_dir",
        "error_traceback",
        "wall_time_s",
        "realtime_factor",
        "events_json",
    }
)
"""Summary columns that describe the machine or the folder, not the run's outcome."""


def comparable_row(row: Mapping[str, Any]) -> dict[str, Any]:
    """A summary row without the machine's columns, events JSON without its timings."""
    out = {k: v for k, v in row.items() if k not in MACHINE_COLUMNS}
    if row.get("events_json"):
        out["events"] = comparable_events(json.loads(row["events_json"]))
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (a == b) or (a != a and b != b)
    return bool(a == b)


def differences(a: Mapping[str, Any], b: Mapping[str, Any]) -> tuple[str, ...]:
    ca, cb = comparable_row(a), comparable_row(b)
    keys = sorted(set(ca) | set(cb))
    return tuple(k for k in keys if not _same(ca.get(k), cb.get(k)))


def rerun(config: RerunConfig) -> RerunResult:
    """Run one planned run again, into ``DIR/reruns/run-NNNNN``, and compare it with the
    campaign's row of it."""
    prep = prepare(config.campaign_path, config.out_dir, None, config.overrides)
    recorded_plans = read_plan(prep.out_dir / PLAN_PARQUET)[0]
    if not 0 <= config.index < len(recorded_plans):
        raise CaptureKitError(
            f"campaign: --rerun {config.index}: the plan has runs 0 to {len(recorded_plans) - 1}"
        )
    if config.index < len(prep.plans):
        plan = prep.plans[config.index]
    else:
        base = load_scenario(prep.scenario_path, prep.spec.meta.overrides).to_dict()
        plan = plan_run(prep.spec, base, config.index)
    run_dir = prep.out_dir / RERUNS_DIR / f"run-{config.index:05d}"
    part = prep.out_dir / RERUNS_DIR / f"run-{config.index:05d}.summary.parquet"
    part.unlink(missing_ok=True)  # an earlier rerun's: this one flies again
    run_task(make_task(prep, plan, run_dir, part))
    row = read_summary_row(part)  # as read back, so that it compares like the recorded one
    recorded_part = part_path(prep.out_dir, config.index)
    recorded = read_summary_row(recorded_part) if recorded_part.exists() else None
    diffs = differences(row, recorded) if recorded is not None else ()
    return RerunResult(
        config.index,
        run_dir,
        row,
        recorded,
        diffs,
        replay_command(prep.out_dir, plan.world_overrides, run_dir),
    )


__all__ = [
    "SUMMARY_DIR",
    "CampaignConfig",
    "CampaignResult",
    "RerunConfig",
    "RerunResult",
    "campaign",
    "replay_command",
    "rerun",
    "rerun_command",
    "run_task",
]
