"""The mission as an animated GIF (Pillow: no ffmpeg needed), from rendered grey frames."""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np


def gif_bytes(
    frames: Sequence[np.ndarray], labels: Sequence[str], frame_ms: int, loop: int = 0
) -> bytes:
    """An animated GIF of 8-bit grey frames, each with its label (the time) drawn in its
    top-left corner, shown ``frame_ms`` each."""
    from PIL import Image, ImageDraw

    if not frames:
        raise ValueError("gif_bytes: no frames")
    if len(labels) != len(frames):
        raise ValueError("gif_bytes: one label per frame expected")
    images = []
    for frame, label in zip(frames, labels, strict=True):
        img = Image.fromarray(np.ascontiguousarray(frame, dtype=np.uint8), mode="L")
        draw = ImageDraw.Draw(img)
        draw.rectangle((4, 4, 12 + 7 * len(label), 20), fill=0)
        draw.text((8, 6), label, fill=255)
        images.append(img)
    buf = io.BytesIO()
    images[0].save(
        buf,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=frame_ms,
        loop=loop,
        optimize=False,
    )
    return buf.getvalue()
