"""calibration.json: the calibrated base stereo pair (docs/calibration.md).

The record's part (C_L, C_R, intrinsics, T_r1_from_left/right, reprojection RMS) is what
``read_calibration`` needs; the stage adds provenance, the true matrices and the errors
against them. A missing or malformed file is one ``ArtifactError`` naming file and key.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.spatial.frames import FloatArray
from capturekit.errors import ArtifactError
from capturekit.io.atomic import atomic_write_bytes

FORMAT = "capturekit.calibration/1"


def _intrinsics(K: FloatArray, dist: FloatArray) -> dict[str, Any]:
    return {
        "K": K.tolist(),
        "fx": float(K[0, 0]),
        "fy": float(K[1, 1]),
        "cx": float(K[0, 2]),
        "cy": float(K[1, 2]),
        # k1, k2, p1, p2, k3 (OpenCV's order); zeros for the distortion-free camera model,
        # where the calibration fixes them at 0.
        "dist": [float(k) for k in dist],
    }


def calibration_dict(calib: StereoCalibration) -> dict[str, Any]:
    """The record as plain JSON data."""
    return {
        "format": FORMAT,
        "C_L": calib.C_left.tolist(),
        "C_R": calib.C_right.tolist(),
        "intrinsics": {
            "left": _intrinsics(calib.K_left, calib.dist_left),
            "right": _intrinsics(calib.K_right, calib.dist_right),
        },
        "extrinsics": {
            "T_r1_from_left": calib.T_r1_from_left.tolist(),
            "T_r1_from_right": calib.T_r1_from_right.tolist(),
            "baseline_m": calib.baseline_m,
        },
        "reprojection": {
            "left_rms_px": calib.left_rms_px,
            "right_rms_px": calib.right_rms_px,
            "stereo_rms_px": calib.stereo_rms_px,
        },
    }


def _merge(base: dict[str, Any], extra: Mapping[str, Any], where: str = "") -> None:
    for key, value in extra.items():
        if key in base and isinstance(base[key], dict) and isinstance(value, Mapping):
            _merge(base[key], value, f"{where}{key}.")
        elif key in base:
            raise ValueError(f"calibration.json: extra key {where}{key} would replace the record's")
        else:
            base[key] = value


def write_calibration(path: Path, calib: StereoCalibration, extra: Mapping[str, Any]) -> None:
    """Write calibration.json atomically: the record, with ``extra`` merged in (nested
    tables are merged; a key of the record itself cannot be overridden)."""
    data = calibration_dict(calib)
    _merge(data, extra)
    atomic_write_bytes(path, (json.dumps(data, indent=2, allow_nan=False) + "\n").encode())


def _get(data: Any, path: Path, key: str) -> Any:
    node = data
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ArtifactError(f"{path}: missing key {key}")
        node = node[part]
    return node


def _matrix(data: Any, path: Path, key: str, shape: tuple[int, int]) -> FloatArray:
    value = _get(data, path, key)
    try:
        M = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        M = np.empty(0)
    if M.shape != shape or not np.all(np.isfinite(M)):
        raise ArtifactError(
            f"{path}: key {key}: expected a finite {shape[0]}×{shape[1]} matrix, got {value!r:.80}"
        )
    return M


def _number(data: Any, path: Path, key: str) -> float:
    value = _get(data, path, key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ArtifactError(f"{path}: key {key}: expected a finite number, got {value!r:.80}")
    return float(value)


def _dist(data: Any, path: Path, key: str) -> FloatArray:
    """5 distortion coefficients; a file without them (older ones) reads as zeros."""
    try:
        value = _get(data, path, key)
    except ArtifactError:
        return np.zeros(5)
    try:
        d = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        d = np.empty(0)
    if d.shape != (5,) or not np.all(np.isfinite(d)):
        raise ArtifactError(f"{path}: key {key}: expected 5 finite numbers, got {value!r:.80}")
    return d


def _full_rank(path: Path, key: str, M: FloatArray) -> None:
    """A camera matrix that projects: its 3×3 part invertible and well conditioned."""
    A = M[:3, :3]
    if not np.linalg.cond(A) < 1e12:
        raise ArtifactError(f"{path}: key {key}: singular matrix (rank {np.linalg.matrix_rank(A)})")


def _rigid(path: Path, key: str, T: FloatArray) -> None:
    R = T[:3, :3]
    ok = np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.isclose(np.linalg.det(R), 1.0)
    if not ok or not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise ArtifactError(f"{path}: key {key}: not a rigid transform")


def read_calibration(path: Path) -> StereoCalibration:
    """The calibrated pair from calibration.json; ArtifactError if missing or malformed."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ArtifactError(f"{path}: calibration not found (run capturekit calibrate)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{path}: cannot read calibration ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ArtifactError(f"{path}: malformed JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ArtifactError(f"{path}: expected a JSON object, got {type(data).__name__}")
    C_left = _matrix(data, path, "C_L", (3, 4))
    C_right = _matrix(data, path, "C_R", (3, 4))
    for key, C in (("C_L", C_left), ("C_R", C_right)):
        # The paper's normalized form (Eqs. 7–8): consumers rely on C[0, 0] = 1.
        if not math.isclose(C[0, 0], 1.0, rel_tol=0.0, abs_tol=1e-9):
            raise ArtifactError(f"{path}: key {key}: expected C[0][0] = 1, got {C[0, 0]!r}")
    K_left = _matrix(data, path, "intrinsics.left.K", (3, 3))
    K_right = _matrix(data, path, "intrinsics.right.K", (3, 3))
    T_left = _matrix(data, path, "extrinsics.T_r1_from_left", (4, 4))
    T_right = _matrix(data, path, "extrinsics.T_r1_from_right", (4, 4))
    for key, M in (
        ("C_L", C_left),
        ("C_R", C_right),
        ("intrinsics.left.K", K_left),
        ("intrinsics.right.K", K_right),
    ):
        _full_rank(path, key, M)
    for key, T in (("extrinsics.T_r1_from_left", T_left), ("extrinsics.T_r1_from_right", T_right)):
        _rigid(path, key, T)
    return StereoCalibration(
        C_left=C_left,
        C_right=C_right,
        K_left=K_left,
        K_right=K_right,
        T_r1_from_left=T_left,
        T_r1_from_right=T_right,
        left_rms_px=_number(data, path, "reprojection.left_rms_px"),
        right_rms_px=_number(data, path, "reprojection.right_rms_px"),
        stereo_rms_px=_number(data, path, "reprojection.stereo_rms_px"),
        dist_left=_dist(data, path, "intrinsics.left.dist"),
        dist_right=_dist(data, path, "intrinsics.right.dist"),
    )
