"""Image files: 8-bit PNG, written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capturekit.errors import ArtifactError
from capturekit.io.atomic import atomic_write_bytes


def encode_png(image: np.ndarray) -> bytes:
    """A (height, width) uint8 image as PNG bytes."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image, dtype=np.uint8))
    if not ok:
        raise ArtifactError("PNG encoding failed")
    return bytes(buf.tobytes())


def write_png(path: Path, image: np.ndarray) -> None:
    """Write a (height, width) uint8 image as PNG."""
    try:
        data = encode_png(image)
    except ArtifactError:
        raise ArtifactError(f"{path}: PNG encoding failed") from None
    atomic_write_bytes(path, data)


def read_png(path: Path) -> np.ndarray:
    """Read an 8-bit greyscale PNG."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ArtifactError(f"{path}: not a readable image")
    return np.asarray(img)
