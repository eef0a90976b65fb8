"""The vessel model (1)-(9) against independent restatements and physical invariants."""

import numpy as np
import pytest

from asvops.core.model import RigidBody, coriolis, drag_matrix, drag_regressor, dynamics, rotation, skew
from asvops.errors import InputError, ShapeError

rng = np.random.default_rng(7)


def random_body() -> RigidBody:
    m_u, m_v, I_r = rng.uniform(1, 300, 3)
    m_rv = rng.uniform(-0.5, 0.5) * np.sqrt(m_v * I_r)
    return RigidBody(m_u, m_v, m_rv, I_r)


def test_rotation_is_orthonormal_and_its_derivative_is_R_S():
    for psi in rng.uniform(-7, 7, 50):
        R = rotation(psi)
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-15)
        h, r = 1e-6, 0.3
        dR = (rotation(psi + h * r) - rotation(psi - h * r)) / (2 * h)
        assert np.allclose(dR, R @ skew(r), atol=1e-8)


def test_rotation_takes_bow_to_heading():
    # ψ = 90°: the bow points east, so a surge velocity moves the vessel east (NED, clockwise angles).
    assert np.allclose(rotation(np.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)


def test_coriolis_is_skew_and_does_no_work():
    for _ in range(200):
        body, nu = random_body(), rng.normal(size=3)
        C = coriolis(body, nu)
        assert np.allclose(C, -C.T, atol=0)
        assert abs(nu @ C @ nu) < 1e-9 * (1 + np.abs(nu).max() ** 2 * body.M.max())


def test_drag_regressor_matches_drag_matrix():
    for _ in range(200):
        d, nu = rng.uniform(0, 50, 10), rng.normal(scale=2, size=3)
        assert np.allclose(drag_regressor(nu) @ d, drag_matrix(d, nu) @ nu, rtol=1e-13, atol=1e-12)


def test_drag_matrix_entries_by_hand():
    d = np.arange(1.0, 11.0)  # X_u=1, Y_v=2, Y_r=3, N_v=4, N_r=5, X_uu=6, Y_vv=7, Y_vr=8, N_vv=9, N_vr=10
    nu = np.array([-2.0, 0.5, 0.25])
    expected = np.array([[1 + 6 * 2, 0, 0], [0, 2 + 7 * 0.5, 3 + 8 * 0.5], [0, 4 + 9 * 0.5, 5 + 10 * 0.5]])
    assert np.array_equal(drag_matrix(d, nu), expected)


def test_dynamics_matches_direct_formula_and_dissipates_energy():
    for _ in range(100):
        body = random_body()
        d = rng.uniform(0, 20, 10)
        x = np.concatenate((rng.normal(size=2) * 10, rng.uniform(-4, 4, 1), rng.normal(size=3)))
        tau = rng.normal(scale=30, size=3)
        xdot = dynamics(body, d, x, tau)
        nu = x[3:]
        c, s = np.cos(x[2]), np.sin(x[2])
        pdot = np.array([c * nu[0] - s * nu[1], s * nu[0] + c * nu[1], nu[2]])
        nudot = np.linalg.inv(body.M) @ (tau - coriolis(body, nu) @ nu - drag_matrix(d, nu) @ nu)
        assert np.allclose(xdot, np.concatenate((pdot, nudot)), rtol=1e-10, atol=1e-10)
        # with no thrust and no cross-coupled drag, kinetic energy ½νᵀMν can only fall: d/dt = −νᵀD(ν)ν ≤ 0
        diagonal = d * np.array([1, 1, 0, 0, 1, 1, 1, 0, 0, 1])
        free = dynamics(body, diagonal, x, np.zeros(3))
        assert nu @ body.M @ free[3:] <= 1e-9


def test_bad_arguments_are_named():
    body = RigidBody(1.0, 1.0, 0.0, 1.0)
    with pytest.raises(ShapeError, match="tau_net"):
        dynamics(body, np.zeros(10), np.zeros(6), np.zeros(2))
    with pytest.raises(InputError, match="tau_net"):
        dynamics(body, np.zeros(10), np.zeros(6), [np.nan, 0, 0])
    with pytest.raises(InputError, match="positive definite"):
        RigidBody(1.0, 1.0, 2.0, 1.0)
    with pytest.raises(InputError):
        RigidBody(-1.0, 1.0, 0.0, 1.0)
