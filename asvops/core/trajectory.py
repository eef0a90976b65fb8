"""Thrust-feasible bang-bang references, the paper's §6: (26)-(33), Algorithm 1 and Remark 4.10.

A leg is a rest-to-rest straight line in (x, y, ψ) with a bang-bang acceleration (28)-(29):

    p̈_d = +a for 0 ≤ t ≤ t_s,  −a for t_s < t ≤ 2t_s,      a = [Δx, Δy, Δψ] / t_s²

so p_d(0) = p_0, p_d(2t_s) = p_f, ṗ_d = 0 at both ends, Δψ = wrap(ψ_f − ψ_0) (the short way round) and the peak
speeds at t = t_s are √(d_tran a_tran) and √(|Δψ| a_ψ). The heading of a reference is continuous (not wrapped):
a leg ends at ψ_0 + Δψ, which equals ψ_f modulo 2π; the controller wraps the heading error.

Two ways to choose t_s:

``paper``    the conservative isotropic bound (30), with τ̄_net of (26) and the safety factor s:
             [m̄(a_tran + vω) + X̄v + X̄₂v²]² + [I_r a_ψ + N̄ω + N̄₂ω²]² = (s τ̄_net)²,  v = d_tran/t_s, ω = |Δψ|/t_s,
             solved for the single t_s (the left side falls monotonically in t_s) by a bracketing root finder;
             that is Algorithm 1 with (31)-(33) folded in.
``feasible`` Remark 4.10: the shortest t_s for which the steady-state force (27) along the leg, with the drag
             bounds d̄, stays inside s·A, A = {Bτ : 0 ≤ τ ≤ τ_max}, on a fine time grid. A is a zonotope, so w ∈ s·A
             iff n·w ≤ s·h(n) for every facet normal ±n = ±B_j × B_k (the normals of (26)); those and h(n) are
             computed once per vessel (:class:`VesselLimits`). t_s is found by bisection.

The steady-state force is the model's force along the reference, ν_d = Rᵀ(ψ_d)ṗ_d:

    τ_ss = M ν̇_d + C(ν_d) ν_d + V(ν_d) d̄,   ν̇_d = Rᵀp̈_d − S(ψ̇_d) Rᵀṗ_d                          (27)

(d/dt Rᵀ = −S Rᵀ. EQUATIONS.md prints the S term with a plus sign; the minus is the one that matches ṗ = Rν and
the feedforward of the control law (15)). With ``worst_case_drag`` the planner instead asks that the force be
attainable for every drag d in the box [0, d̄], which is exact and cheap on a zonotope: n·w_0 + Σ_j max(0,
n·V_j(ν) d̄_j) ≤ s h(n). That matters while braking, where less drag than d̄ needs more reverse thrust.

A :class:`Reference` chains legs rest-to-rest through waypoints, holds each waypoint for its hold time and holds
the last pose after the end. Evaluation is a bisection on precomputed start times plus float maths.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import msgspec
import numpy as np
from numba import njit

from asvops.core._checks import as_array
from asvops.core.model import wrap_angle
from asvops.core.model import RigidBody
from asvops.core.thrusters import tau_bar_net
from asvops.errors import InputError

METHODS = ("paper", "feasible")
_PARALLEL_TOL = 1e-12


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)

# --------------------------------------------------------------------------------------------------------------
# Vessel limits


@dataclass(frozen=True, eq=False)  # holds arrays: compared by identity
class VesselLimits:
    """What the planner needs to know about a vessel: body (M), drag bounds d̄ (10,), B (3, N), τ_max (N,) and
    the safety factor s ∈ (0, 1]. Derived once: τ̄_net (26) and the unit facet normals of A with their support
    values h(n) (the membership test of Remark 4.10)."""

    body: RigidBody
    d_bar: np.ndarray
    B: np.ndarray
    tau_max: np.ndarray
    s: float
    tau_bar_net: float = field(init=False)
    normals: np.ndarray = field(init=False, repr=False)
    support: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        d_bar = as_array(self.d_bar, "d_bar", (10,)).copy()
        B = as_array(self.B, "B", (3, None)).copy()
        n = B.shape[1]
        tau_max = self.tau_max
        if np.ndim(tau_max) == 0:
            tau_max = np.full(n, float(tau_max))
        tau_max = as_array(tau_max, "tau_max", (n,)).copy()
        if np.any(d_bar < 0):
            raise InputError(f"d_bar: drag bounds must be >= 0, got {d_bar.tolist()}")
        if np.any(tau_max < 0):
            raise InputError(f"tau_max: must be >= 0, got {tau_max.tolist()}")
        s = float(self.s)
        if not 0.0 < s <= 1.0:
            raise InputError(f"s: the safety factor must be in (0, 1], got {self.s!r}")
        radius = tau_bar_net(B, tau_max)
        if radius <= 0.0:
            raise InputError("B, tau_max: the thrusters do not positively span R³ (Assumption 4), τ̄_net = 0")
        # facet normals ±(B_j × B_k)/‖·‖ of the zonotope A and h(n) = Σ_i max(0, n·B_i) τ_max_i
        j, k = np.triu_indices(n, 1)
        cr = np.cross(B[:, j].T, B[:, k].T)
        norms = np.linalg.norm(cr, axis=1)
        keep = norms > _PARALLEL_TOL * max(1.0, float(np.max(np.abs(B)))) ** 2
        unit = cr[keep] / norms[keep, None]
        unit = np.vstack((unit, -unit))
        h = np.maximum(unit @ B, 0.0) @ tau_max
        for name, value in (("d_bar", d_bar), ("B", B), ("tau_max", tau_max), ("normals", unit), ("support", h)):
            object.__setattr__(self, name, _readonly(value))
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "tau_bar_net", radius)
        # compile (or load from numba's cache) the planner's test now, not in the middle of a plan
        _leg_margin(_ZERO3, _ZERO3, _ZERO3, 1.0, 2.0, 2, 1.0, 1.0, 0.0, 1.0, d_bar, unit, s * h, False)

    def margin(self, w: np.ndarray) -> np.ndarray:
        """For forces w (K, 3): max over facets of n·w − s·h(n) (N); ≤ 0 iff w ∈ s·A."""
        w = np.atleast_2d(np.asarray(w, dtype=float))
        return np.max(w @ self.normals.T - self.s * self.support, axis=1)


# --------------------------------------------------------------------------------------------------------------
# Legs


@dataclass(frozen=True, eq=False)  # holds arrays: compared by identity
class Leg:
    """A rest-to-rest bang-bang leg (28)-(29). Times are from the leg's start.

    ``start``, ``end`` (3,): poses [x, y, ψ]; ``end[2]`` = start[2] + wrap(ψ_f − start[2]) (continuous heading).
    ``a`` (3,): the inertial acceleration of the first half; ``duration`` = 2 t_s; ``peak_speed`` √(d_tran a_tran)
    (m/s) and ``peak_yaw_rate`` √(|Δψ| a_ψ) (rad/s), reached at t_s; ``method`` "paper" or "feasible".
    """

    start: np.ndarray
    end: np.ndarray
    t_s: float
    a: np.ndarray
    duration: float
    peak_speed: float
    peak_yaw_rate: float
    method: str

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_d, ṗ_d, p̈_d) at leg time ``t`` (clamped to [0, duration])."""
        p, v, a = _leg_grid(self, np.array([float(t)]), second_half=None)
        return p[0], v[0], a[0]


def _leg_grid(leg: Leg, t: np.ndarray, second_half: bool | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """p_d, ṗ_d, p̈_d (K, 3) at leg times t (K,). ``second_half`` forces the branch (for both sides of t_s)."""
    ts = leg.t_s
    t = np.clip(t, 0.0, leg.duration)
    if ts == 0.0:
        k = t.shape[0]
        return np.tile(leg.start, (k, 1)), np.zeros((k, 3)), np.zeros((k, 3))
    late = (t > ts) if second_half is None else np.full(t.shape, second_half)
    tau = np.where(late, 2.0 * ts - t, t)[:, None]
    sign = np.where(late, -1.0, 1.0)[:, None]
    a = leg.a[None, :]
    p = np.where(late[:, None], leg.end - 0.5 * a * tau**2, leg.start + 0.5 * a * tau**2)
    return p, a * tau, sign * a


def _make_leg(start: np.ndarray, target: np.ndarray, t_s: float, method: str) -> Leg:
    d = np.array([target[0] - start[0], target[1] - start[1], wrap_angle(target[2] - start[2])])
    end = start + d
    if t_s == 0.0:
        a = np.zeros(3)
    else:
        a = d / t_s**2
    d_tran = math.hypot(d[0], d[1])
    a_tran = math.hypot(a[0], a[1])
    return Leg(start=_readonly(start.copy()), end=_readonly(end), t_s=float(t_s), a=_readonly(a),
               duration=2.0 * float(t_s), peak_speed=math.sqrt(d_tran * a_tran),
               peak_yaw_rate=math.sqrt(abs(d[2]) * abs(a[2])), method=method)


def steady_state_force(body: RigidBody, d: np.ndarray, p_d: np.ndarray, p_d_dot: np.ndarray,
                       p_d_ddot: np.ndarray) -> np.ndarray:
    """τ_ss (K, 3) of (27) along reference samples (K, 3): M ν̇_d + C(ν_d)ν_d + V(ν_d) d, ν_d = Rᵀṗ_d,
    ν̇_d = Rᵀp̈_d − S(ψ̇_d)ν_d. Use d = d̄ for the planner's bound."""
    p_d, p_d_dot, p_d_ddot = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (p_d, p_d_dot, p_d_ddot))
    d = as_array(d, "d", (10,))
    w0, V = _force_parts(body, p_d, p_d_dot, p_d_ddot)
    return w0 + V @ d


def _force_parts(body: RigidBody, p: np.ndarray, pd: np.ndarray, pdd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drag-free part M ν̇_d + C(ν_d)ν_d (K, 3) and the regressor V(ν_d) (K, 3, 10) of (27)."""
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    u = c * pd[:, 0] + s * pd[:, 1]
    v = -s * pd[:, 0] + c * pd[:, 1]
    r = pd[:, 2]
    # ν̇_d = Rᵀp̈_d − S(r)ν_d,  S(r)ν = [−r v, r u, 0]
    du = c * pdd[:, 0] + s * pdd[:, 1] + r * v
    dv = -s * pdd[:, 0] + c * pdd[:, 1] - r * u
    dr = pdd[:, 2]
    m_u, m_v, m_rv, I_r = body.m_u, body.m_v, body.m_rv, body.I_r
    ca, cb = m_v * v + m_rv * r, m_u * u
    w0 = np.stack((m_u * du - ca * r, m_v * dv + m_rv * dr + cb * r, m_rv * dv + I_r * dr + ca * u - cb * v), axis=1)
    k = p.shape[0]
    V = np.zeros((k, 3, 10))
    au, av = np.abs(u), np.abs(v)
    V[:, 0, 0] = u
    V[:, 0, 5] = au * u
    V[:, 1, 1] = v
    V[:, 1, 2] = r
    V[:, 1, 6] = av * v
    V[:, 1, 7] = av * r
    V[:, 2, 3] = v
    V[:, 2, 4] = r
    V[:, 2, 8] = av * v
    V[:, 2, 9] = av * r
    return w0, V


def leg_margin(limits: VesselLimits, leg: Leg, n_grid: int = 400, worst_case_drag: bool = False) -> float:
    """The largest facet violation max(n·τ_ss − s h(n)) (N) of the steady-state force along ``leg`` on a grid
    of ``n_grid`` times (both sides of the switch at t_s included); ≤ 0 means feasible. ``worst_case_drag``:
    each drag coefficient at whichever of 0 and d̄ pushes the force furthest out along each facet's normal."""
    if leg.t_s == 0.0:
        return float(-np.min(limits.s * limits.support))
    b = limits.body
    return _leg_margin(leg.start, leg.end, leg.a, leg.t_s, leg.duration, max(2, int(n_grid) // 2), float(b.m_u),
                       float(b.m_v), float(b.m_rv), float(b.I_r), limits.d_bar, limits.normals,
                       limits.s * limits.support, bool(worst_case_drag))


@njit(cache=True)
def _leg_margin(start, end, a, t_s, duration, half, m_u, m_v, m_rv, I_r, d, normals, s_support, worst
                ):  # pragma: no cover - compiled
    """:func:`leg_margin` compiled: the planner's bisection calls it some twenty times a leg. The grid is
    numpy.linspace's, point for point (i·step + start, the last point the end); the leg is (28)-(29) as in
    ``_leg_grid``, the force (27) as in ``_force_parts``, in the same order of operations."""
    worst_margin = -math.inf
    for late in (False, True):
        t0, t1 = (t_s, duration) if late else (0.0, t_s)
        step = (t1 - t0) / (half - 1)
        for i in range(half):
            t = t1 if i == half - 1 else i * step + t0
            t = min(max(t, 0.0), duration)
            tau = 2.0 * t_s - t if late else t
            tau2 = tau * tau
            # the force depends on the pose only through ψ_d
            if late:  # (29): decelerating, τ = the time left
                psi = end[2] - 0.5 * a[2] * tau2
                xdd, ydd, psidd = -a[0], -a[1], -a[2]
            else:  # (28): accelerating
                psi = start[2] + 0.5 * a[2] * tau2
                xdd, ydd, psidd = a[0], a[1], a[2]
            xd, yd, r = a[0] * tau, a[1] * tau, a[2] * tau
            c, s = math.cos(psi), math.sin(psi)
            u = c * xd + s * yd
            v = -s * xd + c * yd
            du = c * xdd + s * ydd + r * v  # ν̇_d = Rᵀp̈_d − S(r)ν_d
            dv = -s * xdd + c * ydd - r * u
            dr = psidd
            ca, cb = m_v * v + m_rv * r, m_u * u
            w0 = (m_u * du - ca * r, m_v * dv + m_rv * dr + cb * r, m_rv * dv + I_r * dr + ca * u - cb * v)
            au, av = abs(u), abs(v)
            # the regressor V(ν_d) (9): its nonzero entries, row by row (coefficients 0, 5 | 1, 2, 6, 7 | 3, 4, 8, 9)
            uu, vv, vr = au * u, av * v, av * r
            # V(ν_d) d̄, each row summed in the order of its coefficients
            w_0 = w0[0] + (u * d[0] + uu * d[5])
            w_1 = w0[1] + (v * d[1] + r * d[2] + vv * d[6] + vr * d[7])
            w_2 = w0[2] + (v * d[3] + r * d[4] + vv * d[8] + vr * d[9])
            for q in range(normals.shape[0]):
                n0, n1, n2 = normals[q, 0], normals[q, 1], normals[q, 2]
                if worst:  # n·V_j is one product per coefficient: each sits in one row of V
                    drag = (max(n0 * u, 0.0) * d[0] + max(n1 * v, 0.0) * d[1] + max(n1 * r, 0.0) * d[2]
                            + max(n2 * v, 0.0) * d[3] + max(n2 * r, 0.0) * d[4] + max(n0 * uu, 0.0) * d[5]
                            + max(n1 * vv, 0.0) * d[6] + max(n1 * vr, 0.0) * d[7] + max(n2 * vv, 0.0) * d[8]
                            + max(n2 * vr, 0.0) * d[9])
                    m = (w0[0] * n0 + w0[1] * n1 + w0[2] * n2 + drag) - s_support[q]
                else:
                    m = (w_0 * n0 + w_1 * n1 + w_2 * n2) - s_support[q]
                if m > worst_margin:
                    worst_margin = m
    return worst_margin


def paper_t_s(limits: VesselLimits, d_tran: float, d_psi: float) -> float:
    """The switching time of the conservative bound (30): the root in t_s of

        [m̄(a_tran + vω) + X̄v + X̄₂v²]² + [I_r a_ψ + N̄ω + N̄₂ω²]² = (s τ̄_net)²,

    a_tran = d_tran/t_s², a_ψ = |d_ψ|/t_s², v = √(d_tran a_tran), ω = √(|d_ψ| a_ψ), m̄ = max(m_u, m_v),
    X̄ = max(X̄_u, Ȳ_v), X̄₂ = max(X̄_uu, Ȳ_vv), N̄ = N̄_r, N̄₂ = max(N̄_vv, N̄_vr). 0 for a null move."""
    d_tran, d_psi = abs(float(d_tran)), abs(float(d_psi))
    if d_tran == 0.0 and d_psi == 0.0:
        return 0.0
    b, db = limits.body, limits.d_bar
    m_bar = max(b.m_u, b.m_v)
    X1, X2 = max(db[0], db[1]), max(db[5], db[6])
    N1, N2 = db[4], max(db[8], db[9])
    cap2 = (limits.s * limits.tau_bar_net) ** 2
    # In x = 1/t_s both forces are a x² + b x with a, b ≥ 0, so (30) is the quartic
    # (a₁² + a₂²) x⁴ + 2(a₁b₁ + a₂b₂) x³ + (b₁² + b₂²) x² − cap² = 0, whose left side rises from −cap² on x > 0:
    # one positive root, taken from the companion matrix's eigenvalues and polished by Newton's method.
    a1, b1 = m_bar * (d_tran + d_tran * d_psi) + X2 * d_tran * d_tran, X1 * d_tran
    a2, b2 = b.I_r * d_psi + N2 * d_psi * d_psi, N1 * d_psi
    c4, c3, c2 = a1 * a1 + a2 * a2, 2.0 * (a1 * b1 + a2 * b2), b1 * b1 + b2 * b2
    if cap2 == 0.0:
        raise InputError("no switching time satisfies (30): τ̄_net = 0, the thrusters do not positively span R³")
    roots = np.roots([c4, c3, c2, 0.0, -cap2])
    x = float(max(r.real for r in roots if abs(r.imag) <= 1e-9 * abs(r)))
    for _ in range(3):
        f = ((c4 * x + c3) * x + c2) * x * x - cap2
        df = ((4.0 * c4 * x + 3.0 * c3) * x + 2.0 * c2) * x
        if df <= 0.0:
            break
        x -= f / df
    return 1.0 / x


def plan_leg(limits: VesselLimits, start: Any, target: Any, method: str = "feasible", *, n_grid: int = 400,
             rtol: float = 1e-6, worst_case_drag: bool = False) -> Leg:
    """The bang-bang leg from pose ``start`` to pose ``target`` ([x, y, ψ], m and rad) with t_s by ``method``.

    ``feasible``: bisection on t_s to relative tolerance ``rtol`` for the shortest t_s with leg_margin ≤ 0; the
    returned t_s is on the feasible side. ``n_grid`` sets the time grid of the test (Remark 4.10).
    """
    start = as_array(start, "start", (3,)).copy()
    target = as_array(target, "target", (3,))
    if method not in METHODS:
        raise InputError(f"method: expected one of {METHODS}, got {method!r}")
    d_psi = wrap_angle(target[2] - start[2])
    d_tran = math.hypot(target[0] - start[0], target[1] - start[1])
    t_p = paper_t_s(limits, d_tran, d_psi)
    if method == "paper" or t_p == 0.0:
        return _make_leg(start, target, t_p, method)

    def feasible(t: float) -> bool:
        return leg_margin(limits, _make_leg(start, target, t, method), n_grid, worst_case_drag) <= 1e-9

    if feasible(t_p):
        hi, lo = t_p, t_p / 2.0
        while feasible(lo):
            hi, lo = lo, lo / 2.0
            if lo < 1e-9 * t_p:
                break
    else:
        lo, hi = t_p, 2.0 * t_p
        n = 0
        while not feasible(hi):
            lo, hi = hi, 2.0 * hi
            n += 1
            if n > 60:
                raise InputError("target: no feasible switching time found (is d_bar or τ_max sensible?)")
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if feasible(mid):
            hi = mid
        else:
            lo = mid
    return _make_leg(start, target, hi, method)


# --------------------------------------------------------------------------------------------------------------
# Multi-leg reference


@dataclass(frozen=True, eq=False)  # holds arrays: compared by identity
class Waypoint:
    """A pose [x, y, ψ] (m, m, rad) to reach and the time (s) to hold it before the next leg."""

    pose: np.ndarray
    hold: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "pose", _readonly(as_array(self.pose, "pose", (3,)).copy()))
        hold = float(self.hold)
        if not (hold >= 0.0 and math.isfinite(hold)):
            raise InputError(f"hold: expected a finite time >= 0 s, got {self.hold!r}")
        object.__setattr__(self, "hold", hold)


class ReferenceSample(msgspec.Struct, frozen=True, eq=False, gc=False):  # holds arrays: compared by identity
    """The reference at time t: p_d, ṗ_d, p̈_d (3,), inertial (m, m/s, m/s²; rad, rad/s, rad/s²)."""

    t: float
    p_d: np.ndarray
    p_d_dot: np.ndarray
    p_d_ddot: np.ndarray


@dataclass(frozen=True, slots=True)
class Phase:
    """Where a mission is at time t: ``kind`` "leg" (moving to waypoint ``index``), "hold" (at waypoint
    ``index``) or "done" (holding the last pose), out of ``count`` waypoints; ``t_start``/``t_end`` of the
    phase (t_end = inf when done). Indices are 0-based; ``text`` counts from 1."""

    kind: str
    index: int
    count: int
    t_start: float
    t_end: float

    @property
    def text(self) -> str:
        if self.kind == "leg":
            return f"leg {self.index + 1} of {self.count}"
        if self.kind == "hold":
            return f"holding at waypoint {self.index + 1} of {self.count}"
        return "done"


_LEG, _HOLD, _DONE = 0, 1, 2


@dataclass(frozen=True, eq=False)  # holds arrays: compared by identity
class Reference:
    """A mission reference: ``legs[k]`` takes the vessel to waypoint k, which is then held for ``holds[k]``
    seconds; after the last hold the last pose is held. Time t is from the mission start (t < 0: the start)."""

    legs: tuple[Leg, ...]
    holds: tuple[float, ...]
    _starts: list = field(init=False, repr=False, compare=False)
    _segs: list = field(init=False, repr=False, compare=False)
    _phases: list = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.legs) == 0 or len(self.legs) != len(self.holds):
            raise InputError(f"legs, holds: expected one hold per leg and at least one leg, got "
                             f"{len(self.legs)} legs and {len(self.holds)} holds")
        starts, segs = [], []
        t = 0.0
        for k, (leg, hold) in enumerate(zip(self.legs, self.holds)):
            sx, sy, sp = leg.start.tolist()
            ex, ey, ep = leg.end.tolist()
            ax, ay, ap = leg.a.tolist()
            starts.append(t)
            segs.append((_LEG, k, t, leg.t_s, sx, sy, sp, ex, ey, ep, ax, ay, ap))
            t += leg.duration
            starts.append(t)
            segs.append((_HOLD, k, t, float(hold), ex, ey, ep))
            t += float(hold)
        starts.append(t)
        segs.append((_DONE, len(self.legs) - 1, t, math.inf, ex, ey, ep))
        object.__setattr__(self, "_starts", starts)
        object.__setattr__(self, "_segs", segs)
        kinds = ("leg", "hold", "done")
        object.__setattr__(self, "_phases", [  # one Phase per segment, made once: phase(t) only looks it up
            Phase(kinds[seg[0]], seg[1], len(self.legs), seg[2], starts[i + 1] if i + 1 < len(starts) else math.inf)
            for i, seg in enumerate(segs)])

    @property
    def duration(self) -> float:
        """When the last hold ends (s)."""
        return self._starts[-1]

    @property
    def start_times(self) -> tuple[float, ...]:
        """Start time of each leg (s)."""
        return tuple(self._starts[0:-1:2])

    def _seg(self, t: float) -> tuple:
        i = bisect.bisect_right(self._starts, t) - 1
        return self._segs[i if i > 0 else 0]

    def evaluate(self, t: float) -> tuple[float, float, float, float, float, float, float, float, float]:
        """(x_d, y_d, ψ_d, ẋ_d, ẏ_d, ψ̇_d, ẍ_d, ÿ_d, ψ̈_d) at time ``t`` as plain floats (the fast path)."""
        seg = self._seg(t)
        if seg[0] != _LEG:
            return (seg[4], seg[5], seg[6], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        _, _, t0, ts, sx, sy, sp, ex, ey, ep, ax, ay, ap = seg
        tau = t - t0
        if tau < 0.0:  # only before the mission start
            return (sx, sy, sp, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        if tau <= ts:  # (28): accelerating
            h = 0.5 * tau * tau
            return (sx + ax * h, sy + ay * h, sp + ap * h, ax * tau, ay * tau, ap * tau, ax, ay, ap)
        rem = 2.0 * ts - tau  # (29): decelerating, rem = time left
        h = 0.5 * rem * rem
        return (ex - ax * h, ey - ay * h, ep - ap * h, ax * rem, ay * rem, ap * rem, -ax, -ay, -ap)

    def sample(self, t: float) -> ReferenceSample:
        """p_d(t), ṗ_d(t), p̈_d(t) as a :class:`ReferenceSample`."""
        v = np.array(self.evaluate(t))  # p_d, ṗ_d, p̈_d: one allocation, three views of it
        return ReferenceSample(t, v[0:3], v[3:6], v[6:9])

    def phase(self, t: float) -> Phase:
        """The mission phase at time ``t`` (leg k of n / holding at waypoint k / done)."""
        i = bisect.bisect_right(self._starts, t) - 1
        return self._phases[i if i > 0 else 0]


def plan_reference(limits: VesselLimits, start: Any, waypoints: Sequence[Waypoint], method: str = "feasible",
                   **options: Any) -> Reference:
    """Plan every leg of a mission: from pose ``start`` rest-to-rest through ``waypoints`` (Remark 4.9: start at
    the measured pose). ``options`` go to :func:`plan_leg`. Each leg starts at the previous leg's end, whose
    heading is continuous, so every heading leg takes the short way round."""
    if len(waypoints) == 0:
        raise InputError("waypoints: expected at least one waypoint")
    pose = as_array(start, "start", (3,)).copy()
    legs, holds = [], []
    for wp in waypoints:
        if not isinstance(wp, Waypoint):
            raise InputError(f"waypoints: expected Waypoint items, got {type(wp).__name__}")
        leg = plan_leg(limits, pose, wp.pose, method, **options)
        legs.append(leg)
        holds.append(wp.hold)
        pose = leg.end.copy()
    return Reference(tuple(legs), tuple(holds))
