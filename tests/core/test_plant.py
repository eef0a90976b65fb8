"""The truth plant against closed forms and the model's own dynamics (an independent integrator)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from asvops.core.model import RigidBody, dynamics
from asvops.core.plant import PlantParams, initial_state, step
from asvops.core.thrusters import thrust_matrix

rng = np.random.default_rng(5)
B4 = thrust_matrix(np.radians([0, 90, 180, 270]), [1, 1, 1, 1], np.radians([180, 180, 0, 0]))


def test_constant_surge_force_reaches_the_linear_drag_terminal_speed():
    # with linear drag X_u and a steady force F along the bow: u(t) = F/X_u (1 − exp(−X_u t / m_u))
    body = RigidBody(19.0, 35.2, 0.0, 4.2)
    d = np.zeros(10)
    d[[0, 1, 4]] = (4.0, 10.0, 1.0)
    params = PlantParams(body, d, B4, np.full(4, 25.0), lag_s=0.0)
    state = initial_state(params, (0.0, 0.0, 0.0))
    for _ in range(100):
        state = step(params, state, [10.0, 0, 0, 0], 0.1)
    u = 10.0 / 4.0 * (1 - math.exp(-4.0 * 10.0 / 19.0))
    x = 10.0 / 4.0 * (10.0 - 19.0 / 4.0 * (1 - math.exp(-4.0 * 10.0 / 19.0)))
    assert state.nu[0] == pytest.approx(u, rel=1e-7)
    assert state.p[0] == pytest.approx(x, rel=1e-7)
    assert abs(state.p[1]) < 1e-6 and abs(state.nu[2]) < 1e-6  # roundoff, grown by the Munk moment (m_u < m_v)


def test_matches_an_independent_integration_of_the_model():
    body = RigidBody(30.0, 50.0, 3.0, 6.0)
    d = rng.uniform(0, 5, 10)
    params = PlantParams(body, d, B4, np.full(4, 25.0), lag_s=0.0, max_substep_s=0.01)
    cmd = np.array([12.0, 0.5, 3.0, 0.8])
    sol = solve_ivp(lambda t, x: dynamics(body, d, x, B4 @ cmd), (0, 5), [1.0, 2.0, 0.3, 0.1, 0.0, 0.05],
                    rtol=1e-11, atol=1e-12)
    state = initial_state(params, (1.0, 2.0, 0.3))
    state = type(state)(0.0, state.p, np.array([0.1, 0.0, 0.05]), state.tau)
    for _ in range(50):
        state = step(params, state, cmd, 0.1)
    assert np.allclose(np.concatenate((state.p, state.nu)), sol.y[:, -1], atol=1e-8)


def test_current_carries_a_drifting_vessel_and_thrust_lags_and_clips():
    body = RigidBody(20.0, 20.0, 0.0, 5.0)
    d = np.zeros(10)
    d[[0, 1, 4]] = 5.0
    params = PlantParams(body, d, B4, np.full(4, 25.0), lag_s=0.5, current_ned=(0.0, 0.2))
    state = initial_state(params, (0.0, 0.0, 0.7))
    assert np.allclose(np.hypot(state.nu[0], state.nu[1]), 0.2)  # drifting with the water, at rest in it
    for _ in range(100):
        state = step(params, state, [0.0, 0.0, 0.0, 0.0], 0.1)
    assert state.p[1] == pytest.approx(2.0, abs=1e-9) and abs(state.p[0]) < 1e-9
    state = step(params, state, [100.0, -5.0, np.nan, 10.0], 0.5)
    # clipped to 0..25, and after one time constant 1 − e⁻¹ of the way there
    assert np.allclose(state.tau, np.array([25.0, 0.0, 0.0, 10.0]) * (1 - math.exp(-1)), rtol=1e-4)
