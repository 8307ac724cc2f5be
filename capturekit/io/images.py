"""Image files: 8-bit PNG, written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capturekit.errors import ArtifactError
from capturekit.io.atomic import atomic_write_bytes


def write_png(path: Path, image: np.ndarray) -> None:
    """Write a (height, width) uint8 image as PNG."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image, dtype=np.uint8))
    if not ok:
        raise ArtifactError(f"{path}: PNG encoding failed")
    atomic_write_bytes(path, buf.tobytes())


def read_png(path: Path) -> np.ndarray:
    """Read an 8-bit greyscale PNG."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ArtifactError(f"{path}: not a readable image")
    return np.asarray(img)
