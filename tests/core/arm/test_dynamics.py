"""The arm's joint-space dynamics from the encoders and the gyro equal DART's on the full
true state: mass-matrix blocks and Coriolis term, for any base attitude and velocity."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from capturekit.core.arm.dynamics import joint_space_dynamics
from capturekit.core.arm.momentum import ChaserInertia, MomentumModel
from capturekit.core.spatial.frames import transform


@pytest.fixture(scope="module")
def model(paper):
    return MomentumModel(paper.chaser)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_mass_matrix_blocks_are_the_momentum_models(model, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, 6)
    inertia, _ = joint_space_dynamics(model, q, rng.normal(size=6), rng.normal(size=3))
    ref = model.inertia(q)
    for name in ("H_b", "H_bm", "H_m"):
        np.testing.assert_allclose(getattr(inertia, name), getattr(ref, name), atol=1e-10)


def test_coriolis_vanishes_at_rest_and_is_quadratic_in_the_rates(model):
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi, np.pi, 6)
    _, c0 = joint_space_dynamics(model, q, np.zeros(6), np.zeros(3))
    np.testing.assert_array_equal(c0, np.zeros(6))
    qd, w = rng.normal(size=6), rng.normal(size=3) * 0.1
    _, c1 = joint_space_dynamics(model, q, qd, w)
    _, c3 = joint_space_dynamics(model, q, 3.0 * qd, 3.0 * w)
    np.testing.assert_allclose(c3, 9.0 * c1, rtol=1e-12, atol=1e-12)


def test_equal_to_darts_on_the_full_true_state(paper):
    """DART's mass matrix and Coriolis forces, which need the base's attitude and its whole
    twist, against ours from the joints and the base's body rate alone."""
    pytest.importorskip("dartpy")
    from capturekit.sim.models import build_models, free_joint_positions

    models = build_models(paper)
    model = MomentumModel(paper.chaser)
    rng = np.random.default_rng(7)
    for _ in range(20):
        R = Rotation.random(random_state=rng).as_matrix()
        q = rng.uniform(-np.pi, np.pi, 6)
        models.chaser.setPositions(
            np.concatenate([free_joint_positions(transform(R, rng.normal(size=3))), q])
        )
        dq = np.concatenate([rng.normal(size=3) * 0.2, rng.normal(size=3), rng.normal(size=6)])
        models.chaser.setVelocities(dq)
        inertia, c_m = joint_space_dynamics(model, q, dq[6:], R.T @ dq[:3])
        ref = ChaserInertia.from_world(models.chaser.getMassMatrix(), R)
        np.testing.assert_allclose(c_m, models.chaser.getCoriolisForces()[6:], atol=1e-12)
        for name in ("H_b", "H_bm", "H_m"):
            np.testing.assert_allclose(getattr(inertia, name), getattr(ref, name), atol=1e-10)
