"""The subpixel method's fast paths give the results of the straightforward code.

Each fast path (batched line fits, closed-form corners, cropped sampling, frames translated
instead of recomputed, the vectorised triangulation, sampling the 8-bit images) is checked
against a plain implementation of the same step, and the batched refinement against the
refinement as first written, one image and one line at a time. (The tracker's pose is the
model fit of ``vision.model_fit`` now, not the corners' Eqs. 9–11 and 18–31 that the
chain as first written computed: tests/vision/test_model_fit.py tests the fit.)
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capturekit.core.camera.stereo import triangulate
from capturekit.core.spatial.frames import cross3, transform, transform_from_pose
from capturekit.core.target.support import frames_from_corner_points, support_corner_points
from capturekit.vision import steps
from capturekit.vision.refine import (
    SEGMENTS,
    _crop_float32,
    _masked_median,
    check_edge_points,
    fit_line_robust,
    fit_lines_robust,
    refine_line_arrays,
    refine_lines,
)
from capturekit.vision.steps import LINE_NAMES, Line, NotRecognisedError
from tests.vision.conftest import noisy_pair

Q_BODY = np.array([[0, 1.0, -0.45], [0, 1.0, 0.45], [0, 0.5, 0]])


# --- Eqs. 18–31: a common shift of the six points only translates the frames ----------------


@settings(max_examples=100)
@given(
    st.tuples(*[st.floats(-180, 180)] * 3).filter(lambda a: abs(a[1]) < 89),
    st.tuples(*[st.floats(-10, 10)] * 3),
    st.tuples(*[st.floats(-1, 1)] * 3),
)
def test_shifted_points_give_translated_frames(psi, p, shift):
    """The identity the thickness correction relies on: frames(P + v) = frames(P) + v.

    Q1–Q3, M and the origins are midpoints of the points (they move by v), the axes are
    built from their differences (unchanged), so both rotations stay and both origins move.
    """
    T = transform_from_pose(p, psi)
    P = support_corner_points(Q_BODY, 0.04) @ T[:3, :3].T + T[:3, 3]
    v = np.asarray(shift)
    recomputed = frames_from_corner_points(P + v)
    translated = frames_from_corner_points(P).translated(v)
    for a, b in (
        (recomputed.T_points_from_r2, translated.T_points_from_r2),
        (recomputed.T_points_from_cap, translated.T_points_from_cap),
        (recomputed.centre_triangle_xyz, translated.centre_triangle_xyz),
    ):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_translated_leaves_the_original_alone():
    frames = frames_from_corner_points(support_corner_points(Q_BODY, 0.04))
    before = frames.T_points_from_r2.copy(), frames.T_points_from_cap.copy()
    moved = frames.translated([0.1, 0.2, 0.3])
    np.testing.assert_array_equal(frames.T_points_from_r2, before[0])
    np.testing.assert_array_equal(frames.T_points_from_cap, before[1])
    np.testing.assert_array_equal(moved.T_points_from_r2[:3, :3], frames.T_points_from_r2[:3, :3])


def _reference_frames(P):
    """Eqs. 18–31 as first written: np.cross and np.column_stack."""
    Q1, Q2, Q3 = 0.5 * (P[0] + P[1]), 0.5 * (P[2] + P[3]), 0.5 * (P[4] + P[5])
    M = 0.5 * (Q1 + Q2)
    n = np.cross(Q1 - Q3, Q2 - Q3)
    n = n / np.linalg.norm(n)
    o = (M - Q3) / np.linalg.norm(M - Q3)
    n_cap = (Q2 - Q3) / np.linalg.norm(Q2 - Q3)
    return (
        transform(np.column_stack([n, o, np.cross(n, o)]), 0.5 * (Q3 + M)),
        transform(np.column_stack([n_cap, n, np.cross(n_cap, n)]), 0.5 * (Q3 + Q2)),
    )


def test_frames_are_the_reference_computation():
    rng = np.random.default_rng(0)
    for _ in range(50):
        T = transform_from_pose(rng.uniform(-5, 5, 3), rng.uniform(-80, 80, 3))
        P = support_corner_points(Q_BODY, 0.04) @ T[:3, :3].T + T[:3, 3]
        P = P + rng.normal(0, 1e-3, P.shape)
        frames = frames_from_corner_points(P)
        T_r2, T_cap = _reference_frames(P)
        np.testing.assert_allclose(frames.T_points_from_r2, T_r2, rtol=0, atol=1e-15)
        np.testing.assert_allclose(frames.T_points_from_cap, T_cap, rtol=0, atol=1e-15)


def test_cross3_is_np_cross():
    rng = np.random.default_rng(1)
    for _ in range(200):
        a, b = rng.normal(size=3) * 10.0 ** rng.integers(-6, 6), rng.normal(size=3)
        np.testing.assert_array_equal(cross3(a, b), np.cross(a, b))


def _reference_triangulate(CL, CR, uvL, uvR):
    """Eq. 11 row by row, as first written."""
    rows, rhs = [], []
    for C, uv in ((CL, uvL), (CR, uvR)):
        for axis in (0, 1):
            row = C[axis][None, :] - uv[:, axis : axis + 1] * C[2][None, :]
            rows.append(row[:, :3])
            rhs.append(-row[:, 3])
    K, U = np.stack(rows, axis=1), np.stack(rhs, axis=1)
    KtK = np.einsum("nij,nik->njk", K, K)
    KtU = np.einsum("nij,ni->nj", K, U)
    return np.linalg.solve(KtK, KtU[..., None])[..., 0]


def test_triangulation_is_the_reference_computation():
    rng = np.random.default_rng(2)
    CL, CR = rng.normal(size=(3, 4)), rng.normal(size=(3, 4))
    uvL, uvR = rng.uniform(0, 512, (6, 2)), rng.uniform(0, 512, (6, 2))
    np.testing.assert_allclose(
        triangulate(CL, CR, uvL, uvR), _reference_triangulate(CL, CR, uvL, uvR), atol=1e-12
    )


# --- Corners and line fits in array form ------------------------------------------------------


def _support_like_lines(rng):
    """Six lines as the support's: three edges about 60° apart, each with an outer and an
    inner line 4–20 px apart, normals of either sign."""
    thetas = rng.uniform(0, np.pi) + np.radians([0, 120, 240]) + rng.uniform(-0.2, 0.2, 3)
    lines = {}
    for edge, theta in zip(("right", "upper", "lower"), thetas, strict=True):
        c = rng.uniform(50, 300)
        for part, offset in (("outer", c), ("inner", c - rng.uniform(4, 20))):
            sign = rng.choice([-1.0, 1.0])
            line = Line.from_hough(offset, theta)
            lines[f"{edge}_{part}"] = Line(sign * line.n, sign * line.c)
    return lines


def test_corners_in_array_form_match_corner_points():
    rng = np.random.default_rng(3)
    for _ in range(200):
        lines = _support_like_lines(rng)
        n, c = steps.line_arrays(lines)
        np.testing.assert_allclose(
            steps.corner_points_from_arrays(n, c), steps.corner_points(lines), rtol=0, atol=1e-9
        )
        batched, parallel = steps.intersect_arrays(np.stack([n, n[::-1]]), np.stack([c, c[::-1]]))
        assert batched.shape == (2, 6, 2) and not parallel.any()
        np.testing.assert_array_equal(batched[0], steps.corner_points_from_arrays(n, c))


def test_parallel_lines_are_rejected_in_array_form():
    lines = {name: Line.from_hough(10.0 + i, 0.3 * (i // 2)) for i, name in enumerate(LINE_NAMES)}
    lines["upper_outer"] = Line.from_hough(40.0, 0.0)  # parallel to right_outer
    n, c = steps.line_arrays(lines)
    with pytest.raises(NotRecognisedError, match="parallel"):
        steps.corner_points(lines)
    with pytest.raises(NotRecognisedError, match="parallel"):
        steps.corner_points_from_arrays(n, c)
    corners, parallel = steps.intersect_arrays(n, c)
    assert parallel.tolist() == [True, False, False, False, False, False]
    assert np.isnan(corners[0]).all() and np.isfinite(corners[1:]).all()


def test_masked_median_is_np_median():
    rng = np.random.default_rng(4)
    values = rng.normal(size=(20, 48))
    mask = rng.random((20, 48)) < rng.uniform(0.2, 1.0, (20, 1))
    mask[:, :2] = True
    count = mask.sum(axis=1)
    expected = [np.median(values[i][mask[i]]) for i in range(20)]
    np.testing.assert_array_equal(_masked_median(values, mask, count), expected)


def _same_line(n, c, line, atol):
    sign = np.sign(float(n @ line.n))  # the sign of a normal is free
    np.testing.assert_allclose(sign * n, line.n, rtol=0, atol=atol)
    assert sign * c == pytest.approx(line.c, abs=atol)


def test_batched_fit_matches_line_by_line():
    rng = np.random.default_rng(5)
    L, S = 30, 48
    t = rng.uniform(-100, 100, (L, S))
    theta = rng.uniform(0, np.pi, (L, 1))
    d = np.stack([np.cos(theta), np.sin(theta)], axis=-1)[:, 0]
    base = rng.uniform(0, 500, (L, 2))
    outliers = rng.random((L, S)) < 0.08
    noise = np.where(outliers, rng.normal(0, 4, (L, S)), rng.normal(0, 0.1, (L, S)))
    normal = np.stack([-d[:, 1], d[:, 0]], axis=-1)
    pts = base[:, None] + t[..., None] * d[:, None] + noise[..., None] * normal[:, None]
    valid = rng.random((L, S)) < 0.9
    pts[~valid] = 1e6  # never read
    n, c, count = fit_lines_robust(pts, valid)
    np.testing.assert_array_equal(count, valid.sum(axis=1))
    for i in range(L):
        _same_line(n[i], c[i], fit_line_robust(pts[i][valid[i]]), atol=1e-9)


def test_too_few_edge_points_are_reported_in_line_order():
    count = np.array([48, 48, 5, 48, 0, 48])
    with pytest.raises(NotRecognisedError, match="too few edge points on upper_outer"):
        check_edge_points(count)
    check_edge_points(np.full(6, 6))


def test_sampling_a_crop_reads_what_the_whole_image_gives():
    """remap on the crop around the corners, maps shifted to it, is remap on the image, for
    every position within 4 px (the largest sampling offset) of the corners' bounding box."""
    rng = np.random.default_rng(6)
    image = rng.integers(0, 256, (240, 320), dtype=np.uint8)
    for _ in range(50):
        corners = rng.uniform([5, 5], [315, 235], (6, 2))
        lo, hi = corners.min(axis=0) - 4.0, corners.max(axis=0) + 4.0
        pos = rng.uniform(lo, hi, (2000, 2)).astype(np.float32)
        pos[:8] = [[lo[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]], [hi[0], lo[1]]] * 2
        crop, x0, y0 = _crop_float32(image, corners)
        got = cv2.remap(
            crop,
            pos[:, :1] - np.float32(x0),
            pos[:, 1:] - np.float32(y0),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        whole = cv2.remap(
            image.astype(np.float32),
            pos[:, :1],
            pos[:, 1:],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        np.testing.assert_array_equal(got, whole)


# --- The tracking chain against the method as first written -----------------------------------


def _bar_side(name, lines):
    edge = name.split("_")[0]
    partner = lines[f"{edge}_{'inner' if name.endswith('outer') else 'outer'}"]
    mid = partner.n * partner.c
    return float(np.sign(lines[name].signed_distance(mid[None])[0]))


def _reference_refine(image, lines, corners_uv, samples=48, trim=0.12):
    """refine_lines as first written: the whole image as float32, one line fit at a time."""
    img = image.astype(np.float32)
    h, w = img.shape
    offsets = np.arange(-4.0, 4.0001, 0.5)
    s = np.linspace(trim, 1.0 - trim, samples)
    ends = np.array([SEGMENTS[name] for name in LINE_NAMES])
    a, b = corners_uv[ends[:, 0]], corners_uv[ends[:, 1]]
    normals = np.array([lines[name].n * _bar_side(name, lines) for name in LINE_NAMES])
    stations = a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]
    grid = stations[:, :, None, :] + offsets[None, None, :, None] * normals[:, None, None, :]
    flat = grid.reshape(-1, offsets.size, 2).astype(np.float32)
    prof = cv2.remap(
        img, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    grad = np.diff(prof, axis=1)
    k = np.argmax(grad, axis=1)
    inside = (
        (stations[..., 0] >= 0)
        & (stations[..., 0] < w)
        & (stations[..., 1] >= 0)
        & (stations[..., 1] < h)
    ).reshape(-1)
    ok = (k > 0) & (k < grad.shape[1] - 1) & inside
    kk = np.clip(k, 1, grad.shape[1] - 2)
    idx = np.arange(grad.shape[0])
    g0, g1, g2 = grad[idx, kk - 1], grad[idx, kk], grad[idx, kk + 1]
    denom = g0 - 2.0 * g1 + g2
    safe = np.where(np.abs(denom) > 1e-6, denom, 1.0)
    frac = np.clip(np.where(np.abs(denom) > 1e-6, 0.5 * (g0 - g2) / safe, 0.0), -0.5, 0.5)
    step = offsets[1] - offsets[0]
    offset = offsets[kk] + 0.5 * step + frac * step
    pts = stations.reshape(-1, 2) + offset[:, None] * np.repeat(normals, samples, axis=0)
    pts, ok = pts.reshape(6, samples, 2), ok.reshape(6, samples)
    return {name: fit_line_robust(pts[i][ok[i]], name) for i, name in enumerate(LINE_NAMES)}


def _detected(ctx, image, side):
    med = steps.median_filter(image)
    edges = steps.canny(med)
    found = steps.cluster_lines(steps.hough_lines(edges, 0.5, 0.25))
    pr1, pr2 = (ctx.pr1_left, ctx.pr2_left) if side == "left" else (ctx.pr1_right, ctx.pr2_right)
    return steps.recognise_support(found, edges, pr1, pr2)


def test_sampling_the_8_bit_image_is_sampling_its_float_copy(scene):
    """``grey_levels``: the tracker reads the 8-bit images as they are, each bilinear sample
    rounded to a grey level, instead of a float32 copy of the support's bounding box: the
    lines agree to hundredths of a pixel (the rounding, 0.29 grey levels RMS, beside the
    images' noise of 20)."""
    from capturekit.vision.refine import sample_lines

    pair = noisy_pair(scene, 32)
    ctx = scene["ctx"]
    detected = [
        _detected(ctx, img, side) for img, side in zip(pair, ("left", "right"), strict=True)
    ]
    corners = np.stack([steps.corner_points(lines) for lines in detected])
    arrays = [steps.line_arrays(lines) for lines in detected]
    n, c = np.stack([a[0] for a in arrays]), np.stack([a[1] for a in arrays])
    as_float = sample_lines(pair, n, c, corners, 64, 0.12, 4, smooth=True, centroid=True)
    as_grey = sample_lines(
        pair, n, c, corners, 64, 0.12, 4, smooth=True, centroid=True, grey_levels=True
    )
    np.testing.assert_allclose(as_grey.normals, as_float.normals, atol=2e-4)
    np.testing.assert_allclose(as_grey.offsets, as_float.offsets, atol=0.02)
    assert np.abs(as_grey.centre - as_float.centre).max() < 0.02


def test_refine_in_batches_and_on_crops_matches_the_reference(scene):
    """Both images in one batch, sampled on crops, give each image's lines on its own."""
    pair = noisy_pair(scene, 30)
    ctx = scene["ctx"]
    detected = [
        _detected(ctx, img, side) for img, side in zip(pair, ("left", "right"), strict=True)
    ]
    corners = [steps.corner_points(lines) for lines in detected]
    arrays = [steps.line_arrays(lines) for lines in detected]
    n, c, count = refine_line_arrays(
        pair,
        np.stack([a[0] for a in arrays]),
        np.stack([a[1] for a in arrays]),
        np.stack(corners),
    )
    assert (count >= 6).all()
    for k, (img, lines, uv) in enumerate(zip(pair, detected, corners, strict=True)):
        expected = _reference_refine(img, lines, uv)
        one = refine_lines(img, lines, uv)
        for i, name in enumerate(LINE_NAMES):
            _same_line(n[k, i], c[k, i], expected[name], atol=1e-9)
            _same_line(one[name].n, one[name].c, expected[name], atol=1e-9)


def test_refine_on_a_blank_image_raises_as_before(scene):
    img = np.full_like(noisy_pair(scene, 31)[0], 20)
    lines = _detected(scene["ctx"], noisy_pair(scene, 31)[0], "left")
    uv = steps.corner_points(lines)
    with pytest.raises(NotRecognisedError, match="too few edge points on right_outer"):
        _reference_refine(img, lines, uv)
    with pytest.raises(NotRecognisedError, match="too few edge points on right_outer"):
        refine_lines(img, lines, uv)
