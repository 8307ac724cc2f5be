"""The ground-truth trajectory record and its flat, documented column layout.

``truth.parquet`` holds one row per control step; vectors are split into scalar columns
(``base_position_x`` …) so that pandas, DuckDB and spreadsheets read them as they are.
Frames: positions and velocities are in Σ_O2 unless the name says ``r1_`` (pose of a frame
in Σ_R1); quaternions are scalar-first and give the frame's attitude in its parent.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np

from capturekit.core.spatial.frames import FloatArray, rotation_from_quat_wxyz, transform

_COMPONENTS = {3: ("x", "y", "z"), 4: ("w", "x", "y", "z"), 6: tuple(f"{i}" for i in range(1, 7))}


@dataclass(frozen=True)
class ColumnSpec:
    """One scalar column of a table: name, unit, meaning and type (float64, int64, str)."""

    name: str
    unit: str
    description: str
    dtype: str = "float64"


@dataclass(frozen=True)
class TruthTrajectory:
    """Ground truth of a run, one row per control step (arrays of shape (n, k))."""

    time_s: FloatArray
    base_position_xyz: FloatArray
    base_quat_wxyz: FloatArray
    base_velocity_xyz: FloatArray
    base_omega_xyz: FloatArray
    joint_angles_rad: FloatArray
    joint_rates_rad_s: FloatArray
    target_position_xyz: FloatArray
    target_quat_wxyz: FloatArray
    target_velocity_xyz: FloatArray
    target_omega_xyz: FloatArray
    r1_r2_position_xyz: FloatArray
    r1_r2_quat_wxyz: FloatArray
    r1_cap_position_xyz: FloatArray
    r1_cap_quat_wxyz: FloatArray
    ee_position_xyz: FloatArray
    ee_quat_wxyz: FloatArray
    r1_ee_position_xyz: FloatArray
    r1_ee_quat_wxyz: FloatArray
    momentum_linear_xyz: FloatArray
    momentum_angular_xyz: FloatArray
    base_force_xyz: FloatArray
    base_torque_xyz: FloatArray
    joint_torques_nm: FloatArray
    target_torque_xyz: FloatArray

    # field -> (column prefix, unit, description)
    LAYOUT: ClassVar[dict[str, tuple[str, str, str]]] = {
        "time_s": ("time", "s", "simulation time from the start of the run"),
        "base_position_xyz": ("base_position", "m", "chaser base CM in Σ_O2"),
        "base_quat_wxyz": ("base_quat", "1", "chaser base attitude in Σ_O2"),
        "base_velocity_xyz": ("base_velocity", "m/s", "base CM velocity, Σ_O2 axes"),
        "base_omega_xyz": ("base_omega", "rad/s", "base angular velocity, Σ_O2 axes"),
        "joint_angles_rad": ("joint_angle", "rad", "arm joint angles θ1..θ6"),
        "joint_rates_rad_s": ("joint_rate", "rad/s", "arm joint rates"),
        "target_position_xyz": ("target_position", "m", "target CM in Σ_O2"),
        "target_quat_wxyz": ("target_quat", "1", "target body attitude in Σ_O2"),
        "target_velocity_xyz": ("target_velocity", "m/s", "target CM velocity, Σ_O2 axes"),
        "target_omega_xyz": ("target_omega", "rad/s", "target angular velocity, Σ_O2 axes"),
        "r1_r2_position_xyz": ("r1_r2_position", "m", "origin of Σ_R2 in Σ_R1 (Eqs. 18–26)"),
        "r1_r2_quat_wxyz": ("r1_r2_quat", "1", "attitude of Σ_R2 in Σ_R1"),
        "r1_cap_position_xyz": ("r1_cap_position", "m", "origin of Σ_Cap in Σ_R1 (Eqs. 27–31)"),
        "r1_cap_quat_wxyz": ("r1_cap_quat", "1", "attitude of Σ_Cap in Σ_R1"),
        "ee_position_xyz": ("ee_position", "m", "end-effector frame Σ_E in Σ_O2"),
        "ee_quat_wxyz": ("ee_quat", "1", "attitude of Σ_E in Σ_O2"),
        "r1_ee_position_xyz": ("r1_ee_position", "m", "Σ_E in Σ_R1"),
        "r1_ee_quat_wxyz": ("r1_ee_quat", "1", "attitude of Σ_E in Σ_R1"),
        "momentum_linear_xyz": ("momentum_linear", "kg·m/s", "chaser + target, Σ_O2 axes"),
        "momentum_angular_xyz": (
            "momentum_angular",
            "kg·m²/s",
            "chaser + target, about Σ_O2's origin",
        ),
        "base_force_xyz": ("base_force", "N", "commanded force on the base, base axes"),
        "base_torque_xyz": ("base_torque", "N·m", "commanded torque on the base, base axes"),
        "joint_torques_nm": ("joint_torque", "N·m", "commanded joint torques"),
        "target_torque_xyz": ("target_torque", "N·m", "target controller torque, body axes"),
    }

    @property
    def n_rows(self) -> int:
        return int(self.time_s.shape[0])

    @classmethod
    def column_specs(cls) -> list[ColumnSpec]:
        """Every scalar column, in order, with its unit and meaning."""
        specs = []
        for f in fields(cls):
            prefix, unit, desc = cls.LAYOUT[f.name]
            width = _width(f.name)
            if width == 1:
                specs.append(ColumnSpec(prefix, unit, desc))
            else:
                for comp in _COMPONENTS[width]:
                    specs.append(ColumnSpec(f"{prefix}_{comp}", unit, desc))
        return specs

    def to_columns(self) -> dict[str, FloatArray]:
        """Flat scalar columns, named as in ``column_specs``."""
        out: dict[str, FloatArray] = {}
        for f in fields(self):
            prefix = self.LAYOUT[f.name][0]
            arr = np.asarray(getattr(self, f.name), dtype=float)
            if arr.ndim == 1:
                out[prefix] = arr
            else:
                for j, comp in enumerate(_COMPONENTS[arr.shape[1]]):
                    out[f"{prefix}_{comp}"] = arr[:, j]
        return out

    @classmethod
    def from_columns(cls, columns: dict[str, FloatArray]) -> TruthTrajectory:
        """Inverse of ``to_columns``."""
        kwargs = {}
        for f in fields(cls):
            prefix = cls.LAYOUT[f.name][0]
            width = _width(f.name)
            if width == 1:
                kwargs[f.name] = np.asarray(columns[prefix], dtype=float)
            else:
                kwargs[f.name] = np.column_stack(
                    [np.asarray(columns[f"{prefix}_{c}"], dtype=float) for c in _COMPONENTS[width]]
                )
        return cls(**kwargs)


def _width(field_name: str) -> int:
    if field_name.endswith("_wxyz"):
        return 4
    if field_name.endswith("_xyz"):
        return 3
    if field_name.startswith("joint_"):
        return 6
    return 1


def transform_from_columns(columns: Mapping[str, np.ndarray], prefix: str, row: int) -> FloatArray:
    """The 4×4 transform of one row of a table's ``{prefix}_position_*``/``_quat_*`` columns."""
    q = [columns[f"{prefix}_quat_{c}"][row] for c in "wxyz"]
    p = [columns[f"{prefix}_position_{c}"][row] for c in "xyz"]
    return transform(rotation_from_quat_wxyz(q).as_matrix(), p)
