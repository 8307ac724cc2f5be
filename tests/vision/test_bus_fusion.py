"""``vision.bus_fusion``: a far support pose refused as imprecise is fused with the bus's
contour, where the two agree; the fusion's statistics; tracking on regions asks for the
whole images where the bus is needed."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.feature_measurement import FeatureMeasurement
from capturekit.core.camera.measurement import MeasurementStatus
from capturekit.core.camera.noise import add_noise, frame_rng
from capturekit.core.mission.scene import initial_state
from capturekit.core.spatial.frames import invert_transform, transform
from capturekit.io.scenario_file import load_scenario

pytest.importorskip("moderngl")

from capturekit.render.renderer import Renderer
from capturekit.vision import bus_fusion
from capturekit.vision.bus_fusion import CONSISTENT_CHI2, BusFusion
from capturekit.vision.context import frame_info, vision_context
from capturekit.vision.subpixel import SubpixelAlgorithm
from capturekit.vision.sweep import (
    SweepConfig,
    pose_error_vector,
    sample_viewpoints,
    viewpoint_scenario,
    viewpoint_scene,
)

FAR_VIEW = 87  # of the seed-2010 sweep: 7.6 m, the support alone 0.61° (1σ) about one axis


@pytest.fixture(scope="module")
def far():
    """The far viewpoint's scenario, scene, context and a few noisy pairs of it, the target
    drifting 2 mm and 0.05° a frame (a tracked sequence)."""
    sc = load_scenario()
    first = initial_state(sc)
    vp = sample_viewpoints(sc, first, SweepConfig(count=FAR_VIEW + 1, seed=2010))[FAR_VIEW]
    sc_vp = viewpoint_scenario(sc, vp)
    state = viewpoint_scene(first, vp)
    ctx = vision_context(sc_vp, true_calibration(sc), state)
    r = Renderer(sc)
    try:
        r.set_sun_direction(vp.sun_direction_o2)
        frames = []
        for k in range(6):
            T = state.bodies["target"].copy()
            T[:3, :3] = Rotation.from_euler("z", 0.05 * k, degrees=True).as_matrix() @ T[:3, :3]
            T[:3, 3] += k * np.array([0.002, 0.0, 0.0])
            moved = replace(state, bodies={**state.bodies, "target": T})
            frames.append(
                [
                    add_noise(r.render_state(moved, cam), sc_vp.noise, frame_rng(4, k, i))
                    for i, cam in enumerate(("base_left", "base_right"))
                ]
            )
    finally:
        r.release()
    return sc_vp, state, vp, ctx, frames


def test_a_far_support_pose_is_made_precise_by_the_bus(far, monkeypatch):
    sc_vp, state, vp, ctx, frames = far
    info = frame_info(sc_vp, state)
    m = SubpixelAlgorithm(ctx).measure(*frames[0], info)
    assert m.ok and m.detail == "with the bus"
    e = pose_error_vector(m.T_r1_from_r2, vp.T_r1_from_r2)
    assert np.linalg.norm(e[:3]) < 0.01 and np.degrees(np.abs(e[3:])).max() < 1.0
    sd = np.sqrt(np.diag(m.covariance))
    assert np.degrees(sd[3:]).max() <= ctx.verify.max_attitude_std_deg
    # Where the bus is not known, the same frame is refused as imprecise.
    unknown = SubpixelAlgorithm(replace(ctx, bus_size_m=np.zeros(3))).measure(*frames[0], info)
    assert not unknown.ok and unknown.detail.startswith("too uncertain")
    # Without the bus the same frame is refused as imprecise.
    monkeypatch.setattr(BusFusion, "fuse", lambda self, *a, **k: None)
    alone = SubpixelAlgorithm(ctx).measure(*frames[0], info)
    assert not alone.ok and alone.detail.startswith("too uncertain")


def test_tracking_on_regions_asks_for_whole_images_where_the_bus_is_needed(far):
    """``track`` gives None (whole images wanted) on a frame the bus makes precise, and
    ``measure`` on the whole pair then gives what ``measure`` alone gives."""
    sc_vp, state, _, ctx, frames = far
    info = frame_info(sc_vp, state)
    alone = SubpixelAlgorithm(ctx)
    want = [alone.measure(left, right, info) for left, right in frames]
    assert sum(m.ok and m.detail == "with the bus" for m in want) >= 3
    alg, wanted_whole = SubpixelAlgorithm(ctx), 0
    for (left, right), w in zip(frames, want, strict=True):
        m = None
        if alg.tracking_region() is not None:
            m = alg.track(left, right, info)
            wanted_whole += m is None
        m = m if m is not None else alg.measure(left, right, info)
        assert m.status == w.status and m.detail == w.detail
        if w.ok:
            np.testing.assert_array_equal(m.T_r1_from_r2, w.T_r1_from_r2)
            np.testing.assert_array_equal(m.covariance, w.covariance)
    assert wanted_whole >= 2


class _Bus:
    """``refine_from`` of a bus measured at a given pose and covariance."""

    def __init__(self, T_r1_from_body, cov):
        self.T, self.cov = T_r1_from_body, cov

    def refine_from(self, left, right, T_start, sun=None):
        return FeatureMeasurement(
            MeasurementStatus.OK, "bus", self.T, np.full((4, 4), np.nan), self.cov
        )


def _random_spd(rng, scale):
    A = rng.normal(size=(6, 6))
    return scale * (A @ A.T / 6.0 + 0.1 * np.eye(6))


def test_the_fusion_is_the_information_weighted_mean_and_refuses_disagreement(far):
    """Seeded cases: small differences (where first order is exact to rounding) fuse to
    the information-weighted mean with the summed information; a difference far beyond
    the two covariances is no fusion."""
    _, _, _, ctx, _ = far
    fusion = BusFusion(ctx)
    T_body_from_r2 = fusion.T_bus_from_r2
    rng = np.random.default_rng(5)
    for _ in range(20):
        T_s = transform(Rotation.random(random_state=rng).as_matrix(), rng.normal(size=3))
        C_s = _random_spd(rng, 1e-6)
        C_b2 = _random_spd(rng, 1e-6)  # the bus's, as Σ_R2's
        d = rng.multivariate_normal(np.zeros(6), C_s + C_b2)
        R_b2 = T_s[:3, :3] @ Rotation.from_rotvec(d[3:]).as_matrix()
        T_b2 = transform(R_b2, T_s[:3, 3] + d[:3])
        # The bus measurement that body_to_r2 turns into (T_b2, C_b2).
        T_b = T_b2 @ invert_transform(T_body_from_r2)
        J = _body_to_r2_jacobian(T_b, T_body_from_r2)
        Jinv = np.linalg.inv(J)
        fusion._contour = _Bus(T_b, Jinv @ C_b2 @ Jinv.T)
        fused = fusion.fuse(None, None, T_s, C_s)
        assert fused is not None and fused.chi2 < CONSISTENT_CHI2
        info = np.linalg.inv(C_s) + np.linalg.inv(C_b2)
        np.testing.assert_allclose(np.linalg.inv(fused.covariance), info, rtol=1e-6)
        step = np.linalg.solve(info, np.linalg.inv(C_b2) @ d)
        e = pose_error_vector(fused.T_r1_from_r2, T_s)
        np.testing.assert_allclose(e, step, atol=1e-9)
        # Far beyond both covariances: not one pose.
        far_off = transform(R_b2, T_s[:3, 3] + d[:3] + 0.05)
        fusion._contour = _Bus(far_off @ invert_transform(T_body_from_r2), fusion._contour.cov)
        assert fusion.fuse(None, None, T_s, C_s) is None


def _body_to_r2_jacobian(T_b, T_body_from_r2):
    from capturekit.vision.features.contour_handover import body_to_r2

    m = FeatureMeasurement(MeasurementStatus.OK, "bus", T_b, np.full((4, 4), np.nan), np.eye(6))
    # body_to_r2's covariance of the identity is J Jᵀ; J itself, from unit columns:
    cols = []
    for k in range(6):
        E = np.zeros((6, 6))
        E[k, k] = 1.0
        m_k = replace(m, covariance=E)
        cols.append(body_to_r2(m_k, T_body_from_r2)[1])
    # J E_k Jᵀ = J_k J_kᵀ: J's column k up to sign, fixed by its largest entry's sign in J
    # computed directly below.
    r = T_body_from_r2[:3, 3]
    skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    J = np.zeros((6, 6))
    J[:3, :3] = np.eye(3)
    J[:3, 3:] = -T_b[:3, :3] @ skew
    J[3:, 3:] = T_body_from_r2[:3, :3].T
    for k in range(6):
        np.testing.assert_allclose(np.outer(J[:, k], J[:, k]), cols[k], atol=1e-12)
    return J


def test_no_fusion_without_a_known_bus(far):
    _, _, _, ctx, _ = far
    assert BusFusion.of(replace(ctx, bus_size_m=np.zeros(3))) is None
    assert BusFusion.of(ctx) is not None
    assert pytest.approx(22.46, abs=0.01) == bus_fusion.CONSISTENT_CHI2
