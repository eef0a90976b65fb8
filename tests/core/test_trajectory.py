"""Bang-bang planning (26)-(33) and multi-leg references, against closed forms and an independent allocator."""

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from asvops.core.model import coriolis, drag_regressor, rotation, skew
from asvops.core.trajectory import (Leg, Reference, VesselLimits, Waypoint, leg_margin, paper_t_s, plan_leg,
                                    plan_reference, steady_state_force)
from asvops.errors import InputError, ShapeError
from asvops.profiles import load_profile

rng = np.random.default_rng(3)
SIM_START, SIM_END = np.array([0.0, 0.0, 0.0]), np.array([30.0, -30.0, np.pi / 2])
TANK_START, TANK_END = np.array([4.64, 0.93, np.radians(205.40)]), np.array([2.0, 3.0, np.radians(180.0)])


def limits_of(name: str) -> VesselLimits:
    """The planner's parameters taken from a profile (core does not know profiles)."""
    prof = load_profile(name)
    return VesselLimits(body=prof.body, d_bar=prof.drag_bound, B=prof.B, tau_max=prof.tau_max,
                        s=prof.safety_factor)


SIM, TANK, OPEN = limits_of("usna-sim"), limits_of("usna-tank"), limits_of("usna-openwater")


def wrap(x):
    return np.angle(np.exp(1j * np.asarray(x)))


def tau_ss_direct(body, d, p, pd, pdd):
    """(27) written with the model's matrices: M ν̇_d + C(ν_d)ν_d + V(ν_d)d, ν_d = Rᵀṗ_d."""
    R = rotation(p[2])
    nu = R.T @ pd
    nu_dot = R.T @ pdd - skew(pd[2]) @ nu
    return body.M @ nu_dot + coriolis(body, nu) @ nu + drag_regressor(nu) @ d


def allocation_residual(lim: VesselLimits, w: np.ndarray) -> float:
    """‖Bτ − w/s‖ of the bounded least-squares allocation: 0 iff w ∈ s·A."""
    res = lsq_linear(lim.B, w / lim.s, bounds=(np.zeros_like(lim.tau_max), lim.tau_max), method="bvls", tol=1e-12)
    return float(np.linalg.norm(lim.B @ res.x - w / lim.s))


def random_move(scale=5.0):
    start = np.array([*rng.uniform(-20, 20, 2), rng.uniform(-np.pi, np.pi)])
    end = start + np.array([*rng.uniform(-scale, scale, 2), rng.uniform(-3, 3)])
    return start, end


@pytest.mark.parametrize("method", ["paper", "feasible"])
@pytest.mark.parametrize("lim", [SIM, TANK, OPEN], ids=["sim", "tank", "openwater"])
def test_leg_boundary_conditions_continuity_and_peak_speeds(lim, method):
    for _ in range(4):
        start, end = random_move()
        leg = plan_leg(lim, start, end, method)
        ts = leg.t_s
        p0, v0, a0 = leg.sample(0.0)
        pf, vf, _ = leg.sample(2 * ts)
        assert np.allclose(p0, start, atol=1e-12) and np.allclose(v0, 0, atol=1e-15)
        assert np.allclose(pf[:2], end[:2], atol=1e-9) and abs(wrap(pf[2] - end[2])) < 1e-9
        assert np.allclose(vf, 0, atol=1e-15) and leg.duration == 2 * ts
        d = np.array([end[0] - start[0], end[1] - start[1], wrap(end[2] - start[2])])
        assert np.allclose(leg.a, d / ts**2, rtol=1e-12)
        # continuity of p_d and ṗ_d across the switch; p̈_d = +a before, −a after
        eps = 1e-7 * ts
        pm, vm, am = leg.sample(ts - eps)
        pp, vp, ap = leg.sample(ts + eps)
        assert np.allclose(pm, pp, atol=1e-6) and np.allclose(vm, vp, atol=1e-6)
        assert np.array_equal(am, leg.a) and np.array_equal(ap, -leg.a)
        # peak speeds √(d a) at t_s
        _, vs, _ = leg.sample(ts)
        d_tran, a_tran = math.hypot(*d[:2]), math.hypot(*leg.a[:2])
        assert leg.peak_speed == pytest.approx(math.sqrt(d_tran * a_tran), rel=1e-12)
        assert leg.peak_speed == pytest.approx(math.hypot(vs[0], vs[1]), rel=1e-9)
        assert leg.peak_yaw_rate == pytest.approx(math.sqrt(abs(d[2]) * abs(leg.a[2])), rel=1e-12)
        assert leg.peak_yaw_rate == pytest.approx(abs(vs[2]), rel=1e-9)
        # the straight line: every sample lies on the segment start → end
        t = np.linspace(0, 2 * ts, 37)
        for ti in t:
            p, _, _ = leg.sample(ti)
            lam = (p - start) / d
            assert np.allclose(lam, lam[0], atol=1e-9) and -1e-12 <= lam[0] <= 1 + 1e-12


@pytest.mark.parametrize("lim", [SIM, TANK, OPEN], ids=["sim", "tank", "openwater"])
def test_paper_t_s_satisfies_the_bound_30_with_equality(lim):
    db, b = lim.d_bar, lim.body
    for _ in range(20):
        start, end = random_move(30.0)
        leg = plan_leg(lim, start, end, "paper")
        a_tran, a_psi = math.hypot(*leg.a[:2]), abs(leg.a[2])
        v, w = leg.peak_speed, leg.peak_yaw_rate
        f_tran = max(b.m_u, b.m_v) * (a_tran + v * w) + max(db[0], db[1]) * v + max(db[5], db[6]) * v**2
        f_rot = b.I_r * a_psi + db[4] * w + max(db[8], db[9]) * w**2
        assert f_tran**2 + f_rot**2 == pytest.approx((lim.s * lim.tau_bar_net) ** 2, rel=1e-9)
    assert paper_t_s(lim, 0.0, 0.0) == 0.0


@pytest.mark.parametrize("lim", [SIM, TANK, OPEN], ids=["sim", "tank", "openwater"])
def test_paper_t_s_is_the_root_brentq_finds(lim):
    # the closed form (a quartic in 1/t_s) against a bracketing root finder on (30) itself, over moves from
    # millimetres to kilometres and from no turn to half a turn
    from scipy.optimize import brentq

    db, b = lim.d_bar, lim.body
    cap2 = (lim.s * lim.tau_bar_net) ** 2
    gen = np.random.default_rng(30)
    for _ in range(300):
        d_tran = 10.0 ** gen.uniform(-3, 3) if gen.random() > 0.1 else 0.0
        d_psi = gen.uniform(0, math.pi) if gen.random() > 0.1 else 0.0
        if d_tran == 0.0 and d_psi == 0.0:
            continue

        def excess(t):
            v, w = d_tran / t, d_psi / t
            f_tran = max(b.m_u, b.m_v) * (d_tran / t**2 + v * w) + max(db[0], db[1]) * v + max(db[5], db[6]) * v**2
            f_rot = b.I_r * d_psi / t**2 + db[4] * w + max(db[8], db[9]) * w**2
            return (f_tran**2 + f_rot**2) / cap2 - 1.0

        expected = brentq(excess, 1e-6, 1e6, xtol=1e-14, rtol=1e-14, maxiter=500)
        assert paper_t_s(lim, d_tran, d_psi) == pytest.approx(expected, rel=1e-12)


def test_steady_state_force_matches_the_model_and_differentiates_nu_d():
    leg = plan_leg(SIM, [1.0, 2.0, 0.3], [20.0, -5.0, 2.5], "feasible")
    d = rng.uniform(0, 3, 10)
    h = 1e-5
    for t in rng.uniform(0, leg.duration, 30):
        p, pd, pdd = leg.sample(t)
        w = steady_state_force(SIM.body, d, p, pd, pdd)[0]
        assert np.allclose(w, tau_ss_direct(SIM.body, d, p, pd, pdd), rtol=1e-12, atol=1e-12)
        # ν̇_d is the time derivative of ν_d = Rᵀ(ψ_d)ṗ_d (the sign of the S term in (27))
        nu_of = [rotation(q[2]).T @ qd for q, qd, _ in (leg.sample(t + h), leg.sample(t - h))]
        if abs(t - leg.t_s) > 2 * h:
            nu_dot = (nu_of[0] - nu_of[1]) / (2 * h)
            assert np.allclose(rotation(p[2]).T @ pdd - skew(pd[2]) @ rotation(p[2]).T @ pd, nu_dot, atol=1e-7)


def test_zonotope_membership_agrees_with_bounded_least_squares():
    for lim in (SIM, TANK):
        inside = 0
        for _ in range(150):
            w = rng.normal(size=3) * rng.uniform(0.2, 2.0) * lim.tau_bar_net
            m = float(lim.margin(w)[0])
            res = allocation_residual(lim, w)
            if m < -1e-6:
                inside += 1
                assert res < 1e-6
            elif m > 1e-6:
                assert res > 1e-9
        assert 20 < inside < 140


def check_leg_allocatable(lim, leg, d, n=160):
    """The steady-state force with drag d along the leg is allocatable within s·A (residual zero)."""
    worst = 0.0
    for t in np.concatenate((np.linspace(0, leg.t_s, n // 2), np.linspace(leg.t_s, leg.duration, n // 2)[1:])):
        p, pd, pdd = leg.sample(t)
        worst = max(worst, allocation_residual(lim, tau_ss_direct(lim.body, d, p, pd, pdd)))
    assert worst < 1e-6
    return worst


def test_leg_margin_is_the_largest_facet_violation_on_the_grid_nominal_and_worst_case():
    """The compiled margin against (27) written with the model's matrices on the same time grid, and its
    worst case against every vertex of the drag box (the maximum of a linear function over a box is at one)."""
    vertices = np.array(np.meshgrid(*[[0.0, 1.0]] * 10)).reshape(10, -1).T  # (1024, 10)
    for k in range(12):
        lim = (SIM, TANK, OPEN)[k % 3]
        start, end = random_move(rng.uniform(0.5, 20.0))
        leg = plan_leg(lim, start, end, "paper")
        leg = Leg(**{**leg.__dict__, "t_s": leg.t_s * rng.uniform(0.6, 1.5)})
        leg = Leg(**{**leg.__dict__, "duration": 2 * leg.t_s, "a": (leg.end - leg.start) / leg.t_s**2})
        n_grid = int(rng.integers(4, 41))
        half = n_grid // 2
        nominal, worst = -np.inf, -np.inf
        for grid, late in ((np.linspace(0.0, leg.t_s, half), False), (np.linspace(leg.t_s, leg.duration, half), True)):
            for t in grid:
                tau = 2 * leg.t_s - t if late else t
                sign = -1.0 if late else 1.0
                p = leg.end - 0.5 * leg.a * tau**2 if late else leg.start + 0.5 * leg.a * tau**2
                w0 = tau_ss_direct(lim.body, np.zeros(10), p, leg.a * tau, sign * leg.a)
                # V(ν_d), column by column: (27) with one unit drag coefficient, less the drag-free part
                V = np.column_stack([tau_ss_direct(lim.body, e, p, leg.a * tau, sign * leg.a) - w0 for e in np.eye(10)])
                ws = w0 + (vertices * lim.d_bar) @ V.T  # (1024, 3): the force at every corner of the box
                nominal = max(nominal, float(np.max(lim.margin(w0 + V @ lim.d_bar))))
                worst = max(worst, float(np.max(ws @ lim.normals.T - lim.s * lim.support)))
        scale = max(1.0, abs(nominal), abs(worst))
        assert leg_margin(lim, leg, n_grid) == pytest.approx(nominal, abs=1e-9 * scale)
        assert leg_margin(lim, leg, n_grid, worst_case_drag=True) == pytest.approx(worst, abs=1e-9 * scale)
        assert worst >= nominal - 1e-9 * scale


def test_simulation_move_both_methods_feasible_and_slower_than_printed():
    paper = plan_leg(SIM, SIM_START, SIM_END, "paper")
    feas = plan_leg(SIM, SIM_START, SIM_END, "feasible")
    print(f"\nsimulation move t_s: paper {paper.t_s:.3f} s, feasible {feas.t_s:.3f} s (printed 21.63 s)")
    assert feas.t_s <= paper.t_s
    assert paper.t_s > 21.63 and feas.t_s > 21.63  # EQUATIONS.md §8: (34) as printed cannot do 21.63 s
    for leg in (paper, feas):
        check_leg_allocatable(SIM, leg, SIM.d_bar)
    # the printed t_s asks for more than the thrusters have
    printed = Leg(**{**feas.__dict__, "t_s": 21.63, "duration": 43.26, "a": (SIM_END - SIM_START) / 21.63**2})
    assert leg_margin(SIM, printed) > 0


def test_feasible_t_s_is_tight_and_feasibility_is_monotone():
    for lim, (start, end) in ((SIM, (SIM_START, SIM_END)), (TANK, (TANK_START, TANK_END)),
                              (OPEN, random_move(20.0)), (SIM, random_move(3.0))):
        leg = plan_leg(lim, start, end, "feasible")
        assert leg_margin(lim, leg) <= 1e-9
        shorter = plan_leg(lim, start, end, "paper")
        scaled = [Leg(**{**leg.__dict__, "t_s": t, "duration": 2 * t, "a": leg.a * (leg.t_s / t) ** 2})
                  for t in leg.t_s * np.array([0.995, *np.linspace(1.0, 3.0, 25)])]
        margins = [leg_margin(lim, lg) for lg in scaled]
        assert margins[0] > 0  # just shorter is infeasible: the bisection found the edge
        assert all(m <= 1e-9 for m in margins[1:])  # and everything longer is feasible (monotone)
        assert leg.t_s <= shorter.t_s * (1 + 1e-9)


def test_tank_set_point_both_methods():
    paper = plan_leg(TANK, TANK_START, TANK_END, "paper")
    feas = plan_leg(TANK, TANK_START, TANK_END, "feasible")
    print(f"\ntank set-point t_s: paper {paper.t_s:.3f} s, feasible {feas.t_s:.3f} s")
    assert feas.t_s <= paper.t_s
    assert feas.a[2] < 0  # 205.4° → 180° turns back by 25.4°
    assert feas.end[2] == pytest.approx(np.radians(180.0), abs=1e-12)
    check_leg_allocatable(TANK, feas, TANK.d_bar, n=80)


def test_worst_case_drag_plan_is_feasible_for_every_drag_in_the_box():
    for lim, (start, end) in ((SIM, (SIM_START, SIM_END)), (TANK, (TANK_START, TANK_END))):
        nominal = plan_leg(lim, start, end, "feasible")
        robust = plan_leg(lim, start, end, "feasible", worst_case_drag=True)
        assert robust.t_s >= nominal.t_s * (1 - 1e-6)
        for d in (np.zeros(10), lim.d_bar, rng.uniform(0, 1, 10) * lim.d_bar):
            check_leg_allocatable(lim, robust, d, n=40)


def test_pure_rotation_null_move_and_input_errors():
    rot = plan_leg(SIM, [1.0, 1.0, 0.0], [1.0, 1.0, 1.0], "feasible")
    assert rot.peak_speed == 0.0 and rot.peak_yaw_rate > 0 and rot.t_s > 0
    null = plan_leg(SIM, [1.0, 1.0, 0.5], [1.0, 1.0, 0.5 + 2 * np.pi], "feasible")
    assert null.t_s == 0.0 and null.duration == 0.0 and np.array_equal(null.a, np.zeros(3))
    with pytest.raises(ShapeError, match="start"):
        plan_leg(SIM, [0.0, 0.0], [1.0, 1.0, 0.0])
    with pytest.raises(InputError, match="method"):
        plan_leg(SIM, [0.0, 0.0, 0.0], [1.0, 1.0, 0.0], "fastest")
    with pytest.raises(InputError, match="s"):
        VesselLimits(SIM.body, SIM.d_bar, SIM.B, SIM.tau_max, 1.5)
    with pytest.raises(ShapeError, match="d_bar"):
        VesselLimits(SIM.body, SIM.d_bar[:3], SIM.B, SIM.tau_max, 0.9)
    with pytest.raises(InputError, match="hold"):
        Waypoint([0.0, 0.0, 0.0], -1.0)


def test_multi_leg_reference_chains_legs_and_holds():
    wps = [Waypoint([10.0, 0.0, 0.0], 5.0), Waypoint([10.0, 8.0, np.pi / 2], 0.0), Waypoint([0.0, 0.0, -np.pi], 3.0)]
    start = np.array([0.0, 0.0, 0.1])
    ref = plan_reference(TANK, start, wps)
    legs = ref.legs
    assert len(legs) == 3 and ref.holds == (5.0, 0.0, 3.0)
    t0 = ref.start_times
    assert t0[0] == 0.0 and t0[1] == pytest.approx(legs[0].duration + 5.0)
    assert t0[2] == pytest.approx(t0[1] + legs[1].duration)
    assert ref.duration == pytest.approx(t0[2] + legs[2].duration + 3.0)
    for k in range(2):  # each leg starts where the previous ended (continuous heading)
        assert np.array_equal(legs[k + 1].start, legs[k].end)
    # the reference follows the legs, holds the waypoints, and after the end holds the last pose
    for k, leg in enumerate(legs):
        for tl in rng.uniform(0, leg.duration, 10):
            s = ref.sample(t0[k] + tl)
            p, v, a = leg.sample(tl)
            assert np.allclose(s.p_d, p, atol=1e-9) and np.allclose(s.p_d_dot, v, atol=1e-9)
            assert np.allclose(s.p_d_ddot, a)
            assert ref.phase(t0[k] + tl).kind == "leg" and ref.phase(t0[k] + tl).index == k
    mid_hold = t0[1] - 2.5
    s = ref.sample(mid_hold)
    assert np.allclose(s.p_d, legs[0].end) and not s.p_d_dot.any() and not s.p_d_ddot.any()
    ph = ref.phase(mid_hold)
    assert (ph.kind, ph.index, ph.count, ph.text) == ("hold", 0, 3, "holding at waypoint 1 of 3")
    assert ph.t_start == pytest.approx(legs[0].duration) and ph.t_end == pytest.approx(t0[1])
    assert ref.phase(1.0).text == "leg 1 of 3"
    for t in (ref.duration, ref.duration + 1e3):
        assert np.allclose(ref.sample(t).p_d, legs[2].end) and ref.phase(t).text == "done"
        assert ref.phase(t).t_end == math.inf
    assert np.array_equal(ref.sample(-5.0).p_d, start)
    # continuous p_d and ṗ_d over the whole mission, p̈_d bounded by the legs' |a|
    t = np.linspace(-1.0, ref.duration + 2.0, 20001)
    f = np.array([ref.evaluate(ti) for ti in t])
    dt = t[1] - t[0]
    amax = max(np.max(np.abs(leg.a)) for leg in legs)
    assert np.max(np.abs(np.diff(f[:, 0:3], axis=0))) < 2 * dt * np.max(np.abs(f[:, 3:6])) + 1e-12
    assert np.max(np.abs(np.diff(f[:, 3:6], axis=0))) <= amax * dt * (1 + 1e-9)
    assert np.max(np.abs(f[:, 6:9])) <= amax
    # the last waypoint, −180°, is reached the short way from 90° and equals it modulo 2π
    assert abs(wrap(legs[2].end[2] + np.pi)) < 1e-12 and abs(legs[2].end[2] - legs[2].start[2]) <= np.pi + 1e-12


def test_heading_legs_take_the_short_way_round():
    leg = plan_leg(SIM, [0.0, 0.0, np.radians(350.0)], [0.0, 0.0, np.radians(10.0)], "feasible")
    assert leg.a[2] > 0 and leg.end[2] - leg.start[2] == pytest.approx(np.radians(20.0), abs=1e-12)
    leg = plan_leg(SIM, [0.0, 0.0, np.radians(10.0)], [0.0, 0.0, np.radians(350.0)], "paper")
    assert leg.a[2] < 0 and leg.end[2] - leg.start[2] == pytest.approx(np.radians(-20.0), abs=1e-12)
    ref = plan_reference(SIM, [0.0, 0.0, np.radians(170.0)],
                         [Waypoint([0.0, 0.0, np.radians(-170.0)], 1.0), Waypoint([0.0, 0.0, np.radians(-150.0)])])
    psi = np.array([ref.evaluate(t)[2] for t in np.linspace(0, ref.duration, 400)])
    assert np.all(np.diff(psi) >= -1e-12)  # always turning clockwise: 170° → 190° → 210°
    assert psi[-1] == pytest.approx(np.radians(210.0), abs=1e-9)


def test_reference_rejects_inconsistent_inputs():
    leg = plan_leg(SIM, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    with pytest.raises(InputError, match="holds"):
        Reference((leg,), ())
    with pytest.raises(InputError, match="waypoints"):
        plan_reference(SIM, [0.0, 0.0, 0.0], [])
