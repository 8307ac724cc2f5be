"""What the algorithms share from frame to frame: the reference points Pr1/Pr2 of each
image (the operator's, tracked from each result) and the paper's chain up to the
recognised lines (Sections 4.2.2–4.2.4)."""

from __future__ import annotations

import numpy as np

from capturekit.core.camera.measurement import SupportMeasurement
from capturekit.core.config.sensing import Acquisition
from capturekit.vision import steps
from capturekit.vision.interface import VisionContext
from capturekit.vision.pose import Timer, recognised
from capturekit.vision.steps import Line, NotRecognisedError


def reference_points(ro: Line, ri: Line, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pr1 and Pr2 tracked from a frame's result: the centre triangle's centroid, and a point
    beyond the right edge (outer line ``ro``, inner ``ri``), three bar widths out (on the
    panel)."""
    q = 0.5 * (corners[0::2] + corners[1::2])
    pr1 = q.mean(axis=0)
    mid = 0.5 * (q[0] + q[1])  # on the right bar's centre line
    d_out = float(ro.signed_distance(mid[None])[0])
    width = abs(d_out) + abs(float(ri.signed_distance(mid[None])[0]))
    towards_outer = -np.sign(d_out) * ro.n
    pr2 = mid + towards_outer * (abs(d_out) + 1.5 + 3.0 * width)
    return pr1, pr2


SIDES = ("left", "right")


class Tracked:
    """Shared frame-to-frame bookkeeping: reference points per image (None: not known,
    the automatic acquisition finds the support)."""

    def __init__(self, ctx: VisionContext):
        self.ctx = ctx
        self.refs: dict[str, tuple[np.ndarray, np.ndarray] | None] = (
            {"left": None, "right": None}
            if ctx.acquisition is Acquisition.AUTO
            else {"left": (ctx.pr1_left, ctx.pr2_left), "right": (ctx.pr1_right, ctx.pr2_right)}
        )

    @staticmethod
    def hough(
        image: np.ndarray, timer: Timer, rho_px: float, theta_deg: float
    ) -> tuple[list[Line], np.ndarray]:
        """The paper's chain up to the lines: median, Canny, Hough (and clustering)."""
        med = steps.median_filter(image)
        timer.lap("median")
        edges = steps.canny(med)
        timer.lap("canny")
        lines = steps.cluster_lines(steps.hough_lines(edges, rho_px, theta_deg))
        timer.lap("hough")
        return lines, edges

    def detect(
        self, image: np.ndarray, side: str, timer: Timer, rho_px: float, theta_deg: float
    ) -> tuple[dict[str, Line], np.ndarray]:
        """The paper's chain on one image: median, Canny, Hough, recognition, corners."""
        lines, edges = self.hough(image, timer, rho_px, theta_deg)
        refs = self.refs[side]
        if refs is None:
            raise NotRecognisedError("no reference points")
        found = steps.recognise_support(lines, edges, *refs)
        corners = steps.corner_points(found)
        timer.lap("recognise")
        return found, corners


def best_result(results: list[SupportMeasurement]) -> int | None:
    """The index of the recognised result nearest the model, ok ones first (None: none
    recognised: ``pose.recognised``)."""
    ranked = [
        (not m.ok, m.residual_px if np.isfinite(m.residual_px) else 0.0, k)
        for k, m in enumerate(results)
        if recognised(m)
    ]
    return min(ranked)[2] if ranked else None
