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
spinning faster smears ν, and ν given directly (``nu=``) is then the better input.

**Velocity from the measurements.** A pose track sampled at the loop's rate from 1 Hz fixes with 1 m of noise
differentiates into velocities of metres per second that the hull never had. :func:`smooth_track` makes ν from
the raw fixes and compass headings instead: offline local polynomial fits (centred, no lag) whose windows are
chosen by leave-one-out cross-validation, with the noise of one fix and of one heading estimated from the fits'
residuals and propagated exactly through the (linear) smoothers into ν (see :func:`smooth_track` and
:func:`_smoother`). Its :class:`InputNoise` goes with it into :func:`identify_drag`.

The derivative filter c annihilates constants, so it acts on ν̇ through a kernel (Peano's theorem):
Σ_j c_j ν(t_j) = ∫ K(s) ν̇(s) ds with K(s) = Σ_{t_j > s} c_j, a step function over the window that integrates to
1. Every other term of (2) is put through the same K: the produced force exactly (it is known between samples:
held command plus lag), C(ν)ν and V(ν) by the trapezoid rule on their samples. So the filtered equation

    M (c ⊛ ν) = K ⊛ τ_a − K ⊛ C(ν)ν − (K ⊛ V(ν)) d

holds however much the command changes from one period to the next; smoothing the force with some other
filter than the one that differentiated ν leaves a mismatch of the size of the command's chatter.

V(ν) is block-structured: the surge row holds only (X_u, X_uu), the sway row (Y_v, Y_r, Y_vv, Y_vr) and the yaw
row (N_v, N_r, N_vv, N_vr), so the stacked problem splits into three independent least-squares problems, one
per axis, each with its own residual.

Each is a *constrained* least-squares problem: every drag coefficient >= 0, no upper bound (the model's drag
dissipates, and a profile's d must be >= 0 for the projection (19)), solved by bounded-variable least squares
(scipy.optimize.lsq_linear, method "bvls", bounds [0, ∞)). A coefficient the data would make negative sits at
its bound 0 (status *at bound 0*); the unconstrained least squares is kept beside it (``d_free``) to show by how
much. The residuals are correlated in time (neighbouring windows share data, a smoothed velocity shares its
noise over its window), so the standard errors are Newey-West (HAC, Bartlett weights, bandwidth twice the
filters' span plus the input noise's correlation time, in samples, within each stretch of data): plain OLS
standard errors would be several times too small. Those of a coefficient off its bound are conditional on the
ones at the bound being 0 (OLS on the active set); one at its bound has none. They cover noise, not model error
(a wrong mass, thrust map or lag).

**Noise check.** The fit is repeated ``noise_trials`` times with another independent draw of the input's noise
added (:attr:`InputNoise.draw`: for a :class:`VelocityTrack`, new noise on every fix and heading, pushed through
the smoothers; otherwise white noise on the pose or ν, of the size the second differences of the input show).
The spread of each coefficient over those fits (``noise_sd``) is how much the noise alone moves it, and the RMS
change of the filtered force balance (``noise_floor``) how much of the residual the noise accounts for.

Identifiability rule. A coefficient is *identified* when all four hold:

1. its relative standard error SE/|d̂| is at most ``max_rel_se`` (default 10 %);
2. its term explains at least what the axis's fit leaves unexplained: RMS(K⊛V_j d̂_j) ≥ RMS residual;
3. its term is at least ``min_share`` (default 2 %) of the axis's force balance, the largest of RMS τ_a,
   RMS Mν̇ and RMS C(ν)ν: a drag term that is a small difference of large known terms (e.g. yaw drag beside the
   Munk moment (m_v − m_u)uv of a hull moving with sideslip) is swamped by a few per cent of error in the mass
   or the thrust map, which no standard error shows;
4. the noise alone moves it by at most ``max_rel_se`` of its value (noise_sd ≤ max_rel_se·|d̂|).

A regressor column that is (numerically) zero over the run is *not excited*: no estimate (NaN). Everything
else is *weak* or *at bound 0*: estimated, but the run does not pin it down, and ``cause`` says why:

- ``noise``: the noise alone moves it beyond rule 4 by a force that matters (at least ``max_rel_se`` of its
  term, or of ``min_share`` of the balance, whichever is larger), or the axis's residual is mostly noise
  (noise_floor ≥ 0.7 × residual); at the bound: the noise moves its unconstrained estimate by a force of at
  least ``min_share`` of the balance and by at least half its standard error. Steadier measurements, not a
  different run, would pin it down.
- ``excitation``: not noise, and its term is under ``min_share`` of the balance: the run hardly exercises it.
- ``model``: not noise, its term matters, yet the residual stays above what the noise explains (or, at the
  bound, the unconstrained estimate lies more than 2 SE below 0): the mass, the thrust map, the lag, sensor
  timing, a current or wind are not as modelled.
- ``consistent with 0`` (at the bound only): none of the above; the coefficient may simply be 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.optimize import lsq_linear, nnls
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

DRAG_UNITS: dict[str, str] = {
    "X_u": "N·s/m", "Y_v": "N·s/m", "Y_r": "N·s/rad", "N_v": "N·s", "N_r": "N·m·s/rad",
    "X_uu": "N·s²/m²", "Y_vv": "N·s²/m²", "Y_vr": "N·s²/(m·rad)", "N_vv": "N·s²/m", "N_vr": "N·s²/rad",
}
"""The SI unit of each coefficient of d (a term of V(ν)d is a force in N, or a moment in N·m, in yaw)."""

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
AT_BOUND = "at bound 0"
NOT_EXCITED = "not excited"
FIXED = "fixed"

# why a coefficient is weak or at its bound (DragIdentification.cause)
NOISE = "noise"
EXCITATION = "excitation"
MODEL = "model"
ZERO = "consistent with 0"

FORCE_UNITS: dict[str, str] = {"surge": "N", "sway": "N", "yaw": "N·m"}
SPEED_UNITS: dict[str, str] = {"surge": "m/s", "sway": "m/s", "yaw": "rad/s"}
_SPEED_NAMES = {"surge": "u", "sway": "v", "yaw": "r"}
# the velocity (0 u, 1 v, 2 r) whose noise matters most to each coefficient's regressor in V(ν)
_REGRESSOR_SPEED = {"X_u": 0, "Y_v": 1, "Y_r": 2, "N_v": 1, "N_r": 2, "X_uu": 0, "Y_vv": 1, "Y_vr": 1, "N_vv": 1,
                    "N_vr": 1}


@dataclass(frozen=True, eq=False)
class InputNoise:
    """The noise in the velocity a fit rests on, and a way to draw more of it.

    ``sigma_nu`` (3,): the RMS noise of u, v (m/s) and r (rad/s). ``method``: how it was estimated, in words.
    ``draw(rng)``: the fit's input (the ``pose`` or ``nu`` given to :func:`identify_drag`, same shape) with an
    independent draw of that noise added, which the noise check re-fits. ``correlation_s``: how long the noise
    stays correlated in that input (a smoothing window), for the standard errors' bandwidth. ``detail``: the
    numbers behind it (e.g. σ of one fix in m), for reports.
    """

    sigma_nu: np.ndarray
    method: str
    draw: Callable[[np.random.Generator], np.ndarray] = field(repr=False)
    correlation_s: float = 0.0
    detail: dict = field(default_factory=dict)


# ------------------------------------------------------------------- velocity from the measurements

_WIDTHS = (5, 7, 9, 13, 17, 25, 33)  # candidate windows, in samples, for the cross-validation


def _local_poly(q: np.ndarray, s: np.ndarray, width: float, degree: int):
    """Local polynomial fits: for each time q_k, the polynomial of ``degree`` fitted by least squares to the
    samples at times ``s`` within ±width/2 of q_k, as weight rows (Σ_i w_ki y_i is the fit's value, resp. its
    derivative, at q_k). Returns CSR matrices (values, derivatives) of shape (len(q), len(s)) and a bool mask
    of the rows that have a fit: at least degree + 2 samples with one on each side of q_k (no extrapolation)."""
    from scipy.sparse import csr_matrix

    half = 0.5 * width
    lo = np.searchsorted(s, q - half, side="left")
    hi = np.searchsorted(s, q + half, side="right")
    ok = np.zeros(q.shape[0], bool)
    indptr, indices, wv, wd = [0], [], [], []
    for k in range(q.shape[0]):
        a, b = int(lo[k]), int(hi[k])
        if b - a >= degree + 2 and s[a] <= q[k] <= s[b - 1]:
            x = (s[a:b] - q[k]) / half  # scaled: a well-conditioned normal matrix
            X = np.vander(x, degree + 1, increasing=True)
            try:
                P = np.linalg.solve(X.T @ X, X.T)  # rows: the coefficients' weights
            except np.linalg.LinAlgError:
                P = None
            if P is not None:
                ok[k] = True
                indices.extend(range(a, b))
                wv.append(P[0])
                wd.append(P[1] / half)
        indptr.append(len(indices))
    cat = (lambda parts: np.concatenate(parts) if parts else np.zeros(0))
    shape = (q.shape[0], s.shape[0])
    idx = np.array(indices, dtype=np.int64)
    ptr = np.array(indptr, dtype=np.int64)
    return csr_matrix((cat(wv), idx, ptr), shape=shape), csr_matrix((cat(wd), idx, ptr), shape=shape), ok


def _smoother(s: np.ndarray, y: np.ndarray, width: float | None, degree: int, what: str) -> tuple[float, float]:
    """The window of the local polynomial smoother of samples ``y`` (n, k) at times ``s``, and σ̂ of one
    sample's noise (pooled over the k columns).

    The window, when not given, minimises the leave-one-out cross-validation error (for a linear smoother the
    left-out residual is (y_i − ŷ_i)/(1 − H_ii)) over 5 … 33 sample periods. σ̂² = RSS / (n − 2 tr H + tr HᵀH),
    the residual sum of squares over its expected value per unit noise variance for white noise; motion the
    smoother cannot follow counts as noise, so σ̂ errs high, never low, for white noise."""
    period = float(np.median(np.diff(s)))
    candidates = [width] if width is not None else [k * period for k in _WIDTHS]
    best = None
    for w in candidates:
        H, _, ok = _local_poly(s, s, w, degree)
        if ok.sum() < max(degree + 3, 0.8 * s.shape[0]):
            continue
        h = H.diagonal()
        resid = (y - H @ y)[ok]
        cv = float(np.mean((resid / (1.0 - h[ok])[:, None]) ** 2))
        if best is None or cv < best[0]:
            Hok = H[np.flatnonzero(ok)]
            dof = ok.sum() - 2.0 * h[ok].sum() + float(Hok.multiply(Hok).sum())
            best = (cv, w, math.sqrt(float(np.sum(resid**2)) / (y.shape[1] * max(dof, 1.0))))
    if best is None:
        raise InputError(f"{what}: too few samples, or gaps too long, for a smoothing window "
                         f"(at most {candidates[-1]:.3g} s); expected several samples per window")
    return best[1], best[2]


@dataclass(frozen=True, eq=False)  # holds arrays: compared by identity
class VelocityTrack:
    """Pose and body velocity at times ``t``, smoothed offline from the measurements (:func:`smooth_track`).

    ``pose`` (n, 3: north m, east m, ψ rad, unwrapped) and ``nu`` (n, 3: u, v m/s, r rad/s) are 0 where ``ok`` is
    False (no fit there: before the first or after the last measurement, or in a gap longer than the window).
    ``sigma_position_m`` and ``sigma_heading_rad`` estimate the noise of one fix (per axis) and one heading;
    ``noise`` is what they make of ν (the :class:`InputNoise` to give :func:`identify_drag` with ``nu``).
    """

    t: np.ndarray
    pose: np.ndarray
    nu: np.ndarray
    ok: np.ndarray
    sigma_position_m: float
    sigma_heading_rad: float
    position_window_s: float
    heading_window_s: float
    n_fixes: int
    n_headings: int
    noise: InputNoise


def _measurements(t: object, values: object, name: str, k: int) -> tuple[np.ndarray, np.ndarray]:
    tt = as_array(t, f"{name} times", (None,))
    vv = as_array(values, name, (tt.shape[0], k)) if k > 1 else as_array(values, name, (tt.shape[0],))[:, None]
    order = np.argsort(tt, kind="stable")
    tt, vv = tt[order], vv[order]
    keep = np.append(True, np.diff(tt) > 0)  # one sample per time
    if keep.sum() < 5:
        raise InputError(f"{name}: {int(keep.sum())} samples at distinct times; expected at least 5")
    return tt[keep], vv[keep]


def smooth_track(t: object, fix_t: object, fix_ne: object, heading_t: object, heading_psi: object, *,
                 position_window_s: float | None = None, heading_window_s: float | None = None,
                 degree: int = 2) -> VelocityTrack:
    """Body velocity ν at times ``t`` from the raw measurements: position fixes (``fix_t`` s, ``fix_ne`` (m, 2)
    north and east in metres, of the reference point) and compass headings (``heading_t`` s, ``heading_psi``
    rad, in the same frame).

    Offline, so centred: each of north, east and the unwrapped heading is fitted by a local polynomial of
    ``degree`` (2) over a window around each time of ``t``; the fit's derivative gives ṗ, and ν = Rᵀ(ψ)ṗ (1)
    with ψ and r from the heading's fit. No lag, unlike a causal estimator's velocity (the loop's Kalman filter
    or difference + low-pass), whose noise the loop's gains set, not what the sensors allow. The windows, unless
    given, minimise the leave-one-out cross-validation error of each smoother (see :func:`_smoother`), which
    also estimates the noise of one fix and one heading. That noise, taken as white from one measurement to the
    next, is propagated exactly through the (linear) smoothers into ν: σ_u = σ_v = σ_fix·RMS‖w_ṗ‖,
    σ_r = σ_ψ·RMS‖w_ψ̇‖ over the times used, with w the derivative weights. GPS errors that drift slowly (over
    minutes) look like motion to a smoother: then σ is underestimated and the velocity carries the drift.
    """
    t = as_array(t, "t", (None,))
    ft, ne = _measurements(fix_t, fix_ne, "fix_ne", 2)
    ht, psi = _measurements(heading_t, heading_psi, "heading_psi", 1)
    psi = np.unwrap(psi[:, 0])[:, None]
    for name, value in (("position_window_s", position_window_s), ("heading_window_s", heading_window_s)):
        if value is not None and not (value > 0 and math.isfinite(value)):
            raise InputError(f"{name}: expected a window in seconds > 0, got {value}")
    wp, sigma_p = _smoother(ft, ne, position_window_s, degree, "fixes")
    wh, sigma_h = _smoother(ht, psi, heading_window_s, degree, "headings")
    Pv, Pd, ok_p = _local_poly(t, ft, wp, degree)
    Hv, Hd, ok_h = _local_poly(t, ht, wh, degree)
    ok = ok_p & ok_h

    def body_velocity(ne_: np.ndarray, psi_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        heading, rate = Hv @ psi_[:, 0], Hd @ psi_[:, 0]
        pdot = Pd @ ne_
        c, s = np.cos(heading), np.sin(heading)
        nu = np.column_stack((c * pdot[:, 0] + s * pdot[:, 1], -s * pdot[:, 0] + c * pdot[:, 1], rate))
        pose = np.column_stack((Pv @ ne_, heading))
        return np.where(ok[:, None], pose, 0.0), np.where(ok[:, None], nu, 0.0)

    pose, nu = body_velocity(ne, psi)
    rows = np.flatnonzero(ok)
    rms_w = (lambda W: math.sqrt(float(W[rows].multiply(W[rows]).sum()) / max(rows.size, 1)))
    sigma_nu = np.array([sigma_p * rms_w(Pd), sigma_p * rms_w(Pd), sigma_h * rms_w(Hd)])

    def draw(rng: np.random.Generator) -> np.ndarray:
        return body_velocity(ne + rng.normal(0.0, sigma_p, ne.shape), psi + rng.normal(0.0, sigma_h, psi.shape))[1]

    method = (f"local quadratic fits of the {ft.shape[0]} fixes over {wp:.3g} s and the {ht.shape[0]} headings over "
              f"{wh:.3g} s (windows by leave-one-out cross-validation); σ of one fix {sigma_p:.3g} m and of one "
              f"heading {math.degrees(sigma_h):.3g}° from their residuals, propagated into ν")
    noise = InputNoise(sigma_nu=_readonly(sigma_nu), method=method, draw=draw, correlation_s=wp,
                       detail={"sigma_fix_m": sigma_p, "sigma_heading_deg": math.degrees(sigma_h),
                               "position_window_s": wp, "heading_window_s": wh})
    return VelocityTrack(t=_readonly(t.copy()), pose=_readonly(pose), nu=_readonly(nu), ok=_readonly(ok),
                         sigma_position_m=sigma_p, sigma_heading_rad=sigma_h, position_window_s=wp,
                         heading_window_s=wh, n_fixes=int(ft.shape[0]), n_headings=int(ht.shape[0]), noise=noise)


# ------------------------------------------------------------------------------------------------ identification


@dataclass(frozen=True, eq=False)  # holds arrays: compared by identity
class DragIdentification:
    """The ten drag coefficients identified from a run (in :data:`~asvops.core.model.DRAG_NAMES` order).

    ``d`` (SI units of :data:`DRAG_UNITS`) is the constrained fit, every coefficient >= 0; ``se`` its standard
    error (NaN at the bound); ``d_free``/``se_free`` the unconstrained least squares, for comparison.
    ``status`` per coefficient: ``identified``, ``weak``, ``at bound 0``, ``not excited`` (the rule in the
    module docstring), or ``fixed`` (left out of the fit, held at 0); ``cause`` says why a weak or at-bound one
    is so: ``noise``, ``excitation``, ``model`` or ``consistent with 0`` (None otherwise). ``noise_sd`` is the
    spread of each coefficient when the fit is repeated with another draw of the velocity noise
    (``noise_trials`` times; ``noise_sd_free`` the same for the unconstrained fit), ``sigma_nu`` that noise (u, v m/s, r rad/s) and ``noise_method`` how it was
    estimated. ``term_rms`` is RMS(V_j d̂_j), the force its term explains (N or N·m), ``regressor_rms`` the RMS
    of its regressor. Per axis (surge, sway, yaw): ``rms_residual``, ``r2``, ``balance_rms`` (the largest of RMS
    τ_a, RMS Mν̇ and RMS C(ν)ν), ``noise_floor`` (how much the velocity noise moves the axis's filtered force
    balance, RMS), ``peak_speed`` and ``rms_speed`` (|u|, |v|, |r| over the samples used). ``n_samples`` rows
    were used, from ``n_segments`` stretches of uninterrupted data. ``max_turn_rad`` is the largest heading
    change over the filters' span (|r| × span).
    """

    d: np.ndarray
    se: np.ndarray
    d_free: np.ndarray
    se_free: np.ndarray
    status: tuple[str, ...]
    cause: tuple[str | None, ...]
    term_rms: np.ndarray
    regressor_rms: np.ndarray
    noise_sd: np.ndarray
    noise_sd_free: np.ndarray
    rms_residual: np.ndarray
    r2: np.ndarray
    balance_rms: np.ndarray
    noise_floor: np.ndarray
    peak_speed: np.ndarray
    rms_speed: np.ndarray
    sigma_nu: np.ndarray
    noise_method: str
    noise_trials: int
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
        """SE/|d̂| per coefficient (NaN where there is no estimate or it sits at its bound)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.se / np.abs(self.d)

    def axis_identified(self, axis: str) -> bool:
        """Whether any coefficient of ``axis`` (surge, sway or yaw) was identified."""
        return any(self.status[j] == IDENTIFIED for j in AXIS_COEFFICIENTS[axis])

    def axis_causes(self, axis: str) -> set[str]:
        """The causes of the weak or at-bound coefficients of ``axis``."""
        return {self.cause[j] for j in AXIS_COEFFICIENTS[axis] if self.cause[j] is not None}

    def why(self, j: int) -> str:
        """Why coefficient ``j`` has its status, in words, units on every number."""
        s, axis = self.status[j], next(a for a, cols in AXIS_COEFFICIENTS.items() if j in cols)
        i, name = AXES.index(axis), DRAG_NAMES[j]
        unit, fu = DRAG_UNITS[name], FORCE_UNITS[axis]
        if s == FIXED:
            return "left out of the fit (held at 0)"
        if s == NOT_EXCITED:
            return f"not excited: its regressor is zero over the run (the run never moved that way in {axis})"
        k = _REGRESSOR_SPEED[name]  # the velocity its regressor is made of
        sk, ku = "uvr"[k], ("m/s", "m/s", "rad/s")[k]
        speed = f"σ_{sk} {self.sigma_nu[k]:.2g} {ku} against an RMS {sk} of {self.rms_speed[k]:.2g} {ku}"
        noise = ""
        if math.isfinite(self.noise_sd[j]):
            noise = (f"the velocity noise alone moves it by ±{self.noise_sd[j]:.2g} {unit} (its force by "
                     f"±{self.noise_sd[j] * self.regressor_rms[j]:.3g} {fu}; {speed})")
        if s == IDENTIFIED:
            return f"identified: {self.d[j]:.4g} ± {self.se[j]:.2g} {unit}" + (f"; {noise}" if noise else "")
        cause = self.cause[j]
        if s == AT_BOUND:
            text = (f"held at its bound 0 (drag >= 0): unconstrained it would be {self.d_free[j]:.3g} ± "
                    f"{self.se_free[j]:.2g} {unit}")
            if cause == NOISE:
                return (f"{text}; noise, not the run's excitation, is what limits it: the velocity noise alone moves "
                        f"the unconstrained estimate by ±{self.noise_sd_free[j]:.2g} {unit} (its force by "
                        f"±{self.noise_sd_free[j] * self.regressor_rms[j]:.3g} {fu}; {speed})")
            if cause == MODEL:
                return (f"{text}, more than 2 standard errors below 0: the model lacks something on the {axis} "
                        "axis (the mass, the thrust map, the lag, sensor timing, a current or wind)")
            return f"{text}: consistent with 0"
        reasons = []
        if not self.rel_se[j] <= self.max_rel_se:
            reasons.append(f"relative standard error {self.rel_se[j]:.0%} > {self.max_rel_se:.0%}")
        if self.term_rms[j] < self.rms_residual[i]:
            reasons.append(f"its force {self.term_rms[j]:.3g} {fu} is below the {axis} residual "
                           f"{self.rms_residual[i]:.3g} {fu}")
        if self.term_rms[j] < self.min_share * self.balance_rms[i]:
            reasons.append(f"its force {self.term_rms[j]:.3g} {fu} is under {self.min_share:.0%} of the {axis} "
                           f"force balance {self.balance_rms[i]:.3g} {fu}")
        if math.isfinite(self.noise_sd[j]) and not self.noise_sd[j] <= self.max_rel_se * abs(self.d[j]):
            reasons.append(f"noise alone spreads it by {self.noise_sd[j] / abs(self.d[j]):.0%}" if self.d[j] else
                           "noise alone spreads it")
        lead = {NOISE: f"noise, not the run's excitation, limits it: {noise}",
                EXCITATION: "the run hardly exercises it",
                MODEL: (f"the {axis} residual {self.rms_residual[i]:.3g} {fu} is more than the velocity noise "
                        f"explains ({self.noise_floor[i]:.3g} {fu}): model error (the mass, the thrust map, the "
                        "lag, sensor timing, a current or wind)")}.get(cause, "weak")
        return f"{self.d[j]:.3g} ± {self.se[j]:.2g} {unit}, {lead}" + ("; " + "; ".join(reasons) if reasons else "")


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


def _bounded(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """min ‖X c − y‖ subject to c >= 0 (scipy.optimize.lsq_linear, bounded-variable least squares, bounds
    [0, ∞) on every coefficient); returns c and the mask of coefficients at their bound 0."""
    res = lsq_linear(X, y, bounds=(0.0, np.inf), method="bvls", tol=1e-12)
    c = np.maximum(res.x, 0.0)
    return c, (res.active_mask == -1) | (c <= 0.0)


class _Balance:
    """The filtered force balance of a run for any velocity track of it: what stays fixed (segments, filters,
    the produced force through the kernel) is computed once, so the noise check can re-fit cheaply."""

    def __init__(self, t: np.ndarray, tau_net: np.ndarray, body: RigidBody, use: np.ndarray, is_pose: bool,
                 lag_s: float, window_s: float, polyorder: int) -> None:
        self.body, self.is_pose = body, is_pose
        self.period = period = float(np.median(np.diff(t)))
        self.w = w = max(round(window_s / period) | 1, (polyorder + 2) | 1)  # odd, longer than the polynomial
        self.polyorder = polyorder
        self.passes = 2 if is_pose else 1  # the pose is differentiated once to ν, then ν once more
        self.need = self.passes * (w - 1) + 1
        self.segments = _segments(t, use, self.need)
        force = _produced_force(t, tau_net, lag_s)  # (n−1, nodes, 3), in the body frame
        self.parts = []
        for a, b in self.segments:
            dt = float(np.mean(np.diff(t[a:b])))
            c0 = savgol_coeffs(w, polyorder, deriv=0, use="dot")
            c1 = savgol_coeffs(w, polyorder, deriv=1, delta=dt, use="dot")
            first = a + (w // 2 if is_pose else 0)  # the sample the first velocity belongs to
            m = (b - a) - self.passes * (w - 1)  # windows of the velocity
            q, hw = _kernel_weights(c1, dt)
            periods = sliding_window_view(force[first:first + m + w - 2], w - 1, axis=0)  # (m, nodes, 3, w − 1)
            self.parts.append((a, b, c0, c1, hw, np.einsum("in,cnji->cj", q, periods)))

    def _sg(self, x: np.ndarray, c: np.ndarray) -> np.ndarray:
        # the filter at every sample with a whole window: one dot product per window
        return np.tensordot(sliding_window_view(x, self.w, axis=0), c, axes=([-1], [0]))

    def rows(self, track: np.ndarray):
        """y (rows, 3), V (rows, 3, 10), sums of squares of the three terms (3, 3), ν at the window centres."""
        ys, Vs, nus = [], [], []
        sq = np.zeros((3, 3))
        for a, b, c0, c1, hw, force in self.parts:
            if self.is_pose:
                p = track[a:b].copy()
                p[:, 2] = np.unwrap(p[:, 2])
                psi, p_dot = self._sg(p[:, 2], c0), self._sg(p, c1)
                cos, sin = np.cos(psi), np.sin(psi)
                # ν = Rᵀ(ψ)ṗ (1) at each sample: rotate before differentiating again, as the body frame turns
                x = np.column_stack((cos * p_dot[:, 0] + sin * p_dot[:, 1], -sin * p_dot[:, 0] + cos * p_dot[:, 1],
                                     p_dot[:, 2]))
            else:
                x = track[a:b]
            y, V, sq_s, centre = _balance(self.body, x, self._sg(x, c1), force, hw, self.w)
            ys.append(y)
            Vs.append(V)
            nus.append(centre)
            sq += sq_s
        return np.concatenate(ys), np.concatenate(Vs), sq, np.concatenate(nus)

    def default_noise(self, track: np.ndarray) -> InputNoise:
        """White noise per axis of the input, σ̂ by the difference-based estimator of Gasser, Sroka and
        Jennen-Steinmetz (1986): the pseudo-residuals ε_i = ½x_{i−1} − x_i + ½x_{i+1} (what a straight line
        through the two neighbours misses) have variance 1.5 σ² for white noise and next to none for motion
        that is smooth over three samples, so σ̂² = mean(ε²)/1.5. For a pose the noise is pushed through the
        derivative filter into ν (σ_ν = σ̂·‖c₁‖). Noise correlated from sample to sample (a filter's output, a
        pose track predicted between fixes) looks smooth to it, so σ̂ is then too small; motion that kinks from
        sample to sample counts as noise."""
        res = []
        for a, b, *_ in self.parts:
            x = track[a:b].copy()
            if self.is_pose:
                x[:, 2] = np.unwrap(x[:, 2])
            res.append(0.5 * x[:-2] - x[1:-1] + 0.5 * x[2:])
        sigma_in = np.sqrt(np.mean(np.concatenate(res) ** 2, axis=0) / 1.5)
        c1_norm = float(np.linalg.norm(self.parts[0][3]))
        if self.is_pose:
            horizontal = math.sqrt(0.5 * (sigma_in[0] ** 2 + sigma_in[1] ** 2))
            sigma_nu = np.array([horizontal, horizontal, sigma_in[2]]) * c1_norm
            what = (f"the pose track's second differences (σ {horizontal:.3g} m, {math.degrees(sigma_in[2]):.3g}°; "
                    "Gasser et al. 1986), taken as white, through the derivative filter")
        else:
            sigma_nu = sigma_in
            what = "the velocity's second differences (Gasser et al. 1986), taken as white"
        mask = np.zeros(track.shape[0], bool)
        for a, b, *_ in self.parts:
            mask[a:b] = True

        def draw(rng: np.random.Generator) -> np.ndarray:
            return track + np.where(mask[:, None], rng.normal(0.0, 1.0, track.shape) * sigma_in, 0.0)

        return InputNoise(sigma_nu=sigma_nu, method=what, draw=draw, detail={"sigma_input": sigma_in.tolist()})


def _fit(V: np.ndarray, y: np.ndarray, fit: np.ndarray, seg: np.ndarray | None, bandwidth: int,
         live_cols: dict[str, np.ndarray] | None = None) -> dict:
    """The three per-axis fits; ``seg`` None skips the standard errors (the noise check needs only d)."""
    d, d_free = np.full(10, np.nan), np.full(10, np.nan)
    se, se_free = np.full(10, np.nan), np.full(10, np.nan)
    at_bound = np.zeros(10, bool)
    term, reg = np.full(10, np.nan), np.full(10, np.nan)
    rms_res, r2 = np.zeros(3), np.zeros(3)
    live_out = {}
    for i, axis in enumerate(AXES):
        cols = np.array([j for j in AXIS_COEFFICIENTS[axis] if fit[j]], dtype=int)
        X, yi = V[:, i, cols], y[:, i]
        scale = np.sqrt(np.mean(X * X, axis=0))
        if live_cols is None:
            # a column that is zero to rounding: the run never moved along that regressor
            live = scale > 1e-12 * max(1.0, float(np.max(scale, initial=0.0)))
        else:
            live = live_cols[axis]
        live_out[axis] = live
        resid = yi
        if np.any(live):
            sc = scale[live]
            Xl = X[:, live] / sc  # unit-RMS columns: a well-scaled problem
            coef, bound = _bounded(Xl, yi)
            resid = yi - Xl @ coef
            free_coef, *_ = np.linalg.lstsq(Xl, yi, rcond=None)
            sd, sd_free = np.full(coef.shape, np.nan), np.full(coef.shape, np.nan)
            if seg is not None:
                try:
                    cov = _newey_west(Xl, yi - Xl @ free_coef, seg, bandwidth)
                    sd_free = np.sqrt(np.maximum(np.diag(cov), 0.0))
                except np.linalg.LinAlgError:  # collinear regressors: no separate estimates
                    sd_free = np.full(coef.shape, np.inf)
                free = ~bound
                if np.any(free):  # the bound ones held at 0: OLS on the others (the active set)
                    try:
                        cov = _newey_west(Xl[:, free], resid, seg, bandwidth)
                        sd[free] = np.sqrt(np.maximum(np.diag(cov), 0.0))
                    except np.linalg.LinAlgError:
                        sd[free] = np.inf
            for k, j in enumerate(cols[live]):
                d[j], d_free[j] = coef[k] / sc[k], free_coef[k] / sc[k]
                se[j], se_free[j] = sd[k] / sc[k], sd_free[k] / sc[k]
                at_bound[j] = bound[k]
                term[j] = abs(coef[k])  # RMS of V_j d̂_j: a unit column times its coefficient
                reg[j] = sc[k]
        rms_res[i] = math.sqrt(float(np.mean(resid**2)))
        r2[i] = _r2(yi, float(resid @ resid))
    return {"d": d, "se": se, "d_free": d_free, "se_free": se_free, "at_bound": at_bound, "term": term,
            "reg": reg, "rms_res": rms_res, "r2": r2, "live": live_out}


def identify_drag(t: object, tau_net: object, body: RigidBody, *, pose: object = None, nu: object = None,
                  use: object = None, lag_s: float = 0.0, window_s: float = 2.0, polyorder: int = 3,
                  coefficients: object = None, max_rel_se: float = 0.1, min_share: float = 0.02,
                  noise: InputNoise | None = None, noise_trials: int = 16, seed: int = 0) -> DragIdentification:
    """Identify the drag coefficients from a run (see the module docstring for the maths and the rule).

    ``t`` (n,) sample times, strictly increasing; ``tau_net`` (n, 3) the net force commanded at t_k and held
    until t_{k+1} (Bτ of what was sent); exactly one of ``pose`` (n, 3: north m, east m, ψ rad) or ``nu``
    (n, 3: body velocity, e.g. :attr:`VelocityTrack.nu`); ``use`` (n,) bool, the samples to fit (e.g. not held;
    a False sample also splits the run there, as does a gap in t over 1.5 periods); ``lag_s`` the thrusters'
    time constant; ``window_s`` and ``polyorder`` the Savitzky-Golay window (seconds, rounded to an odd number
    of samples) and polynomial order; ``coefficients`` the names to fit (default all ten; the others are held
    at 0); ``max_rel_se`` and ``min_share`` the thresholds of the identifiability rule. ``noise``: the noise in
    the input (:attr:`VelocityTrack.noise`; default: estimated from the input itself, see
    :meth:`_Balance.default_noise`); the fit is repeated ``noise_trials`` times with another draw of it added
    (random ``seed``) to see how far noise alone moves each coefficient (0 trials: no noise check).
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
    if not (isinstance(noise_trials, int) and 0 <= noise_trials <= 1000):
        raise InputError(f"noise_trials: expected an integer 0..1000, got {noise_trials!r}")
    fit = _coefficient_mask(coefficients)

    bal = _Balance(t, tau_net, body, use_arr, pose is not None, lag_s, window_s, polyorder)
    if not bal.segments:
        raise InputError(f"identify_drag: no stretch of at least {bal.need} usable samples "
                         f"({bal.need * bal.period:.1f} s without a hold or a gap) to fit")
    y, V, sq, centre_nu = bal.rows(track)
    seg = np.concatenate([np.full(b - a - bal.passes * (bal.w - 1), s) for s, (a, b) in enumerate(bal.segments)])
    n_rows = y.shape[0]
    peak = np.max(np.abs(centre_nu), axis=0)
    rms_speed = np.sqrt(np.mean(centre_nu**2, axis=0))
    balance = np.sqrt(np.max(sq, axis=0) / n_rows)
    if noise is None:
        noise = bal.default_noise(track)
    bandwidth = 2 * (bal.need - 1) + int(round(noise.correlation_s / bal.period))
    f = _fit(V, y, fit, seg, bandwidth)

    # the noise check: the same fit on the same run with another draw of the velocity noise added
    rng = np.random.default_rng(seed)
    draws, free_draws, floor = [], [], np.zeros(3)
    for _ in range(noise_trials):
        yk, Vk, _, _ = bal.rows(np.asarray(noise.draw(rng), dtype=float))
        fk = _fit(Vk, yk, fit, None, 0, live_cols=f["live"])
        draws.append(fk["d"])
        free_draws.append(fk["d_free"])
        floor += np.mean((yk - y) ** 2, axis=0)
    noise_sd = np.std(draws, axis=0, ddof=1) if noise_trials >= 2 else np.full(10, np.nan)
    noise_sd_free = np.std(free_draws, axis=0, ddof=1) if noise_trials >= 2 else np.full(10, np.nan)
    noise_floor = np.sqrt(floor / noise_trials) if noise_trials else np.full(3, np.nan)

    d, se, term = f["d"], f["se"], f["term"]
    status = [FIXED if not fit[j] else NOT_EXCITED for j in range(10)]
    cause: list[str | None] = [None] * 10
    for i, axis in enumerate(AXES):
        res = f["rms_res"][i]
        for j in AXIS_COEFFICIENTS[axis]:
            if not fit[j] or math.isnan(d[j]):
                continue
            noisy = math.isfinite(noise_sd[j]) and noise_sd[j] > max_rel_se * abs(d[j])  # rule 4
            if f["at_bound"][j]:
                status[j] = AT_BOUND
                if (math.isfinite(noise_sd_free[j]) and noise_sd_free[j] * f["reg"][j] >= min_share * balance[i]
                        and noise_sd_free[j] >= 0.5 * f["se_free"][j]):
                    cause[j] = NOISE  # noise moves this term by a force that matters and makes most of its SE
                elif f["d_free"][j] < -2.0 * f["se_free"][j]:
                    cause[j] = MODEL
                else:
                    cause[j] = ZERO
                continue
            good = (se[j] <= max_rel_se * abs(d[j]) and term[j] >= res and term[j] >= min_share * balance[i]
                    and not noisy)
            if good:
                status[j] = IDENTIFIED
                continue
            status[j] = WEAK
            # noise moves it by a force that matters (not just a large fraction of a value near 0), or the
            # residual behind its standard error is mostly noise
            felt = noisy and noise_sd[j] * f["reg"][j] >= max_rel_se * max(term[j], min_share * balance[i])
            if felt or noise_floor[i] >= 0.7 * res:
                cause[j] = NOISE
            else:
                cause[j] = EXCITATION if term[j] < min_share * balance[i] else MODEL
    return DragIdentification(
        d=_readonly(np.where(np.isnan(d), d, np.maximum(d, 0.0))), se=_readonly(se), d_free=_readonly(f["d_free"]),
        se_free=_readonly(f["se_free"]), status=tuple(status), cause=tuple(cause), term_rms=_readonly(term),
        regressor_rms=_readonly(f["reg"]), noise_sd=_readonly(noise_sd), noise_sd_free=_readonly(noise_sd_free),
        rms_residual=_readonly(f["rms_res"]),
        r2=_readonly(f["r2"]), balance_rms=_readonly(balance), noise_floor=_readonly(noise_floor),
        peak_speed=_readonly(peak), rms_speed=_readonly(rms_speed), sigma_nu=_readonly(np.array(noise.sigma_nu, float)),
        noise_method=noise.method, noise_trials=noise_trials, n_samples=n_rows, n_segments=len(bal.segments),
        window_s=bal.w * bal.period, polyorder=polyorder, lag_s=lag_s, max_rel_se=max_rel_se,
        min_share=min_share, max_turn_rad=float(peak[2] * (bal.need - 1) * bal.period))
