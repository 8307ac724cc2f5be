"""The vision instants of a run: which truth rows the cameras image, and the scene at one.

The stage ``render`` images the scene at these rows; ``bench render`` times the same
scenes, so both take them from here.
"""

from __future__ import annotations

import numpy as np

from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.scene import SceneState, scene_state
from capturekit.core.mission.truth import ColumnSpec, TruthTrajectory
from capturekit.errors import ArtifactError, ScenarioError


def vision_step(scenario: Scenario) -> int:
    """Control steps (truth rows) per vision instant: the control rate over the vision
    rate, which must divide it."""
    rate, ctrl = scenario.vision.rate_hz, scenario.simulation.control_rate_hz
    per = ctrl / rate
    if abs(per - round(per)) > 1e-9:
        raise ScenarioError(
            f"vision.rate_hz: expected a divisor of simulation.control_rate_hz ({ctrl}), got {rate}"
        )
    return round(per)


def check_vision_times(scenario: Scenario, times_s: np.ndarray) -> None:
    """ArtifactError unless the times of the vision rows are k / vision rate from t = 0."""
    expected = np.arange(times_s.size) / scenario.vision.rate_hz
    if times_s.size == 0 or np.abs(times_s - expected).max() > 1e-9:
        raise ArtifactError("truth.parquet: rows are not on the control-rate grid from t = 0")


def vision_rows(scenario: Scenario, truth: TruthTrajectory) -> np.ndarray:
    """Truth row of each vision instant: multiples of 1 / vision rate from t = 0."""
    rows = np.arange(0, truth.n_rows, vision_step(scenario))
    check_vision_times(scenario, truth.time_s[rows])
    return rows


def scene_at(scenario: Scenario, truth: TruthTrajectory, row: int) -> SceneState:
    """The scene at one truth row."""
    return scene_state(
        scenario,
        truth.base_position_xyz[row],
        truth.base_quat_wxyz[row],
        truth.joint_angles_rad[row],
        truth.target_position_xyz[row],
        truth.target_quat_wxyz[row],
    )


# Truth columns repeated in frames.parquet: the poses at each image's stamp.
_FRAME_TRUTH_PREFIXES = (
    "r1_r2_",
    "r1_cap_",
    "base_position_",
    "base_quat_",
    "target_position_",
    "target_quat_",
    "joint_angle_",
)


def frame_columns() -> list[ColumnSpec]:
    """Schema of frames.parquet (render, import): frame index, stamp and the truth at that
    stamp."""
    truth = [s for s in TruthTrajectory.column_specs() if s.name.startswith(_FRAME_TRUTH_PREFIXES)]
    return [
        ColumnSpec("frame", "1", "frame index in the images bag", "int64"),
        ColumnSpec(
            "stamp_ns", "ns", "image time (the images bag's stamp minus its epoch)", "int64"
        ),
        ColumnSpec("time", "s", "image time from the start of the run"),
        *truth,
    ]
