"""Stage ``replay``: the closed-loop mission on the chaser's own measurements.

DART dynamics, the cameras in the loop at the vision rate (rendered, measured by the
chosen algorithm, delivered after the latency), the navigation filter, guidance, control
and thrusters (``core.gnc.closed_loop``). Writes ``closed_loop.parquet``, ``closed_loop.bag`` and
``events.json`` (docs/closed-loop-schema.md).
"""

from __future__ import annotations

import itertools
import logging
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.camera.calibration_drift import CalibrationDrift
from capturekit.core.config.scenario import PlannerKind, Scenario
from capturekit.core.gnc.closed_loop import APPROACH_PHASES, ClosedLoopGNC
from capturekit.core.mission.events import (
    EVENTS_SCHEMA,
    CaptureRecord,
    Collision,
    Contacts,
    MeasurementCounts,
    MeasurementError,
    MissionEvents,
    Sensing,
    Tracking,
    record_from_dict,
)
from capturekit.core.mission.metrics import measurement_error, nees_summary, tracking_error
from capturekit.core.spatial.frames import (
    FloatArray,
    rotation_from_quat_wxyz,
)
from capturekit.errors import ArtifactError, ScenarioError
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder
from capturekit.io.events import write_events
from capturekit.io.scenario_file import write_scenario
from capturekit.stages._common import Staging, check_inputs, progress, record_stage, staging
from capturekit.stages._replay_writer import open_closed_loop_writer

log = logging.getLogger(__name__)

CLOSED_LOOP_SCENARIO_TOML = catalog.CLOSED_LOOP_SCENARIO_TOML.path
CLOSED_LOOP_PARQUET = catalog.CLOSED_LOOP_PARQUET.path
CLOSED_LOOP_SCHEMA = catalog.CLOSED_LOOP_PARQUET.schema_id
CLOSED_LOOP_BAG = catalog.CLOSED_LOOP_BAG.path
EVENTS_JSON = catalog.EVENTS_JSON.path
WITHIN_RANGE_M = 2.0  # the paper's "closer than 2 m" error bounds


@dataclass(frozen=True)
class ReplayConfig:
    """Inputs of ``replay``."""

    scenario: Scenario
    run_dir: Path
    sensing: Sensing = Sensing.VISION
    algorithm: str = "subpixel"
    latency_compensation: bool | None = None  # None: the scenario's navigation setting
    recorded_run: Path | None = None  # --sensing recorded: where measurements.parquet is
    planner: PlannerKind | None = None  # None: the scenario's capture.planner
    capture: bool = True  # go on to the capture once the desired pose is reached
    render_in_process: bool = False  # no rendering processes (e.g. inside a Dask worker)
    # In this process, render only the pixels the tracker reads (the same results).
    render_regions: bool = True
    write_bag: bool = True  # False: no closed_loop.bag (a campaign that drops it), same table
    quiet: bool = False


@dataclass(frozen=True)
class ReplayResult:
    run_dir: Path
    events: MissionEvents
    wall_time_s: float  # the stage: set-up, the loop, the outputs
    loop_wall_s: float | None = None  # the simulation loop alone
    approach_wall_s: float | None = None  # the loop up to the desired pose (None: not reached)
    vision_wait_s: float | None = None  # of the loop's time, waiting for vision results
    vision_start_wait_s: float | None = None  # before the loop, for the vision processes
    # Of the pairs' pixels, the share rendered (regions; None: rendering processes or none)
    rendered_share: float | None = None

    @property
    def table_path(self) -> Path:
        return self.run_dir / CLOSED_LOOP_PARQUET


def _wall_at(marks: list[tuple[float, float]], time_s: float | None) -> float | None:
    """Wall time since the loop's start at simulated ``time_s``, interpolated between the
    loop's progress marks (simulated s, wall s)."""
    if time_s is None or len(marks) < 2:
        return None
    t, w = np.array(marks).T
    return float(np.interp(time_s, t, w))


def _calibration(config: ReplayConfig) -> StereoCalibration:
    from capturekit.io.calibration import read_calibration

    cal_path = catalog.CALIBRATION_JSON.under(config.run_dir)
    if not cal_path.exists():
        raise ArtifactError(
            f"{cal_path}: not found (--sensing vision needs the stereo calibration: "
            "run `capturekit calibrate` first)"
        )
    return read_calibration(cal_path)


def _start_vision(
    config: ReplayConfig, scenario: Scenario, calibration: StereoCalibration | None
) -> Any:
    """With vision in the loop and rendering processes, the processes started (they start
    while the DART models are built); else None."""
    from capturekit.stages._vision_pipeline import VisionPipeline
    from capturekit.stages.sensors import default_workers

    if calibration is None or config.render_in_process:
        return None
    workers = default_workers(scenario.closed_loop.render_workers)
    return VisionPipeline(scenario, calibration, config.algorithm, workers)


def _source(
    config: ReplayConfig,
    sim: Any,
    scenario: Scenario,
    calibration: StereoCalibration | None,
    pipeline: Any = None,
) -> Any:
    from capturekit.sim.sensors import TruthSource
    from capturekit.stages import sensors

    args = (scenario, sim.T_base_from_r1, sim.T_target_from_r2, sim.T_target_from_cap)
    if config.sensing is Sensing.TRUTH:
        return TruthSource(*args)
    if config.sensing is Sensing.RECORDED:
        return sensors.recorded_source(*args, run_dir=config.recorded_run or config.run_dir)
    assert calibration is not None  # vision: read by _build_loop
    return sensors.VisionSource(
        *args,
        calibration=calibration,
        algorithm=config.algorithm,
        workers=0 if pipeline is None else pipeline.workers,
        pipeline=pipeline,
        regions=config.render_regions,
    )


@dataclass
class _Loop:
    """The closed loop's parts: DART, the GNC, the measurement source, the capture's hooks
    (the arm, the contact monitor, the wrist sensor; None without the capture), the gyro."""

    sim: Any
    gnc: ClosedLoopGNC
    source: Any
    hooks: Any
    gyro: Any


def _build_loop(config: ReplayConfig, sc: Scenario, planner: PlannerKind) -> _Loop:
    """DART (with the arm, its sensors and the contact bookkeeping when capturing), the
    source of measurements and the GNC wired into the simulation loop behind the chaser's
    sensors: the GNC is handed the gyro's readings and the vision's results, the arm its
    encoders', its wrist sensor's and the navigation's state."""
    from capturekit.sim.arm_control import CaptureHooks
    from capturekit.sim.chaser_sensors import Gyro, SensedNavigator, sensor_rng
    from capturekit.sim.engine import Simulator

    # The chaser's stereo calibration, read once: the vision's and the navigation's.
    calibration = _calibration(config) if config.sensing is Sensing.VISION else None
    pipeline = _start_vision(config, sc, calibration)
    try:
        hooks = CaptureHooks(sc, planner=planner) if config.capture else None
        if hooks is not None:
            sim = Simulator(
                sc, contact_monitor=hooks.step_monitor, arm_controller=hooks.arm_controller
            )
        else:
            sim = Simulator(sc)
        source = _source(config, sim, sc, calibration, pipeline)
    except BaseException:
        if pipeline is not None:
            pipeline.close()
        raise
    gnc = ClosedLoopGNC(
        sc,
        source,
        sim.T_base_from_r1,
        sim.T_target_from_r2,
        sim.chaser_mass_kg,
        sim.chaser_inertia_base,
        latency_compensation=config.latency_compensation,
        # The cameras' drift since their calibration, as the chaser specifies it: the
        # vision's poses share its error.
        calibration_drift=(
            CalibrationDrift.of(sc, calibration) if calibration is not None else None
        ),
    )
    gyro = Gyro(sc.navigation.gyro, gnc.period_s, sensor_rng(sc.seed, "gyro"))
    gnc.arm = hooks.arm if hooks is not None else None
    sim.navigator = SensedNavigator(gnc, gyro, hooks.arm if hooks is not None else None)
    sim.controller = gnc
    sim.samplers = [source]
    return _Loop(sim, gnc, source, hooks, gyro)


def replay(config: ReplayConfig) -> ReplayResult:
    """Fly the closed loop and write closed_loop.parquet, closed_loop.bag, events.json."""
    from capturekit.vision.algorithms import get_algorithm

    sc0, run_dir = config.scenario, ensure_run_folder(config.run_dir)
    if config.sensing is Sensing.VISION:
        get_algorithm(config.algorithm)  # an unknown name fails before any work
        from capturekit.vision.features.contour_handover import backup_feature

        backup_feature(sc0)  # vision.backup_algorithm: a feature algorithm of the target's
        check_inputs(run_dir, "replay", (catalog.CALIBRATION_JSON.path,))
    duration = sc0.closed_loop.duration_s
    sc = replace(sc0, simulation=replace(sc0.simulation, duration_s=duration))
    t_start = time.perf_counter()
    planner = config.planner or sc.capture.planner
    loop = _build_loop(config, sc, planner)
    with staging(run_dir, "replay") as staged:
        # Its own file: scenario.toml is simulate's and must keep matching truth.parquet
        # after a replay with --set.
        write_scenario(staged.path(CLOSED_LOOP_SCENARIO_TOML), sc0)
        result, writer, marks, vision_start_s = _fly(config, sc0, sc, loop, staged)
        times = (time.perf_counter() - t_start - writer.wall_s, duration)
        events = _mission_events(
            config,
            sc,
            loop.gnc,
            writer.event_columns(),
            writer.errors(),
            loop.hooks,
            planner,
            times,
        )
        write_events(staged.path(EVENTS_JSON), events)
        wall = time.perf_counter() - t_start
        record_stage(
            run_dir,
            "replay",
            sc0,
            wall_time_s=wall,
            artifacts=[
                CLOSED_LOOP_SCENARIO_TOML,
                CLOSED_LOOP_PARQUET,
                *([CLOSED_LOOP_BAG] if config.write_bag else []),
                EVENTS_JSON,
            ],
            extra={
                "sensing": config.sensing.value,
                "algorithm": _algorithm(config),
                "latency_compensation": events.latency_compensation,
                "realtime_factor": events.realtime_factor,
            },
            staged=staged,
        )
    if not config.write_bag:
        # An earlier replay's bag would no longer match the table; the manifest just
        # committed does not list it.
        shutil.rmtree(run_dir / CLOSED_LOOP_BAG, ignore_errors=True)
    _log_outcome(config, events)
    return ReplayResult(
        run_dir,
        events,
        wall,
        loop_wall_s=result.wall_time_s,
        approach_wall_s=_wall_at(marks, events.reached_desired_pose_s),
        vision_wait_s=getattr(loop.source, "wait_s", None),
        rendered_share=getattr(loop.source, "rendered_share", None),
        vision_start_wait_s=vision_start_s if config.sensing is Sensing.VISION else None,
    )


def _fly(
    config: ReplayConfig, sc0: Scenario, sc: Scenario, loop: _Loop, staged: Staging
) -> tuple[Any, Any, list[tuple[float, float]], float]:
    """The loop flown, its table and bag written into ``staged`` as it runs
    (``_replay_writer``: memory flat in the mission's length): the run, the writer, the
    loop's progress marks (simulated s, wall s from its first step) and the wait for the
    vision processes to start."""
    from capturekit.sim import engine  # dartpy: heavy, only here

    n_steps = round(sc.simulation.duration_s * sc.simulation.control_rate_hz)
    step_s = 1.0 / sc.simulation.control_rate_hz
    marks: list[tuple[float, float]] = []
    try:
        # The vision processes started with the loop's set-up; the loop starts once they
        # are ready (their start is the stage's, not the loop's).
        vision_start_s = loop.source.wait_ready() if hasattr(loop.source, "wait_ready") else 0.0
        with (
            open_closed_loop_writer(
                (
                    staged.path(CLOSED_LOOP_PARQUET),
                    staged.path(CLOSED_LOOP_BAG) if config.write_bag else None,
                ),
                sc,
                loop,
                _table_meta(config, sc0, sc, loop.gnc),
            ) as writer,
            progress(n_steps, f"replay {config.sensing.value}", "step", config.quiet) as bar,
        ):

            def on_progress(k: int, n: int) -> None:
                marks.append((k * step_s, time.perf_counter()))
                bar.update(k - bar.n)

            result = loop.sim.run_streamed(
                writer.block, progress=on_progress, block_rows=engine.STREAM_BLOCK_ROWS
            )
    finally:
        loop.source.close()
    marks = [(t, w - marks[0][1]) for t, w in marks] if marks else []
    return result, writer, marks, vision_start_s


def _algorithm(config: ReplayConfig) -> str | None:
    return config.algorithm if config.sensing is Sensing.VISION else None


def _table_meta(
    config: ReplayConfig, sc0: Scenario, sc: Scenario, gnc: ClosedLoopGNC
) -> dict[str, Any]:
    """The run metadata of the closed-loop table."""
    return {
        "scenario": sc.scenario.name,
        "scenario_sha256": sc0.digest(),
        "seed": sc.seed,
        "sensing": config.sensing.value,
        "algorithm": _algorithm(config),
        "latency_compensation": gnc.filter.config.latency_compensation,
        "epoch_utc": sc.simulation.epoch_utc,
    }


def _log_outcome(config: ReplayConfig, events: MissionEvents) -> None:
    reached = events.reached_desired_pose_s
    log.info(
        "closed loop (%s): desired pose %s, tracking %.1f mm / %.2f° max, %.1f× real time",
        config.sensing.value,
        f"reached at {reached:.2f} s" if reached is not None else "not reached",
        1e3 * (events.tracking.overall.position_max_m or np.nan),
        events.tracking.overall.attitude_max_deg or np.nan,
        events.realtime_factor or np.nan,
    )


def _mission_events(
    config: ReplayConfig,
    sc: Scenario,
    gnc: ClosedLoopGNC,
    table: dict[str, np.ndarray],
    errors: tuple[FloatArray, FloatArray],
    hooks: Any,
    planner: PlannerKind,
    times_s: tuple[float, float],
) -> MissionEvents:
    """The mission events record: the loop's events, then the capture's (when it ran)."""
    err, nees = errors
    loop_wall_s, duration_s = times_s
    events = _events(config, sc, gnc, table, err, nees, loop_wall_s, duration_s)
    if config.capture:
        events = _capture_events(events, hooks, planner)
    end_s = float(table["time"][-1]) if table["time"].size else 0.0
    hold_s = sum((end if end is not None else end_s) - start for start, end in gnc.holds)
    return replace(
        events,
        capture_attempts=gnc.capture_attempts,
        holds=len(gnc.holds),
        hold_s=round(float(hold_s), 6),
    )


def _events(
    config: ReplayConfig,
    sc: Scenario,
    gnc: ClosedLoopGNC,
    table: dict[str, np.ndarray],
    err: FloatArray,
    nees: FloatArray,
    loop_wall_s: float,
    duration_s: float,
) -> MissionEvents:
    t = table["time"]
    valid = np.isfinite(err[:, 0])
    phase = table["phase"]
    approach = valid & np.isin(phase, APPROACH_PHASES)
    capture = valid & np.isin(phase, ["capture", "captured"])
    rng_m = np.linalg.norm(np.column_stack([table[f"r1_r2_position_{c}"] for c in "xyz"]), axis=1)
    T_true = np.tile(np.eye(4), (t.size, 1, 1))
    T_true[:, :3, 3] = np.column_stack([table[f"r1_r2_position_{c}"] for c in "xyz"])
    q = np.column_stack([table[f"r1_r2_quat_{c}"] for c in "wxyz"])
    T_true[:, :3, :3] = rotation_from_quat_wxyz(q).as_matrix()
    statuses = [a.status for a in gnc.arrivals]
    reached_truth = next(
        (float(t[i]) for i in range(t.size) if gnc.within_thresholds(T_true[i])), None
    )
    dof = 6
    return MissionEvents(
        schema=EVENTS_SCHEMA,
        scenario=sc.scenario.name,
        seed=sc.seed,
        sensing=config.sensing,
        algorithm=config.algorithm if config.sensing is Sensing.VISION else None,
        latency_compensation=gnc.filter.config.latency_compensation,
        planner=None,
        duration_s=duration_s,
        reached_desired_pose_s=gnc.reached_s,
        reached_desired_pose_truth_s=reached_truth,
        paper_reached_desired_pose_s=float(_paper()["reached_desired_pose_s"]),
        capture_started_s=None,
        captured_s=None,
        success=gnc.reached_s is not None,
        failure_reason=_approach_failure(gnc, approach, statuses),
        min_clearance_m=None,
        collisions=(),
        propellant_kg=gnc.propellant_kg,
        approach_started_s=float(t[approach][0]) if approach.any() else None,
        tracking=Tracking(
            # The approach: from its start (the filter converged) to the capture's start,
            # Fig. 17's span; the bounds of the paper and the issue apply to it.
            overall=tracking_error(err, approach),
            within_2m=tracking_error(err, approach & (rng_m < WITHIN_RANGE_M)),
            # The filter's convergence before it, and the capture after it (the arm in
            # front of the cameras), for the record.
            acquisition=tracking_error(err, valid & ~approach & ~capture),
            capture=tracking_error(err, capture),
        ),
        measurement_error=_measurement_error(gnc, log_backup=True),
        nees=nees_summary(nees, approach, dof),
        nees_capture=nees_summary(nees, capture, dof),
        measurements=MeasurementCounts(
            frames=len(statuses),
            ok=int(sum(s == "ok" for s in statuses)),
            accepted=int(sum(r.accepted for _, r in gnc.fusions)),
            rejected=int(sum(not r.accepted for _, r in gnc.fusions)),
        ),
        wall_time_s=loop_wall_s,
        realtime_factor=duration_s / loop_wall_s if loop_wall_s > 0 else None,
    )


def _paper() -> dict[str, Any]:
    """The paper's closed-loop times (data/paper2010-published.toml)."""
    from capturekit.io.published import read_published

    closed_loop: dict[str, Any] = read_published()["closed_loop"]
    return closed_loop


def _approach_failure(gnc: ClosedLoopGNC, approach: np.ndarray, statuses: list[str]) -> str | None:
    """Why the desired pose was not reached (None when it was)."""
    if gnc.reached_s is not None:
        return None
    ok = sum(s == "ok" for s in statuses)
    if not approach.any():
        return (
            f"navigation never converged, the approach did not start "
            f"({ok} of {len(statuses)} vision results ok)"
        )
    return f"desired pose not reached by the end of the run ({ok} of {len(statuses)} results ok)"


def _capture_events(events: MissionEvents, hooks: Any, planner: PlannerKind) -> MissionEvents:
    """The capture's part of events.json: the arm's events and the contact monitor's (the
    simulator's record of every contact, for the report)."""
    arm = record_from_dict(CaptureRecord, hooks.arm.events.to_dict(), "capture")
    contacts = dict(hooks.contacts.summary())
    collisions = contacts.pop("collisions")
    if arm.success:
        failure = None
    elif events.reached_desired_pose_s is None:
        failure = events.failure_reason
    else:
        failure = arm.failure_reason
    return replace(
        events,
        planner=planner,
        capture=arm,
        capture_started_s=arm.capture_started_s,
        captured_s=arm.captured_s,
        paper_captured_s=float(_paper()["captured_s"]),
        success=arm.success,
        failure_reason=failure,
        min_clearance_m=contacts["min_clearance_m"],
        collisions=tuple(
            record_from_dict(Collision, c, f"collisions[{i}]") for i, c in enumerate(collisions)
        ),
        contacts=record_from_dict(Contacts, contacts, "contacts"),
    )


def _measurement_error(gnc: ClosedLoopGNC, log_backup: bool = False) -> MeasurementError:
    """The measured poses against the truth at their image time (``core.mission.metrics``):
    the sources that know the truth (vision, recorded) pair each frame with it. With
    ``log_backup``, the far-range backup's share is logged (``_log_backup``)."""
    truth = {frame: T2 for frame, _, T2, _ in getattr(gnc.source, "truth", [])}
    if log_backup:
        _log_backup(gnc, truth)
    pairs = [
        (a.T_r1_from_r2, truth[a.frame])
        for a in gnc.arrivals
        if a.T_r1_from_r2 is not None and a.frame in truth
    ]
    T_meas = np.array([m for m, _ in pairs]).reshape(-1, 4, 4)
    T_true = np.array([t for _, t in pairs]).reshape(-1, 4, 4)
    return measurement_error(T_meas, T_true, WITHIN_RANGE_M)


def _log_backup(gnc: ClosedLoopGNC, truth: dict[int, np.ndarray]) -> None:
    """With a far-range backup (vision.backup_algorithm): until when the bus's poses were
    used, where the support took over, and each source's errors against the truth."""
    used = [a for a in gnc.arrivals if a.T_r1_from_r2 is not None and a.source]
    if not used:
        return
    for source in ("body", "support"):
        got = [a for a in used if a.source == source and a.frame in truth]
        if not got:
            continue
        e = np.array([np.asarray(a.T_r1_from_r2)[:3, 3] - truth[a.frame][:3, 3] for a in got])
        r = [float(np.linalg.norm(truth[a.frame][:3, 3])) for a in got]
        log.info(
            "vision: %d poses from the %s, images %.2f–%.2f s, %.1f–%.1f m, position error "
            "RMS %.1f mm, max %.1f mm",
            len(got), source, got[0].image_time_s, got[-1].image_time_s, max(r), min(r),
            1e3 * float(np.sqrt(np.mean(np.sum(e**2, axis=1)))),
            1e3 * float(np.max(np.linalg.norm(e, axis=1))),
        )  # fmt: skip
    changes = [b for a, b in itertools.pairwise(used) if a.source != b.source]
    for a in changes:
        rng = float(np.linalg.norm(np.asarray(a.T_r1_from_r2)[:3, 3]))
        log.info("vision: the %s from the image of %.2f s (%.2f m)", a.source, a.image_time_s, rng)


def parse_sensing(text: str) -> Sensing:
    try:
        return Sensing(text)
    except ValueError:
        names = ", ".join(s.value for s in Sensing)
        raise ScenarioError(f"--sensing: expected one of {names}, got {text!r}") from None
