"""The paper's detection chain on one image with every intermediate result kept (Figs. 8–12).

The same steps as ``PaperAlgorithm``'s detect (median filter, Canny, Hough, recognition of
the support from Pr1/Pr2, corners), one call each, so that each result can be shown; a
failed recognition is kept as its reason instead of raised.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from capturekit.core.spatial.frames import FloatArray
from capturekit.vision import steps
from capturekit.vision.steps import LINE_NAMES, Line


@dataclass(frozen=True)
class StepTrace:
    """One image through the paper's steps; ``support`` and ``corners_uv`` are None when
    the support was not recognised (``detail`` says why)."""

    noisy: np.ndarray  # (h, w) uint8: the camera image
    filtered: np.ndarray  # (h, w) uint8: median-filtered
    edges: np.ndarray  # (h, w) uint8: Canny edges, 0 or 255
    lines: tuple[Line, ...]  # the clustered Hough lines, strongest first
    hough_bins: tuple[float, float]  # ρ bin (px), θ bin (°)
    pr1_uv: FloatArray  # (2,) the reference points recognition started from
    pr2_uv: FloatArray
    support: Mapping[str, Line] | None  # the six lines, in LINE_NAMES order
    corners_uv: FloatArray | None  # P1–P6 (6, 2)
    detail: str  # why recognition failed; empty when it did not

    @property
    def recognised(self) -> bool:
        return self.support is not None


def trace_steps(
    image: np.ndarray,
    pr1_uv: np.ndarray,
    pr2_uv: np.ndarray,
    hough_bins: tuple[float, float],
) -> StepTrace:
    """Run the paper's chain on ``image`` (h, w) uint8 from the reference points Pr1, Pr2
    with Hough bins (ρ px, θ °), keeping each step's result."""
    pr1, pr2 = np.asarray(pr1_uv, float), np.asarray(pr2_uv, float)
    filtered = steps.median_filter(image)
    edges = steps.canny(filtered)
    lines = steps.cluster_lines(steps.hough_lines(edges, *hough_bins))
    support: dict[str, Line] | None = None
    corners: FloatArray | None = None
    detail = ""
    try:
        found = steps.recognise_support(lines, edges, pr1, pr2)
        corners = steps.corner_points(found)
        support = {name: found[name] for name in LINE_NAMES}
    except steps.NotRecognisedError as exc:
        detail = str(exc)
    return StepTrace(
        image, filtered, edges, tuple(lines), hough_bins, pr1, pr2, support, corners, detail
    )
