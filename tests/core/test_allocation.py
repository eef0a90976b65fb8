"""Thrust allocation, cross-checked against independent methods: scipy BVLS, Clarabel and a HiGHS LP.

The allocator claims the lexicographic optimum of (‖Bτ − τ_net‖², Σ τ) within the bounds. Stage 1 is checked
against BVLS and Clarabel (objective to 1e-9 relative to max(1, ‖τ_net‖²), never worse than either), stage 2
against an LP (least Σ τ among all τ with the same achieved force), on 1000 demands per configuration, a third
of them outside the attainable set.
"""

from __future__ import annotations

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, lsq_linear

from asvops.core.allocation import STATUSES, AllocationResult, Allocator
from asvops.core.thrusters import positively_spans, tau_bar_net, thrust_matrix
from asvops.errors import AsvopsError, InputError, ShapeError, SpanError
from asvops.profiles import load_profile

REL = 1e-9  # objective tolerance, relative to max(1, ‖τ_net‖²)
LP_REL = 1e-9  # total-thrust tolerance, relative to 1 + Σ τ
PROFILES = ("usna-sim", "usna-tank", "usna-openwater")
RANDOM_N = (4, 5, 7, 11, 18, 30, 50)
M = 1000  # demands per configuration


def random_config(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A random thruster layout with positive span (non-spanning draws rejected) and random τ_max."""
    while True:
        B = thrust_matrix(rng.uniform(0, 2 * np.pi, n), rng.uniform(0.2, 3.0, n), rng.uniform(0, 2 * np.pi, n))
        tau_max = rng.uniform(1.0, 100.0, n)
        if positively_spans(B, tau_max):
            return B, tau_max


def support_many(B: np.ndarray, lo: np.ndarray, hi: np.ndarray, U: np.ndarray) -> np.ndarray:
    """h(u) = max over the attainable set of u·x, for each row u of U (closed form for a zonotope)."""
    s = U @ B
    return np.sum(np.maximum(s * hi, s * lo), axis=1)


def demands(rng: np.random.Generator, B: np.ndarray, lo: np.ndarray, hi: np.ndarray, m: int):
    """m demands: a third inside the τ̄_net ball, a third B τ for random feasible τ, a third unattainable.

    Returns the demands and, for the unattainable ones, the lower bound u·τ_net − h(u) > 0 on the distance to
    the attainable set (0 for the others).
    """
    n = B.shape[1]
    k = m // 3
    U = rng.normal(size=(m, 3))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    radius = tau_bar_net(B, hi, lo)
    ball = U[:k] * (radius * rng.uniform(0, 1, (k, 1)) ** (1 / 3))
    inner = rng.uniform(lo, hi, (k, n)) @ B.T
    rest = m - 2 * k
    h = support_many(B, lo, hi, U[2 * k:])
    scale = rng.uniform(1.05, 20.0, rest)
    scale[::10] *= 1e3  # far out
    outside = U[2 * k:] * (h * scale)[:, None]
    T = np.vstack((ball, inner, outside))
    gap = np.zeros(m)
    gap[2 * k:] = h * (scale - 1.0)
    order = rng.permutation(m)
    return T[order], gap[order]


def clarabel_solver(B: np.ndarray, lo: np.ndarray, hi: np.ndarray, strict: bool = True):
    """An independent Clarabel QP: min ½τᵀBᵀBτ − (Bᵀt)ᵀτ s.t. lo ≤ τ ≤ hi, tight tolerances; returns solve(t).

    Not ``strict``: whatever Clarabel stopped at, clipped (still a feasible point, an upper bound).
    """
    n = B.shape[1]
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-12
    s.tol_ktratio = 1e-10
    s.max_iter = 400
    s.presolve_enable = False
    A = sp.csc_matrix(np.vstack((np.eye(n), -np.eye(n))))
    P = sp.csc_matrix(np.triu(B.T @ B))
    solver = clarabel.DefaultSolver(P, np.zeros(n), A, np.concatenate((hi, -lo)), [clarabel.NonnegativeConeT(2 * n)], s)

    def solve(t: np.ndarray) -> np.ndarray:
        g = 1.0 / max(1.0, float(np.linalg.norm(t)))  # scale the objective: huge demands upset the solver
        solver.update(P=P.data * g, q=-(B.T @ t) * g)
        sol = solver.solve()
        assert not strict or sol.status in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
        return np.clip(np.asarray(sol.x), lo, hi)

    return solve


def bvls(B: np.ndarray, lo: np.ndarray, hi: np.ndarray, t: np.ndarray) -> np.ndarray:
    """scipy BVLS on the thrusters that can move (it refuses lo = hi)."""
    free = lo < hi
    x = lo.copy()
    res = lsq_linear(B[:, free], t - B[:, ~free] @ lo[~free], bounds=(lo[free], hi[free]), method="bvls", tol=1e-13)
    x[free] = res.x
    return x


def lp_least_totals(B: np.ndarray, lo: np.ndarray, hi: np.ndarray, W: np.ndarray) -> np.ndarray:
    """min Σ τ s.t. B τ = w, lo ≤ τ ≤ hi, for every row w of W, as one block-diagonal HiGHS LP.

    The blocks are independent, so each block of an optimal solution is optimal for its own w.
    """
    m, n = W.shape[0], B.shape[1]
    for tol in (1e-10, 1e-9):  # HiGHS occasionally calls a badly scaled instance infeasible at 1e-10
        res = linprog(np.ones(m * n), A_eq=sp.block_diag([sp.csr_matrix(B)] * m, format="csr"), b_eq=W.ravel(),
                      bounds=np.tile(np.column_stack((lo, hi)), (m, 1)), method="highs",
                      options={"primal_feasibility_tolerance": tol, "dual_feasibility_tolerance": tol})
        if res.status == 0:
            break
    assert res.status == 0, res.message
    return res.x.reshape(m, n).sum(axis=1)


def assert_kkt(B: np.ndarray, lo: np.ndarray, hi: np.ndarray, tau: np.ndarray, t: np.ndarray) -> None:
    """KKT of stage 1, independent of any solver: g = Bᵀ(Bτ − t) ≥ 0 at lower bounds, ≤ 0 at upper, 0 between.

    On an ε-active set (within 1e-9 of the range from a bound counts as on it), with g relative to its scale;
    a thruster whose range is below 1e-12 of the largest bound (hypothesis finds τ_max = 5e-324) counts as fixed.
    """
    g = B.T @ (B @ tau - t)
    tol = 1e-9 * np.linalg.norm(B, axis=0) * (np.linalg.norm(t) + np.abs(B).sum() * np.abs(hi).max() + 1)
    movable = hi - lo > 1e-12 * max(1.0, float(np.abs(hi).max()))
    near = 1e-9 * (hi - lo)
    at_lo, at_hi = movable & (tau <= lo + near), movable & (tau >= hi - near)
    inside = movable & ~at_lo & ~at_hi
    assert np.all(g[at_lo] >= -tol[at_lo]), (g, tau)
    assert np.all(g[at_hi] <= tol[at_hi]), (g, tau)
    assert np.all(np.abs(g[inside]) <= tol[inside]), (g, tau)


def objective(B: np.ndarray, tau: np.ndarray, t: np.ndarray) -> float:
    r = B @ tau - t
    return float(r @ r)


def configurations():
    for name in PROFILES:
        yield pytest.param(name, id=name)
    for n in RANDOM_N:
        yield pytest.param(n, id=f"random-N{n}")


def load_config(which) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.random.Generator]:
    if isinstance(which, str):
        p = load_profile(which)
        return np.array(p.B), np.zeros(len(p.tau_max)), p.tau_max, np.random.default_rng(len(which))
    rng = np.random.default_rng(1000 + which)
    B, tau_max = random_config(rng, which)
    return B, np.zeros(which), tau_max, rng


# --------------------------------------------------------------------------------------------------------
# the cross-check


@pytest.mark.parametrize("which", list(configurations()))
def test_exact_lexicographic_optimum_against_bvls_clarabel_and_lp(which):
    B, lo, hi, rng = load_config(which)
    T, gap = demands(rng, B, lo, hi, M)
    warm = Allocator(B, lo, hi)  # warm-started from the previous, unrelated demand
    cold = Allocator(B, lo, hi, warm_start=False)
    ref_qp = clarabel_solver(B, lo, hi)
    taus, achieved = np.empty((M, B.shape[1])), np.empty((M, 3))
    for k, t in enumerate(T):
        res = warm.solve(t)
        assert res.status == "optimal"
        tau = res.tau
        assert np.all(tau >= lo - 1e-12) and np.all(tau <= hi + 1e-12)
        assert np.allclose(res.tau_net_achieved, B @ tau, rtol=0, atol=1e-12 * (1 + np.abs(B) @ hi).max())
        assert res.residual == pytest.approx(np.linalg.norm(B @ tau - t), rel=1e-9, abs=1e-12)
        assert np.array_equal(res.saturated, tau >= hi)
        scale = max(1.0, float(t @ t))
        f = objective(B, tau, t)
        for ref in (bvls(B, lo, hi, t), ref_qp(t)):
            f_ref = objective(B, ref, t)
            assert f <= f_ref + REL * scale  # never worse than a reference
            assert abs(f - f_ref) <= REL * scale  # and the same optimum
        # outside the attainable set the residual is at least the separation u·τ_net − h(u) > 0
        assert res.residual >= gap[k] * (1 - 1e-12)
        if gap[k] == 0:  # attainable demand: met exactly
            assert res.residual <= 1e-9 * max(1.0, float(np.linalg.norm(t)))
        # warm-started equals cold-started: same residual, same total thrust, and for these generic
        # configurations (a unique LP optimum) the same τ
        res_cold = cold.solve(t)
        assert res_cold.residual == pytest.approx(res.residual, rel=1e-9, abs=1e-9 * np.sqrt(scale))
        assert res_cold.tau.sum() == pytest.approx(tau.sum(), rel=1e-9, abs=1e-9)
        assert np.allclose(res_cold.tau, tau, rtol=0, atol=1e-7 * hi.max())
        taus[k], achieved[k] = tau, res.tau_net_achieved
    least = lp_least_totals(B, lo, hi, achieved)
    totals = taus.sum(axis=1)
    assert np.all(totals <= least + LP_REL * (1 + np.abs(least)))
    assert np.all(totals >= least - LP_REL * (1 + np.abs(least)))


def test_configuration_34_never_fires_opposing_pairs_inside_the_ball():
    p = load_profile("usna-sim")
    B, hi = np.array(p.B), p.tau_max
    alloc = Allocator(B, 0.0, hi)
    rng = np.random.default_rng(34)
    U = rng.normal(size=(3000, 3))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    T = U * (0.999 * tau_bar_net(B, hi) * rng.uniform(0, 1, (3000, 1)) ** (1 / 3))
    for t in T:
        on = alloc.solve(t).tau > 1e-9 * hi
        assert not (on[0] and on[3]) and not (on[1] and on[4]) and not (on[2] and on[5]), (t, on)


def test_a_min_norm_tie_break_would_fire_opposing_pairs():
    """The test above is not vacuous: min ‖τ‖² s.t. Bτ = τ_net (Clarabel) does fire opposing pairs."""
    p = load_profile("usna-sim")
    B, hi, n = np.array(p.B), p.tau_max, 6
    s = clarabel.DefaultSettings()
    s.verbose = False
    A = sp.csc_matrix(np.vstack((B, np.eye(n), -np.eye(n))))
    rng = np.random.default_rng(5)
    fired = 0
    for _ in range(60):
        u = rng.normal(size=3)
        t = u / np.linalg.norm(u) * 0.9 * tau_bar_net(B, hi)
        solver = clarabel.DefaultSolver(sp.csc_matrix(np.eye(n)), np.zeros(n), A, np.concatenate((t, hi, np.zeros(n))),
                                        [clarabel.ZeroConeT(3), clarabel.NonnegativeConeT(2 * n)], s)
        on = np.asarray(solver.solve().x) > 1e-6
        fired += bool((on[0] and on[3]) or (on[1] and on[4]) or (on[2] and on[5]))
    assert fired >= 5


# --------------------------------------------------------------------------------------------------------
# warm start, determinism, budgets


def smooth_sequence(radius: float, m: int) -> np.ndarray:
    s = np.arange(m) * 0.1
    return 1.3 * radius * np.column_stack((np.sin(s / 7.0), np.cos(s / 11.0), np.sin(s / 5.0 + 1.0)))


@pytest.mark.parametrize("which", ["usna-sim", 24])
def test_warm_start_along_a_smooth_sequence_matches_cold_and_is_deterministic(which):
    B, lo, hi, _ = load_config(which)
    T = smooth_sequence(tau_bar_net(B, hi), 600)
    warm_a, warm_b, cold = Allocator(B, lo, hi), Allocator(B, lo, hi), Allocator(B, lo, hi, warm_start=False)
    iters_warm = iters_cold = 0
    for t in T:
        a, b, c = warm_a.solve(t), warm_b.solve(t), cold.solve(t)
        assert np.array_equal(a.tau, b.tau) and a.iterations == b.iterations  # bit for bit
        assert np.allclose(a.tau, c.tau, rtol=0, atol=1e-8 * hi.max())
        assert a.residual == pytest.approx(c.residual, rel=1e-9, abs=1e-9)
        iters_warm += a.iterations
        iters_cold += c.iterations
    assert iters_warm < iters_cold  # the warm start pays


def test_explicit_start_point_is_honoured_and_replayable():
    B, lo, hi, rng = load_config(11)
    a = Allocator(B, lo, hi)
    for _ in range(100):
        t = rng.normal(size=3) * 50
        tau0 = rng.uniform(lo - 5, hi + 5)  # anything: clipped, purified
        r1 = a.solve(t, tau0=tau0)
        r2 = Allocator(B, lo, hi).solve(t, tau0=tau0)
        assert np.array_equal(r1.tau, r2.tau)
        assert r1.residual == pytest.approx(Allocator(B, lo, hi, warm_start=False).solve(t).residual,
                                            rel=1e-9, abs=1e-9)


def test_time_budget_fallback_is_feasible_reported_and_replayable():
    B, lo, hi, rng = load_config(50)
    cut = Allocator(B, lo, hi, time_budget_s=0.0, warm_start=False, check_every=1)
    full = Allocator(B, lo, hi, warm_start=False)
    seen = set()
    for _ in range(200):
        t = rng.normal(size=3) * rng.choice([10.0, 100.0, 1000.0])
        res = cut.solve(t)
        seen.add(res.status)
        assert res.status in ("budget_exceeded", "tiebreak_budget_exceeded", "optimal")
        assert np.all(res.tau >= lo) and np.all(res.tau <= hi)
        best = full.solve(t)
        assert res.residual >= best.residual * (1 - 1e-12) - 1e-12  # a feasible point cannot beat the optimum
        if res.status == "tiebreak_budget_exceeded":  # stage 1 finished: residual-optimal
            assert res.residual_optimal and not res.optimal
            assert res.residual == pytest.approx(best.residual, rel=1e-9, abs=1e-9)
            assert res.tau.sum() >= best.tau.sum() - 1e-9 * (1 + best.tau.sum())
        # replay: the same iteration count, no clock, gives the same τ bit for bit
        replay = full.solve(t, max_iter=res.iterations)
        assert np.array_equal(replay.tau, res.tau)
    assert "budget_exceeded" in seen


def test_generous_budget_changes_nothing():
    B, lo, hi, rng = load_config("usna-openwater")
    a, b = Allocator(B, lo, hi, time_budget_s=10.0, check_every=1), Allocator(B, lo, hi)
    for t in rng.normal(size=(200, 3)) * 300:
        ra, rb = a.solve(t), b.solve(t)
        assert ra.status == "optimal" and np.array_equal(ra.tau, rb.tau)


def test_iteration_cap_is_reported_and_feasible():
    B, lo, hi, _ = load_config(30)
    a = Allocator(B, lo, hi, max_iter=2, warm_start=False)
    res = a.solve(np.array([500.0, -300.0, 200.0]))
    assert res.status == "iteration_limit" and res.iterations == 2
    assert np.all(res.tau >= lo) and np.all(res.tau <= hi)


def test_result_is_a_frozen_dataclass_with_the_documented_fields():
    p = load_profile("usna-sim")
    res = Allocator(p.B, 0.0, p.tau_max).solve(np.array([10.0, 5.0, 2.0]))
    assert isinstance(res, AllocationResult)
    assert res.tau.shape == (6,) and res.tau_net_achieved.shape == (3,) and res.saturated.dtype == bool
    assert res.status in STATUSES and res.optimal and res.residual_optimal and res.solve_time_s > 0
    with pytest.raises(AttributeError):
        res.status = "x"  # type: ignore[misc]


# --------------------------------------------------------------------------------------------------------
# degenerate input


def test_zero_demand_gives_zero_thrust():
    p = load_profile("usna-sim")
    a = Allocator(p.B, 0.0, p.tau_max)
    a.solve(np.array([20.0, -5.0, 3.0]))  # a warm start away from zero
    res = a.solve(np.zeros(3))
    assert res.status == "optimal" and np.all(res.tau == 0) and res.residual == 0


@pytest.mark.parametrize("which", ["usna-sim", 100])
def test_huge_demand_saturates_cleanly(which):
    B, lo, hi, _ = load_config(which)
    a = Allocator(B, lo, hi)
    for t in (np.array([1e9, 0, 0]), np.array([-1e9, 1e9, 1e9]), np.array([0, 0, -1e9])):
        res = a.solve(t)
        assert res.status == "optimal"
        assert np.all(res.tau >= lo) and np.all(res.tau <= hi)
        f, f_ref = objective(B, res.tau, t), objective(B, bvls(B, lo, hi, t), t)
        assert f <= f_ref + REL * (t @ t)


def test_dead_and_duplicated_thrusters():
    p = load_profile("usna-sim")
    # exact duplicates of thrusters 2 and 5, and a dead thruster (tau_max = 0) placed like thruster 1
    B = np.hstack((p.B[:, [0]], p.B, p.B[:, [1, 4]]))
    hi = np.concatenate(([0.0], p.tau_max, [25.0, 25.0]))
    lo = np.zeros(9)
    a = Allocator(B, lo, hi)
    ref_qp = clarabel_solver(B, lo, hi)
    rng = np.random.default_rng(8)
    T = rng.normal(size=(300, 3)) * 15
    achieved, totals = [], []
    for t in T:
        res = a.solve(t)
        assert res.status == "optimal" and res.tau[0] == 0.0 and not res.saturated[0]
        f = objective(B, res.tau, t)
        for ref in (bvls(B, lo, hi, t), ref_qp(t)):
            assert abs(f - objective(B, ref, t)) <= REL * max(1.0, t @ t)
        achieved.append(res.tau_net_achieved)
        totals.append(res.tau.sum())
    least = lp_least_totals(B, lo, hi, np.array(achieved))
    assert np.allclose(totals, least, rtol=LP_REL, atol=LP_REL)


def test_fixed_nonzero_thrust_and_bidirectional_bounds():
    rng = np.random.default_rng(9)
    B, _ = random_config(rng, 9)
    lo = rng.uniform(-20, 0, 9)
    hi = lo + rng.uniform(5, 30, 9)
    lo[3] = hi[3] = 4.0  # held at 4 N
    a = Allocator(B, lo, hi)
    for t in rng.normal(size=(200, 3)) * 40:
        res = a.solve(t)
        assert res.status == "optimal" and res.tau[3] == 4.0
        assert np.all(res.tau >= lo) and np.all(res.tau <= hi)
        assert abs(objective(B, res.tau, t) - objective(B, bvls(B, lo, hi, t), t)) <= REL * max(1.0, t @ t)


def test_minimal_four_thrusters():
    # forward/aft and port/starboard pairs with opposite moments: four columns summing to zero, rank 3
    B = np.array([[1.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, -1.0], [1.0, 1.0, -1.0, -1.0]])
    assert positively_spans(B, np.ones(4))
    a = Allocator(B, 0.0, 10.0)
    rng = np.random.default_rng(4)
    for t in rng.normal(size=(200, 3)) * 10:
        res = a.solve(t)
        assert abs(objective(B, res.tau, t) - objective(B, bvls(B, np.zeros(4), np.full(4, 10.0), t), t)) \
            <= REL * max(1.0, t @ t)


# --------------------------------------------------------------------------------------------------------
# bad input


def good():
    p = load_profile("usna-sim")
    return np.array(p.B), np.zeros(6), p.tau_max


@pytest.mark.parametrize(("mutate", "error", "name"), [
    (lambda B, lo, hi: (B[:2], lo, hi), ShapeError, "B"),
    (lambda B, lo, hi: (B[0], lo, hi), ShapeError, "B"),
    (lambda B, lo, hi: (B, lo[:5], hi), ShapeError, "tau_min"),
    (lambda B, lo, hi: (B, lo, hi[:, None]), ShapeError, "tau_max"),
    (lambda B, lo, hi: (np.where(np.eye(3, 6) > 0, np.nan, B), lo, hi), InputError, "B"),
    (lambda B, lo, hi: (np.where(np.eye(3, 6) > 0, np.inf, B), lo, hi), InputError, "B"),
    (lambda B, lo, hi: (B, np.full(6, np.nan), hi), InputError, "tau_min"),
    (lambda B, lo, hi: (B, lo, np.full(6, np.inf)), InputError, "tau_max"),
    (lambda B, lo, hi: (B, lo + 30.0, hi), InputError, "tau_min > tau_max"),
    (lambda B, lo, hi: (np.abs(B), lo, hi), SpanError, "B"),  # every thruster pushes forward and to starboard
    (lambda B, lo, hi: (B[:, :3], lo[:3], hi[:3]), SpanError, "B"),
    (lambda B, lo, hi: (B, lo, np.array([25, 25, 25, 0, 0, 0.0])), SpanError, "B"),
])
def test_bad_construction_names_the_argument(mutate, error, name):
    with pytest.raises(error, match=name) as info:
        Allocator(*mutate(*good()))
    assert isinstance(info.value, AsvopsError)


@pytest.mark.parametrize("options", [{"method": "simplex"}, {"time_budget_s": -1.0}, {"time_budget_s": np.nan},
                                     {"max_iter": 0}, {"check_every": 0}, {"tol": 0.0}])
def test_bad_options(options):
    with pytest.raises(InputError, match=next(iter(options))):
        Allocator(*good(), **options)


@pytest.mark.parametrize(("demand", "error"), [
    (np.zeros(4), ShapeError), (np.zeros((3, 1)), ShapeError), (5.0, ShapeError), ([1.0, 2.0], ShapeError),
    (np.array([np.nan, 0, 0]), InputError), (np.array([0, np.inf, 0]), InputError), ([0, 0, -np.inf], InputError),
])
@pytest.mark.parametrize("method", ["active_set", "bvls"])
def test_bad_demand_names_tau_net_and_keeps_the_warm_start(demand, error, method):
    a = Allocator(*good(), method=method)
    a.solve(np.array([10.0, 2.0, 1.0]))
    before = a.warm_tau
    with pytest.raises(error, match="tau_net"):
        a.solve(demand)
    assert np.array_equal(a.warm_tau, before)


def test_bad_start_point_names_tau0():
    a = Allocator(*good())
    with pytest.raises(ShapeError, match="tau0"):
        a.solve(np.zeros(3), tau0=np.zeros(5))
    with pytest.raises(InputError, match="tau0"):
        a.solve(np.zeros(3), tau0=np.full(6, np.nan))


def test_demand_may_be_a_list_a_strided_view_or_read_only_without_recompiling():
    from asvops.core.allocation import _kernel

    a = Allocator(*good())
    signatures = len(_kernel.signatures)
    base = a.solve(np.array([3.0, 1.0, 0.5]))
    assert np.array_equal(a.solve([3.0, 1.0, 0.5]).tau, base.tau)
    assert np.array_equal(a.solve(np.array([3.0, 0, 1.0, 0, 0.5])[::2]).tau, base.tau)
    frozen = np.array([3.0, 1.0, 0.5])
    frozen.setflags(write=False)
    assert np.array_equal(a.solve(frozen).tau, base.tau)
    assert np.array_equal(a.solve(np.array([3, 1, 0.5], dtype=np.float32)).tau.round(5), base.tau.round(5))
    assert len(_kernel.signatures) == signatures  # one compiled specialisation serves every input


# --------------------------------------------------------------------------------------------------------
# the reference methods behind the same API


@pytest.mark.parametrize("method", ["clarabel", "bvls"])
def test_reference_methods_agree(method):
    B, lo, hi, rng = load_config("usna-tank")
    ours, ref = Allocator(B, lo, hi), Allocator(B, lo, hi, method=method)
    T, _ = demands(rng, B, lo, hi, 150)
    for t in T:
        a, b = ours.solve(t), ref.solve(t)
        assert b.status == "optimal"
        scale = max(1.0, float(t @ t))
        assert abs(a.residual**2 - b.residual**2) <= 1e-8 * scale
        assert a.tau.sum() <= b.tau.sum() + 1e-6 * (1 + b.tau.sum())


def test_reference_method_with_a_dead_thruster():
    B, lo, hi = good()
    hi = hi.copy()
    hi[2] = 0.0
    for method in ("clarabel", "bvls"):
        res = Allocator(B, lo, hi, method=method).solve(np.array([5.0, 1.0, -1.0]))
        assert res.status == "optimal" and res.tau[2] == 0.0


# --------------------------------------------------------------------------------------------------------
# properties


@st.composite
def problems(draw):
    n = draw(st.integers(4, 12))
    # whole degrees, as profiles give them: arbitrary floats make entries of B like 1e-10, which HiGHS (the
    # oracle) silently drops (its small_matrix_value is 1e-9) and then calls feasible problems infeasible
    angle = st.integers(0, 359)
    alpha = np.radians(draw(st.lists(angle, min_size=n, max_size=n)))
    theta = np.radians(draw(st.lists(angle, min_size=n, max_size=n)))
    r = np.array(draw(st.lists(st.floats(0.1, 3.0), min_size=n, max_size=n)))
    tau_max = np.array(draw(st.lists(st.sampled_from([0.0, 1.0, 5.0, 25.0, 133.0]), min_size=n, max_size=n)))
    dup = draw(st.integers(0, n - 1))
    alpha[(dup + 1) % n], theta[(dup + 1) % n], r[(dup + 1) % n] = alpha[dup], theta[dup], r[dup]  # a duplicate
    t = np.array(draw(st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=3, max_size=3)))
    return thrust_matrix(alpha, r, theta), tau_max, t


@settings(max_examples=250)
@given(problems())
def test_kkt_and_least_total_thrust(problem):
    B, hi, t = problem
    lo = np.zeros_like(hi)
    try:
        a = Allocator(B, lo, hi)
    except SpanError:
        assert not positively_spans(B, hi)
        return
    res = a.solve(t)
    assert res.status == "optimal"
    tau = res.tau
    assert np.all(tau >= lo) and np.all(tau <= hi)
    assert_kkt(B, lo, hi, tau, t)
    # stage 2 against the LP
    least = lp_least_totals(B, lo, hi, res.tau_net_achieved[None, :])[0]
    assert tau.sum() == pytest.approx(least, rel=LP_REL, abs=LP_REL)


@settings(max_examples=200)
@given(st.integers(4, 9).flatmap(lambda n: st.tuples(
    st.lists(st.floats(0, 2 * np.pi), min_size=n, max_size=n),
    st.lists(st.floats(0, 2 * np.pi), min_size=n, max_size=n),
    st.lists(st.floats(0.0, 3.0), min_size=n, max_size=n),
    st.lists(st.floats(0.0, 200.0), min_size=n, max_size=n),
    st.lists(st.floats(-1e6, 1e6), min_size=3, max_size=3))))
def test_arbitrary_geometry_kkt_and_never_worse_than_references(data):
    """Any float geometry (tiny and huge entries alike): KKT holds and no reference finds a smaller residual.

    The references can be wrong here: scipy's BVLS stops short when a bound is tiny (τ_max = 8e-115: it
    returned ‖r‖² = 0.3556 where Clarabel and this allocator find 0.3427), and Clarabel sometimes stalls
    (InsufficientProgress) at tight tolerances, so optimality is certified by KKT, not by agreement. KKT in
    τ is only checked where the layout is not nearly degenerate (τ̄_net ≥ 1e-6 of the largest force): on a
    barely spanning layout (τ̄_net = 3e-8 N from a 1e-11 m lever) a residual-optimal τ is only determined to
    about cond(B)·eps, though ‖Bτ − τ_net‖ still is.
    """
    alpha, theta, r, hi, t = (np.array(v) for v in data)
    B, lo = thrust_matrix(alpha, r, theta), np.zeros_like(hi)
    try:
        a = Allocator(B, lo, hi)
    except SpanError:
        return
    res = a.solve(t)
    assert res.status == "optimal" and np.all(res.tau >= lo) and np.all(res.tau <= hi)
    f = objective(B, res.tau, t)
    for ref in (bvls(B, lo, hi, t), clarabel_solver(B, lo, hi, strict=False)(t)):
        assert f <= objective(B, ref, t) + REL * max(1.0, t @ t)
    if a.tau_bar_net >= 1e-6 * float(np.max(np.abs(B) * hi)):
        assert_kkt(B, lo, hi, res.tau, t)


def test_row_weights_give_the_weighted_optimum_and_report_unweighted_figures():
    """With weights w the allocator solves min ‖diag(w)(Bτ − τ_net)‖² (checked against BVLS on the weighted
    problem) and reports the physical achieved force and residual."""
    profile = load_profile("usna-openwater")
    w = np.array([1.0, 1.0, 3.0])
    alloc = Allocator(profile.B, 0.0, profile.tau_max, weights=w)
    rng = np.random.default_rng(12)
    for _ in range(300):
        t = rng.normal(scale=200.0, size=3)
        r = alloc.solve(t)
        ref = lsq_linear(w[:, None] * profile.B, w * t, bounds=(0.0, profile.tau_max), method="bvls", tol=1e-12)
        ours = np.sum((w * (profile.B @ r.tau - t)) ** 2)
        theirs = np.sum((w * (profile.B @ ref.x - t)) ** 2)
        assert ours <= theirs + 1e-9 * max(1.0, theirs)
        assert np.allclose(r.tau_net_achieved, profile.B @ r.tau, atol=1e-9)
        assert r.residual == pytest.approx(np.linalg.norm(profile.B @ r.tau - t), abs=1e-9)
    with pytest.raises(InputError, match="weights"):
        Allocator(profile.B, 0.0, profile.tau_max, weights=[1.0, 0.0, 1.0])
