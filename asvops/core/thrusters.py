"""Thruster geometry and capability: B from (4)-(5), Assumption 4, τ̄_net by (26), attainable-set queries.

The attainable set of net forces is the zonotope  A = {B τ : τ_min ≤ τ ≤ τ_max}  (usually τ_min = 0). Its
support function in a direction n is closed form, h(n) = Σ_i max(n·B_i τ_max_i, n·B_i τ_min_i), and its facet
normals are the cross products B_j × B_k, which is what (26) uses.

Single failures (the "worst-case failure" of a DP class 2 consequence analysis): losing a set L of thrusters
(one thruster, or every thruster of one motor controller) sets τ_max_i = 0 for i ∈ L; the attainable set shrinks
to A_L = {B τ : 0 ≤ τ ≤ τ_max, τ_i = 0 for i ∈ L}, and :func:`single_failures` reports, per failure,
Assumption 4, τ̄_net (26) and the largest pure forces of A_L.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from asvops.core._checks import as_array
from asvops.errors import InputError

_PARALLEL_TOL = 1e-12


def linprog(*args, **kwargs):
    """:func:`scipy.optimize.linprog`, imported on the first LP: every profile load imports this module (the mock
    vessel's too, which never solves one), and scipy.optimize alone takes a third of a second to import."""
    from scipy.optimize import linprog as solve

    return solve(*args, **kwargs)


#: The six pure force and moment directions (body frame: forward, starboard, clockwise seen from above), keyed as
#: ``asvops profile check`` reports them. The value along each is the largest pure force (moment) the set reaches.
PURE_AXES: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("surge_forward_N", (1.0, 0.0, 0.0)),
    ("surge_aft_N", (-1.0, 0.0, 0.0)),
    ("sway_starboard_N", (0.0, 1.0, 0.0)),
    ("sway_port_N", (0.0, -1.0, 0.0)),
    ("yaw_clockwise_Nm", (0.0, 0.0, 1.0)),
    ("yaw_anticlockwise_Nm", (0.0, 0.0, -1.0)),
)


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
    return _spans(B, tmax, tau_bar_net(B, tmax), rtol)


def _spans(B: np.ndarray, tmax: object, radius: float, rtol: float = 1e-9) -> bool:
    """The verdict of :func:`positively_spans` from an already computed τ̄_net ``radius``."""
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
    return _reach(B, tmax, tmin, u / norm)


def _reach(B: np.ndarray, tmax: np.ndarray, tmin: np.ndarray, u: np.ndarray) -> float:
    """The LP of :func:`reach` on checked arguments, ``u`` a unit vector. Thrusters with τ_min = τ_max are
    constants, not variables: a dead one (both 0) drops out, which keeps the failure analysis's LPs small."""
    fixed = tmin == tmax
    offset = B[:, fixed] @ tmax[fixed]
    B, tmax, tmin = B[:, ~fixed], tmax[~fixed], tmin[~fixed]
    n = B.shape[1]
    # variables [τ_1 … τ_N, t]; maximise t
    c = np.zeros(n + 1)
    c[-1] = -1.0
    A_eq = np.hstack((B, -u[:, None]))
    bounds = [(float(lo), float(hi)) for lo, hi in zip(tmin, tmax)] + [(0.0, None)]
    res = linprog(c, A_eq=A_eq, b_eq=-offset, bounds=bounds, method="highs")
    if res.status != 0:
        raise InputError(f"reach: the LP failed ({res.message})")
    return max(0.0, float(res.x[-1]))  # t ≥ 0 is a bound: this only turns HiGHS's −0.0 into 0.0


def _pure_reaches(B: np.ndarray, tmax: np.ndarray, axes: list[np.ndarray]) -> list[float] | None:
    """:func:`reach` along each unit vector of ``axes`` with τ_min = 0, closed form: where the ray t·u leaves the
    zonotope A. A full-dimensional A is the intersection of its facets' half-spaces n·x ≤ h(n), and its facet
    normals are among ±(B_j × B_k), so (the origin being in A) the ray leaves it at min h(n)/(n·u) over those
    with n·u > 0. None when the surviving columns do not have rank 3 (a flat A has no such facets in its plane):
    the caller solves the LP instead."""
    alive = tmax > 0.0
    Ba = B[:, alive]
    if Ba.shape[1] < 3 or np.linalg.matrix_rank(Ba) < 3:
        return None
    j_idx, k_idx = np.triu_indices(Ba.shape[1], 1)
    normals = np.cross(Ba[:, j_idx].T, Ba[:, k_idx].T)
    norms = np.linalg.norm(normals, axis=1)
    keep = norms > _PARALLEL_TOL * max(1.0, float(np.max(np.abs(Ba))) ** 2)
    normals = normals[keep] / norms[keep, None]
    normals = np.vstack((normals, -normals))
    h = np.maximum(normals @ B * tmax, 0.0).sum(axis=1)
    reaches = []
    for u in axes:
        along = normals @ u
        out = along > 1e-12  # a facet parallel to u (n·u = 0 up to rounding) does not stop the ray
        reaches.append(max(0.0, float(np.min(h[out] / along[out]))))
    return reaches


def capability_polar(B: np.ndarray, tau_max: object, n_directions: int = 72) -> tuple[np.ndarray, np.ndarray]:
    """Attainable horizontal force magnitude at zero moment, per direction (radians from the bow, clockwise)."""
    phi = np.linspace(0.0, 2.0 * math.pi, n_directions, endpoint=False)
    mags = np.array([reach(B, tau_max, np.array([math.cos(p), math.sin(p), 0.0])) for p in phi])
    return phi, mags


@dataclass(frozen=True)
class FailureCase:
    """What is left after one failure takes out the thrusters ``lost`` (their τ_max set to 0).

    ``positive_span``: Assumption 4 for the survivors. ``tau_bar_net``: τ̄_net (26) of the survivors, the radius of
    the largest ball about the origin inside A_L (0.0 when they no longer positively span R³). The six ``surge_*``,
    ``sway_*``, ``yaw_*`` are the largest pure forces (N) and moments (N·m) of A_L along :data:`PURE_AXES`.
    """

    name: str
    lost: tuple[int, ...]
    positive_span: bool
    tau_bar_net: float
    surge_forward: float
    surge_aft: float
    sway_starboard: float
    sway_port: float
    yaw_clockwise: float
    yaw_anticlockwise: float

    @property
    def max_pure(self) -> dict[str, float]:
        """The six pure maxima keyed as :data:`PURE_AXES` (``surge_forward_N`` … ``yaw_anticlockwise_Nm``)."""
        return {key: getattr(self, key.rsplit("_", 1)[0]) for key, _ in PURE_AXES}


def _group(name: object, members: object, n: int) -> tuple[int, ...]:
    where = f"groups[{name!r}]"
    if not isinstance(name, str):
        raise InputError(f"{where}: a failure's name must be a string, got {type(name).__name__}")
    if isinstance(members, (str, bytes)) or not isinstance(members, Iterable):
        raise InputError(f"{where}: expected the indices of the thrusters it takes out, got {members!r}")
    lost = set()
    for m in members:
        try:
            i = operator.index(m)
        except TypeError:
            raise InputError(f"{where}: {m!r} is not a thruster index (an integer)") from None
        if not 0 <= i < n:
            raise InputError(f"{where}: thruster index {i} out of range; expected 0..{n - 1} (B has {n} columns)")
        lost.add(i)
    if not lost:
        raise InputError(f"{where}: takes out no thruster; expected at least one index")
    return tuple(sorted(lost))


def single_failures(B: np.ndarray, tau_max: object, groups: Mapping[str, Iterable[int]]) -> tuple[FailureCase, ...]:
    """One :class:`FailureCase` per entry of ``groups`` (failure name → indices of the thrusters it takes out), in
    the mapping's order.

    For a failure that loses the set L:  τ_max' = τ_max with τ_max'_i = 0 for i ∈ L, and

        positive_span  = Assumption 4 for the columns B_i, i ∉ L (as :func:`positively_spans`),
        tau_bar_net    = τ̄_net(B, τ_max') by (26), 0.0 when positive_span is false,
        pure maxima    = max t  s.t.  B τ = t·e,  0 ≤ τ ≤ τ_max'   for each e of :data:`PURE_AXES` (the LP of
                         :func:`reach`, with the lost thrusters dropped from it).

    Losing more never helps: A_L ⊆ A_L' when L ⊇ L', so a controller's figures are at most those of each of its
    thrusters. Cost: one vectorised (26) and the six pure maxima from the same facet normals per failure (six small LPs
    for a failure that leaves the surviving columns without rank 3).
    """
    B, tmax, tmin = _check_bounds(B, tau_max, None)
    if not isinstance(groups, Mapping):
        raise InputError(f"groups: expected a mapping of failure name to thruster indices, got {type(groups).__name__}")
    n = B.shape[1]
    axes = [np.array(u) for _, u in PURE_AXES]
    cases = []
    for name, members in groups.items():
        lost = _group(name, members, n)
        left = tmax.copy()
        left[list(lost)] = 0.0
        radius = tau_bar_net(B, left)
        spans = _spans(B, left, radius)
        pure = _pure_reaches(B, left, axes)
        if pure is None:
            pure = [_reach(B, left, tmin, u) for u in axes]
        cases.append(FailureCase(name, lost, spans, radius if spans else 0.0, *pure))
    return tuple(cases)


def worst_case(cases: Iterable[FailureCase]) -> FailureCase:
    """The failure that leaves the smallest τ̄_net: the isotropic capability the vessel keeps whatever single failure
    happens. Of equals (within 1e-9 of the largest τ̄_net, so that rounding does not pick), the first. One that
    breaks Assumption 4 (τ̄_net = 0) is always among the worst."""
    cases = tuple(cases)
    if not cases:
        raise InputError("cases: empty; expected at least one FailureCase")
    values = [c.tau_bar_net for c in cases]
    limit = min(values) + 1e-9 * max(values)
    return next(c for c in cases if c.tau_bar_net <= limit)
