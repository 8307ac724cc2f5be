"""The pictures of the paper's steps drawn from a trace: which files, their colours, and
what a frame without a recognised support leaves."""

from dataclasses import dataclass

import numpy as np
import pytest

from capturekit.report.step_figures import (
    EXACT_PICTURES,
    LINE_COLOURS,
    PICTURES,
    picture_path,
    write_step_pictures,
)

pytest.importorskip("matplotlib")
Image = pytest.importorskip("PIL.Image")


@dataclass(frozen=True)
class _Line:
    n: np.ndarray
    c: float


def _through(p: np.ndarray, q: np.ndarray) -> _Line:
    d = (q - p) / np.linalg.norm(q - p)
    n = np.array([-d[1], d[0]])
    return _Line(n, float(n @ p))


@dataclass(frozen=True)
class _Steps:
    noisy: np.ndarray
    filtered: np.ndarray
    edges: np.ndarray
    lines: tuple[_Line, ...]
    hough_bins: tuple[float, float]
    pr1_uv: np.ndarray
    pr2_uv: np.ndarray
    support: dict[str, _Line] | None
    corners_uv: np.ndarray | None
    detail: str


def _steps(recognised: bool) -> _Steps:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 60, (120, 160), dtype=np.uint8)
    # A triangle's two outlines a few pixels apart: P1, P3, P5 outer, P2, P4, P6 inner.
    outer = np.array([[110.0, 20.0], [110.0, 100.0], [40.0, 60.0]])
    inner = np.array([[104.0, 30.0], [104.0, 90.0], [52.0, 60.0]])
    corners = np.array([outer[0], inner[0], outer[1], inner[1], outer[2], inner[2]])
    support = {
        "right_outer": _through(outer[0], outer[1]),
        "right_inner": _through(inner[0], inner[1]),
        "upper_outer": _through(outer[0], outer[2]),
        "upper_inner": _through(inner[0], inner[2]),
        "lower_outer": _through(outer[1], outer[2]),
        "lower_inner": _through(inner[1], inner[2]),
    }
    return _Steps(
        image,
        image,
        np.where(image > 50, 255, 0).astype(np.uint8),
        tuple(support.values()),
        (0.5, 0.25),
        np.array([85.0, 60.0]),
        np.array([140.0, 60.0]),
        support if recognised else None,
        corners if recognised else None,
        "" if recognised else "no line separates the reference points",
    )


def _rgb(path):
    with Image.open(path) as img:
        return np.asarray(img.convert("RGB")).astype(int)


def _has_colour(rgb, hex_colour, tol=40):
    target = np.array([int(hex_colour[k : k + 2], 16) for k in (1, 3, 5)])
    return int(np.all(np.abs(rgb - target) <= tol, axis=-1).sum()) > 20


def test_the_drawn_pictures_in_order_with_the_six_colours(tmp_path):
    written = write_step_pictures(_steps(True), tmp_path / "figures", "left", "Frame 0")
    drawn = [name for name in PICTURES if name not in EXACT_PICTURES]
    assert list(written) == [picture_path(tmp_path / "figures", name) for name in drawn]
    assert all(p.is_file() for p in written)
    support = _rgb(picture_path(tmp_path / "figures", "support"))
    assert all(_has_colour(support, c) for c in LINE_COLOURS)
    # The exact images are the stage's to write (PNG encoding is OpenCV's).
    assert not any(picture_path(tmp_path / "figures", n).exists() for n in EXACT_PICTURES)


def test_without_a_support_stale_pictures_are_removed(tmp_path):
    figures = tmp_path / "figures"
    figures.mkdir()
    for name in ("support", "features"):
        picture_path(figures, name).write_bytes(b"from another frame")
    written = write_step_pictures(_steps(False), figures, "right", "Frame 3")
    assert [p.name for p in written] == ["steps_lines.png", "steps_overview.png"]
    assert not picture_path(figures, "support").exists()
    assert not picture_path(figures, "features").exists()
    # The overview says why: the failure box is drawn in its red.
    assert _has_colour(_rgb(picture_path(figures, "overview")), "#b00020")
