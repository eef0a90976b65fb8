"""Drag-model fitting: from tow-tank data (speed, force) and from field runs (pose, thrust).

**Tow tank.** One axis at a time: speed u (m/s, or the yaw rate r in rad/s) against the measured drag force X
(N, or the moment in N·m), the force along the axis that resists the motion (positive when towed forward). Two
models are fitted by least squares:

    free       X(u) = a u² + b u + c                     the paper's Fig. 14 fit (27u² − 4.2u + 0.57 N)
    physical   X(u) = d_lin u + d_quad |u| u,   d ≥ 0     the model's drag on one axis, V(ν)d of (7)-(9)

The physical model is odd (X(−u) = −X(u)), as drag is. Rows with u < 0 are mirrored to (−u, −X) before both
fits: that leaves the physical fit exactly as it was (its regressors u and |u|u are odd, so a mirrored row is
the same equation times −1) and makes the free quadratic describe the forward half, as in the paper.

The free fit is ordinary least squares; with p = 3 parameters and n > p points its covariance is
σ̂² (XᵀX)⁻¹ with σ̂² = RSS / (n − p). The physical fit is nonnegative least squares on the columns [u, |u|u]
(a coefficient the data would make negative sits at its bound 0). Its standard errors are those of ordinary
least squares on the coefficients off their bound (the active set): σ̂² [(X_AᵀX_A)⁻¹]_jj with
σ̂² = RSS / (n − |A|); a coefficient at its bound has no standard error (NaN) and the others' are conditional
on it being 0. R² is 1 − RSS / Σ(X − X̄)² for both fits (the centred form, so the two are comparable; a model
through the origin can score below 0). The RMS residual is √(RSS / n).

**Field runs.** The ten coefficients d (EQUATIONS.md §1, D(ν)ν = V(ν)d) from a recorded run, by least squares
on the model (1)-(2) rearranged:

    V(ν) d = τ_a − M ν̇ − C(ν) ν

τ_a is the net force the thrusters actually produced. Commands are held over each control period (zero-order
hold) and real thrusters follow them with a lag: :func:`identify_drag` models it as the plant does, a first-order
lag of time constant T (``lag_s``; 0: thrust follows the command at once).

ν̇ comes from a Savitzky-Golay differentiator (scipy.signal.savgol_coeffs): a cubic (``polyorder``) fitted over a
centred window (``window_s``) and differentiated at its centre. Offline the window is centred, so the
derivative has no phase lag (a causal estimator's velocity lags the truth, and differencing it lags more).
Given the pose track p = [x, y, ψ] (ψ unwrapped), ν is found the same way first, per sample, from ṗ = R(ψ)ν
(1): ν = Rᵀ(ψ) ṗ. The local polynomial must follow the track as the hull turns: that holds while the heading
changes little over the filters' span (``max_turn_rad``, the largest |r| × span, well under 1 rad); a hull
spinning faster smears ν, and ν from an estimator (``nu=``) is then the better input.

The derivative filter c annihilates constants, so it acts on ν̇ through a kernel (Peano's theorem):
Σ_j c_j ν(t_j) = ∫ K(s) ν̇(s) ds with K(s) = Σ_{t_j > s} c_j, a step function over the window that integrates to
1. Every other term of (2) is put through the same K: the produced force exactly (it is known between samples:
held command plus lag), C(ν)ν and V(ν) by the trapezoid rule on their samples. So the filtered equation

    M (c ⊛ ν) = K ⊛ τ_a − K ⊛ C(ν)ν − (K ⊛ V(ν)) d

holds however much the command changes from one period to the next; smoothing the force with some other
filter than the one that differentiated ν leaves a mismatch of the size of the command's chatter.

V(ν) is block-structured: the surge row holds only (X_u, X_uu), the sway row (Y_v, Y_r, Y_vv, Y_vr) and the yaw
row (N_v, N_r, N_vv, N_vr), so the stacked problem splits into three independent least-squares problems, one
per axis, each with its own residual. The residuals are correlated in time (neighbouring windows share data),
so the standard errors are Newey-West (HAC, Bartlett weights, bandwidth twice the filters' span in samples,
within each stretch of data): plain OLS standard errors would be several times too small. They cover noise, not
model error (a wrong mass, thrust map or lag).

Identifiability rule. A coefficient is *identified* when all three hold:

1. its relative standard error SE/|d̂| is at most ``max_rel_se`` (default 10 %);
2. its term explains at least what the axis's fit leaves unexplained: RMS(K⊛V_j d̂_j) ≥ RMS residual;
3. its term is at least ``min_share`` (default 2 %) of the axis's force balance, the largest of RMS τ_a,
   RMS Mν̇ and RMS C(ν)ν: a drag term that is a small difference of large known terms (e.g. yaw drag beside the
   Munk moment (m_v − m_u)uv of a hull moving with sideslip) is swamped by a few per cent of error in the mass
   or the thrust map, which no standard error shows.

A regressor column that is (numerically) zero over the run is *not excited*: no estimate (NaN). Everything
else is *weak*: estimated, but the run does not pin it down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.optimize import nnls
from scipy.signal import savgol_coeffs

from asvops.core._checks import as_array
from asvops.core.model import DRAG_NAMES, RigidBody
from asvops.errors import InputError, ShapeError

AXES: tuple[str, ...] = ("surge", "sway", "yaw")

AXIS_COEFFICIENTS: dict[str, tuple[int, ...]] = {
    "surge": (0, 5),  # X_u, X_uu: the surge row of V(ν)
    "sway": (1, 2, 6, 7),  # Y_v, Y_r, Y_vv, Y_vr
    "yaw": (3, 4, 8, 9),  # N_v, N_r, N_vv, N_vr
}
"""Indices into :data:`~asvops.core.model.DRAG_NAMES` of the coefficients in each row of V(ν)."""

TOW_COEFFICIENTS: dict[str, tuple[str, str | None]] = {
    "surge": ("X_u", "X_uu"),  # X = X_u u + X_uu |u|u
    "sway": ("Y_v", "Y_vv"),  # Y = Y_v v + Y_vv |v|v (pure sway, r = 0)
    "yaw": ("N_r", None),  # N = N_r r in pure rotation (v = 0): V(ν) has no |r|r term, N_vr multiplies |v|r
}
"""The profile coefficients (linear, quadratic) a single-axis tow test measures; None: the model has none."""


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _r2(y: np.ndarray, rss: float) -> float:
    tss = float(np.sum((y - y.mean()) ** 2))
    return 1.0 - rss / tss if tss > 0 else math.nan  # constant data: R² is undefined


# ------------------------------------------------------------------------------------------------ tow tank


@dataclass(frozen=True)
class FreeQuadraticFit:
    """X(u) = a u² + b u + c by ordinary least squares, with standard errors and the 3×3 covariance of (a, b, c)."""

    a: float
    b: float
    c: float
    se_a: float
    se_b: float
    se_c: float
    cov: np.ndarray = field(repr=False)
    r2: float
    rms: float
    n: int

    def __call__(self, u: np.ndarray | float) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        return (self.a * u + self.b) * u + self.c


@dataclass(frozen=True)
class PhysicalFit:
    """X(u) = linear·u + quadratic·|u|u with both ≥ 0 (nonnegative least squares).

    ``at_bound`` says which coefficients sit at 0 because the data would make them negative; those have NaN
    standard errors and the other's is conditional on them being 0. ``fixed_quadratic``: the model of this axis
    has no quadratic term (yaw), so only the linear one was fitted.
    """

    linear: float
    quadratic: float
    se_linear: float
    se_quadratic: float
    linear_at_bound: bool
    quadratic_at_bound: bool
    fixed_quadratic: bool
    r2: float
    rms: float
    n: int

    def __call__(self, u: np.ndarray | float) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        return self.linear * u + self.quadratic * np.abs(u) * u


@dataclass(frozen=True, eq=False)  # holds arrays: compared by identity
class TowTankFit:
    """Both fits of one axis, and the data they were fitted to (negative-speed rows mirrored; see the module)."""

    speed: np.ndarray  # as fitted: u >= 0
    force: np.ndarray
    mirrored: np.ndarray  # (n,) bool: the row had u < 0 and was mirrored to (−u, −X)
    free: FreeQuadraticFit
    physical: PhysicalFit

    @property
    def n(self) -> int:
        return int(self.speed.shape[0])


def _tow_data(speed: object, force: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    u = as_array(speed, "speed", (None,))
    x = as_array(force, "force", (None,))
    if u.shape != x.shape:
        raise ShapeError(f"force: expected shape {u.shape} like speed, got {x.shape}")
    mirrored = u < 0
    return np.where(mirrored, -u, u), np.where(mirrored, -x, x), mirrored


def _check_points(u: np.ndarray, parameters: int, distinct: int, what: str) -> None:
    n = u.shape[0]
    if n <= parameters:
        raise InputError(f"{what}: {n} data points for {parameters} parameters; expected at least "
                         f"{parameters + 1} so that the standard errors exist")
    if n and np.all(u == u[0]):
        raise InputError(f"{what}: every speed is {u[0]:g}; a drag fit needs measurements at different speeds")
    if len(np.unique(u)) < distinct:
        raise InputError(f"{what}: only {len(np.unique(u))} distinct speeds (after mirroring negative ones); "
                         f"expected at least {distinct}")


def fit_free_quadratic(speed: object, force: object) -> FreeQuadraticFit:
    """The paper's free fit X(u) = a u² + b u + c (rows with u < 0 mirrored first); see the module docstring."""
    u, x, _ = _tow_data(speed, force)
    _check_points(u, 3, 3, "free quadratic fit")
    X = np.column_stack((u * u, u, np.ones_like(u)))
    # QR rather than the normal equations: speeds up to a few m/s square into a mildly ill-conditioned XᵀX
    q, r = np.linalg.qr(X)
    coef = np.linalg.solve(r, q.T @ x)
    resid = x - X @ coef
    rss = float(resid @ resid)
    n = u.shape[0]
    r_inv = np.linalg.inv(r)
    cov = (rss / (n - 3)) * (r_inv @ r_inv.T)  # σ̂²(XᵀX)⁻¹ with XᵀX = RᵀR
    se = np.sqrt(np.diag(cov))
    return FreeQuadraticFit(a=float(coef[0]), b=float(coef[1]), c=float(coef[2]), se_a=float(se[0]),
                            se_b=float(se[1]), se_c=float(se[2]), cov=_readonly(cov), r2=_r2(x, rss),
                            rms=math.sqrt(rss / n), n=n)


def fit_physical(speed: object, force: object, *, quadratic: bool = True) -> PhysicalFit:
    """X(u) = linear·u + quadratic·|u|u with both coefficients ≥ 0; ``quadratic=False`` fits linear·u alone.

    Nonnegative least squares (scipy.optimize.nnls); standard errors from the active set, see the module.
    """
    u, x, _ = _tow_data(speed, force)
    k = 2 if quadratic else 1
    _check_points(u, k, 1, "physical fit")
    X = np.column_stack((u, u * u))[:, :k]  # u >= 0 after mirroring, so |u|u = u²
    coef, _ = nnls(X, x)
    resid = x - X @ coef
    rss = float(resid @ resid)
    n = u.shape[0]
    active = coef > 0
    se = np.full(k, math.nan)
    if np.any(active):
        XA = X[:, active]
        sigma2 = rss / (n - int(active.sum()))
        se[active] = np.sqrt(sigma2 * np.diag(np.linalg.inv(XA.T @ XA)))
    coef = np.append(coef, 0.0) if k == 1 else coef
    se = np.append(se, math.nan) if k == 1 else se
    return PhysicalFit(linear=float(coef[0]), quadratic=float(coef[1]), se_linear=float(se[0]),
                       se_quadratic=float(se[1]), linear_at_bound=not bool(active[0]),
                       quadratic_at_bound=bool(quadratic and not active[1]), fixed_quadratic=not quadratic,
                       r2=_r2(x, rss), rms=math.sqrt(rss / n), n=n)


def fit_tow_tank(speed: object, force: object, *, quadratic: bool = True) -> TowTankFit:
    """Both fits of one axis' tow-tank data; ``quadratic=False`` for yaw (see :data:`TOW_COEFFICIENTS`)."""
    u, x, mirrored = _tow_data(speed, force)
    free = fit_free_quadratic(u, x)
    physical = fit_physical(u, x, quadratic=quadratic)
    return TowTankFit(speed=_readonly(u), force=_readonly(x), mirrored=_readonly(mirrored), free=free,
                      physical=physical)


# ------------------------------------------------------------------------------------------------ field runs

IDENTIFIED = "identified"
WEAK = "weak"
NOT_EXCITED = "not excited"
FIXED = "fixed"


@dataclass(frozen=True, eq=False)  # holds arrays: compared by identity
class DragIdentification:
    """The ten drag coefficients identified from a run (in :data:`~asvops.core.model.DRAG_NAMES` order).

    ``status`` per coefficient: ``identified``, ``weak`` or ``not excited`` (the rule in the module docstring),
    or ``fixed`` (left out of the fit, held at 0). ``d`` and ``se`` are NaN where not excited or fixed.
    ``term_rms`` is RMS(V_j d̂_j), the force its term explains. Per axis (surge, sway, yaw): ``rms_residual``,
    ``r2``, ``balance_rms`` (the largest of RMS τ_a, RMS Mν̇ and RMS C(ν)ν: the terms the drag is the small
    difference of) and ``peak_speed`` (max |u|, |v|, |r| over the samples used). ``n_samples`` rows were used,
    from ``n_segments`` stretches of uninterrupted data. ``max_turn_rad`` is the largest heading change over the
    filters' span (|r| × span); see the module docstring for why it matters with a pose track.
    """

    d: np.ndarray
    se: np.ndarray
    status: tuple[str, ...]
    term_rms: np.ndarray
    rms_residual: np.ndarray
    r2: np.ndarray
    balance_rms: np.ndarray
    peak_speed: np.ndarray
    n_samples: int
    n_segments: int
    window_s: float
    polyorder: int
    lag_s: float
    max_rel_se: float
    min_share: float
    max_turn_rad: float

    @property
    def rel_se(self) -> np.ndarray:
        """SE/|d̂| per coefficient (NaN where there is no estimate)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.se / np.abs(self.d)

    def axis_identified(self, axis: str) -> bool:
        """Whether any coefficient of ``axis`` (surge, sway or yaw) was identified."""
        return any(self.status[j] == IDENTIFIED for j in AXIS_COEFFICIENTS[axis])

    def why(self, j: int) -> str:
        """Why coefficient ``j`` has its status, in words."""
        s, axis = self.status[j], next(a for a, cols in AXIS_COEFFICIENTS.items() if j in cols)
        i = AXES.index(axis)
        if s == FIXED:
            return "left out of the fit (held at 0)"
        if s == NOT_EXCITED:
            return f"not excited: its regressor is zero over the run (the run never moved that way in {axis})"
        reasons = []
        if not self.rel_se[j] <= self.max_rel_se:
            reasons.append(f"relative standard error {self.rel_se[j]:.0%} > {self.max_rel_se:.0%}")
        if self.term_rms[j] < self.rms_residual[i]:
            reasons.append(f"its force {self.term_rms[j]:.3g} is below the {axis} residual {self.rms_residual[i]:.3g}")
        if self.term_rms[j] < self.min_share * self.balance_rms[i]:
            reasons.append(f"its force {self.term_rms[j]:.3g} is under {self.min_share:.0%} of the {axis} force "
                           f"balance {self.balance_rms[i]:.3g}")
        return "; ".join(reasons) if reasons else "identified"


_GAUSS_S, _GAUSS_W = np.polynomial.legendre.leggauss(4)
_GAUSS_S = 0.5 * (_GAUSS_S + 1.0)  # nodes on [0, 1]
_GAUSS_W = 0.5 * _GAUSS_W


def _produced_force(t: np.ndarray, tau_net: np.ndarray, lag_s: float) -> np.ndarray:
    """The force the thrusters produce at Gauss-Legendre nodes inside each period [t_k, t_{k+1}): (n−1, 4, 3).

    Command τ_k holds over the period (zero-order hold); the produced force follows it with a first-order lag,
    τ_a(t_k + s) = τ_k + (τ_a(t_k) − τ_k) e^(−s/T), from rest (τ_a(t_0) = 0) as the plant starts. The lag is the
    same for every thruster, so it acts on τ_net = Bτ as it does on τ. Within a period the force is smooth, so
    four nodes integrate it against the filter kernel (constant over the period) essentially exactly.
    """
    n = t.shape[0]
    dt = np.diff(t)
    start = np.zeros((n, 3))  # τ_a at t_k
    if lag_s > 0:
        decay = np.exp(-dt / lag_s)
        for k in range(n - 1):
            start[k + 1] = tau_net[k] + (start[k] - tau_net[k]) * decay[k]
        node_decay = np.exp(-np.outer(dt, _GAUSS_S) / lag_s)  # (n−1, 4)
    else:
        node_decay = np.zeros((n - 1, _GAUSS_S.size))
    gap = start[:-1] - tau_net[:-1]
    return tau_net[:-1, None, :] + node_decay[:, :, None] * gap[:, None, :]


def _kernel_weights(coeffs: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The Savitzky-Golay first-derivative filter ``coeffs`` (window of w samples, period ``dt``) as a kernel.

    The filter annihilates constants, so (Peano) Σ_j c_j x(t_j) = ∫ K(s) ẋ(s) ds with the step kernel
    K(s) = Σ_{t_j > s} c_j, constant over each of the w − 1 periods of the window and integrating to 1. Returns
    ``q`` (w − 1, nodes): K times the Gauss-Legendre weights, to integrate the produced force exactly, and
    ``h`` (w,): trapezoid weights of K for a smooth signal known at the samples (∫K g ≈ Σ h_j g(t_j)).
    Filtering every term of (2) with the same K is what keeps the equation balanced however much the command
    changes from one period to the next.
    """
    K = np.cumsum(coeffs[::-1])[::-1][1:]  # K_i = Σ_{j > i} c_j on period i
    q = K[:, None] * _GAUSS_W[None, :] * dt
    h = 0.5 * dt * (np.append(K, 0.0) + np.insert(K, 0, 0.0))
    return q, h


def _segments(t: np.ndarray, use: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    """Runs [i, j) of usable samples with no gap (a step over 1.5× the median period splits a run)."""
    dt = np.diff(t)
    period = float(np.median(dt))
    runs, i = [], None
    for k in range(t.shape[0]):
        ok = use[k] and (i is None or dt[k - 1] <= 1.5 * period)
        if i is not None and not ok:
            runs.append((i, k))
            i = None
        if use[k] and i is None:
            i = k
    if i is not None:
        runs.append((i, t.shape[0]))
    return [(a, b) for a, b in runs if b - a >= min_len]


def _newey_west(X: np.ndarray, e: np.ndarray, seg: np.ndarray, bandwidth: int) -> np.ndarray:
    """HAC covariance (XᵀX)⁻¹ Ŝ (XᵀX)⁻¹, Ŝ = Σ_l (1 − l/(L+1)) Σ_i (x_i e_i)(x_{i+l} e_{i+l})ᵀ + transpose for
    l > 0 (Bartlett weights, Newey & West 1987), with products only between samples of the same segment."""
    g = X * e[:, None]
    S = g.T @ g
    for lag in range(1, bandwidth + 1):
        if lag >= len(e):
            break
        same = seg[lag:] == seg[:-lag]
        G = g[lag:][same].T @ g[:-lag][same]
        S += (1.0 - lag / (bandwidth + 1)) * (G + G.T)
    inv = np.linalg.inv(X.T @ X)
    return inv @ S @ inv


def _balance(body: RigidBody, nu: np.ndarray, nu_dot: np.ndarray, force: np.ndarray, hw: np.ndarray, w: int,
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One segment's rows: y = K⊛τ_a − M(K⊛ν̇) − K⊛(C(ν)ν), regressors K⊛V(ν), and RMS of the three terms.

    ``nu`` holds the m + w − 1 samples of ν the m windows span, ``nu_dot`` the m filtered derivatives, ``force``
    the m filtered produced forces.
    """
    xs = sliding_window_view(nu, w, axis=0)  # (m, 3, w)
    u, v, r = xs[:, 0], xs[:, 1], xs[:, 2]
    a = body.m_v * v + body.m_rv * r
    # C(ν)ν of (3), row by row, at the samples, then through the kernel
    cnu = np.stack((-a * r, body.m_u * u * r, a * u - body.m_u * u * v), axis=1) @ hw
    inertia = nu_dot @ body.M.T
    au, av = np.abs(u), np.abs(v)
    V = np.zeros((u.shape[0], 3, 10))  # V(ν) (EQUATIONS.md §1), through the kernel
    V[:, 0, 0], V[:, 0, 5] = u @ hw, (au * u) @ hw
    V[:, 1, 1], V[:, 1, 2], V[:, 1, 6], V[:, 1, 7] = v @ hw, r @ hw, (av * v) @ hw, (av * r) @ hw
    V[:, 2, 3], V[:, 2, 4], V[:, 2, 8], V[:, 2, 9] = v @ hw, r @ hw, (av * v) @ hw, (av * r) @ hw
    sq = np.stack([np.sum(x * x, axis=0) for x in (force, inertia, cnu)])  # sums of squares, per axis
    return force - inertia - cnu, V, sq, xs[:, :, w // 2]


def _coefficient_mask(coefficients: object) -> np.ndarray:
    if coefficients is None:
        return np.ones(10, bool)
    names = [coefficients] if isinstance(coefficients, str) else list(coefficients)
    unknown = [c for c in names if c not in DRAG_NAMES]
    if unknown or not names:
        raise InputError(f"coefficients: expected names among {', '.join(DRAG_NAMES)}, got {names!r}")
    return np.array([name in names for name in DRAG_NAMES])


def identify_drag(t: object, tau_net: object, body: RigidBody, *, pose: object = None, nu: object = None,
                  use: object = None, lag_s: float = 0.0, window_s: float = 2.0, polyorder: int = 3,
                  coefficients: object = None, max_rel_se: float = 0.1,
                  min_share: float = 0.02) -> DragIdentification:
    """Identify the drag coefficients from a run (see the module docstring for the maths and the rule).

    ``t`` (n,) sample times, strictly increasing; ``tau_net`` (n, 3) the net force commanded at t_k and held
    until t_{k+1} (Bτ of what was sent); exactly one of ``pose`` (n, 3: north m, east m, ψ rad) or ``nu``
    (n, 3: body velocity); ``use`` (n,) bool, the samples to fit (e.g. not held; a False sample also splits
    the run there, as does a gap in t over 1.5 periods); ``lag_s`` the thrusters' time constant; ``window_s``
    and ``polyorder`` the Savitzky-Golay window (seconds, rounded to an odd number of samples) and polynomial
    order; ``coefficients`` the names to fit (default all ten; the others are held at 0); ``max_rel_se`` and
    ``min_share`` the thresholds of the identifiability rule.
    """
    t = as_array(t, "t", (None,))
    n = t.shape[0]
    tau_net = as_array(tau_net, "tau_net", (n, 3))
    if (pose is None) == (nu is None):
        raise InputError("identify_drag: give exactly one of pose or nu")
    track = as_array(pose if pose is not None else nu, "pose" if pose is not None else "nu", (n, 3))
    use_arr = np.ones(n, bool) if use is None else np.asarray(use, dtype=bool)
    if use_arr.shape != (n,):
        raise ShapeError(f"use: expected shape ({n},), got {use_arr.shape}")
    if n < 3 or np.any(np.diff(t) <= 0):
        raise InputError("t: expected at least 3 strictly increasing sample times")
    if not (lag_s >= 0 and math.isfinite(lag_s)):
        raise InputError(f"lag_s: expected a time constant >= 0, got {lag_s}")
    if not (window_s > 0 and math.isfinite(window_s)):
        raise InputError(f"window_s: expected a window in seconds > 0, got {window_s}")
    if not (isinstance(polyorder, int) and 1 <= polyorder <= 6):
        raise InputError(f"polyorder: expected an integer 1..6, got {polyorder!r}")
    for name, value in (("max_rel_se", max_rel_se), ("min_share", min_share)):
        if not (value > 0 and math.isfinite(value)):
            raise InputError(f"{name}: expected a number > 0, got {value}")
    fit = _coefficient_mask(coefficients)

    period = float(np.median(np.diff(t)))
    w = max(round(window_s / period) | 1, (polyorder + 2) | 1)  # odd, and longer than the polynomial
    half = w // 2
    force = _produced_force(t, tau_net, lag_s)  # (n−1, nodes, 3), in the body frame
    passes = 2 if pose is not None else 1  # the pose is differentiated once to ν, then ν once more
    need = passes * (w - 1) + 1
    rows_y, rows_V, seg_ids, nus = [], [], [], []
    sq = np.zeros((3, 3))
    segments = _segments(t, use_arr, need)
    for s, (a, b) in enumerate(segments):
        dt = float(np.mean(np.diff(t[a:b])))
        c0 = savgol_coeffs(w, polyorder, deriv=0, use="dot")
        c1 = savgol_coeffs(w, polyorder, deriv=1, delta=dt, use="dot")

        def sg(x: np.ndarray, c: np.ndarray = c1) -> np.ndarray:
            # the filter at every sample with a whole window: one dot product per window
            return np.tensordot(sliding_window_view(x, w, axis=0), c, axes=([-1], [0]))

        if pose is not None:
            p = track[a:b].copy()
            p[:, 2] = np.unwrap(p[:, 2])
            psi, p_dot = sg(p[:, 2], c0), sg(p)
            cos, sin = np.cos(psi), np.sin(psi)
            # ν = Rᵀ(ψ)ṗ (1) at each sample: rotate before differentiating again, as the body frame turns
            x = np.column_stack((cos * p_dot[:, 0] + sin * p_dot[:, 1], -sin * p_dot[:, 0] + cos * p_dot[:, 1],
                                 p_dot[:, 2]))
            first = a + half  # the sample x[0] belongs to
        else:
            x, first = track[a:b], a
        m = x.shape[0] - w + 1  # windows of x
        q, hw = _kernel_weights(c1, dt)
        periods = sliding_window_view(force[first:first + m + w - 2], w - 1, axis=0)  # (m, nodes, 3, w − 1)
        y, V, sq_s, centre_nu = _balance(body, x, sg(x), np.einsum("in,cnji->cj", q, periods), hw, w)
        rows_y.append(y)
        rows_V.append(V)
        sq += sq_s
        seg_ids.append(np.full(m, s))
        nus.append(centre_nu)
    if not rows_y:
        raise InputError(f"identify_drag: no stretch of at least {need} usable samples "
                         f"({need * period:.1f} s without a hold or a gap) to fit")
    y = np.concatenate(rows_y)
    V = np.concatenate(rows_V)
    seg = np.concatenate(seg_ids)
    n_rows = y.shape[0]
    peak = np.max(np.abs(np.concatenate(nus)), axis=0)
    balance = np.sqrt(np.max(sq, axis=0) / n_rows)

    d, se, term = np.full(10, np.nan), np.full(10, np.nan), np.full(10, np.nan)
    status = [FIXED if not fit[j] else NOT_EXCITED for j in range(10)]
    rms_res, r2 = np.zeros(3), np.zeros(3)
    for i, axis in enumerate(AXES):
        cols = np.array([j for j in AXIS_COEFFICIENTS[axis] if fit[j]], dtype=int)
        X, yi = V[:, i, cols], y[:, i]
        scale = np.sqrt(np.mean(X * X, axis=0))
        # a column that is zero to rounding: the run never moved along that regressor
        live = scale > 1e-12 * max(1.0, float(np.max(scale, initial=0.0)))
        resid = yi
        if np.any(live):
            Xl = X[:, live] / scale[live]  # unit-RMS columns: a well-scaled normal matrix
            coef, *_ = np.linalg.lstsq(Xl, yi, rcond=None)
            resid = yi - Xl @ coef
            try:
                sd = np.sqrt(np.maximum(np.diag(_newey_west(Xl, resid, seg, 2 * (need - 1))), 0.0))
            except np.linalg.LinAlgError:  # collinear regressors: no separate estimates
                sd = np.full(coef.shape, np.inf)
            for k, j in enumerate(cols[live]):
                d[j] = coef[k] / scale[live][k]
                se[j] = sd[k] / scale[live][k]
                term[j] = abs(coef[k])  # RMS of V_j d̂_j: a unit column times its coefficient
        rms_res[i] = math.sqrt(float(np.mean(resid**2)))
        r2[i] = _r2(yi, float(resid @ resid))
        for j in cols:
            if not math.isnan(d[j]):
                good = (se[j] <= max_rel_se * abs(d[j]) and term[j] >= rms_res[i]
                        and term[j] >= min_share * balance[i])
                status[j] = IDENTIFIED if good else WEAK
    return DragIdentification(d=_readonly(d), se=_readonly(se), status=tuple(status), term_rms=_readonly(term),
                              rms_residual=_readonly(rms_res), r2=_readonly(r2), balance_rms=_readonly(balance),
                              peak_speed=_readonly(peak), n_samples=n_rows, n_segments=len(segments),
                              window_s=w * period, polyorder=polyorder, lag_s=lag_s, max_rel_se=max_rel_se,
                              min_share=min_share, max_turn_rad=float(peak[2] * (need - 1) * period))
