"""Stage ``pictures``: the paper's image-processing steps on one frame (Figs. 8–12).

Reads ``images.bag``, ``frames.parquet`` and ``calibration.json`` and writes into
``figures/``:

- ``steps_noisy.png``, ``steps_filtered.png``, ``steps_edges.png``: the camera image, the
  median-filtered image and the Canny edges, as the exact 8-bit arrays (no resampling);
- ``steps_lines.png``: every clustered Hough line over the filtered image;
- ``steps_support.png``: the six recognised lines, each its own colour, with Pr1, Pr2 and the
  segment between them (recognition starts from the lines that cross it);
- ``steps_features.png``: P1–P6, the lines' intersections, on a crop around the support;
- ``steps_overview.png``: the six in one titled grid.

The steps and their parameters are those of ``PaperAlgorithm``; for a frame after the
first, ``PaperAlgorithm`` is run over the earlier frames so that the reference points are
the ones it tracks to that frame.

If the support is not recognised, the noisy, filtered, edges, lines and overview pictures
are still written (the overview says why recognition failed), stale support and features
pictures are removed, the stage is recorded with status ``not_recognised``, and
``SupportNotRecognisedError`` is raised: a one-line error from the CLI, with the written
paths in its ``result`` for notebooks.
"""

from __future__ import annotations

import contextlib
import io
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np

from capturekit.core.config.scenario import Scenario
from capturekit.core.spatial.frames import FloatArray
from capturekit.errors import ArtifactError, CaptureKitError, ScenarioError
from capturekit.io import catalog
from capturekit.io.atomic import atomic_write_bytes, ensure_run_folder
from capturekit.io.calibration import read_calibration
from capturekit.io.images import write_png
from capturekit.io.parquet import read_table
from capturekit.io.rosbag import StereoFrame, read_stereo_frames
from capturekit.stages._common import record_stage
from capturekit.stages.measure import FRAMES_SCHEMA, vision_context

if TYPE_CHECKING:
    from collections.abc import Generator

    from matplotlib.axes import Axes

    from capturekit.vision.algorithms import Algorithm
    from capturekit.vision.steps import Line

log = logging.getLogger(__name__)

FIGURES_DIR = catalog.FIGURES_DIR.path
PICTURES = ("noisy", "filtered", "edges", "lines", "support", "features", "overview")
SIDES = ("left", "right")
# Six colours told apart on a dark image, one per support line (LINE_NAMES order).
LINE_COLOURS = ("#ff3b30", "#ff9500", "#ffe600", "#34c759", "#00c7ff", "#ff4fd8")
_DPI = 150


@dataclass(frozen=True)
class StepPicturesConfig:
    """Inputs of ``step_pictures``."""

    scenario: Scenario
    run_dir: Path
    frame: int = 0
    side: str = "left"


@dataclass(frozen=True)
class StepPicturesResult:
    run_dir: Path
    frame: int
    side: str
    paths: tuple[Path, ...]  # the PNGs written, in PICTURES order
    hough_lines: int  # clustered Hough lines
    pr1: FloatArray  # the reference points recognition started from (tracked to the frame)
    pr2: FloatArray
    corners_uv: FloatArray | None  # P1–P6 (6, 2); None when not recognised
    detail: str  # why recognition failed; empty when it did not
    wall_time_s: float

    @property
    def recognised(self) -> bool:
        return self.corners_uv is not None


class SupportNotRecognisedError(CaptureKitError):
    """The support was not recognised on the chosen frame; the pictures up to the Hough
    lines (and the overview) were written, see ``result``."""

    def __init__(self, message: str, result: StepPicturesResult):
        super().__init__(message)
        self.result = result


def _picture_path(run_dir: Path, name: str) -> Path:
    return run_dir / FIGURES_DIR / f"steps_{name}.png"


def _track_to(bag: Path, stamps: np.ndarray, index: int, algorithm: Algorithm) -> StereoFrame:
    """Stereo pair ``index`` of the bag, after the algorithm has measured the earlier ones
    (streamed: a late frame does not hold the run in memory)."""
    seen = 0
    # A generator: closing it shuts the bag reader now, not when it is collected.
    gen = cast("Generator[StereoFrame, None, None]", read_stereo_frames(bag))
    with contextlib.closing(gen) as pairs:
        for fr in pairs:
            seen += 1
            if int(stamps[fr.index]) != fr.stamp_ns:
                raise ArtifactError(
                    f"{bag}: frame {fr.index} (stamp {fr.stamp_ns} ns) "
                    "does not match frames.parquet"
                )
            if fr.index == index:
                return fr
            algorithm.measure(fr.left, fr.right)
    raise ArtifactError(f"{bag}: {seen} stereo pairs, frames.parquet lists {stamps.size}")


def _image_axes(ax: Axes, image: np.ndarray, title: str, fontsize: float) -> None:
    h, w = image.shape
    ax.imshow(image, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    # Fixed limits: lines drawn later must not widen the view (autoscaling is then off).
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_title(title, fontsize=fontsize)
    ax.set_xticks([])
    ax.set_yticks([])


def _draw_line(ax: Axes, line: Line, **kw: Any) -> None:
    p0 = line.n * line.c
    p1 = p0 + 100.0 * line.direction
    ax.axline((float(p0[0]), float(p0[1])), (float(p1[0]), float(p1[1])), **kw)


_Corner = Literal["upper left", "upper right", "lower left", "lower right"]


def _free_corner(points: np.ndarray, width: int, height: int) -> _Corner:
    """The image corner farthest from the points' centroid: where the legend goes."""
    c = np.asarray(points, float).mean(axis=0)
    right, lower = bool(c[0] < 0.5 * width), bool(c[1] < 0.5 * height)
    corners: dict[tuple[bool, bool], _Corner] = {
        (False, False): "upper left",
        (True, False): "upper right",
        (False, True): "lower left",
        (True, True): "lower right",
    }
    return corners[right, lower]


def _inside(points: np.ndarray, width: int, height: int) -> bool:
    return bool(np.all((points >= -0.5) & (points <= np.array([width - 0.5, height - 0.5]))))


def _pretty(name: str) -> str:
    edge, kind = name.split("_")
    return f"{edge} {kind}"


def _show_refs(
    ax: Axes, pr1: np.ndarray, pr2: np.ndarray, width: int, height: int, fontsize: float
) -> None:
    """Pr1, Pr2 and the segment between them; the view widened to show them (Pr2 may lie
    outside the image, on the panel's far part)."""
    refs = np.vstack([pr1, pr2])
    if not _inside(refs, width, height):
        from matplotlib.patches import Rectangle

        pad = 0.03 * max(width, height)
        pts = np.vstack([[-0.5, -0.5], [width - 0.5, height - 0.5], refs])
        lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
        ax.set_facecolor("#1c2340")  # outside the image: not to be taken for dark sky
        ax.add_patch(Rectangle((-0.5, -0.5), width, height, fill=False, ec="0.8", lw=0.8, ls=":"))
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(hi[1], lo[1])
    ax.plot(*refs.T, color="white", lw=0.8, ls="--", label="Pr1 → Pr2")
    for p, name, marker in ((pr1, "Pr1", "P"), (pr2, "Pr2", "X")):
        ax.plot(*p, marker=marker, ms=8, mfc="white", mec="black", mew=0.8, ls="none")
        ax.annotate(
            name,
            (float(p[0]), float(p[1])),
            xytext=(6, 6),
            textcoords="offset points",
            color="black",
            fontsize=fontsize * 0.8,
            bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.85},
        )


def _draw_support(
    ax: Axes,
    image: np.ndarray,
    found: dict[str, Line],
    pr1: np.ndarray,
    pr2: np.ndarray,
    title: str,
    fontsize: float,
) -> None:
    """The six lines in their colours, with a legend, and the reference points."""
    from capturekit.vision.steps import LINE_NAMES, corner_points

    h, w = image.shape
    _image_axes(ax, image, title, fontsize)
    for name, colour in zip(LINE_NAMES, LINE_COLOURS, strict=True):
        _draw_line(ax, found[name], color=colour, lw=1.0, label=_pretty(name))
    _show_refs(ax, pr1, pr2, w, h, fontsize)
    loc = _free_corner(np.vstack([corner_points(found), pr1]), w, h)
    ax.legend(loc=loc, fontsize=fontsize * 0.65, framealpha=0.85, handlelength=1.5)


def _draw_features(
    ax: Axes,
    image: np.ndarray,
    found: dict[str, Line],
    corners: np.ndarray,
    title: str,
    fontsize: float,
) -> None:
    """P1–P6 and their labels on a crop of the image around the support (inner and outer
    corners are a bar width apart, a few pixels: unreadable on the whole image)."""
    from capturekit.vision.steps import LINE_NAMES

    h, w = image.shape
    centre = corners.mean(axis=0)
    half = 0.5 * float(np.max(corners.max(axis=0) - corners.min(axis=0))) * 1.3 + 8.0
    # A square window on the support, shifted to stay inside the image where it fits.
    size = np.array([w, h], float)
    lo = np.minimum(np.maximum(centre - half, -0.5), size - 0.5 - 2 * half)
    lo = np.where(2 * half > size, centre - half, lo)
    hi = lo + 2 * half
    _image_axes(
        ax,
        image,
        f"{title} (x {lo[0]:.0f}–{hi[0]:.0f}, y {lo[1]:.0f}–{hi[1]:.0f} px)",
        fontsize,
    )
    ax.set_facecolor("#1c2340")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(hi[1], lo[1])
    for name, colour in zip(LINE_NAMES, LINE_COLOURS, strict=True):
        _draw_line(ax, found[name], color=colour, lw=0.6, alpha=0.6)
    ax.plot(*corners.T, "o", ms=5, mfc="#ff3b30", mec="white", mew=0.7, ls="none")
    for k, p in enumerate(corners):
        # Outer corners (P1, P3, P5) labelled outwards, inner ones inwards: never overlapping.
        d = p - centre
        d = d / max(float(np.linalg.norm(d)), 1e-9) * (1.0 if k % 2 == 0 else -1.0)
        ax.annotate(
            f"P{k + 1}",
            (float(p[0]), float(p[1])),
            xytext=(1.1 * fontsize * d[0], -1.1 * fontsize * d[1]),  # points: y upwards
            textcoords="offset points",
            ha="center",
            va="center",
            color="white",
            fontsize=fontsize * 0.8,
            fontweight="bold",
        )


def _figure(grid: bool = False) -> Any:
    # Figure without pyplot: no global backend switch in the caller's notebook, and PNGs
    # are rendered by Agg.
    from matplotlib.figure import Figure

    if grid:
        return Figure(figsize=(13.5, 9.6), dpi=_DPI * 0.8, layout="constrained")
    return Figure(figsize=(7.0, 7.4), dpi=_DPI, layout="constrained")


def _save(fig: Any, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(path, buf.getvalue())


def step_pictures(config: StepPicturesConfig) -> StepPicturesResult:
    """Pictures of the paper's steps on one frame of a run, into ``run_dir/figures``."""
    from capturekit.vision import steps
    from capturekit.vision.algorithms import PaperAlgorithm

    t0 = time.perf_counter()
    sc, side, index = config.scenario, config.side, config.frame
    if side not in SIDES:
        raise ScenarioError(f"--side {side}: expected left or right")
    run_dir = ensure_run_folder(config.run_dir)
    frames, _ = read_table(catalog.FRAMES_PARQUET.under(run_dir), FRAMES_SCHEMA)
    n = int(frames["frame"].size)
    if not 0 <= index < n:
        raise ScenarioError(f"--frame {index}: out of range (0..{n - 1})")
    calibration = read_calibration(catalog.CALIBRATION_JSON.under(run_dir))
    algorithm = PaperAlgorithm(vision_context(sc, calibration, frames))  # type: ignore[arg-type]
    pair = _track_to(
        catalog.IMAGES_BAG.under(run_dir), np.asarray(frames["stamp_ns"]), index, algorithm
    )
    pr1, pr2 = (np.asarray(p, float) for p in algorithm.refs[side])
    noisy = pair.left if side == "left" else pair.right

    # The chain of PaperAlgorithm's detect, step by step so that each result can be shown.
    filtered = steps.median_filter(noisy)
    edges = steps.canny(filtered)
    lines = steps.cluster_lines(steps.hough_lines(edges, *PaperAlgorithm.HOUGH))
    found: dict[str, Line] | None = None
    corners: np.ndarray | None = None
    detail = ""
    try:
        found = steps.recognise_support(lines, edges, pr1, pr2)
        corners = steps.corner_points(found)
    except steps.NotRecognisedError as exc:
        detail = str(exc)

    figures = run_dir / FIGURES_DIR
    figures.mkdir(exist_ok=True)
    written: list[Path] = []
    for name, img in (("noisy", noisy), ("filtered", filtered), ("edges", edges)):
        write_png(_picture_path(run_dir, name), img)
        written.append(_picture_path(run_dir, name))

    rho, theta = PaperAlgorithm.HOUGH
    titles = {
        "noisy": f"Noisy image ({side} camera)",
        "filtered": "Median-filtered",
        "edges": "Canny edges",
        "lines": f"Hough lines: {len(lines)} ({rho:g} px, {theta:g}° bins)",
        "support": "Recognised support",
        "features": "Feature points P1–P6",
        "support_failed": "Support not recognised",
        "features_failed": "No feature points",
    }

    def draw(ax: Axes, name: str, fontsize: float) -> None:
        if name in ("noisy", "filtered", "edges"):
            image = {"noisy": noisy, "filtered": filtered, "edges": edges}[name]
            _image_axes(ax, image, titles[name], fontsize)
        elif name == "lines":
            _image_axes(ax, filtered, titles[name], fontsize)
            for ln in lines:
                _draw_line(ax, ln, color="#00e5ff", lw=0.5, alpha=0.8)
        elif found is None or corners is None:
            _image_axes(ax, filtered, titles[f"{name}_failed"], fontsize)
            if name == "support":
                _show_refs(ax, pr1, pr2, filtered.shape[1], filtered.shape[0], fontsize)
            ax.text(
                0.5,
                0.9,
                f"not recognised:\n{detail}",
                transform=ax.transAxes,
                ha="center",
                va="top",
                color="white",
                fontsize=fontsize * 0.9,
                bbox={"fc": "#b00020", "ec": "none", "alpha": 0.85},
            )
        elif name == "support":
            _draw_support(ax, filtered, found, pr1, pr2, titles[name], fontsize)
        else:
            _draw_features(ax, filtered, found, corners, titles[name], fontsize)

    drawn = ["lines", *(["support", "features"] if found is not None else [])]
    for name in drawn:
        fig = _figure()
        draw(fig.add_subplot(), name, 13)
        _save(fig, _picture_path(run_dir, name))
        written.append(_picture_path(run_dir, name))
    if found is None:
        # Pictures of an earlier call (another frame) must not pass for this one's.
        for name in ("support", "features"):
            _picture_path(run_dir, name).unlink(missing_ok=True)

    fig = _figure(grid=True)
    for k, name in enumerate(PICTURES[:-1]):
        draw(fig.add_subplot(2, 3, k + 1), name, 12)
    status = "recognised" if found is not None else f"not recognised ({detail})"
    fig.suptitle(
        f"The steps of Xu et al. 2010, Figs. 8–12: {sc.scenario.name}, frame {index} "
        f"(t = {pair.time_s:.2f} s), {side} camera\nsupport {status}",
        fontsize=13,
    )
    _save(fig, _picture_path(run_dir, "overview"))
    written.append(_picture_path(run_dir, "overview"))

    wall = time.perf_counter() - t0
    record_stage(
        run_dir,
        "pictures",
        sc,
        wall_time_s=wall,
        artifacts=[p.relative_to(run_dir).as_posix() for p in written],
        extra={
            "frame": index,
            "side": side,
            "status": "ok" if found is not None else "not_recognised",
            "detail": detail,
            "hough_lines": len(lines),
        },
    )
    result = StepPicturesResult(
        run_dir, index, side, tuple(written), len(lines), pr1, pr2, corners, detail, wall
    )
    if found is None:
        raise SupportNotRecognisedError(
            f"frame {index}, {side} image: support not recognised ({detail}); the pictures up "
            f"to the Hough lines are in {figures}",
            result,
        )
    log.info("wrote %d step pictures of frame %d (%s) to %s", len(written), index, side, figures)
    return result
