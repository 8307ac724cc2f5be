"""``subpixel`` as a ``RegionTracker``: while it tracks it reads no pixel outside
``tracking_region``, so the closed loop may render only those (docs/rendering.md,
"Regions"); ``track`` then ``measure`` on a lost frame is ``measure`` alone."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.camera.pixel_box import PixelBox
from capturekit.core.mission.scene import initial_state

pytest.importorskip("moderngl")

from capturekit.render.renderer import Renderer
from capturekit.vision.interface import RegionTracker
from capturekit.vision.refine import READ_MARGIN_PX
from capturekit.vision.subpixel import SubpixelAlgorithm

FRAMES = 12
BLANK = 6  # a frame with nothing in it: the support lost, and found again after


@pytest.fixture(scope="module")
def sequence(scene):
    """The paper's initial view with the target drifting 10 mm and 0.3° a frame, as the
    closed loop renders it (analytic edges, the counter generator's noise)."""
    sc = scene["scenario"]
    r = Renderer(sc)
    try:
        pairs = []
        for k in range(FRAMES):
            state = initial_state(sc)
            T = state.bodies["target"].copy()
            turn = Rotation.from_euler("xyz", [0.2 * k, -0.15 * k, 0.2 * k], degrees=True)
            T[:3, :3] = turn.as_matrix() @ T[:3, :3]
            T[:3, 3] += k * np.array([0.004, -0.003, 0.009])
            state = replace(state, bodies={**state.bodies, "target": T})
            pair = [
                r.render_state_noisy(state, cam, sc.noise, (sc.seed, k, i))
                for i, cam in enumerate(("base_left", "base_right"))
            ]
            if k == BLANK:
                pair = [np.zeros_like(p) for p in pair]
            pairs.append(pair)
        return pairs
    finally:
        r.release()


def _outside_spoiled(img, box, rng):
    """The image with every pixel outside ``box`` replaced by noise."""
    out = rng.integers(0, 256, img.shape, dtype=np.uint8)
    out[box.slices] = img[box.slices]
    return out


def _fly(ctx, pairs, shrink_px=0):
    """Each frame measured the closed loop's way: tracked on images spoiled outside the
    tracking region (shrunk by ``shrink_px``), else measured on the whole pair."""
    rng = np.random.default_rng(11)
    alg = SubpixelAlgorithm(ctx)
    assert isinstance(alg, RegionTracker)
    out, regions = [], []
    for left, right in pairs:
        boxes = alg.tracking_region()
        m = None
        if boxes is not None:
            boxes = tuple(
                PixelBox(
                    b.col0 + shrink_px, b.row0 + shrink_px, b.col1 - shrink_px, b.row1 - shrink_px
                )
                for b in boxes
            )
            regions.append(boxes)
            m = alg.track(
                *(_outside_spoiled(im, b, rng) for im, b in zip((left, right), boxes, strict=True))
            )
        out.append(m if m is not None else alg.measure(left, right))
    return out, regions


def test_tracking_reads_only_its_region(scene, sequence):
    ctx = scene["ctx_auto"]
    alone = SubpixelAlgorithm(ctx)
    want = [alone.measure(left, right) for left, right in sequence]
    got, regions = _fly(ctx, sequence)
    assert [m.status for m in got] == [m.status for m in want]
    assert sum(m.ok for m in want) >= FRAMES - 2 and not want[BLANK].ok
    for g, w in zip(got, want, strict=True):
        if w.ok:
            np.testing.assert_array_equal(g.T_r1_from_r2, w.T_r1_from_r2)
            np.testing.assert_array_equal(g.covariance, w.covariance)
    # Tracked on every frame after a verified one (the blank frame's too, where it is lost).
    assert len(regions) >= FRAMES - 3
    share = np.mean([sum(b.area_px for b in r) / (2 * 512 * 512) for r in regions])
    assert 0.01 < share < 0.3


def test_a_region_too_small_changes_the_results(scene, sequence):
    """The test above can fail: the lines' samples reach the region's margin."""
    ctx = scene["ctx_auto"]
    want, _ = _fly(ctx, sequence)
    got, _ = _fly(ctx, sequence, shrink_px=READ_MARGIN_PX + 2)
    assert any(
        g.ok != w.ok or (w.ok and not np.array_equal(g.T_r1_from_r2, w.T_r1_from_r2))
        for g, w in zip(got, want, strict=True)
    )


def test_no_region_before_the_first_verified_pose(scene):
    alg = SubpixelAlgorithm(scene["ctx_auto"])
    assert alg.tracking_region() is None
    blank = np.zeros((512, 512), np.uint8)
    assert alg.track(blank, blank) is None
