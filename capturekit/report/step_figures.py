"""Pictures of the paper's image-processing steps on one frame (Figs. 8–12).

Draws what the vision layer's step trace holds (``capturekit.vision.step_trace``; read
here through the ``StepsToDraw`` protocol, the report does not import vision) into a
figures folder, beside the exact 8-bit ``steps_noisy.png``, ``steps_filtered.png`` and
``steps_edges.png`` the stage writes (PNG encoding is OpenCV's, outside the report):

- ``steps_lines.png``: every clustered Hough line over the filtered image;
- ``steps_support.png``: the six recognised lines, each its own colour, with Pr1, Pr2 and the
  segment between them (recognition starts from the lines that cross it);
- ``steps_features.png``: P1–P6, the lines' intersections, on a crop around the support;
- ``steps_overview.png``: the six in one titled grid.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np

from capturekit.io.atomic import atomic_write_bytes

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

# The exact images (written by the stage) and the drawn pictures, in the paper's order.
EXACT_PICTURES = ("noisy", "filtered", "edges")
PICTURES = ("noisy", "filtered", "edges", "lines", "support", "features", "overview")
# Six colours told apart on a dark image, one per support line (in the support's order).
LINE_COLOURS = ("#ff3b30", "#ff9500", "#ffe600", "#34c759", "#00c7ff", "#ff4fd8")
_DPI = 150


class LineToDraw(Protocol):
    """A line n · p = c in pixel coordinates (x = column, y = row), |n| = 1."""

    @property
    def n(self) -> np.ndarray: ...

    @property
    def c(self) -> float: ...


class StepsToDraw(Protocol):
    """One image through the paper's steps (``capturekit.vision.step_trace.StepTrace``)."""

    @property
    def noisy(self) -> np.ndarray: ...

    @property
    def filtered(self) -> np.ndarray: ...

    @property
    def edges(self) -> np.ndarray: ...

    @property
    def lines(self) -> Sequence[LineToDraw]: ...

    @property
    def hough_bins(self) -> tuple[float, float]: ...

    @property
    def pr1_uv(self) -> np.ndarray: ...

    @property
    def pr2_uv(self) -> np.ndarray: ...

    @property
    def support(self) -> Mapping[str, LineToDraw] | None: ...

    @property
    def corners_uv(self) -> np.ndarray | None: ...

    @property
    def detail(self) -> str: ...


def picture_path(figures_dir: Path, name: str) -> Path:
    """Where the picture ``name`` (one of PICTURES) goes."""
    return figures_dir / f"steps_{name}.png"


def _image_axes(ax: Axes, image: np.ndarray, title: str, fontsize: float) -> None:
    h, w = image.shape
    ax.imshow(image, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    # Fixed limits: lines drawn later must not widen the view (autoscaling is then off).
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_title(title, fontsize=fontsize)
    ax.set_xticks([])
    ax.set_yticks([])


def _draw_line(ax: Axes, line: LineToDraw, **kw: Any) -> None:
    p0 = line.n * line.c
    direction = np.array([-line.n[1], line.n[0]])
    p1 = p0 + 100.0 * direction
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
    support: Mapping[str, LineToDraw],
    corners: np.ndarray,
    pr1: np.ndarray,
    pr2: np.ndarray,
    title: str,
    fontsize: float,
) -> None:
    """The six lines in their colours, with a legend, and the reference points."""
    h, w = image.shape
    _image_axes(ax, image, title, fontsize)
    for (name, line), colour in zip(support.items(), LINE_COLOURS, strict=True):
        _draw_line(ax, line, color=colour, lw=1.0, label=_pretty(name))
    _show_refs(ax, pr1, pr2, w, h, fontsize)
    loc = _free_corner(np.vstack([corners, pr1]), w, h)
    ax.legend(loc=loc, fontsize=fontsize * 0.65, framealpha=0.85, handlelength=1.5)


def _draw_features(
    ax: Axes,
    image: np.ndarray,
    support: Mapping[str, LineToDraw],
    corners: np.ndarray,
    title: str,
    fontsize: float,
) -> None:
    """P1–P6 and their labels on a crop of the image around the support (inner and outer
    corners are a bar width apart, a few pixels: unreadable on the whole image)."""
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
    for line, colour in zip(support.values(), LINE_COLOURS, strict=True):
        _draw_line(ax, line, color=colour, lw=0.6, alpha=0.6)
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


def _draw_not_recognised(ax: Axes, steps: StepsToDraw, name: str, fontsize: float) -> None:
    """The support or features panel of a frame whose support was not recognised."""
    filtered = steps.filtered
    title = "Support not recognised" if name == "support" else "No feature points"
    _image_axes(ax, filtered, title, fontsize)
    if name == "support":
        _show_refs(ax, steps.pr1_uv, steps.pr2_uv, filtered.shape[1], filtered.shape[0], fontsize)
    ax.text(
        0.5,
        0.9,
        f"not recognised:\n{steps.detail}",
        transform=ax.transAxes,
        ha="center",
        va="top",
        color="white",
        fontsize=fontsize * 0.9,
        bbox={"fc": "#b00020", "ec": "none", "alpha": 0.85},
    )


def _draw(ax: Axes, steps: StepsToDraw, name: str, side: str, fontsize: float) -> None:
    """Panel ``name`` (one of PICTURES but the overview)."""
    rho, theta = steps.hough_bins
    if name in ("noisy", "filtered", "edges"):
        titles = {
            "noisy": f"Noisy image ({side} camera)",
            "filtered": "Median-filtered",
            "edges": "Canny edges",
        }
        image = {"noisy": steps.noisy, "filtered": steps.filtered, "edges": steps.edges}[name]
        _image_axes(ax, image, titles[name], fontsize)
    elif name == "lines":
        title = f"Hough lines: {len(steps.lines)} ({rho:g} px, {theta:g}° bins)"
        _image_axes(ax, steps.filtered, title, fontsize)
        for ln in steps.lines:
            _draw_line(ax, ln, color="#00e5ff", lw=0.5, alpha=0.8)
    elif steps.support is None or steps.corners_uv is None:
        _draw_not_recognised(ax, steps, name, fontsize)
    elif name == "support":
        _draw_support(
            ax,
            steps.filtered,
            steps.support,
            steps.corners_uv,
            steps.pr1_uv,
            steps.pr2_uv,
            "Recognised support",
            fontsize,
        )
    else:
        _draw_features(
            ax, steps.filtered, steps.support, steps.corners_uv, "Feature points P1–P6", fontsize
        )


def _figure(grid: bool = False) -> Figure:
    # Figure without pyplot: no global backend switch in the caller's notebook, and PNGs
    # are rendered by Agg.
    from matplotlib.figure import Figure

    if grid:
        return Figure(figsize=(13.5, 9.6), dpi=_DPI * 0.8, layout="constrained")
    return Figure(figsize=(7.0, 7.4), dpi=_DPI, layout="constrained")


def _save(fig: Figure, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(path, buf.getvalue())


def write_step_pictures(
    steps: StepsToDraw, figures_dir: Path, side: str, heading: str
) -> tuple[Path, ...]:
    """Draw the pictures of ``steps`` (the ``side`` camera's image) but the exact ones
    into ``figures_dir``, the overview titled ``heading``; returns the paths written, in
    PICTURES order.

    Without a recognised support the support and features pictures are not drawn, and
    those of an earlier call are removed (they must not pass for this frame's).
    """
    recognised = steps.support is not None
    figures_dir.mkdir(exist_ok=True)
    written: list[Path] = []
    for name in ["lines", *(["support", "features"] if recognised else [])]:
        fig = _figure()
        _draw(fig.add_subplot(), steps, name, side, 13)
        _save(fig, picture_path(figures_dir, name))
        written.append(picture_path(figures_dir, name))
    if not recognised:
        for name in ("support", "features"):
            picture_path(figures_dir, name).unlink(missing_ok=True)

    fig = _figure(grid=True)
    for k, name in enumerate(PICTURES[:-1]):
        _draw(fig.add_subplot(2, 3, k + 1), steps, name, side, 12)
    status = "recognised" if recognised else f"not recognised ({steps.detail})"
    fig.suptitle(f"{heading}\nsupport {status}", fontsize=13)
    _save(fig, picture_path(figures_dir, "overview"))
    written.append(picture_path(figures_dir, "overview"))
    return tuple(written)
