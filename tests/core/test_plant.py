"""The truth plant against closed forms and the model's own dynamics (an independent integrator)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from asvops.core import plant
from asvops.core.model import RigidBody, dynamics, rotation
from asvops.core.plant import PlantParams, PlantState, initial_state, step
from asvops.core.thrusters import thrust_matrix
from asvops.errors import InputError, ShapeError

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


# ----------------------------------------------------------------------------------------------------------
# The compiled RK4 against integrations written here from the model (asvops.core.model), on random cases


def _random_case(rng):
    """A truth (mass with sway-yaw coupling, drag, thrusters, lag or none, current, wind), a state and a command."""
    m_v, I_r = rng.uniform(10, 300), rng.uniform(1, 40)
    body = RigidBody(rng.uniform(10, 300), m_v, rng.uniform(-0.5, 0.5) * math.sqrt(m_v * I_r), I_r)
    n = int(rng.integers(4, 9))
    B = thrust_matrix(rng.uniform(0, 2 * np.pi, n), rng.uniform(0.2, 2, n), rng.uniform(0, 2 * np.pi, n))
    tau_max = rng.uniform(5, 150, n)
    params = PlantParams(body, rng.uniform(0, 10, 10) * (rng.random(10) < 0.8), B, tau_max,
                         lag_s=float(rng.choice([0.0, rng.uniform(0.05, 1.0)])),
                         current_ned=tuple(rng.normal(0, 0.3, 2)), wind_ned=tuple(rng.normal(0, 10, 3)),
                         max_substep_s=float(rng.choice([0.05, rng.uniform(0.005, 0.05)])))
    state = PlantState(float(rng.uniform(0, 100)), rng.normal(0, 20, 3), rng.normal(0, 0.7, 3) * [1, 1, 0.5],
                       rng.uniform(0, 1, n) * tau_max)
    cmd = rng.uniform(-0.3, 1.3, n) * tau_max  # some out of range, to be clipped
    cmd[rng.random(n) < 0.1] = np.nan  # no thrust
    return params, state, cmd


def _rates(params, x, tau):
    """ẋ for x = (p, ν_r) under the thrust τ: ṗ = R(ψ)ν_r + v_c, M ν̇_r + C(ν_r)ν_r + D(ν_r)ν_r = Bτ + τ_wind."""
    fn, fe, mn = params.wind_ned
    wind = rotation(x[2]).T @ np.array([fn, fe, 0.0]) + np.array([0.0, 0.0, mn])
    xdot = dynamics(params.body, params.d, x, params.B @ tau + wind)
    xdot[:2] += params.current_ned
    return xdot


def _relative(params, state):
    """(p, ν_r): the state with the water's velocity Rᵀ(ψ) v_c taken out of ν."""
    nu_r = state.nu - rotation(state.p[2]).T @ np.array([*params.current_ned, 0.0])
    return np.concatenate((state.p, nu_r))


def _python_rk4_step(params, state, tau_cmd, dt):
    """(p, ν, τ) after ``dt``: the classical RK4 on the same substeps, the lag solved exactly, in numpy."""
    cmd = np.clip(np.nan_to_num(np.asarray(tau_cmd, float), nan=0.0), 0.0, params.tau_max)
    tau0 = cmd if params.lag_s == 0 else state.tau

    def thrust(t):
        return cmd + (tau0 - cmd) * (math.exp(-t / params.lag_s) if params.lag_s > 0 else 0.0)

    x = _relative(params, state)
    steps = max(1, math.ceil(dt / params.max_substep_s - 1e-12))
    h = dt / steps
    for i in range(steps):
        t = i * h
        k1 = _rates(params, x, thrust(t))
        k2 = _rates(params, x + h / 2 * k1, thrust(t + h / 2))
        k3 = _rates(params, x + h / 2 * k2, thrust(t + h / 2))
        k4 = _rates(params, x + h * k3, thrust(t + h))
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    nu = x[3:] + rotation(x[2]).T @ np.array([*params.current_ned, 0.0])
    return x[:3], nu, thrust(dt)


def test_compiled_rk4_matches_a_python_rk4_of_the_model_on_random_cases():
    # the same discretisation, so the two agree to rounding: any slip in a term, a sign or a stage shows
    rng = np.random.default_rng(15)
    for _ in range(300):
        params, state, cmd = _random_case(rng)
        dt = float(rng.choice([0.0, 0.01, 0.1, rng.uniform(0, 0.5)]))
        got = step(params, state, cmd, dt)
        p, nu, tau = _python_rk4_step(params, state, cmd, dt)
        assert got.t == state.t + dt
        np.testing.assert_allclose(got.p, p, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got.nu, nu, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got.tau, tau, rtol=1e-13, atol=1e-12)


def test_compiled_rk4_matches_solve_ivp_with_the_lag_as_a_state_over_random_commands_and_steps():
    # independent of the discretisation and of the lag's closed form: τ̇ = (clip(τ_cmd) − τ)/T integrated too.
    # RK4 drops to low order where u or v crosses zero (|u|u and |v|v are not smooth there): hence 1e-6 m
    rng = np.random.default_rng(16)
    for _ in range(12):
        params, state, _ = _random_case(rng)
        params = plant.with_truth(params, lag_s=float(rng.uniform(0.1, 1.0)), max_substep_s=0.002)
        y = np.concatenate((_relative(params, state), state.tau))
        for _ in range(4):
            cmd = rng.uniform(-0.3, 1.3, len(state.tau)) * params.tau_max
            dt = float(rng.uniform(0.01, 0.3))
            state = step(params, state, cmd, dt)
            held = np.clip(cmd, 0.0, params.tau_max)
            y = solve_ivp(lambda t, y: np.concatenate((_rates(params, y[:6], y[6:]), (held - y[6:]) / params.lag_s)),
                          (0.0, dt), y, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
            nu = y[3:6] + rotation(y[2]).T @ np.array([*params.current_ned, 0.0])
            np.testing.assert_allclose(state.p, y[:3], rtol=0, atol=1e-6)
            np.testing.assert_allclose(state.nu, nu, rtol=0, atol=1e-6)
            np.testing.assert_allclose(state.tau, y[6:], rtol=0, atol=1e-9)


def test_step_checks_its_arguments_at_the_edge_and_leaves_the_command_alone():
    params = PlantParams(RigidBody(20.0, 30.0, 1.0, 5.0), np.full(10, 2.0), B4, np.full(4, 25.0))
    state = step(params, initial_state(params, (1.0, 2.0, 0.3)), np.array([5.0, 1.0, 0.0, 3.0]), 0.1)
    cmd = np.array([30.0, -1.0, np.nan, 4.0])
    want = step(params, state, cmd, 0.1)
    assert np.isnan(cmd[2]) and cmd[0] == 30.0  # the caller's array is not clipped in place
    # lists, integers, strided and read-only arrays take the checked path and give the same result
    strided = np.zeros(8)
    strided[::2] = cmd
    frozen = state.p.copy()
    frozen.flags.writeable = False
    frozen_cmd = cmd.copy()  # as an allocation hands out its τ
    frozen_cmd.flags.writeable = False
    for other_state, other_cmd in ((PlantState(state.t, list(state.p), tuple(state.nu), list(state.tau)), list(cmd)),
                                   (PlantState(state.t, frozen, state.nu, state.tau), strided[::2]),
                                   (state, frozen_cmd)):
        got = step(params, other_state, other_cmd, 0.1)
        assert np.array_equal(got.p, want.p) and np.array_equal(got.nu, want.nu) and np.array_equal(got.tau, want.tau)
    assert np.array_equal(step(params, state, cmd, 1).p, step(params, state, cmd, 1.0).p)
    # one compiled signature: the one PlantParams warmed up, so no call compiles again
    assert len(plant._advance.signatures) == 1
    with pytest.raises(ShapeError, match="tau_cmd"):
        step(params, state, np.zeros(3), 0.1)
    with pytest.raises(ShapeError, match="state.tau"):
        step(params, PlantState(state.t, state.p, state.nu, np.zeros(5)), np.zeros(4), 0.1)
    for dt in (-0.1, math.nan, math.inf):
        with pytest.raises(InputError, match="dt"):
            step(params, state, np.zeros(4), dt)
