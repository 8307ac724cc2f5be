import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from capturekit.core.dynamics.orbit import cw_acceleration, cw_state_transition


@settings(max_examples=10, deadline=None)
@given(st.tuples(*[st.floats(-10, 10)] * 3), st.tuples(*[st.floats(-0.05, 0.05)] * 3))
def test_transition_matches_integrated_acceleration(p, v):
    n = 1.1e-3  # LEO: CW terms large enough to matter over one orbit
    x0 = np.array([*p, *v])
    sol = solve_ivp(
        lambda _t, s: np.r_[s[3:], cw_acceleration(s[:3], s[3:], n)],
        (0, 3000),
        x0,
        rtol=1e-11,
        atol=1e-12,
    )
    np.testing.assert_allclose(sol.y[:, -1], cw_state_transition(n, 3000) @ x0, atol=1e-6)


def test_v_bar_is_an_equilibrium():
    assert np.allclose(cw_acceleration([-5.0, 0, 0], [0, 0, 0], 7.29e-5), 0.0)
    np.testing.assert_allclose(cw_state_transition(7.29e-5, 0.0), np.eye(6))
