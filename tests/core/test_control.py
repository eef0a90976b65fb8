"""The adaptive tracking law (15)/(20) and update (19): an independent matrix restatement, the closed loop
M ė = −e_p − K e with Ẇ ≤ 0, adaptation from d̂(0) = 0, projection, freezing, and a property test."""

import copy

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from asvops.core.control import AdaptiveController, ControllerParams, ControllerState, control_step, initial_state
from asvops.core.model import RigidBody, coriolis, drag_regressor, dynamics, rotation, skew, wrap_angle
from asvops.core.trajectory import ReferenceSample, VesselLimits, Waypoint, plan_leg, plan_reference
from asvops.errors import InputError, ShapeError
from asvops.profiles import load_profile

rng = np.random.default_rng(5)
SIM_PROF, TANK_PROF = load_profile("usna-sim"), load_profile("usna-tank")


def limits_of(prof):
    return VesselLimits(prof.body, prof.drag_bound, prof.B, prof.tau_max, prof.safety_factor)


def controller_of(prof, d_hat0):
    g = prof.gains
    return AdaptiveController(prof.body, g.kp, g.k, g.gamma, prof.drag_bound, d_hat0)


def random_body():
    m_u, m_v, I_r = rng.uniform(1, 300, 3)
    return RigidBody(m_u, m_v, rng.uniform(-0.5, 0.5) * np.sqrt(m_v * I_r), I_r)


def direct_law(body, K_p, K, p, nu, p_d, pd, pdd, d_hat):
    """(20) with full numpy matrices, as printed in EQUATIONS.md §3-§4."""
    R = rotation(p[2])
    e_p = R.T @ (p - p_d)
    e_p[2] = np.angle(np.exp(1j * (p[2] - p_d[2])))
    e_nu = nu - R.T @ pd
    Kp = np.diag(K_p)
    e = e_nu + Kp @ e_p
    S = skew(nu[2])
    bracket = S @ R.T @ pd - Kp @ S @ e_p - R.T @ pdd + Kp @ e_nu
    tau = coriolis(body, nu) @ nu + drag_regressor(nu) @ d_hat - body.M @ bracket - e_p - np.diag(K) @ e
    return tau, e_p, e_nu, e


def ref_at(p_d, pd, pdd):
    return ReferenceSample(0.0, np.asarray(p_d, float), np.asarray(pd, float), np.asarray(pdd, float))


def test_wrap_angle():
    assert wrap_angle(np.pi) == np.pi and wrap_angle(-np.pi) == np.pi and wrap_angle(3 * np.pi) == np.pi
    for x in rng.uniform(-50, 50, 500):
        w = wrap_angle(x)
        assert -np.pi < w <= np.pi and abs(np.sin(w) - np.sin(x)) < 1e-12 and abs(np.cos(w) - np.cos(x)) < 1e-12


def test_tau_net_matches_an_independent_matrix_implementation():
    for _ in range(300):
        body = random_body()
        K_p, K = rng.uniform(0.1, 10, 3), rng.uniform(0.1, 50, 3)
        d_bar = rng.uniform(0, 30, 10) * (rng.uniform(size=10) < 0.8)
        params = ControllerParams(body, K_p, K, rng.uniform(0, 3, 10), d_bar)
        d_hat = rng.uniform(0, 1, 10) * d_bar
        p = np.array([*rng.uniform(-100, 100, 2), rng.uniform(-20, 20)])
        nu = rng.normal(size=3) * [2, 1, 0.5]
        p_d = p + rng.normal(size=3) * [3, 3, 4]
        pd, pdd = rng.normal(size=3), rng.normal(size=3) * 0.3
        _, out = control_step(params, ControllerState(d_hat), p, nu, ref_at(p_d, pd, pdd), 0.1, freeze=True)
        tau, e_p, e_nu, e = direct_law(body, K_p, K, p, nu, p_d, pd, pdd, d_hat)
        scale = 1.0 + np.max(np.abs(tau))
        assert np.allclose(out.tau_net, tau, rtol=0, atol=1e-12 * scale)
        assert np.allclose(out.e_p, e_p, rtol=0, atol=1e-12 * (1 + np.max(np.abs(e_p))))
        assert np.allclose(out.e_nu, e_nu, rtol=0, atol=1e-12 * (1 + np.max(np.abs(e_nu))))
        assert np.allclose(out.e, e, rtol=0, atol=1e-12 * (1 + np.max(np.abs(e))))
        assert np.array_equal(out.d_hat, d_hat) and not out.adapted


def test_adaptive_update_is_projected_euler_of_19():
    for _ in range(300):
        body = random_body()
        d_bar = rng.uniform(0, 5, 10) * (rng.uniform(size=10) < 0.8)
        Gamma = rng.uniform(0, 3, 10)
        params = ControllerParams(body, rng.uniform(0.1, 5, 3), rng.uniform(0.1, 5, 3), Gamma, d_bar)
        # start some components exactly on a bound
        d_hat = rng.uniform(0, 1, 10) * d_bar
        d_hat[rng.uniform(size=10) < 0.2] = 0.0
        on_top = rng.uniform(size=10) < 0.2
        d_hat[on_top] = d_bar[on_top]
        p, nu = rng.normal(size=3) * 5, rng.normal(size=3)
        ref = ref_at(rng.normal(size=3) * 5, rng.normal(size=3), rng.normal(size=3))
        dt = rng.uniform(0.001, 2.0)
        new, out = control_step(params, ControllerState(d_hat), p, nu, ref, dt)
        _, _, _, e = direct_law(body, params.K_p, params.K, p, nu, ref.p_d, ref.p_d_dot, ref.p_d_ddot, d_hat)
        rate = -Gamma * (drag_regressor(nu).T @ e)
        rate[(d_hat >= d_bar) & (rate > 0)] = 0.0
        rate[(d_hat <= 0) & (rate < 0)] = 0.0
        expect = np.clip(d_hat + dt * rate, 0.0, d_bar)
        assert np.allclose(new.d_hat, expect, rtol=1e-12, atol=1e-14) and np.array_equal(out.d_hat, new.d_hat)
        assert np.all(new.d_hat >= 0) and np.all(new.d_hat <= d_bar) and out.adapted


def test_projection_keeps_d_hat_in_bounds_under_large_errors():
    ctl = controller_of(SIM_PROF, SIM_PROF.drag_bound / 2)
    d_bar = SIM_PROF.drag_bound
    hit_top = hit_zero = False
    for _ in range(2000):
        p, nu = rng.normal(size=3) * 50, rng.normal(size=3) * 5
        out = ctl.update(p, nu, ref_at(rng.normal(size=3) * 50, rng.normal(size=3) * 5, rng.normal(size=3)),
                         dt=rng.uniform(0, 5))
        assert np.all(out.d_hat >= 0.0) and np.all(out.d_hat <= d_bar)
        assert np.all(out.d_hat[d_bar == 0] == 0.0)  # a zero bound: never invented
        hit_top |= bool(np.any((out.d_hat == d_bar) & (d_bar > 0)))
        hit_zero |= bool(np.any((out.d_hat == 0) & (d_bar > 0)))
    assert hit_top and hit_zero


def test_freeze_keeps_d_hat_and_state_is_copyable_and_replayable():
    ctl = controller_of(TANK_PROF, TANK_PROF.drag)
    args = (np.array([1.0, 2.0, 3.0]), np.array([0.2, -0.1, 0.05]), ref_at([0.5, 2.5, 2.5], [0.1, 0.1, 0.0],
                                                                            [0.0, 0.01, 0.0]))
    before = ctl.state
    out = ctl.update(*args, dt=0.1, freeze=True)
    assert ctl.state is before and np.array_equal(out.d_hat, TANK_PROF.drag) and not out.adapted
    out0 = ctl.update(*args, dt=0.0)  # dt = 0: nothing to integrate
    assert np.array_equal(out0.d_hat, TANK_PROF.drag)
    saved = copy.deepcopy(ctl.state)
    a = ctl.update(*args, dt=0.1)
    assert not np.array_equal(a.d_hat, saved.d_hat)
    ctl.state = saved  # replay from the saved state: bit for bit
    b = ctl.update(*args, dt=0.1)
    assert np.array_equal(a.tau_net, b.tau_net) and np.array_equal(a.d_hat, b.d_hat)
    assert ctl.state == ControllerState(a.d_hat) and ctl.state != saved
    assert hash(ctl.state) == hash(ControllerState(a.d_hat))
    with pytest.raises(ValueError):
        ctl.state.d_hat[0] = 1.0  # the state is immutable
    ctl.reset(np.zeros(10))
    assert not ctl.d_hat.any()


def test_input_errors_name_the_argument():
    ctl = controller_of(SIM_PROF, SIM_PROF.drag)
    ref = ref_at([0, 0, 0], [0, 0, 0], [0, 0, 0])
    with pytest.raises(ShapeError, match="nu"):
        ctl.update(np.zeros(3), np.zeros(2), ref, 0.1)
    with pytest.raises(ShapeError, match="p_d_dot"):
        ctl.update(np.zeros(3), np.zeros(3), ReferenceSample(0.0, np.zeros(3), np.zeros((3, 1)), np.zeros(3)), 0.1)
    with pytest.raises(InputError, match="p"):
        ctl.update([0.0, np.nan, 0.0], np.zeros(3), ref, 0.1)
    with pytest.raises(InputError, match="dt"):
        ctl.update(np.zeros(3), np.zeros(3), ref, -0.1)
    with pytest.raises(InputError, match="d_hat0"):
        controller_of(SIM_PROF, SIM_PROF.drag_bound + 1)
    with pytest.raises(InputError, match="K_p"):
        ControllerParams(SIM_PROF.body, [1, 0, 1], [1, 1, 1], np.ones(10), np.ones(10))
    with pytest.raises(ShapeError, match="Gamma"):
        ControllerParams(SIM_PROF.body, [1, 1, 1], [1, 1, 1], np.ones(3), np.ones(10))
    with pytest.raises(ShapeError, match="d_hat"):
        initial_state(ControllerParams(SIM_PROF.body, [1, 1, 1], [1, 1, 1], np.ones(10), np.ones(10)), np.ones(3))


def error_derivative(body, d, K_p, x, tau, ref):
    """ė from the model: ė_p = −S(r)e_p + e_ν (11), ė_ν = ν̇ − Rᵀp̈_d + S(r)Rᵀṗ_d, ė = ė_ν + K_p ė_p."""
    p, nu = x[:3], x[3:]
    R, S = rotation(p[2]), skew(nu[2])
    nu_dot = dynamics(body, d, x, tau)[3:]
    e_p = R.T @ (p - ref.p_d)
    e_p[2] = wrap_angle(p[2] - ref.p_d[2])
    e_nu = nu - R.T @ ref.p_d_dot
    ep_dot = -S @ e_p + e_nu
    enu_dot = nu_dot - R.T @ ref.p_d_ddot + S @ R.T @ ref.p_d_dot
    return enu_dot + K_p * ep_dot, e_p, e_nu + K_p * e_p


def test_closed_loop_is_M_e_dot_equals_minus_e_p_minus_K_e_at_random_states():
    for _ in range(200):
        body = random_body()
        d = rng.uniform(0, 5, 10)
        K_p, K = rng.uniform(0.1, 5, 3), rng.uniform(0.1, 5, 3)
        params = ControllerParams(body, K_p, K, np.ones(10), d)
        x = np.concatenate((rng.normal(size=3) * 5, rng.normal(size=3)))
        ref = ref_at(rng.normal(size=3) * 5, rng.normal(size=3), rng.normal(size=3))
        _, out = control_step(params, ControllerState(d), x[:3], x[3:], ref, 0.0)
        e_dot, e_p, e = error_derivative(body, d, K_p, x, out.tau_net, ref)
        assert np.allclose(body.M @ e_dot, -e_p - K * e, atol=1e-9 * (1 + np.max(np.abs(out.tau_net))))


def simulate(prof, ref, x0, d_true, d_hat0, t_end, dt, adapt=True, record=False):
    """RK4 on model.dynamics. τ_net is recomputed at every RK4 stage (the continuous law, d̂ held over the
    step); d̂ is then advanced once per step by the controller's projected Euler update. The step grid
    includes the reference's switching instants, where p̈_d jumps, so that RK4 never straddles them."""
    ctl = controller_of(prof, d_hat0)
    params, body = ctl.params, prof.body
    x = np.array(x0, float)
    breaks = [t0 + f * leg.t_s for t0, leg in zip(ref.start_times, ref.legs) for f in (1.0, 2.0)]
    grid = np.unique(np.concatenate((np.arange(0.0, t_end, dt), [t_end], [b for b in breaks if b < t_end])))
    grid = grid[np.concatenate(([True], np.diff(grid) > 1e-9))]
    rows = []

    def f(t, xs):
        _, out = control_step(params, ctl.state, xs[:3], xs[3:], ref.sample(t), 0.0, freeze=True)
        return dynamics(body, d_true, xs, out.tau_net), out

    for t, t_next in zip(grid[:-1], grid[1:]):
        h = t_next - t
        k1, out = f(t + 1e-12, x)
        if record:
            rows.append((t, x.copy(), out))
        ctl.update(x[:3], x[3:], ref.sample(t), h, freeze=not adapt)
        assert np.all(ctl.d_hat >= 0) and np.all(ctl.d_hat <= prof.drag_bound)
        # stages just inside the interval: one at a switching instant sees this interval's side of the jump
        k2, _ = f(t + h / 2, x + h / 2 * k1)
        k3, _ = f(t + h / 2, x + h / 2 * k2)
        k4, _ = f(t_next - 1e-12, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    _, out = f(grid[-1], x)
    rows.append((grid[-1], x.copy(), out))
    return rows, ctl


SIM_REF = plan_reference(limits_of(SIM_PROF), [0.0, 0.0, 0.0], [Waypoint([30.0, -30.0, np.pi / 2], 0.0)])


def test_simulation_move_with_exact_drag_W_decreases_and_errors_vanish():
    d = SIM_PROF.drag
    x0 = np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.0])  # start off the reference so that there is something to decay
    t_end = SIM_REF.duration + 130.0
    rows, _ = simulate(SIM_PROF, SIM_REF, x0, d, d, t_end, 0.05, adapt=False, record=True)
    M, K_p, K = SIM_PROF.M, SIM_PROF.gains.kp, SIM_PROF.gains.k
    W = np.array([0.5 * o.e_p @ o.e_p + 0.5 * o.e @ M @ o.e for _, _, o in rows])
    assert np.all(np.diff(W) <= 1e-9 * W[0])  # Ẇ ≤ 0
    # Ẇ = −e_pᵀK_p e_p − eᵀK e, checked against the finite difference of W
    Wdot = np.array([-(o.e_p * K_p) @ o.e_p - (o.e * K) @ o.e for _, _, o in rows])
    t = np.array([r[0] for r in rows])
    assert np.allclose(np.diff(W) / np.diff(t), 0.5 * (Wdot[1:] + Wdot[:-1]), atol=1e-4 * abs(Wdot[0]))
    # M ė = −e_p − K e along the trajectory
    for t, x, o in rows[::50]:
        e_dot, e_p, e = error_derivative(SIM_PROF.body, d, K_p, x, o.tau_net, SIM_REF.sample(t))
        assert np.allclose(M @ e_dot, -e_p - K * e, atol=1e-9)
    final = rows[-1][2]
    assert np.linalg.norm(final.e_p[:2]) < 0.01 and abs(final.e_p[2]) < 0.01
    assert np.linalg.norm(rows[-1][1][:2] - [30.0, -30.0]) < 0.01


def test_simulation_move_adapts_from_zero_drag_estimate():
    x0 = np.zeros(6)
    t_end = SIM_REF.duration + 150.0
    rows, ctl = simulate(SIM_PROF, SIM_REF, x0, SIM_PROF.drag, np.zeros(10), t_end, 0.05, record=True)
    err = np.array([np.linalg.norm(o.e_p[:2]) for _, _, o in rows])
    assert np.max(err) < 1.0
    assert err[-1] < 0.01 and abs(rows[-1][2].e_p[2]) < 0.01
    assert np.any(ctl.d_hat > 0)  # it did learn something (tracking, not identification: no equality)
    assert np.all(ctl.d_hat[SIM_PROF.drag_bound == 0] == 0)


TANK_LIMITS = limits_of(TANK_PROF)


@settings(max_examples=10, deadline=None, derandomize=True)
@given(move=st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-1.2, 1.2)),
       truth=st.lists(st.floats(0.0, 1.0), min_size=10, max_size=10),
       start_guess=st.floats(0.0, 1.0))
def test_property_adaptive_closed_loop_converges_for_random_set_points(move, truth, start_guess):
    start = np.array([2.0, 1.0, 0.5])
    target = start + np.array(move)
    d_true = np.array(truth) * TANK_PROF.drag_bound
    d_hat0 = start_guess * TANK_PROF.drag_bound
    ref = plan_reference(TANK_LIMITS, start, [Waypoint(target, 0.0)])
    rows, ctl = simulate(TANK_PROF, ref, np.concatenate((start, np.zeros(3))), d_true, d_hat0,
                         ref.duration + 45.0, 0.1)
    final = rows[-1][2]
    assert np.linalg.norm(final.e_p[:2]) < 0.02 and abs(final.e_p[2]) < 0.02
    assert np.all(ctl.d_hat >= 0) and np.all(ctl.d_hat <= TANK_PROF.drag_bound)


def test_a_plan_leg_reference_starts_with_zero_error_and_exact_drag_tracks_exactly():
    # Remark 4.9: starting at rest at the measured pose, with d̂ = d the errors stay at zero
    leg_ref = plan_reference(TANK_LIMITS, [1.0, 1.0, 0.0], [Waypoint([2.0, 1.5, 0.7], 0.0)])
    rows, _ = simulate(TANK_PROF, leg_ref, [1.0, 1.0, 0.0, 0, 0, 0], TANK_PROF.drag, TANK_PROF.drag,
                       leg_ref.duration + 1.0, 0.05, adapt=False, record=True)
    assert max(np.max(np.abs(o.e_p)) for _, _, o in rows) < 1e-6
    assert plan_leg(TANK_LIMITS, [1.0, 1.0, 0.0], [2.0, 1.5, 0.7]).t_s == leg_ref.legs[0].t_s
