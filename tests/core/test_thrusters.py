"""Thruster geometry and capability, checked against independent constructions (cross products, an LP)."""

import numpy as np
import pytest

from asvops.core.thrusters import positively_spans, reach, support, tau_bar_net, thrust_matrix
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
