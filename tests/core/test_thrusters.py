"""Thruster geometry and capability, checked against independent constructions (cross products, an LP)."""

import numpy as np
import pytest

from asvops.core import thrusters
from asvops.core.thrusters import (PURE_AXES, FailureCase, positively_spans, reach, single_failures, support,
                                   tau_bar_net, thrust_matrix, worst_case)
from asvops.errors import InputError, ShapeError

rng = np.random.default_rng(11)
CONFIG_34 = (np.radians([10, 75, 100, 180, 250, 272]), [1.4, 0.87, 0.57, 1.7, 0.87, 0.57],
             np.radians([190, 205, 275, 17, 125, 94]))


def test_B_is_force_and_moment_r_cross_F():
    alpha, r, theta = rng.uniform(-np.pi, np.pi, 20), rng.uniform(0, 3, 20), rng.uniform(-np.pi, np.pi, 20)
    B = thrust_matrix(alpha, r, theta)
    for i in range(20):
        pos = r[i] * np.array([np.cos(theta[i]), np.sin(theta[i]), 0.0])
        force = np.array([np.cos(alpha[i]), np.sin(alpha[i]), 0.0])
        assert np.allclose(B[:, i], [force[0], force[1], np.cross(pos, force)[2]], atol=1e-15)


def test_B_of_configuration_34_first_column():
    B = thrust_matrix(*CONFIG_34)
    # thruster 1 sits nearly astern on the centreline pushing 10° to starboard of the bow: a small moment
    assert np.allclose(B[:, 0], [np.cos(np.radians(10)), np.sin(np.radians(10)),
                                 1.4 * np.sin(np.radians(10 - 190))], atol=1e-15)


def random_spanning(n: int) -> tuple[np.ndarray, np.ndarray]:
    while True:
        B = thrust_matrix(rng.uniform(0, 2 * np.pi, n), rng.uniform(0.2, 3, n), rng.uniform(0, 2 * np.pi, n))
        tau_max = rng.uniform(1, 100, n)
        if positively_spans(B, tau_max):
            return B, tau_max


@pytest.mark.parametrize("n", [4, 6, 9, 15])
def test_tau_bar_net_equals_the_lp_inscribed_radius(n):
    for _ in range(5):
        B, tau_max = random_spanning(n)
        radius = tau_bar_net(B, tau_max)
        # the nearest facet: its normal direction is where the LP reach is smallest
        i, j = np.triu_indices(n, 1)
        normals = np.cross(B[:, i].T, B[:, j].T)
        normals = normals[np.linalg.norm(normals, axis=1) > 1e-9]
        normals = np.vstack((normals, -normals))
        dist = [support(B, tau_max, u) / np.linalg.norm(u) for u in normals]
        u_min = normals[int(np.argmin(dist))]
        assert reach(B, tau_max, u_min) == pytest.approx(radius, rel=1e-7, abs=1e-9)
        # and no direction reaches less far than the inscribed radius
        for u in rng.normal(size=(40, 3)):
            assert reach(B, tau_max, u) >= radius * (1 - 1e-7)


def test_support_is_the_lp_maximum():
    B, tau_max = random_spanning(7)
    from scipy.optimize import linprog

    for n in rng.normal(size=(20, 3)):
        res = linprog(-(n @ B), bounds=list(zip(np.zeros(7), tau_max)), method="highs")
        assert support(B, tau_max, n) == pytest.approx(-res.fun, rel=1e-9, abs=1e-9)


def test_positive_span_verdicts():
    assert positively_spans(thrust_matrix(*CONFIG_34), 25.0)
    B3 = thrust_matrix(np.radians([0, 120, 240]), [1, 1, 1], np.radians([0, 120, 240]))
    assert not positively_spans(B3)  # three thrusters can never positively span R³
    forward = thrust_matrix(np.radians([0, 10, -10, 5]), [1, 1, 1, 1], np.radians([90, 270, 180, 0]))
    assert not positively_spans(forward)  # nothing pushes astern
    pure_force = thrust_matrix(np.radians([0, 90, 180, 270]), [0, 0, 0, 0], [0, 0, 0, 0])
    assert not positively_spans(pure_force)  # all at the centre: no moment at all


def strictly_positive_null_vector(B: np.ndarray) -> bool:
    """Independent oracle: columns positively span R³ iff rank 3 and some τ > 0 (every entry) has Bτ = 0."""
    from scipy.optimize import linprog

    n = B.shape[1]
    if np.linalg.matrix_rank(B) < 3:
        return False
    # max s s.t. Bτ = 0, s ≤ τ_i ≤ 1
    c = np.zeros(n + 1)
    c[-1] = -1
    A_ub = np.hstack((-np.eye(n), np.ones((n, 1))))
    res = linprog(c, A_ub=A_ub, b_ub=np.zeros(n), A_eq=np.hstack((B, np.zeros((3, 1)))), b_eq=np.zeros(3),
                  bounds=[(0, 1)] * n + [(None, None)], method="highs")
    return res.x[-1] > 1e-9


@pytest.mark.parametrize("n", [3, 4, 5, 6, 8])
def test_positive_span_agrees_with_the_null_vector_oracle(n):
    verdicts = set()
    for _ in range(60):
        B = thrust_matrix(rng.uniform(0, 2 * np.pi, n), rng.uniform(0.2, 3, n), rng.uniform(0, 2 * np.pi, n))
        expected = strictly_positive_null_vector(B)
        verdicts.add(expected)
        assert positively_spans(B) == expected
    assert n == 3 or verdicts == {True, False}  # both verdicts were exercised


def test_losing_thrusters_of_configuration_34():
    B = thrust_matrix(*CONFIG_34)
    for dead in range(6):
        tau_max = np.full(6, 25.0)
        tau_max[dead] = 0.0
        alive = np.delete(B, dead, axis=1)
        assert positively_spans(B, tau_max) == strictly_positive_null_vector(alive)
        assert (tau_bar_net(B, tau_max) > 1e-9) == strictly_positive_null_vector(alive)


def test_tau_bar_net_scales_with_tau_max_and_ignores_dead_duplicates():
    B = thrust_matrix(*CONFIG_34)
    assert tau_bar_net(B, 50.0) == pytest.approx(2 * tau_bar_net(B, 25.0), rel=1e-12)
    B_dup = np.hstack((B, B[:, :1]))
    assert tau_bar_net(B_dup, [25] * 6 + [0]) == pytest.approx(tau_bar_net(B, 25.0), rel=1e-12)


def test_bad_arguments():
    B = thrust_matrix(*CONFIG_34)
    with pytest.raises(ShapeError, match="tau_max"):
        tau_bar_net(B, [1, 2, 3])
    with pytest.raises(InputError, match="tau_min > tau_max"):
        tau_bar_net(B, 1.0, tau_min=2.0)
    with pytest.raises(ShapeError, match="B"):
        tau_bar_net(np.zeros((2, 6)), 1.0)
    with pytest.raises(InputError, match="direction"):
        reach(B, 25.0, np.zeros(3))
    with pytest.raises(InputError, match="alpha"):
        thrust_matrix([np.nan], [1.0], [0.0])


# ---- single failures (DP class 2 worst-case failure), against an LP written here from scratch ----

def lp_reach(B: np.ndarray, tau_max: np.ndarray, u: np.ndarray) -> float:
    """max s s.t. B τ = s·u, 0 ≤ τ ≤ τ_max, u normalised; every thruster a variable, a dead one in [0, 0]."""
    from scipy.optimize import linprog

    n = B.shape[1]
    u = np.asarray(u, dtype=float) / np.linalg.norm(u)
    c = np.zeros(n + 1)
    c[-1] = -1.0
    res = linprog(c, A_eq=np.hstack((B, -u[:, None])), b_eq=np.zeros(3),
                  bounds=[(0.0, float(t)) for t in tau_max] + [(0.0, None)], method="highs")
    assert res.status == 0, res.message
    return float(res.x[-1])


def facet_normals(B: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """±(B_j × B_k) over the surviving pairs: a zonotope's facet normals are among them, so the inscribed ball touches
    the boundary along one of them and the LP reach there is the inscribed radius exactly."""
    Ba = B[:, alive]
    j, k = np.triu_indices(Ba.shape[1], 1)
    normals = np.cross(Ba[:, j].T, Ba[:, k].T)
    normals = normals[np.linalg.norm(normals, axis=1) > 1e-9]
    return np.vstack((normals, -normals))


def cube_grid(k: int) -> tuple[np.ndarray, float]:
    """Directions through a (k+1)×(k+1) grid on each face of the cube [−1, 1]³, and their covering angle θ_max:
    every unit vector is within θ_max of one of them. A direction meets some face z = ±1 (or x, y) at a point
    within h/√2 (h = 2/k) of a grid node, and a segment of length d on a plane at distance ≥ 1 from the origin
    subtends at most 2·atan(d/2) ≤ d, so θ_max ≤ √2/k."""
    g = np.linspace(-1.0, 1.0, k + 1)
    a, b = (m.ravel() for m in np.meshgrid(g, g))
    one = np.ones_like(a)
    faces = [np.column_stack(cols) for sign in (1.0, -1.0)
             for cols in ((sign * one, a, b), (a, sign * one, b), (a, b, sign * one))]
    return np.vstack(faces), np.sqrt(2.0) / k


def check_case_against_lp(B, tau_max, case, n_random=30):
    left = np.array(tau_max, dtype=float)
    left[list(case.lost)] = 0.0
    alive = left > 0
    scale = float(np.max(left)) if np.any(alive) else 1.0
    for key, u in PURE_AXES:
        assert case.max_pure[key] == pytest.approx(lp_reach(B, left, np.array(u)), rel=1e-7, abs=1e-8 * scale), key
    # τ̄_net is the inscribed radius: no direction reaches less far, and the nearest facet's normal reaches exactly it
    random_dirs = rng.normal(size=(n_random, 3))
    reaches = np.array([lp_reach(B, left, u) for u in np.vstack((random_dirs, facet_normals(B, alive)))])
    assert np.all(reaches >= case.tau_bar_net - 1e-7 * scale)
    assert reaches.min() == pytest.approx(case.tau_bar_net, rel=1e-7, abs=1e-8 * scale)
    assert case.positive_span == strictly_positive_null_vector(B[:, alive])
    assert case.positive_span == (reaches.min() > 1e-7 * scale)
    if not case.positive_span:
        assert case.tau_bar_net == 0.0


def random_groups(n: int) -> dict[str, tuple[int, ...]]:
    groups = {f"thruster {i}": (i,) for i in range(n)}
    for c, start in enumerate(range(0, n, 2)):
        groups[f"controller {c}"] = tuple(range(start, min(start + 2, n)))
    return groups


@pytest.mark.parametrize("n, repeats", [(5, 2), (6, 2), (8, 1)])
def test_single_failures_match_an_independent_lp(n, repeats):
    verdicts = set()
    for _ in range(repeats):
        B, tau_max = random_spanning(n)
        groups = random_groups(n)
        cases = single_failures(B, tau_max, groups)
        assert [c.name for c in cases] == list(groups)
        assert [c.lost for c in cases] == [tuple(sorted(g)) for g in groups.values()]
        for case in cases:
            check_case_against_lp(B, tau_max, case)
            verdicts.add(case.positive_span)
    assert verdicts == {True, False} or n == 8  # both verdicts were exercised (eight rarely break on one loss)


def test_pure_maxima_match_the_lp_on_many_random_failures():
    # the closed form (where the ray leaves the zonotope) against the LP, on random geometries: some thrusters
    # pushing exactly along or across the hull, others mounted on the centre line, so that facets parallel to a
    # pure axis (n·u = 0) and thrusters without moment are exercised; some sets that do not span R³ positively
    gen = np.random.default_rng(2026)
    for _ in range(150):
        n = int(gen.integers(3, 11))
        alpha = gen.uniform(0, 2 * np.pi, n)
        snap = gen.random(n) < 0.4
        alpha[snap] = np.radians(90.0) * gen.integers(0, 4, int(snap.sum()))
        theta = gen.uniform(0, 2 * np.pi, n)
        theta[gen.random(n) < 0.2] = 0.0
        B = thrust_matrix(alpha, gen.uniform(0.2, 3, n), theta)
        tau_max = gen.uniform(1, 100, n)
        lost = tuple(sorted(gen.choice(n, int(gen.integers(1, n)), replace=False).tolist()))
        (case,) = single_failures(B, tau_max, {"loss": lost})
        left = tau_max.copy()
        left[list(lost)] = 0.0
        for key, u in PURE_AXES:
            assert case.max_pure[key] == pytest.approx(lp_reach(B, left, np.array(u)), rel=1e-7, abs=1e-7), key


def usna_sim_groups() -> dict[str, tuple[int, ...]]:
    return {**{f"thruster T{i + 1}": (i,) for i in range(6)}, "controller 0": (0, 1), "controller 1": (2, 3),
            "controller 2": (4, 5)}


def test_single_failures_of_usna_sim_match_the_lp():
    from asvops.profiles import load_profile

    profile = load_profile("usna-sim")
    cases = single_failures(profile.B, profile.tau_max, usna_sim_groups())
    for case in cases:
        check_case_against_lp(profile.B, profile.tau_max, case, n_random=60)
    by_name = {c.name: c for c in cases}
    # losing T1 or T6 alone breaks Assumption 4 (and so do their controllers); of the losses that keep it, T2
    # leaves the least (0.73 N of 10.40 N), less than losing its neighbours T3 and T4 together (controller 1)
    assert [c.name for c in cases if not c.positive_span] == ["thruster T1", "thruster T6", "controller 0",
                                                              "controller 2"]
    assert by_name["thruster T2"].tau_bar_net == pytest.approx(0.7317, abs=1e-4)
    assert by_name["controller 1"].tau_bar_net == pytest.approx(1.2538, abs=1e-4)
    assert by_name["thruster T3"].tau_bar_net == pytest.approx(profile.tau_bar_net, rel=1e-12)  # T3 is slack
    assert worst_case(cases).name == "thruster T1"
    assert worst_case(c for c in cases if c.positive_span).name == "thruster T2"


def test_tau_bar_net_after_a_failure_is_bracketed_by_a_direction_grid():
    """Sampled directions alone: r ≤ min over the grid ≤ r / cos θ_max, since the nearest facet's half-space
    {x : u*·x ≤ r} bounds every ray at angle θ from u* at r / cos θ."""
    from asvops.profiles import load_profile

    profile = load_profile("usna-sim")
    dirs, theta_max = cube_grid(6)  # 294 directions, θ_max ≤ 0.236 rad: brackets within 2.9 %
    cases = {c.name: c for c in single_failures(profile.B, profile.tau_max, usna_sim_groups())}
    for name in ("thruster T2", "controller 1"):
        case = cases[name]
        left = profile.tau_max.copy()
        left[list(case.lost)] = 0.0
        sampled = min(lp_reach(profile.B, left, u) for u in dirs)
        assert case.tau_bar_net * (1 - 1e-7) <= sampled <= case.tau_bar_net / np.cos(theta_max)


def test_losing_any_thruster_of_a_minimal_set_breaks_the_span():
    B = thrust_matrix(np.radians([45, 315, 135, 225]), [1, 1, 1, 1], np.radians([0, 0, 180, 180]))
    assert positively_spans(B, 10.0)
    cases = single_failures(B, 10.0, {f"thruster {i}": [i] for i in range(4)})
    assert [c.positive_span for c in cases] == [False] * 4
    assert [c.tau_bar_net for c in cases] == [0.0] * 4
    for case in cases:
        check_case_against_lp(B, np.full(4, 10.0), case)
    assert worst_case(cases) is cases[0]  # all tied at zero: the first


def test_losing_more_never_leaves_more():
    B, tau_max = random_spanning(7)
    groups = {**{f"t{i}": (i,) for i in range(7)}, "c01": (0, 1), "c23": (2, 3), "c456": (4, 5, 6)}
    cases = {c.name: c for c in single_failures(B, tau_max, groups)}
    for ctrl, members in (("c01", (0, 1)), ("c23", (2, 3)), ("c456", (4, 5, 6))):
        for i in members:
            assert cases[ctrl].tau_bar_net <= cases[f"t{i}"].tau_bar_net + 1e-9
            for key in cases[ctrl].max_pure:
                assert cases[ctrl].max_pure[key] <= cases[f"t{i}"].max_pure[key] + 1e-7


def test_single_failures_solve_lps_only_for_survivors_without_rank_3(monkeypatch):
    calls = []
    real = thrusters.linprog

    def counting(c, **kw):
        calls.append(len(c))
        return real(c, **kw)

    monkeypatch.setattr(thrusters, "linprog", counting)
    B = thrust_matrix(*CONFIG_34)
    single_failures(B, 25.0, usna_sim_groups())
    assert calls == []  # every survivor set has rank 3: the pure maxima come from the facet normals
    # losing four of six leaves two columns (rank 2, a flat set): six LPs with 2 τ and t as variables
    cases = single_failures(B, 25.0, {"four": (0, 1, 2, 3)})
    assert calls == [3] * 6
    check_case_against_lp(B, np.full(6, 25.0), cases[0])


def test_worst_case_is_the_smallest_tau_bar_net_first_of_equals():
    def case(name, radius):
        return FailureCase(name, (0,), radius > 0, radius, *([1.0] * 6))

    cases = [case("a", 3.0), case("b", 1.0), case("c", 1.0), case("d", 2.0)]
    assert worst_case(cases).name == "b"
    assert worst_case(iter(cases)).name == "b"
    assert worst_case([case("a", 1.0 + 1e-13), case("b", 1.0), case("c", 5.0)]).name == "a"  # rounding is a tie
    assert worst_case([case("a", 1.0 + 1e-6), case("b", 1.0), case("c", 5.0)]).name == "b"
    assert case("a", 3.0).max_pure == {key: 1.0 for key, _ in PURE_AXES}
    with pytest.raises(InputError, match="cases"):
        worst_case([])


def test_single_failures_bad_arguments():
    B = thrust_matrix(*CONFIG_34)
    with pytest.raises(ShapeError, match="B"):
        single_failures(np.zeros((2, 6)), 25.0, {"x": (0,)})
    with pytest.raises(ShapeError, match="tau_max"):
        single_failures(B, [25.0] * 5, {"x": (0,)})
    with pytest.raises(InputError, match=r"groups\['x'\].*out of range"):
        single_failures(B, 25.0, {"x": (6,)})
    with pytest.raises(InputError, match=r"groups\['x'\].*out of range"):
        single_failures(B, 25.0, {"x": (-1,)})
    with pytest.raises(InputError, match=r"groups\['x'\].*no thruster"):
        single_failures(B, 25.0, {"x": ()})
    with pytest.raises(InputError, match=r"groups\['x'\].*not a thruster index"):
        single_failures(B, 25.0, {"x": (1.5,)})
    with pytest.raises(InputError, match=r"groups\['x'\]"):
        single_failures(B, 25.0, {"x": 3})
    with pytest.raises(InputError, match="groups"):
        single_failures(B, 25.0, [(0,)])
    assert single_failures(B, 25.0, {}) == ()
    assert single_failures(B, 25.0, {"x": (np.int64(2), 2)})[0].lost == (2,)
