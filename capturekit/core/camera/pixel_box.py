"""Rectangles of an image's pixels: the part of a frame an algorithm reads, and the part the
renderer draws for it (docs/rendering.md, "Regions")."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PixelBox:
    """Columns ``col0 … col1 − 1`` and rows ``row0 … row1 − 1`` of an image, row 0 at the
    top (the images' array indices); empty when either range is."""

    col0: int
    row0: int
    col1: int
    row1: int

    @staticmethod
    def around(points_uv: np.ndarray, margin_px: float, width: int, height: int) -> PixelBox:
        """The pixels within ``margin_px`` of the finite points' bounding box (pixel
        coordinates (u, v), (0, 0) the centre of the top-left pixel), clipped to the image;
        empty where no point is finite."""
        p = np.asarray(points_uv, float).reshape(-1, 2)
        p = p[np.isfinite(p).all(axis=1)]
        if p.size == 0:
            return PixelBox(0, 0, 0, 0)
        (u0, v0), (u1, v1) = p.min(axis=0), p.max(axis=0)
        return PixelBox(
            max(0, math.floor(u0 - margin_px)),
            max(0, math.floor(v0 - margin_px)),
            min(width, math.ceil(u1 + margin_px) + 1),
            min(height, math.ceil(v1 + margin_px) + 1),
        )

    @property
    def empty(self) -> bool:
        return self.col1 <= self.col0 or self.row1 <= self.row0

    @property
    def area_px(self) -> int:
        return 0 if self.empty else (self.col1 - self.col0) * (self.row1 - self.row0)

    @property
    def slices(self) -> tuple[slice, slice]:
        """The box as an array index: ``image[box.slices]``."""
        return slice(self.row0, self.row1), slice(self.col0, self.col1)

    def grown(self, px: int, width: int, height: int) -> PixelBox:
        """The box with ``px`` more on every side, clipped to the image."""
        return PixelBox(
            max(0, self.col0 - px),
            max(0, self.row0 - px),
            min(width, self.col1 + px),
            min(height, self.row1 + px),
        )

    def aligned(self, cols: int, width: int) -> PixelBox:
        """The box widened to columns that are multiples of ``cols`` (the renderer writes
        ``cols`` pixels of a row per texel), clipped to the image; an empty box stays so."""
        if self.empty:
            return self
        return PixelBox(
            self.col0 - self.col0 % cols,
            self.row0,
            min(width, -(-self.col1 // cols) * cols),
            self.row1,
        )

    def contains(self, other: PixelBox) -> bool:
        return other.empty or (
            self.col0 <= other.col0
            and self.row0 <= other.row0
            and other.col1 <= self.col1
            and other.row1 <= self.row1
        )
