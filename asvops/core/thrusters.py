"""Thruster geometry and capability: B from (4)-(5), Assumption 4, τ̄_net by (26), attainable-set queries.

The attainable set of net forces is the zonotope  A = {B τ : τ_min ≤ τ ≤ τ_max}  (usually τ_min = 0). Its
support function in a direction n is closed form, h(n) = Σ_i max(n·B_i τ_max_i, n·B_i τ_min_i), and its facet
normals are the cross products B_j × B_k, which is what (26) uses.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linprog

from asvops.core._checks import as_array
from asvops.errors import InputError

_PARALLEL_TOL = 1e-12


def thrust_matrix(alpha: np.ndarray, r: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """B ∈ R^{3×N} of (4)-(5) from push angles α_i, polar radii r_i and polar angles θ_i (radians, metres).

    B_i = [cos α_i, sin α_i, −r_i sin θ_i cos α_i + r_i cos θ_i sin α_i]  (moment = r × force, about down)
    """
    alpha = as_array(alpha, "alpha", (None,))
    n = alpha.shape[0]
    r = as_array(r, "r", (n,))
    theta = as_array(theta, "theta", (n,))
    ca, sa = np.cos(alpha), np.sin(alpha)
    return np.vstack((ca, sa, r * (np.cos(theta) * sa - np.sin(theta) * ca)))


def _check_bounds(B: np.ndarray, tau_max: object, tau_min: object | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    B = as_array(B, "B", (3, None))
    n = B.shape[1]
    tmax = as_array(np.broadcast_to(np.asarray(tau_max, dtype=float), (n,)) if np.ndim(tau_max) == 0 else tau_max, "tau_max", (n,))
    tmin = np.zeros(n) if tau_min is None else as_array(
        np.broadcast_to(np.asarray(tau_min, dtype=float), (n,)) if np.ndim(tau_min) == 0 else tau_min, "tau_min", (n,))
    if np.any(tmin > tmax):
        bad = np.flatnonzero(tmin > tmax)
        raise InputError(f"tau_min > tau_max for thrusters {bad.tolist()}: {tmin[bad].tolist()} > {tmax[bad].tolist()}")
    return B, tmax, tmin


def support(B: np.ndarray, tau_max: object, n: np.ndarray, tau_min: object | None = None) -> float:
    """h(n) = max over the attainable set of n·(B τ): how far the set reaches along n (times ‖n‖)."""
    B, tmax, tmin = _check_bounds(B, tau_max, tau_min)
    s = as_array(n, "n", (3,)) @ B
    return float(np.sum(np.maximum(s * tmax, s * tmin)))


def tau_bar_net(B: np.ndarray, tau_max: object, tau_min: object | None = None) -> float:
    """τ̄_net of (26): the radius of the largest ball about the origin inside the attainable set.

    τ̄_net = min over facet normals n = B_j × B_k ≠ 0 of h(n)/‖n‖ − (the origin's offset, zero when τ_min = 0),
    clipped at zero: 0 means the origin is on the boundary, i.e. the thrusters do not positively span R³.
    """
    B, tmax, tmin = _check_bounds(B, tau_max, tau_min)
    active = tmax > tmin
    Ba = B[:, active]
    k = Ba.shape[1]
    if k < 3:
        return 0.0
    j_idx, k_idx = np.triu_indices(k, 1)
    normals = np.cross(Ba[:, j_idx].T, Ba[:, k_idx].T)
    norms = np.linalg.norm(normals, axis=1)
    keep = norms > _PARALLEL_TOL * max(1.0, float(np.max(np.abs(Ba))) ** 2)
    if not np.any(keep):
        return 0.0
    normals = normals[keep] / norms[keep, None]
    s = normals @ B
    up = np.maximum(s * tmax, s * tmin).sum(axis=1)  # h(n)
    down = np.maximum(-s * tmax, -s * tmin).sum(axis=1)  # h(−n)
    return max(0.0, float(min(up.min(), down.min())))


def positively_spans(B: np.ndarray, tau_max: object | None = None, *, rtol: float = 1e-9) -> bool:
    """Assumption 4: the columns of B (those that can push, τ_max > 0) positively span R³."""
    B = as_array(B, "B", (3, None))
    tmax = np.ones(B.shape[1]) if tau_max is None else tau_max
    radius = tau_bar_net(B, tmax)
    scale = float(np.max(np.abs(B) * np.broadcast_to(tmax, (B.shape[1],)))) if B.size else 0.0
    return radius > rtol * max(scale, 1e-300)


def reach(B: np.ndarray, tau_max: object, direction: np.ndarray, tau_min: object | None = None) -> float:
    """The largest t ≥ 0 with t·u attainable, u = direction/‖direction‖: an LP, max t s.t. B τ = t u, bounds.

    For the capability polar and the largest pure surge, sway and yaw forces. Independent of (26), so it is
    also the oracle τ̄_net is tested against.
    """
    B, tmax, tmin = _check_bounds(B, tau_max, tau_min)
    u = as_array(direction, "direction", (3,))
    norm = float(np.linalg.norm(u))
    if norm == 0.0:
        raise InputError("direction: must be non-zero")
    u = u / norm
    n = B.shape[1]
    # variables [τ_1 … τ_N, t]; maximise t
    c = np.zeros(n + 1)
    c[-1] = -1.0
    A_eq = np.hstack((B, -u[:, None]))
    bounds = [(float(lo), float(hi)) for lo, hi in zip(tmin, tmax)] + [(0.0, None)]
    res = linprog(c, A_eq=A_eq, b_eq=np.zeros(3), bounds=bounds, method="highs")
    if res.status != 0:
        raise InputError(f"reach: the LP failed ({res.message})")
    return float(res.x[-1])


def capability_polar(B: np.ndarray, tau_max: object, n_directions: int = 72) -> tuple[np.ndarray, np.ndarray]:
    """Attainable horizontal force magnitude at zero moment, per direction (radians from the bow, clockwise)."""
    phi = np.linspace(0.0, 2.0 * math.pi, n_directions, endpoint=False)
    mags = np.array([reach(B, tau_max, np.array([math.cos(p), math.sin(p), 0.0])) for p in phi])
    return phi, mags
