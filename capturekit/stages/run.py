"""``capturekit run``: every stage of the mission on one scenario, then the report.

Like a build tool: each stage declares the artifacts it reads and writes (``STAGES``, one
entry per stage). Before a stage runs, its inputs are summed up — the scenario's SHA-256,
the stage's options, capturekit's version and the SHA-256 of every input artifact — and
after it has run they are recorded beside its entry in ``manifest.json`` (``inputs``). A
stage whose recorded inputs equal the current ones and whose recorded artifacts all exist
with their recorded checksums is skipped ("up to date"); ``force`` runs everything.

Every stage stages its outputs and commits them with its manifest entry in one journaled
step (``io.atomic.Staging``), so a stage killed part-way leaves the previous artifacts and
entry, or the new ones once its journal was written: any next stage finishes or rolls back
the commit (``io.atomic.recover_run_folder``), and ``run`` also removes the temporaries
killed writers left in subfolders (``io.atomic.recover_interrupted``). One writer per run
folder at a time.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from capturekit import __version__
from capturekit.core.config.scenario import Scenario
from capturekit.errors import ArtifactError, RunFolderError, ScenarioError
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder, recover_interrupted
from capturekit.io.manifest import read_manifest, sha256_file, update_stage
from capturekit.stages._common import imported_from

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MissionConfig:
    """Inputs of ``run_mission``: the scenario, the run folder and the stages' options."""

    scenario: Scenario
    run_dir: Path
    force: bool = False
    quiet: bool = False
    png_frames: tuple[int, ...] = (0, 100, 200)  # render: frames exported as PNG (in range)
    workers: int = 0  # render: processes (0: one per core); does not change the images
    algorithm: str = "subpixel"  # measure
    pictures_frame: int = 0  # pictures: the frame of Figs. 8–12
    initial_seeds: int = 100  # bench vision: noise draws of the initial-state study
    animation_hz: float = 2.0  # report: frames per simulated second of the mission GIF
    stages: tuple[str, ...] = ()  # a subset of STAGES by name (empty: all), in STAGES order


@dataclass(frozen=True)
class Stage:
    """One step of the mission: what it reads and writes, its options, how to run it.

    ``inputs`` and ``outputs`` are paths relative to the run folder (a folder stands for
    every file in it) of artifacts of the catalog (``io.catalog``), ``outputs`` those the
    stage writes on every run, ``optional_outputs`` those it writes with some options
    only; ``optional_inputs`` are summed up when present. ``options`` gives the settings
    that change the stage's outputs; ``run`` runs it (and records it in the manifest, as
    every stage function does).
    """

    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    options: Callable[[MissionConfig], Mapping[str, Any]]
    run: Callable[[MissionConfig], object]
    optional_inputs: tuple[str, ...] = ()
    optional_outputs: tuple[str, ...] = ()


@dataclass(frozen=True)
class StageOutcome:
    name: str
    ran: bool
    reason: str  # why it ran, or "up to date"
    wall_time_s: float


@dataclass(frozen=True)
class MissionResult:
    run_dir: Path
    outcomes: tuple[StageOutcome, ...]
    recovered: tuple[Path, ...] = ()  # leftovers of an interrupted writer, cleaned up

    @property
    def report_path(self) -> Path:
        return catalog.REPORT_DIR.under(self.run_dir) / "index.html"


# ---- the stages -------------------------------------------------------------------------


def vision_frames(scenario: Scenario) -> int:
    """Stereo pairs a run renders: one per 1 / vision rate from t = 0 to the duration."""
    sim, rate = scenario.simulation, scenario.vision.rate_hz
    return math.floor(sim.duration_s * rate + 1e-9) + 1


def _png_frames(c: MissionConfig) -> tuple[int, ...]:
    n = vision_frames(c.scenario)
    return tuple(k for k in c.png_frames if 0 <= k < n)


def _simulate(c: MissionConfig) -> object:
    from capturekit.stages.simulate import SimulateConfig, simulate

    return simulate(SimulateConfig(c.scenario, c.run_dir, c.quiet))


def _calibrate(c: MissionConfig) -> object:
    from capturekit.stages.calibrate import CalibrateConfig, calibrate

    return calibrate(CalibrateConfig(c.scenario, c.run_dir, c.quiet))


def _render(c: MissionConfig) -> object:
    from capturekit.stages.render import RenderImagesConfig, render_images

    config = RenderImagesConfig(c.scenario, c.run_dir, c.quiet, _png_frames(c), c.workers)
    return render_images(config)


def _measure(c: MissionConfig) -> object:
    from capturekit.stages.measure import MeasureConfig, measure

    return measure(MeasureConfig(c.scenario, c.run_dir, c.algorithm, c.quiet))


def _replay(c: MissionConfig) -> object:
    from capturekit.stages.replay import ReplayConfig, replay

    return replay(ReplayConfig(c.scenario, c.run_dir, algorithm=c.algorithm, quiet=c.quiet))


def _pictures(c: MissionConfig) -> object:
    from capturekit.stages.pictures import (
        StepPicturesConfig,
        SupportNotRecognisedError,
        step_pictures,
    )

    frame = min(c.pictures_frame, vision_frames(c.scenario) - 1)
    try:
        return step_pictures(StepPicturesConfig(c.scenario, c.run_dir, frame, "left"))
    except SupportNotRecognisedError as exc:
        # The pictures up to the Hough lines are written and the stage recorded: the report
        # shows them and why recognition failed, and the mission goes on.
        log.warning("pictures: %s", exc)
        return exc.result


def _bench_vision(c: MissionConfig) -> object:
    from capturekit.stages.bench_vision import BenchVisionConfig, bench_vision

    return bench_vision(BenchVisionConfig(c.scenario, c.run_dir, (), c.initial_seeds, c.quiet))


def _report(c: MissionConfig) -> object:
    from capturekit.stages.report import ReportConfig, report

    return report(ReportConfig(c.run_dir, c.scenario, animation_hz=c.animation_hz, quiet=c.quiet))


def _stage(
    name: str,
    inputs: tuple[catalog.Artifact, ...],
    options: Callable[[MissionConfig], Mapping[str, Any]],
    run: Callable[[MissionConfig], object],
    optional_inputs: tuple[catalog.Artifact, ...] = (),
) -> Stage:
    """A stage whose outputs are the catalog's artifacts written by ``name``."""
    outputs = catalog.written_by(name)
    return Stage(
        name,
        tuple(a.path for a in inputs),
        tuple(a.path for a in outputs if a.required),
        options,
        run,
        tuple(a.path for a in optional_inputs),
        tuple(a.path for a in outputs if not a.required),
    )


_IMAGES = (catalog.IMAGES_BAG, catalog.FRAMES_PARQUET, catalog.CALIBRATION_JSON)

STAGES: tuple[Stage, ...] = (
    _stage("simulate", (), lambda c: {}, _simulate),
    _stage("calibrate", (), lambda c: {}, _calibrate),
    _stage(
        "render",
        (catalog.TRUTH_PARQUET,),
        lambda c: {"png_frames": list(_png_frames(c))},
        _render,
    ),
    _stage("measure", _IMAGES, lambda c: {"algorithm": c.algorithm}, _measure),
    _stage(
        "replay",
        (catalog.CALIBRATION_JSON,),
        lambda c: {"algorithm": c.algorithm, "sensing": "vision"},
        _replay,
    ),
    _stage(
        "pictures",
        _IMAGES,
        lambda c: {"frame": min(c.pictures_frame, vision_frames(c.scenario) - 1), "side": "left"},
        _pictures,
    ),
    _stage(
        "bench_vision",
        _IMAGES,
        lambda c: {"algorithms": "all registered", "initial_seeds": c.initial_seeds},
        _bench_vision,
    ),
    _stage(
        "report",
        (),
        lambda c: {"animation_hz": c.animation_hz},
        _report,
        optional_inputs=(
            catalog.SCENARIO_TOML,
            catalog.TRUTH_PARQUET,
            catalog.FRAMES_PARQUET,
            catalog.MEASUREMENTS_PARQUET,
            catalog.CLOSED_LOOP_SCENARIO_TOML,
            catalog.CLOSED_LOOP_PARQUET,
            catalog.EVENTS_JSON,
            catalog.FIGURES_DIR,
            catalog.BENCH_VISION_CSV,
            catalog.BENCH_INITIAL_CSV,
        ),
    ),
)


def stage_names() -> tuple[str, ...]:
    return tuple(s.name for s in STAGES)


# ---- up-to-date checks ------------------------------------------------------------------


class _Checksums:
    """SHA-256 of files, remembered by (size, mtime) for the length of one mission."""

    def __init__(self) -> None:
        self._seen: dict[tuple[str, int, int], str] = {}

    def file(self, path: Path) -> str:
        st = path.stat()
        key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
        if key not in self._seen:
            self._seen[key] = sha256_file(path)
        return self._seen[key]

    def artifacts(self, run_dir: Path, name: str) -> dict[str, str]:
        path = run_dir / name
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        return {f.relative_to(run_dir).as_posix(): self.file(f) for f in files}


def stage_inputs(
    stage: Stage, config: MissionConfig, sums: _Checksums | None = None
) -> dict[str, Any]:
    """What a stage's outputs depend on, as recorded in the manifest."""
    sums = sums or _Checksums()
    run_dir = config.run_dir
    artifacts: dict[str, str | None] = {}
    for name in stage.inputs:
        if not (run_dir / name).exists():
            raise ArtifactError(f"{run_dir / name}: input of stage {stage.name} not found")
        artifacts.update(sums.artifacts(run_dir, name))
    for name in stage.optional_inputs:
        if (run_dir / name).exists():
            artifacts.update(sums.artifacts(run_dir, name))
        else:
            artifacts[name] = None
    return {
        "capturekit": __version__,
        "scenario_sha256": config.scenario.digest(),
        "options": dict(stage.options(config)),
        "artifacts": artifacts,
    }


def out_of_date(
    stage: Stage,
    inputs: Mapping[str, Any],
    manifest: Mapping[str, Any],
    run_dir: Path,
    sums: _Checksums | None = None,
) -> str | None:
    """Why a stage must run again, or None when it is up to date."""
    sums = sums or _Checksums()
    entry = manifest.get("stages", {}).get(stage.name)
    if entry is None:
        return "not run yet"
    if "inputs" not in entry:
        return "inputs not recorded"
    if entry["inputs"] != json_ready(inputs):
        changed = [k for k in inputs if entry["inputs"].get(k) != json_ready(inputs)[k]]
        return f"{', '.join(changed)} changed"
    recorded: dict[str, Any] = entry.get("artifacts", {})
    for out in stage.outputs:
        if not any(a == out or a.startswith(f"{out}/") for a in recorded):
            return f"{out} not recorded"
    for name, info in recorded.items():
        path = run_dir / name
        if not path.is_file():
            return f"{name} missing"
        if sums.file(path) != info.get("sha256"):
            return f"{name} changed"
    return None


def json_ready(value: Any) -> Any:
    """The value as it reads back from JSON (tuples become lists)."""
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    return value


# ---- the mission ------------------------------------------------------------------------


SIMULATING = ("simulate", "calibrate", "render", "replay")
"""The stages that simulate the mission (and its cameras): not run on a run folder made by
``capturekit import``, whose images, frames and calibration are a recording's."""


def _imported(config: MissionConfig) -> str | None:
    """The recording the run folder was imported from (None for a simulated run); a
    RunFolderError where ``stages`` names a stage that would simulate over it."""
    recording = imported_from(config.run_dir)
    asked = [s for s in config.stages if s in SIMULATING]
    if recording is not None and asked:
        raise RunFolderError(
            f"{config.run_dir}: imported from {recording} (capturekit import); stage "
            f"{asked[0]} would simulate over the recording; run "
            f"{', '.join(s for s in stage_names() if s not in SIMULATING)} on it"
        )
    return recording


def run_mission(config: MissionConfig) -> MissionResult:
    """Run the stages that are out of date (all with ``force``), in order, then the report."""
    unknown = [s for s in config.stages if s not in stage_names()]
    if unknown:
        raise ScenarioError(
            f"stage {unknown[0]!r}: unknown; expected one of {', '.join(stage_names())}"
        )
    try:  # before ensure_run_folder's own recovery: run reports what it recovered
        recovered = tuple(recover_interrupted(config.run_dir))
    except OSError as exc:
        raise RunFolderError(f"{config.run_dir}: cannot recover ({exc.strerror or exc})") from None
    for path in recovered:
        log.warning("recovered %s, left by an interrupted stage", path)
    run_dir = ensure_run_folder(config.run_dir)
    config = replace(config, run_dir=run_dir)
    recording = _imported(config)
    sums = _Checksums()
    outcomes: list[StageOutcome] = []
    for stage in STAGES:
        if config.stages and stage.name not in config.stages:
            continue
        if recording is not None and stage.name in SIMULATING:
            log.info("%s: skipped (imported from %s)", stage.name, recording)
            outcomes.append(StageOutcome(stage.name, False, f"imported from {recording}", 0.0))
            continue
        inputs = stage_inputs(stage, config, sums)
        reason = (
            "forced"
            if config.force
            else out_of_date(stage, inputs, read_manifest(run_dir), run_dir, sums)
        )
        if reason is None:
            log.info("%s: up to date", stage.name)
            outcomes.append(StageOutcome(stage.name, False, "up to date", 0.0))
            continue
        log.info("%s: running (%s)", stage.name, reason)
        t0 = time.perf_counter()
        stage.run(config)
        wall = time.perf_counter() - t0
        update_stage(run_dir, stage.name, {"inputs": json_ready(inputs)})
        outcomes.append(StageOutcome(stage.name, True, reason, wall))
    return MissionResult(run_dir, tuple(outcomes), recovered)


__all__ = [
    "STAGES",
    "MissionConfig",
    "MissionResult",
    "Stage",
    "StageOutcome",
    "run_mission",
]
