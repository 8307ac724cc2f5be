"""Stage ``campaign``: Monte Carlo runs of the mission, locally or on Dask.

``campaign(CampaignConfig(...))`` plans the runs of a campaign file (core.campaign.spec: each
run is the base scenario plus ``--set`` overrides), skips the runs whose summary part
exists, and runs the rest as independent tasks:

- ``Executor.LOCAL``: in this process one after the other (``workers=1``), or on a pool
  of spawned processes (``workers>1``; DART is not fork-safe, so never forked);
- ``Executor.DASK``: ``dask.distributed`` — a ``LocalCluster`` of ``workers`` nanny
  processes with one thread each (``processes=True``, spawned), or an existing scheduler
  by address (its workers must see ``out_dir`` and have capturekit installed).

Each task (``run_task``, in ``stages._campaign_run``) builds its scenario, runs the mission
into ``DIR/runs/run-NNNNN`` and writes its one-row summary part
``DIR/summary/part-NNNNN.summary.parquet`` atomically, *in the worker*: a run is finished
once its part exists, whatever happens to the client or the other workers afterwards. A
run that raises is recorded with its error
(``status = "error"``, type, message, traceback) and never stops the others; a run whose
worker dies is retried (Dask: on another worker, up to ``allowed-failures``; the local
pool: up to ``MAX_ATTEMPTS``) and then recorded as an error.

The mission itself is behind one adapter, ``stages._campaign_run._mission``: see its
docstring.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from capturekit.campaign.commands import replay_command, rerun_command
from capturekit.campaign.executors import ExecutorInfo, Runner, run_dask, run_local
from capturekit.core.campaign.columns import flatten_values
from capturekit.core.campaign.plan import check_against, plan_run
from capturekit.core.campaign.spec import CampaignSpec, Executor, RunPlan
from capturekit.core.mission.events import comparable_events
from capturekit.errors import CaptureKitError, ScenarioError
from capturekit.io import catalog
from capturekit.io.atomic import atomic_write_bytes, ensure_run_folder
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
    summary_columns,
    write_plan,
)
from capturekit.io.manifest import sha256_file, versions
from capturekit.io.scenario_file import load_scenario
from capturekit.stages._campaign_run import Columns, RunTask, lost_run, run_task
from capturekit.stages._common import progress

log = logging.getLogger(__name__)

PLAN_PARQUET = catalog.PLAN_PARQUET.path
RUNS_DIR = catalog.RUNS_DIR.path
_WARM = ("capturekit.stages.simulate",)
"""Modules a worker imports before its first run (the mission's imports, warmed up)."""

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

        runner = Runner(run_task, lost_run, _WARM)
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
