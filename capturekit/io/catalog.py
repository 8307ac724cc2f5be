"""The artifact catalog: every file or folder capturekit writes, named once.

Each ``Artifact`` gives its path (relative to its root folder: a run folder, a campaign
folder or the benchmark folder), its kind, its schema id where it has one, the stage that
writes it and its reader and writer as lazy ``"module:function"`` references: the catalog
imports nothing heavy, ``Artifact.reader()`` / ``Artifact.writer()`` import on demand.

Stages refer to artifacts through the constants below (``TRUTH_PARQUET.path``) instead of
bare file names; ``stages.run`` builds each stage's inputs and outputs from here, and
``stages._common.record_stage`` refuses to record an artifact its stage does not declare.
"""

from __future__ import annotations

import enum
import importlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from capturekit.errors import ArtifactError


class ArtifactKind(enum.Enum):
    """What an artifact is on disk."""

    PARQUET = "parquet"
    PARQUET_FOLDER = "parquet-folder"  # a folder of Parquet parts read as one table
    ROSBAG2 = "rosbag2"  # a rosbag2 folder NAME/ (metadata.yaml + NAME_0.mcap)
    URDF = "urdf"  # a URDF robot description (XML)
    JSON = "json"
    TOML = "toml"
    PNG_FOLDER = "png-folder"
    MARKDOWN = "markdown"
    CSV = "csv"
    HTML_FOLDER = "html-folder"  # an HTML page with its images
    FOLDER = "folder"  # a folder of run folders


class Root(enum.Enum):
    """The folder an artifact's path is relative to."""

    RUN = "run"  # a run folder (``capturekit run --run DIR``)
    CAMPAIGN = "campaign"  # a campaign folder (``capturekit campaign --out DIR``)
    BENCH = "bench"  # the benchmark results folder (``BENCH_DIR``)


BENCH_DIR = Path("data/bench")
"""Where the benchmark commands write their results by default."""


def resolve(ref: str) -> Callable[..., Any]:
    """The function a ``"package.module:function"`` reference names, imported now."""
    module_name, sep, attr = ref.partition(":")
    if not sep or not module_name or not attr:
        raise ArtifactError(f"{ref!r}: expected a 'package.module:function' reference")
    module = importlib.import_module(module_name)
    try:
        func: Any = module
        for part in attr.split("."):  # "Class.method" names a class's function
            func = getattr(func, part)
    except AttributeError:
        raise ArtifactError(f"{ref!r}: {module_name} has no {attr!r}") from None
    if not callable(func):
        raise ArtifactError(f"{ref!r}: not callable")
    return func


@dataclass(frozen=True)
class Artifact:
    """One artifact: where it lives, what it is, who writes it and how to read it.

    ``stage`` is the stage (or command) that writes it; ``required`` is False for an
    artifact the stage writes only with some options (render's PNGs, for instance).
    ``reader`` is None where nothing in capturekit reads the artifact back (a page for
    people).
    """

    name: str
    path: str  # POSIX, relative to ``root``
    kind: ArtifactKind
    stage: str
    writer: str
    reader: str | None = None
    schema: str | None = None
    root: Root = Root.RUN
    required: bool = True
    columns: str | None = None  # Parquet: a reference to the function giving its ColumnSpecs

    @property
    def is_folder(self) -> bool:
        return self.kind not in _FILE_KINDS

    @property
    def schema_id(self) -> str:
        """The schema id; ArtifactError for an artifact without one."""
        if self.schema is None:
            raise ArtifactError(f"{self.path}: no schema id")
        return self.schema

    def under(self, folder: Path) -> Path:
        """The artifact's path in ``folder`` (its root folder)."""
        return folder / self.path

    def covers(self, relative: str) -> bool:
        """Whether a path relative to the root is this artifact or a file inside it."""
        return relative == self.path or (self.is_folder and relative.startswith(f"{self.path}/"))

    def column_specs(self) -> list[Any] | None:
        """A Parquet table's columns (``core.mission.truth.ColumnSpec``), imported now;
        None where the catalog does not fix them (they depend on the scenario)."""
        return None if self.columns is None else list(resolve(self.columns)())

    def write_function(self) -> Callable[..., Any]:
        """The writer, imported now."""
        return resolve(self.writer)

    def read_function(self) -> Callable[..., Any]:
        """The reader, imported now; ArtifactError if the artifact has none."""
        if self.reader is None:
            raise ArtifactError(f"{self.path}: no reader (not read back by capturekit)")
        return resolve(self.reader)


_FILE_KINDS = frozenset(
    {
        ArtifactKind.PARQUET,
        ArtifactKind.JSON,
        ArtifactKind.TOML,
        ArtifactKind.MARKDOWN,
        ArtifactKind.CSV,
        ArtifactKind.URDF,
    }
)

_PARQUET_W, _PARQUET_R = "capturekit.io.parquet:write_table", "capturekit.io.parquet:read_table"
_SCENARIO_W, _SCENARIO_R = (
    "capturekit.io.scenario_file:write_scenario",
    "capturekit.io.scenario_file:load_scenario",
)
_BYTES_W = "capturekit.io.atomic:atomic_write_bytes"
_K = ArtifactKind

# ---- a run folder -----------------------------------------------------------------------

MANIFEST_JSON = Artifact(
    "manifest",
    "manifest.json",
    _K.JSON,
    "every stage",
    "capturekit.io.manifest:record_stage",
    "capturekit.io.manifest:read_manifest",
)
SCENARIO_TOML = Artifact("scenario", "scenario.toml", _K.TOML, "simulate", _SCENARIO_W, _SCENARIO_R)
TRUTH_PARQUET = Artifact(
    "truth",
    "truth.parquet",
    _K.PARQUET,
    "simulate",
    "capturekit.io.parquet:write_truth",
    "capturekit.io.parquet:read_truth",
    "capturekit.truth/1",
    columns="capturekit.core.mission.truth:TruthTrajectory.column_specs",
)
TRUTH_BAG = Artifact(
    "truth_bag",
    "truth",
    _K.ROSBAG2,
    "simulate",
    "capturekit.io.rosbag:write_truth_bag",
    "capturekit.io.rosbag:read_pose_series",
)
CHASER_URDF = Artifact(
    "chaser_urdf",
    "chaser.urdf",
    _K.URDF,
    "simulate",
    "capturekit.io.urdf:write_urdf",
    "capturekit.io.urdf:read_urdf",
)
TARGET_URDF = Artifact(
    "target_urdf",
    "target.urdf",
    _K.URDF,
    "simulate",
    "capturekit.io.urdf:write_urdf",
    "capturekit.io.urdf:read_urdf",
)
CALIBRATION_JSON = Artifact(
    "calibration",
    "calibration.json",
    _K.JSON,
    "calibrate",
    "capturekit.io.calibration:write_calibration",
    "capturekit.io.calibration:read_calibration",
)
IMAGES_BAG = Artifact(
    "images",
    "images",
    _K.ROSBAG2,
    "render",
    "capturekit.io.rosbag:open_bag",
    "capturekit.io.rosbag:read_stereo_frames",
)
FRAMES_PARQUET = Artifact(
    "frames",
    "frames.parquet",
    _K.PARQUET,
    "render",
    _PARQUET_W,
    _PARQUET_R,
    "capturekit.frames/1",
    columns="capturekit.stages.render:frame_columns",
)
PNG_DIR = Artifact(
    "png",
    "png",
    _K.PNG_FOLDER,
    "render",
    "capturekit.io.images:write_png",
    "capturekit.io.images:read_png",
    required=False,  # only the frames asked for with --png
)
MEASUREMENTS_PARQUET = Artifact(
    "measurements",
    "measurements.parquet",
    _K.PARQUET,
    "measure",
    _PARQUET_W,
    _PARQUET_R,
    "capturekit.measurements/1",
    columns="capturekit.stages.measure:measurement_columns",
)
VISION_BAG = Artifact(
    "vision_bag",
    "vision",
    _K.ROSBAG2,
    "measure",
    "capturekit.io.rosbag:open_bag",
    "capturekit.io.rosbag:read_pose_series",
)
CLOSED_LOOP_SCENARIO_TOML = Artifact(
    "closed_loop_scenario",
    "closed_loop.scenario.toml",
    _K.TOML,
    "replay",
    _SCENARIO_W,
    _SCENARIO_R,
)
CLOSED_LOOP_PARQUET = Artifact(
    "closed_loop",
    "closed_loop.parquet",
    _K.PARQUET,
    "replay",
    _PARQUET_W,
    _PARQUET_R,
    "capturekit.closed_loop/1",
)
CLOSED_LOOP_BAG = Artifact(
    "closed_loop_bag",
    "closed_loop",
    _K.ROSBAG2,
    "replay",
    "capturekit.io.rosbag_closed_loop:write_closed_loop_bag",
    "capturekit.io.rosbag:read_pose_series",
)
EVENTS_JSON = Artifact(
    "events",
    "events.json",
    _K.JSON,
    "replay",
    "capturekit.io.events:write_events",
    "capturekit.io.events:read_events",
    "capturekit.events/2",
)
FIGURES_DIR = Artifact(
    "figures",
    "figures",
    _K.PNG_FOLDER,
    "pictures",
    "capturekit.io.images:write_png",
    "capturekit.io.images:read_png",
)
BENCH_VISION_MD = Artifact(
    "bench_vision_md", "bench/vision.md", _K.MARKDOWN, "bench_vision", _BYTES_W
)
BENCH_VISION_CSV = Artifact(
    "bench_vision_csv", "bench/vision.csv", _K.CSV, "bench_vision", _BYTES_W, "csv:DictReader"
)
BENCH_INITIAL_MD = Artifact(
    "bench_initial_md",
    "bench/initial.md",
    _K.MARKDOWN,
    "bench_vision",
    _BYTES_W,
    required=False,  # not with --initial-seeds 0
)
BENCH_INITIAL_CSV = Artifact(
    "bench_initial_csv",
    "bench/initial.csv",
    _K.CSV,
    "bench_vision",
    _BYTES_W,
    "csv:DictReader",
    required=False,
)
BENCH_SWEEP_MD = Artifact(
    "bench_sweep_md",
    "bench/sweep.md",
    _K.MARKDOWN,
    "bench_vision",
    _BYTES_W,
    required=False,  # only with --sweep N
)
BENCH_SWEEP_CSV = Artifact(
    "bench_sweep_csv",
    "bench/sweep.csv",
    _K.CSV,
    "bench_vision",
    _BYTES_W,
    "csv:DictReader",
    required=False,
)
REPORT_DIR = Artifact("report", "report", _K.HTML_FOLDER, "report", _BYTES_W)

# ---- a campaign folder ------------------------------------------------------------------

CAMPAIGN_JSON = Artifact(
    "campaign_record",
    "campaign.json",
    _K.JSON,
    "campaign",
    _BYTES_W,
    "json:loads",
    root=Root.CAMPAIGN,
)
CAMPAIGN_TOML = Artifact(
    "campaign_file",
    "campaign.toml",
    _K.TOML,
    "campaign",
    _BYTES_W,
    "capturekit.io.campaign:read_campaign",
    root=Root.CAMPAIGN,
)
BASE_SCENARIO_TOML = Artifact(
    "base_scenario",
    "base_scenario.toml",
    _K.TOML,
    "campaign",
    _BYTES_W,
    _SCENARIO_R,
    root=Root.CAMPAIGN,
)
PLAN_PARQUET = Artifact(
    "plan",
    "plan.parquet",
    _K.PARQUET,
    "campaign",
    "capturekit.io.campaign:write_plan",
    "capturekit.io.campaign:read_plan",
    "capturekit.campaign_plan/1",
    root=Root.CAMPAIGN,
)
SUMMARY_DIR = Artifact(
    "summary",
    "summary",
    _K.PARQUET_FOLDER,
    "campaign",
    "capturekit.io.campaign:write_summary_row",
    "capturekit.io.campaign:read_summary",
    "capturekit.campaign_summary/1",
    root=Root.CAMPAIGN,
)
RUNS_DIR = Artifact(
    "runs",
    "runs",
    _K.FOLDER,
    "campaign",
    "capturekit.io.atomic:ensure_run_folder",
    root=Root.CAMPAIGN,
)
RERUNS_DIR = Artifact(
    "reruns",
    "reruns",
    _K.FOLDER,
    "campaign",
    "capturekit.io.atomic:ensure_run_folder",
    root=Root.CAMPAIGN,
    required=False,
)
CAMPAIGN_REPORT_MD = Artifact(
    "campaign_report", "report.md", _K.MARKDOWN, "campaign_report", _BYTES_W, root=Root.CAMPAIGN
)
CAMPAIGN_FIGURES_DIR = Artifact(
    "campaign_figures", "figures", _K.PNG_FOLDER, "campaign_report", _BYTES_W, root=Root.CAMPAIGN
)

# ---- benchmark results (``BENCH_DIR``) --------------------------------------------------

BENCH_SIM_JSON = Artifact(
    "bench_sim", "sim.json", _K.JSON, "bench sim", _BYTES_W, "json:loads", root=Root.BENCH
)
BENCH_REPLAY_JSON = Artifact(
    "bench_replay", "replay.json", _K.JSON, "bench replay", _BYTES_W, "json:loads", root=Root.BENCH
)
BENCH_REPLAY_MD = Artifact(
    "bench_replay_md", "replay.md", _K.MARKDOWN, "bench replay", _BYTES_W, root=Root.BENCH
)
BENCH_RENDER_JSON = Artifact(
    "bench_render", "render.json", _K.JSON, "bench render", _BYTES_W, "json:loads", root=Root.BENCH
)
BENCH_CAPTURE_JSON = Artifact(
    "bench_capture",
    "capture.json",
    _K.JSON,
    "bench capture",
    _BYTES_W,
    "json:loads",
    root=Root.BENCH,
)
BENCH_PLAN_JSON = Artifact(
    "bench_plan", "plan.json", _K.JSON, "bench plan", _BYTES_W, "json:loads", root=Root.BENCH
)
BENCH_CAMPAIGN_JSON = Artifact(
    "bench_campaign",
    "campaign.json",
    _K.JSON,
    "bench campaign",
    _BYTES_W,
    "json:loads",
    root=Root.BENCH,
)
BENCH_FEATURES_JSON = Artifact(
    "bench_features",
    "features.json",
    _K.JSON,
    "bench features",
    _BYTES_W,
    "json:loads",
    root=Root.BENCH,
)
BENCH_FEATURES_MD = Artifact(
    "bench_features_md", "features.md", _K.MARKDOWN, "bench features", _BYTES_W, root=Root.BENCH
)
BENCH_FEATURES_CSV = Artifact(
    "bench_features_csv",
    "features.csv",
    _K.CSV,
    "bench features",
    _BYTES_W,
    "csv:DictReader",
    root=Root.BENCH,
)
BENCH_FEATURES_FIGURES = Artifact(
    "bench_features_figures",
    "features-figures",
    _K.PNG_FOLDER,
    "bench features",
    _BYTES_W,
    root=Root.BENCH,
)

CATALOG: tuple[Artifact, ...] = tuple(
    value for value in tuple(globals().values()) if isinstance(value, Artifact)
)
"""Every artifact, in the order defined above."""

_BY_NAME = {a.name: a for a in CATALOG}


def artifact(name: str) -> Artifact:
    """The artifact of this catalog name; ArtifactError if there is none."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ArtifactError(f"{name!r}: not an artifact of the catalog") from None


def written_by(stage: str, root: Root = Root.RUN) -> tuple[Artifact, ...]:
    """The artifacts a stage declares it writes (under ``root``), in catalog order."""
    return tuple(a for a in CATALOG if a.stage == stage and a.root is root)


def undeclared(stage: str, relative_paths: Iterable[str], root: Root = Root.RUN) -> list[str]:
    """The paths among ``relative_paths`` that are none of the stage's declared outputs."""
    declared = written_by(stage, root)
    return [p for p in relative_paths if not any(a.covers(p) for a in declared)]


__all__ = [
    "BENCH_DIR",
    "CATALOG",
    "Artifact",
    "ArtifactKind",
    "Root",
    "artifact",
    "resolve",
    "undeclared",
    "written_by",
]
