"""Benchmark ``campaign``: the same runs on one Dask worker, on K, and in-process.

Measured in one call, on the same machine: the runs' wall time (first task submitted to
last result; the cluster's start and the workers' warm-up are reported apart) on a
LocalCluster of 1 worker and of K workers — the speed-up is their ratio — and in this
process (the local executor, once). 1 and K workers alternate, ``repeats`` times each,
and the fastest of each counts: the machine may be shared, and other jobs only ever slow
a campaign down. All the campaigns' per-run results must be identical (summary rows
without the machine's columns, and the digest of each run's time series). Memory: the
1-worker campaign's worker does every run; its RSS after each run gives the slope in MB
per run.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from capturekit.core.campaign.spec import Executor
from capturekit.core.campaign.statistics import rss_slope_mb_per_run
from capturekit.io.atomic import atomic_write_bytes, ensure_run_folder
from capturekit.io.campaign import default_campaign_path, read_summary
from capturekit.io.manifest import machine
from capturekit.stages.campaign import (
    CampaignConfig,
    CampaignResult,
    campaign,
    campaign_versions,
    differences,
)


@dataclass(frozen=True)
class BenchCampaignConfig:
    campaign_path: Path | None
    out: Path
    runs: int = 32
    workers: int = 2
    overrides: tuple[str, ...] = ()
    quiet: bool = False
    repeats: int = 2


@dataclass(frozen=True)
class BenchCampaignResult:
    machine: str
    campaign: str
    runs: int
    workers: int
    dask_1_s: float  # runs' wall time, 1 worker (the baseline), fastest of the repeats
    dask_k_s: float  # the same on K workers
    dask_1_all_s: tuple[float, ...]  # every repeat, in order (alternating with K)
    dask_k_all_s: tuple[float, ...]
    local_s: float  # in this process, one after the other
    startup_1_s: float
    startup_k_s: float
    speedup: float  # dask_1_s / dask_k_s
    speedup_with_startup: float
    mean_run_s: float  # mean run wall time in the 1-worker campaign
    identical: bool
    differing_runs: tuple[int, ...]
    failed_runs: int
    rss_first_mb: float
    rss_last_mb: float
    rss_slope_mb_per_run: float  # 1-worker campaign, runs 2..N (the first loads the libraries)
    probes: tuple[dict[str, Any], ...]  # the K workers: pid, threads, start method, …
    phases: tuple[dict[str, Any], ...] = ()  # every campaign run, with the others' CPU load
    foreign_load_1: float = float("nan")  # other processes' CPU share, counted 1-worker run
    foreign_load_k: float = float("nan")

    @property
    def disturbed(self) -> bool:
        """Other jobs used more than a tenth of the CPUs during a counted campaign."""
        return bool(max(self.foreign_load_1, self.foreign_load_k) > 0.10)

    def markdown(self) -> str:
        lines = [
            f"campaign speed, {self.runs} runs of {self.campaign}, {self.machine}",
            "",
            "| what | runs wall (s) | + start-up (s) | speed-up over 1 worker |",
            "|---|---:|---:|---:|",
            f"| Dask LocalCluster, 1 worker (baseline) | {self.dask_1_s:.1f} | "
            f"{self.startup_1_s:.1f} | 1.000 |",
            f"| Dask LocalCluster, {self.workers} workers | {self.dask_k_s:.1f} | "
            f"{self.startup_k_s:.1f} | {self.speedup:.3f} |",
            f"| local executor, in-process | {self.local_s:.1f} | – | "
            f"{self.dask_1_s / self.local_s:.3f} |",
            "",
            f"- fastest of {len(self.dask_1_all_s)} alternating repeats; every campaign "
            "(runs wall s, other processes' share of the CPUs meanwhile): "
            + ", ".join(
                f"{p['name']} {p['runs_wall_s']:.1f} s ({100 * p['foreign_load']:.0f} %)"
                for p in self.phases
            ),
            f"- other processes' share of the CPUs during the two counted campaigns: "
            f"{100 * self.foreign_load_1:.0f} % (1 worker), {100 * self.foreign_load_k:.0f} % "
            f"({self.workers} workers)"
            + (" — figures disturbed by other jobs" if self.disturbed else ""),
            f"- speed-up with the start-up included: {self.speedup_with_startup:.3f}×; "
            f"mean run {self.mean_run_s:.2f} s",
            f"- per-run results identical on the three executors: "
            f"{'yes' if self.identical else 'NO, runs ' + str(list(self.differing_runs))}"
            f" ({self.failed_runs} runs with an error)",
            f"- worker memory over {self.runs} runs (1 worker): RSS {self.rss_first_mb:.0f} MB "
            f"after the first run, {self.rss_last_mb:.0f} MB after the last, slope "
            f"{self.rss_slope_mb_per_run:+.3f} MB/run (runs 2–{self.runs})",
            "- workers: "
            + "; ".join(
                f"pid {p.get('pid')}, {p.get('nthreads')} thread(s), {p.get('start_method')}, "
                f"nanny {p.get('nanny')}, OMP_NUM_THREADS={p.get('omp_num_threads')}"
                for p in self.probes
            ),
        ]
        return "\n".join(lines)


def _compare(a: Any, b: Any) -> list[int]:
    rows_a = {int(r["run_index"]): r for r in a.to_dict("records")}
    rows_b = {int(r["run_index"]): r for r in b.to_dict("records")}
    bad = sorted(set(rows_a) ^ set(rows_b))
    for i in sorted(set(rows_a) & set(rows_b)):
        if differences(_plain(rows_a[i]), _plain(rows_b[i])):
            bad.append(i)
    return sorted(bad)


def _plain(row: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in row.items():
        if isinstance(v, np.ndarray):
            v = v.tolist()
        elif isinstance(v, np.generic):
            v = v.item()
        out[k] = v
    return out


def _machine_cpu() -> tuple[float, float]:
    """(CPU seconds the machine spent busy, incl. time stolen by the hypervisor; CPU seconds
    of this process and its reaped descendants): their difference over an interval is what
    other processes used."""
    tick = os.sysconf("SC_CLK_TCK")
    try:
        with open("/proc/stat") as fh:
            user, nice, system, _idle, _iowait, irq, softirq, steal = map(
                int, fh.readline().split()[1:9]
            )
        busy = (user + nice + system + irq + softirq + steal) / tick
    except (OSError, ValueError):
        busy = float("nan")
    t = os.times()
    return busy, t.user + t.system + t.children_user + t.children_system


_Timed = tuple[CampaignResult, Any]  # a campaign's result and its summary rows


def _timed_campaign(
    config: BenchCampaignConfig,
    path: Path,
    out: Path,
    executor: Executor,
    workers: int,
    phases: list[dict[str, Any]],
) -> _Timed:
    """One campaign of the benchmark; its wall time and the others' CPU load go to phases."""
    cpu0, t0 = _machine_cpu(), time.perf_counter()
    res = campaign(
        CampaignConfig(
            path,
            out,
            config.runs,
            executor,
            workers,
            None,
            config.overrides,
            report=False,
            quiet=config.quiet,
        )
    )
    wall = time.perf_counter() - t0
    busy, ours = (b - a for a, b in zip(cpu0, _machine_cpu(), strict=True))
    phases.append(
        {
            "name": out.name,
            "workers": workers,
            "runs_wall_s": round(res.runs_wall_s, 3),
            "startup_s": round(res.executor.startup_s, 3),
            # CPU time of other processes while it ran, as a share of the machine.
            "foreign_load": round(max(0.0, busy - ours) / (wall * (os.cpu_count() or 1)), 3),
        }
    )
    return res, read_summary(out)


def _result(
    config: BenchCampaignConfig,
    path: Path,
    local: _Timed,
    ones: list[_Timed],
    manys: list[_Timed],
    phases: list[dict[str, Any]],
) -> BenchCampaignResult:
    """The figures: the fastest 1- and K-worker campaigns, identity of all, memory slope."""
    i1 = min(range(len(ones)), key=lambda i: ones[i][0].runs_wall_s)
    ik = min(range(len(manys)), key=lambda i: manys[i][0].runs_wall_s)
    (one, rows_1), (many, _) = ones[i1], manys[ik]
    differing = sorted(
        {i for _, rows in (*ones, *manys) for i in _compare(rows_1, rows)}
        | set(_compare(rows_1, local[1]))
    )
    mem = rows_1.sort_values("worker_run_number")
    later = mem[mem["worker_run_number"] >= 2]
    return BenchCampaignResult(
        machine=machine(),
        campaign=path.name + (f" with {' '.join(config.overrides)}" if config.overrides else ""),
        runs=config.runs,
        workers=config.workers,
        dask_1_s=one.runs_wall_s,
        dask_k_s=many.runs_wall_s,
        dask_1_all_s=tuple(round(r.runs_wall_s, 2) for r, _ in ones),
        dask_k_all_s=tuple(round(r.runs_wall_s, 2) for r, _ in manys),
        local_s=local[0].runs_wall_s,
        startup_1_s=one.executor.startup_s,
        startup_k_s=many.executor.startup_s,
        speedup=one.runs_wall_s / many.runs_wall_s,
        speedup_with_startup=(one.runs_wall_s + one.executor.startup_s)
        / (many.runs_wall_s + many.executor.startup_s),
        mean_run_s=float(rows_1["run_wall_time_s"].mean()),
        identical=not differing,
        differing_runs=tuple(differing),
        failed_runs=int((rows_1["status"] != "ok").sum()),
        rss_first_mb=float(mem["worker_rss_mb"].iloc[0]),
        rss_last_mb=float(mem["worker_rss_mb"].iloc[-1]),
        rss_slope_mb_per_run=rss_slope_mb_per_run(
            later["worker_run_number"], later["worker_rss_mb"]
        ),
        probes=many.executor.probes,
        phases=tuple(phases),
        foreign_load_1=phases[1 + 2 * i1]["foreign_load"],
        foreign_load_k=phases[2 + 2 * ik]["foreign_load"],
    )


def bench_campaign(config: BenchCampaignConfig) -> BenchCampaignResult:
    """The same campaign in-process, on 1 Dask worker and on K; ``config.out`` as JSON."""
    path = config.campaign_path or default_campaign_path()
    with tempfile.TemporaryDirectory(prefix="capturekit-bench-campaign-") as tmp:
        phases: list[dict[str, Any]] = []

        def run(name: str, executor: Executor, workers: int) -> _Timed:
            return _timed_campaign(config, path, Path(tmp) / name, executor, workers, phases)

        # 1 and K workers alternate, `repeats` times each; the fastest of each counts (the
        # machine is shared: other jobs only ever slow a campaign down).
        # The local campaign first: it warms the file cache for the others.
        local = run("local", Executor.LOCAL, 1)
        ones, manys = [], []
        for r in range(config.repeats):
            ones.append(run(f"dask-1-{r}", Executor.DASK, 1))
            manys.append(run(f"dask-{config.workers}-{r}", Executor.DASK, config.workers))
        result = _result(config, path, local, ones, manys, phases)
    ensure_run_folder(config.out.parent)
    payload = {"benchmark": "campaign", **asdict(result), "versions": campaign_versions()}
    atomic_write_bytes(config.out, (json.dumps(payload, indent=2, default=str) + "\n").encode())
    return result
