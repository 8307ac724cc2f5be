"""``PixelBox``: the pixels within a margin of points, clipped, widened to texels."""

import numpy as np

from capturekit.core.camera.pixel_box import PixelBox


def test_around_holds_every_pixel_a_bilinear_read_near_the_points_touches():
    rng = np.random.default_rng(3)
    for _ in range(200):
        w, h = (int(x) for x in rng.integers(8, 700, 2))
        pts = rng.uniform(-20, [w + 20, h + 20], size=(int(rng.integers(1, 12)), 2))
        margin = float(rng.uniform(0, 8))
        box = PixelBox.around(pts, margin, w, h)
        assert box.col0 >= 0 and box.col1 <= w and box.row0 >= 0 and box.row1 <= h
        # A read at a point moved by up to the margin touches floor(x) and floor(x) + 1.
        q = pts + rng.uniform(-margin, margin, size=pts.shape)
        cols = np.clip(np.concatenate([np.floor(q[:, 0]), np.floor(q[:, 0]) + 1]), 0, w - 1)
        rows = np.clip(np.concatenate([np.floor(q[:, 1]), np.floor(q[:, 1]) + 1]), 0, h - 1)
        inside = (pts >= -margin).all(axis=1) & (pts <= [w - 1 + margin, h - 1 + margin]).all(
            axis=1
        )
        if inside.all():
            assert (box.col0 <= cols).all() and (cols < box.col1).all()
            assert (box.row0 <= rows).all() and (rows < box.row1).all()


def test_non_finite_points_are_ignored_and_none_gives_an_empty_box():
    box = PixelBox.around(np.array([[np.nan, 3.0], [10.0, 20.0]]), 2.0, 100, 100)
    assert box == PixelBox(8, 18, 13, 23)
    empty = PixelBox.around(np.full((3, 2), np.nan), 2.0, 100, 100)
    assert empty.empty and empty.area_px == 0


def test_grown_aligned_and_contains():
    b = PixelBox(5, 6, 11, 9)
    assert b.area_px == 18 and b.slices == (slice(6, 9), slice(5, 11))
    assert b.grown(10, 12, 12) == PixelBox(0, 0, 12, 12)
    a = b.aligned(4, 14)
    assert a == PixelBox(4, 6, 12, 9) and a.contains(b) and not b.contains(a)
    assert PixelBox(9, 0, 14, 2).aligned(4, 14) == PixelBox(8, 0, 14, 2)  # clipped at the edge
    assert b.contains(PixelBox(3, 3, 3, 3))  # an empty box is in every box
