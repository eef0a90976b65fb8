"""Thrust allocation as it is usually done, for ``asvops bench`` to set beside asvops's own: one regularised QP,

    min ‖Bτ − τ_net‖² + ε‖τ‖²   subject to   τ_min ≤ τ ≤ τ_max,   ε = :data:`REGULARISATION`,

solved by two dense active-set QP solvers, DAQP (dual active set, recursive LDLᵀ updates) and quadprog
(Goldfarb–Idnani), each through its documented Python call. Both take the problem as ½τᵀHτ + fᵀτ with
H = BᵀB + εI and f = −Bᵀτ_net (the objective above halved: the same minimiser; quadprog's a is −f). The ε‖τ‖²
term is what makes H positive definite and picks one τ among the many that reach the same force; asvops instead
takes the least total thrust among the exact minimisers (its stage 2), so the two answers differ mostly in Σ|τ|,
and in the force only by what ε‖τ‖² pulls it short.

A peer is built once per thrust configuration (H and the bounds, in the layout its solver wants);
:meth:`QPPeer.linear_terms` gives the per-demand vectors ahead of time, so that the timed call is
:meth:`QPPeer.solve` alone. Nothing here times or prints: :mod:`asvops.cli.bench` does.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

REGULARISATION = 1e-6
"""ε of the regularised QP: small enough not to move the force noticeably, large enough to make H definite."""


class QPPeer(Protocol):
    """One QP solver set up for one thrust configuration."""

    name: str  # the row's label and the solver's Python package

    def linear_terms(self, demands: np.ndarray) -> np.ndarray:
        """The solver's linear-term vector for each demand τ_net (rows of ``demands``, shape (m, 3)): (m, N)."""

    def solve(self, q: np.ndarray) -> object:
        """The solver's own call on one row of :meth:`linear_terms`, its raw answer (the part to time)."""

    def solution(self, raw: object) -> np.ndarray | None:
        """τ from :meth:`solve`'s raw answer, or None when the solver did not report an optimum."""


def _hessian(B: np.ndarray, eps: float) -> np.ndarray:
    return np.ascontiguousarray(B.T @ B + eps * np.eye(B.shape[1]))


class DaqpPeer:
    """``daqp.solve(H, f, A, bupper, blower, sense)`` with every constraint a simple bound: A has no rows, so
    bupper and blower (length N) bound τ itself."""

    name = "daqp"

    @staticmethod
    def load() -> object:
        """The package (ImportError when it is not installed)."""
        import daqp

        return daqp

    def __init__(self, B: np.ndarray, tau_min: np.ndarray, tau_max: np.ndarray, eps: float = REGULARISATION) -> None:
        n = B.shape[1]
        self._call = self.load().solve
        self._B = np.ascontiguousarray(B, dtype=np.float64)
        self._H = _hessian(self._B, eps)
        self._A = np.zeros((0, n))
        self._upper = np.array(tau_max, dtype=np.float64)
        self._lower = np.array(tau_min, dtype=np.float64)
        self._sense = np.zeros(n, dtype=np.intc)  # 0: an inequality, not in the starting working set

    def linear_terms(self, demands: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(-(demands @ self._B))

    def solve(self, q: np.ndarray) -> object:
        return self._call(self._H, q, self._A, self._upper, self._lower, self._sense)

    def solution(self, raw: object) -> np.ndarray | None:
        x, _, exitflag, _ = raw  # type: ignore[misc]
        return np.asarray(x) if exitflag == 1 else None  # 1: optimal (2, "soft optimal", needs soft constraints)


class QuadprogPeer:
    """``quadprog.solve_qp(G, a, C, b, meq)``: min ½τᵀGτ − aᵀτ subject to Cᵀτ ≥ b, so a = Bᵀτ_net and the bounds
    are the 2N columns of C = [I, −I] with b = [τ_min, −τ_max], meq = 0 (no equalities)."""

    name = "quadprog"

    @staticmethod
    def load() -> object:
        """The package (ImportError when it is not installed)."""
        import quadprog

        return quadprog

    def __init__(self, B: np.ndarray, tau_min: np.ndarray, tau_max: np.ndarray, eps: float = REGULARISATION) -> None:
        n = B.shape[1]
        self._call = self.load().solve_qp
        self._B = np.ascontiguousarray(B, dtype=np.float64)
        self._G = _hessian(self._B, eps)
        self._C = np.ascontiguousarray(np.hstack((np.eye(n), -np.eye(n))))
        self._b = np.concatenate((np.asarray(tau_min, dtype=np.float64), -np.asarray(tau_max, dtype=np.float64)))

    def linear_terms(self, demands: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(demands @ self._B)

    def solve(self, q: np.ndarray) -> object:
        try:
            return self._call(self._G, q, self._C, self._b, 0)
        except ValueError:  # how quadprog reports "no solution" or a G it cannot factorise
            return None

    def solution(self, raw: object) -> np.ndarray | None:
        return None if raw is None else np.asarray(raw[0])  # type: ignore[index]


PEERS: tuple[type[DaqpPeer | QuadprogPeer], ...] = (DaqpPeer, QuadprogPeer)


def available_peers() -> tuple[list[type[DaqpPeer | QuadprogPeer]], list[str]]:
    """The peers whose package imports here, and the names of those whose package does not."""
    found, missing = [], []
    for peer in PEERS:
        try:
            peer.load()
        except ImportError:
            missing.append(peer.name)
        else:
            found.append(peer)
    return found, missing
