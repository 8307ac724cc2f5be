"""The far-range backup's hand-over (vision.features.contour_handover): the policy on scripted
results, the body-to-Σ_R2 conversion of pose and covariance, the scenario's key, and the
far-start scenario."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.feature_measurement import FeatureMeasurement
from capturekit.core.camera.measurement import MeasurementStatus, SupportMeasurement
from capturekit.core.spatial.frames import transform
from capturekit.core.spatial.geometry import target_support_frames
from capturekit.errors import ScenarioError
from capturekit.io.scenario_file import load_scenario
from capturekit.vision.features.contour_handover import (
    HandOver,
    HandOverConfig,
    HandOverPolicy,
    Source,
    backup_feature,
    body_to_r2,
    with_backup,
)
from tests.conftest import REPO

OK, LOST = MeasurementStatus.OK, MeasurementStatus.NOT_RECOGNISED


@pytest.fixture(scope="module")
def far():
    return load_scenario(REPO / "pipelines" / "far-start.toml")


def test_far_start_scenario_loads_and_validates(far):
    paper = load_scenario(REPO / "pipelines" / "paper2010.toml")
    assert far.vision.backup_algorithm == "body_contour"
    assert backup_feature(far) == "body_contour"
    assert paper.vision.backup_algorithm == "" and backup_feature(paper) is None
    # The paper's mission from farther out: Σ_R1 12 m from the bus, a longer loop.
    r1 = np.asarray(far.chaser.initial.position) + np.asarray(far.chaser.base.r1_offset)
    assert 11.0 < np.linalg.norm(r1) < 13.0
    assert far.closed_loop.duration_s > paper.closed_loop.duration_s
    assert far.target.support == paper.target.support
    assert far.approach == paper.approach


def test_backup_key_errors_name_the_key(far):
    bad = replace(far, vision=replace(far.vision, backup_algorithm="ring"))
    with pytest.raises(ScenarioError, match=r"vision\.backup_algorithm: 'ring' measures"):
        backup_feature(bad)
    bad = replace(far, vision=replace(far.vision, backup_algorithm="nope"))
    with pytest.raises(ScenarioError, match=r"vision\.backup_algorithm: expected a feature"):
        backup_feature(bad)
    no_contour = replace(
        far, target=replace(far.target, features=far.target.features[:1])
    )  # the support alone
    with pytest.raises(ScenarioError, match="body_contour"):
        backup_feature(no_contour)


def test_body_to_r2_pose_and_covariance(far):
    """The converted covariance is the first-order propagation of the body's: checked on
    sampled body errors pushed through the exact conversion."""
    T_b2 = target_support_frames(far.target).T_points_from_r2
    R = Rotation.from_euler("zyx", (20.0, -10.0, 5.0), degrees=True).as_matrix()
    T_body = transform(R, [8.0, 0.3, -0.2])
    A = np.random.default_rng(1).normal(size=(6, 6))
    cov = 1e-4 * (A @ A.T + np.eye(6))
    m = FeatureMeasurement(OK, "body_contour", T_body, np.full((4, 4), np.nan), cov)
    T2, cov2 = body_to_r2(m, T_b2)
    assert np.allclose(T2, T_body @ T_b2)
    rng = np.random.default_rng(2)
    errs = []
    for x in rng.multivariate_normal(np.zeros(6), cov, 4000):
        Tb = transform(R @ Rotation.from_rotvec(x[3:]).as_matrix(), T_body[:3, 3] + x[:3])
        Tq = Tb @ T_b2
        e = np.concatenate([
            Tq[:3, 3] - T2[:3, 3],
            Rotation.from_matrix(T2[:3, :3].T @ Tq[:3, :3]).as_rotvec(),
        ])  # fmt: skip
        errs.append(e)
    sample = np.cov(np.array(errs).T)
    assert np.allclose(sample, cov2, atol=0.08 * np.max(np.abs(cov2)))


def _support(T):
    return SupportMeasurement(OK, T, covariance=np.diag([1e-6] * 3 + [1e-5] * 3))


def test_policy_hands_over_when_support_agrees_and_falls_back_when_lost():
    p = HandOverPolicy(HandOverConfig(lost_frames=3, fallback_range_m=3.0))
    assert p.source is Source.BODY
    assert p.try_support(body_ok=False, support_predicted_visible=False)
    assert not p.try_support(body_ok=True, support_predicted_visible=False)
    assert p.try_support(body_ok=True, support_predicted_visible=True)
    T = transform(np.eye(3), [6.0, 0.0, 0.0])
    body_cov = np.diag([0.01**2] * 3 + [np.radians(0.5) ** 2] * 3)
    near = transform(Rotation.from_rotvec([0, 0, np.radians(0.3)]).as_matrix(), [6.01, 0, 0])
    far_off = transform(np.eye(3), [6.5, 0.0, 0.0])  # 50 σ off: a wrong support pose
    assert p.agrees(_support(near), T, body_cov)
    assert not p.agrees(_support(far_off), T, body_cov)
    # A support pose that disagrees does not hand over; one that agrees does.
    assert not p.support_result(0, True, 6.5, agrees=False) and p.source is Source.BODY
    assert p.support_result(1, True, 6.0, agrees=True) and p.source is Source.SUPPORT
    assert p.handed_over_frames == [1]
    # Lost for fewer than lost_frames: stays; then back to the body (last seen at 6 m).
    assert not p.support_result(2, False, np.nan, True) and p.source is Source.SUPPORT
    assert not p.support_result(3, False, np.nan, True) and p.source is Source.SUPPORT
    p.support_result(4, False, np.nan, True)
    assert p.source is Source.BODY
    # Close in (the bus no longer fits the images) a lost support keeps the support.
    q = HandOverPolicy(HandOverConfig(lost_frames=2, fallback_range_m=3.0))
    q.support_result(0, True, 2.0, True)
    for k in range(1, 6):
        q.support_result(k, False, np.nan, True)
    assert q.source is Source.SUPPORT


class _Scripted:
    """An algorithm that returns the given results in turn, counting its calls."""

    def __init__(self, results):
        self.results, self.calls = list(results), 0

    def measure(self, left, right, info=None):
        self.calls += 1
        return self.results.pop(0)


def test_hand_over_runs_the_support_only_when_it_can_be_seen(far):
    """Far: the body's poses, converted to Σ_R2, the support not even run; near: the support
    tried, agreeing, handed over; then the support alone."""
    cal = true_calibration(far)
    frames = target_support_frames(far.target)
    T_b2, T_bc = frames.T_points_from_r2, frames.T_points_from_cap
    cov = np.diag([0.01**2] * 3 + [np.radians(0.5) ** 2] * 3)

    def body(range_m):
        T = transform(np.eye(3), [range_m, -0.75, 0.0])  # Σ_R2 straight ahead
        return FeatureMeasurement(OK, "body_contour", T, np.full((4, 4), np.nan), cov)

    near_T2 = body(5.0).T_r1_from_feature @ T_b2
    backup = _Scripted([body(12.0), body(11.9), body(5.0)])
    support = _Scripted([_support(near_T2), _support(near_T2), SupportMeasurement(LOST)])
    handover = with_backup(far, cal, support)
    assert isinstance(handover, HandOver)
    handover.backup = backup
    img = np.zeros((512, 512), np.uint8)
    m0 = handover.measure(img, img)
    assert m0.ok and np.allclose(m0.T_r1_from_r2, body(12.0).T_r1_from_feature @ T_b2)
    assert np.allclose(m0.T_r1_from_cap, body(12.0).T_r1_from_feature @ T_bc)
    assert m0.covariance.shape == (6, 6) and handover.last_source == "body"
    assert support.calls == 0  # at 12 m the support's bars are under 5 px: not tried
    handover.measure(img, img)
    assert support.calls == 0
    m2 = handover.measure(img, img)  # at 5 m the support is predicted in view: tried
    assert support.calls == 1 and m2.ok and handover.last_source == "support"
    assert np.allclose(m2.T_r1_from_r2, near_T2)
    m3 = handover.measure(img, img)
    assert backup.calls == 3 and support.calls == 2 and m3.ok  # the support alone
    m4 = handover.measure(img, img)
    assert not m4.ok and handover.last_source == "" and backup.calls == 3


def test_without_backup_the_support_algorithm_is_unchanged():
    paper = load_scenario(REPO / "pipelines" / "paper2010.toml")
    alg = object()
    assert with_backup(paper, true_calibration(paper), alg) is alg


def test_without_the_bus_a_far_support_pose_does_not_hand_over(far):
    """A support pose with no bus pose to check it against hands over only where it puts
    the support well in view itself (bars of 5 px): not at 12 m, at 5 m."""
    cal = true_calibration(far)
    T_b2 = target_support_frames(far.target).T_points_from_r2
    T12 = transform(np.eye(3), [12.0, -0.75, 0.0]) @ T_b2
    T5 = transform(np.eye(3), [5.0, -0.75, 0.0]) @ T_b2
    lost = FeatureMeasurement(LOST, "body_contour")
    handover = with_backup(far, cal, _Scripted([_support(T12), _support(T5)]))
    handover.backup = _Scripted([lost, lost])
    img = np.zeros((512, 512), np.uint8)
    m = handover.measure(img, img)
    assert not m.ok and handover.policy.source is Source.BODY
    m = handover.measure(img, img)
    assert m.ok and handover.policy.source is Source.SUPPORT
