"""Executors of a campaign's tasks: this process, a pool of spawned processes, or Dask.

A task is small and picklable and names its summary part (``Task``); the executor runs
``Runner.task`` on it wherever it runs, and hands each row to ``on_row`` as it arrives. A
task whose worker died is tried again (the local pool: up to ``MAX_ATTEMPTS``; Dask: up
to its ``allowed-failures``) and then given to ``Runner.lost``; a task whose part exists
when its worker died counts as finished (the part is the row).
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Generic, Protocol, TypeVar

from capturekit.errors import CaptureKitError
from capturekit.io.atomic import die_with_parent
from capturekit.io.campaign import read_summary_row

MAX_ATTEMPTS = 3
"""Local pool: tries of a run whose worker process died before it is recorded as an error."""
THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
"""One thread per worker process: the runs are the parallelism."""

LOCAL_CLUSTER_CONFIG = {
    # Spawned nanny processes, one thread each: DART is not fork-safe, and the runs are the
    # parallelism (the nanny also sets OMP_NUM_THREADS=1 and the other BLAS thread counts).
    "distributed.worker.multiprocessing-method": "spawn",
    # Dask's statistical profiler samples the task thread's stack every 10 ms and keeps an
    # hour of history: on these deep pure-Python loops it cost ~0.1 MB of worker memory per
    # run and several per cent of the run time (measured; docs/campaign.md).
    "distributed.worker.profile.enabled": False,
}
"""dask.config of the LocalCluster (a cluster by address has its own: see docs/campaign.md)."""

log = logging.getLogger(__name__)


class Task(Protocol):
    """What an executor needs of a task: its index and its summary part's path."""

    @property
    def index(self) -> int: ...

    @property
    def part(self) -> str: ...


TaskT = TypeVar("TaskT", bound=Task)
OnRow = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class Runner(Generic[TaskT]):
    """The task function (top level: it is pickled by reference), the row of a task whose
    worker died every time, and the modules a worker imports before its first task."""

    task: Callable[[TaskT], dict[str, Any]]
    lost: Callable[[TaskT, BaseException], dict[str, Any]]
    warm: tuple[str, ...] = ()


@dataclass(frozen=True)
class ExecutorInfo:
    kind: str
    workers: int
    startup_s: float  # cluster or pool start and worker warm-up, before the first task
    probes: tuple[dict[str, Any], ...] = ()  # per worker: pid, threads, start method, …


def probe(dask_worker: Any = None, warm: Sequence[str] = ()) -> dict[str, Any]:
    """What a worker process is: pid, threads, start method, thread env, DART's version;
    it imports the modules ``warm`` first (the task's imports, before the first task)."""
    import importlib
    import multiprocessing
    import threading

    import dartpy

    for name in warm:
        importlib.import_module(name)

    info = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "python_threads": threading.active_count(),
        "start_method": multiprocessing.get_start_method(allow_none=True),
        "main_process": multiprocessing.parent_process() is None,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "dartpy": getattr(dartpy, "__version__", "unknown"),
    }
    if dask_worker is not None:
        import dask

        info["nthreads"] = dask_worker.state.nthreads
        info["nanny"] = dask_worker.nanny is not None
        info["profiler"] = bool(dask.config.get("distributed.worker.profile.enabled"))
    return info


@contextlib.contextmanager
def _thread_env() -> Iterator[None]:
    """One BLAS/OpenMP thread in the processes started inside (they inherit it)."""
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update(THREAD_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_local(
    tasks: Sequence[TaskT],
    workers: int,
    run: Runner[TaskT],
    on_row: OnRow,
    *,
    isolate: bool = False,
) -> ExecutorInfo:
    """The tasks in this process (``workers`` 1 without ``isolate``) or on a pool of
    spawned processes that die with this one, each task tried up to ``MAX_ATTEMPTS``
    times when its process dies."""
    if workers <= 1 and not isolate:
        t0 = time.perf_counter()
        info = ExecutorInfo("local", 1, time.perf_counter() - t0, (probe(warm=run.warm),))
        for task in tasks:
            on_row(run.task(task))
        return info
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("spawn")
    attempts: dict[int, int] = {}
    pending = list(tasks)
    probes: tuple[dict[str, Any], ...] = ()
    startup = 0.0
    with _thread_env():
        while pending:
            t0 = time.perf_counter()
            with ProcessPoolExecutor(
                max_workers=max(1, workers), mp_context=ctx, initializer=die_with_parent
            ) as pool:
                if not probes:
                    probes = tuple(
                        f.result()
                        for f in [pool.submit(probe, warm=run.warm) for _ in range(workers)]
                    )
                    startup = time.perf_counter() - t0
                futures = {pool.submit(run.task, t): t for t in pending}
                pending = []
                for fut in as_completed(futures):
                    task = futures[fut]
                    try:
                        on_row(fut.result())
                    except BrokenProcessPool as exc:
                        if Path(task.part).exists():  # finished before the pool broke
                            on_row(read_summary_row(Path(task.part)))
                            continue
                        attempts[task.index] = attempts.get(task.index, 0) + 1
                        if attempts[task.index] >= MAX_ATTEMPTS:
                            on_row(run.lost(task, exc))
                        else:
                            pending.append(task)
            if pending:
                log.warning("a worker process died: %d runs to try again", len(pending))
    return ExecutorInfo("local", workers, startup, probes)


def run_dask(
    tasks: Sequence[TaskT], workers: int, scheduler: str | None, run: Runner[TaskT], on_row: OnRow
) -> ExecutorInfo:
    """The tasks on ``dask.distributed``: a LocalCluster of ``workers`` spawned nanny
    processes with one thread each, or the scheduler at ``scheduler``."""
    import dask
    from dask.distributed import Client, LocalCluster, as_completed

    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        # The scheduler and client run in this process: their info lines (workers coming
        # and going) are not the campaign's; warnings (a worker died) still show.
        dist_log = logging.getLogger("distributed")
        stack.callback(dist_log.setLevel, dist_log.level)
        dist_log.setLevel(max(logging.WARNING, dist_log.getEffectiveLevel()))
        if scheduler:
            try:
                client = stack.enter_context(Client(scheduler, timeout="30s"))
            except OSError as exc:
                raise CaptureKitError(
                    f"campaign: no Dask scheduler at {scheduler} ({exc})"
                ) from None
            kind = f"dask scheduler {scheduler}"
        else:
            stack.enter_context(dask.config.set(LOCAL_CLUSTER_CONFIG))
            cluster = stack.enter_context(
                LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
            )
            client = stack.enter_context(Client(cluster))
            client.wait_for_workers(workers)
            kind = "dask LocalCluster"
        probes = tuple(client.run(partial(probe, warm=run.warm)).values())
        info = ExecutorInfo(kind, len(probes), time.perf_counter() - t0, probes)
        token = uuid.uuid4().hex[:8]
        futures = {
            client.submit(run.task, t, key=f"capturekit-run-{t.index:05d}-{token}", pure=False): t
            for t in tasks
        }
        for fut in as_completed(futures):
            task = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # KilledWorker: its worker died allowed-failures times
                row = read_summary_row(Path(task.part)) if Path(task.part).exists() else None
                if row is None:
                    row = run.lost(task, exc)
            on_row(row)
            fut.release()
    return info
