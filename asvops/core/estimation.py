"""Pose and velocity estimation from position fixes and headings (the paper's §5.2-§5.3, EQUATIONS.md §7).

Inputs are timestamped position fixes (NED metres; GPS at 0.5-10 Hz or a camera at 10 Hz, irregular, with
gaps) and headings (radians, clockwise from north, possibly at another rate). Both estimators give the pose
p = [x, y, ψ] and the body velocity

    ν = Rᵀ(ψ) ṗ                                                                                     (1)

through one small interface, :class:`EstimatorParams`: each estimator's parameters are a frozen dataclass
whose methods are pure functions of a state, ``update_position(state, t, north, east, sigma_north,
sigma_east)``, ``update_heading(state, t, psi)``, ``estimate(state, t)`` (the estimate at t, a
:class:`StateEstimate`, or None before a position and a heading have both arrived) and ``thrust(state, t, τ)``
(the thrust commanded from t on, for an observer that uses the vessel's model, :mod:`asvops.core.observer`):
each returns the new state, so the loop's step function and a replay give the same results.
:class:`EstimatorRunner` carries the state between calls for everyone else.

:class:`LowPassEstimator` is the paper's method: a backward difference of consecutive fixes (and of consecutive
headings, wrapped) followed by a first-order low-pass filter, discretised exactly for the irregular step,
v ← v + (1 − exp(−2π f_c Δt)) (v_raw − v).

:class:`KalmanEstimator` is a constant-velocity Kalman filter with state (x, y, ẋ, ẏ, ψ, r): white acceleration
with spectral densities q_pos (m²/s³, per axis) and q_psi (rad²/s³), so for a step Δt each (position, rate)
pair has F = [[1, Δt], [0, 1]], Q = q [[Δt³/3, Δt²/2], [Δt²/2, Δt]]; measurements z = x, y (σ_pos, m) and
z = ψ (σ_psi, rad), where each fix may bring its own σ north and east (the receiver's GST). With isotropic q and
diagonal measurement noise this model is exactly three independent two-state filters (x, ẋ), (y, ẏ), (ψ, r),
which is how it is computed, in small compiled kernels on one state array. The translational and heading parts keep their own
times, so position and heading may arrive at different rates and in either order; within one stream times
must not decrease (an older measurement is ignored as stale). Heading innovations are wrapped to (−π, π].

Gating: a fix whose innovation has squared Mahalanobis distance above ``gate_pos`` (chi-square, 2 dof) is
rejected and counted, as is a heading beyond ``gate_psi`` (1 dof): a one-fix GPS jump is not chased. After
``reset_after`` consecutive rejections the measurements are believed instead (the vessel did move, or the
filter was wrong): that block is re-initialised at the latest measurement, with the rate of the last two
rejected measurements (a two-point start), not the rate that lost the track. During a dropout the covariance
simply grows with Δt, which also widens the gate.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any, Protocol

import msgspec
import numpy as np
from numba import njit

from asvops.core.model import wrap_angle, wrap_compiled
from asvops.errors import InputError


class UpdateResult(str, Enum):
    """What an estimator did with one measurement."""

    INITIALISED = "initialised"  # the first of its kind: (re)started the estimate
    ACCEPTED = "accepted"
    REJECTED = "rejected"  # failed the innovation gate; the estimate is unchanged
    RESET = "reset"  # the reset_after-th consecutive rejection: the estimate restarts at it
    STALE = "stale"  # older than what the estimator already used; ignored


class StateEstimate(msgspec.Struct, frozen=True, eq=False, gc=False):  # holds arrays: compared by identity
    """The estimate at time ``t``: pose p = [x, y, ψ] (m, m, rad; ψ in (−π, π]), body velocity ν = [u, v, r],
    inertial rates ṗ = [ẋ, ẏ, ψ̇], the covariance of (x, y, ẋ, ẏ, ψ, r) (6, 6) or None, and the ages (s) of
    the last position and heading used."""

    t: float
    p: np.ndarray
    nu: np.ndarray
    p_dot: np.ndarray
    cov: np.ndarray | None
    position_age: float
    heading_age: float


class EstimatorParams(Protocol):
    """What the step needs of an estimator: its parameters, whose methods are pure functions of a state."""

    def initial_state(self) -> Any: ...

    def update_position(self, state: Any, t: float, north: float, east: float, sigma_north: float | None = None,
                        sigma_east: float | None = None) -> tuple[Any, UpdateResult]: ...

    def update_heading(self, state: Any, t: float, psi: float) -> tuple[Any, UpdateResult]: ...

    def estimate(self, state: Any, t: float) -> tuple[Any, StateEstimate | None]: ...

    def thrust(self, state: Any, t: float, tau: np.ndarray) -> Any: ...


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise InputError(f"{name}: expected a finite number, got {v!r}")


def _sigmas(sigma_north: float | None, sigma_east: float | None) -> None:
    """Raise the error for a fix's standard deviation that is not positive and finite (None is the default)."""
    for name, sigma in (("sigma_north", sigma_north), ("sigma_east", sigma_east)):
        if sigma is not None and not (sigma > 0 and math.isfinite(sigma) and math.isfinite(sigma * sigma)):
            raise InputError(f"{name}: expected a positive standard deviation, got {sigma!r}")
    raise InputError(f"sigma_north, sigma_east: expected positive standard deviations, got {sigma_north!r}, "
                     f"{sigma_east!r}")


def _make_estimate(t: float, x: float, y: float, psi: float, xd: float, yd: float, r: float,
                   cov: np.ndarray | None, t_pos: float, t_hdg: float) -> StateEstimate:
    c, s = math.cos(psi), math.sin(psi)
    rows = np.array(((x, y, psi), (c * xd + s * yd, -s * xd + c * yd, r), (xd, yd, r)))  # p, ν, ṗ: one allocation
    return StateEstimate(t, rows[0], rows[1], rows[2], cov, t - t_pos if t > t_pos else 0.0,
                         t - t_hdg if t > t_hdg else 0.0)


# --------------------------------------------------------------------------------------------------------------
# The paper's estimator: backward difference + first-order low-pass


@dataclass(frozen=True)
class LowPassParams:
    """Cutoff frequencies (Hz) of the first-order low-pass on the differenced velocity and yaw rate."""

    cutoff_hz: float = 0.5
    rate_cutoff_hz: float | None = None  # None: the same as cutoff_hz

    def __post_init__(self) -> None:
        if not (self.cutoff_hz > 0 and math.isfinite(self.cutoff_hz)):
            raise InputError(f"cutoff_hz: expected a positive frequency, got {self.cutoff_hz!r}")
        if self.rate_cutoff_hz is not None and not (self.rate_cutoff_hz > 0 and math.isfinite(self.rate_cutoff_hz)):
            raise InputError(f"rate_cutoff_hz: expected a positive frequency or None, got {self.rate_cutoff_hz!r}")

    def initial_state(self) -> LowPassState:
        return LowPassState()

    def update_position(self, state: LowPassState, t: float, north: float, east: float,
                        sigma_north: float | None = None,
                        sigma_east: float | None = None) -> tuple[LowPassState, UpdateResult]:
        """:func:`lowpass_update_position` (a difference has no use for the fix's accuracy)."""
        return lowpass_update_position(self, state, t, north, east)

    def update_heading(self, state: LowPassState, t: float, psi: float) -> tuple[LowPassState, UpdateResult]:
        return lowpass_update_heading(self, state, t, psi)

    def estimate(self, state: LowPassState, t: float) -> tuple[LowPassState, StateEstimate | None]:
        return state, lowpass_estimate(self, state, t)

    def thrust(self, state: LowPassState, t: float, tau: np.ndarray) -> LowPassState:
        """The thrust commanded from ``t`` on: the low-pass does not use it."""
        return state


@dataclass(frozen=True, slots=True)
class LowPassState:
    """Last fix (t_pos, x, y) with the filtered velocity (vx, vy); last heading (t_hdg, psi) with the filtered
    yaw rate r. ``t_pos``/``t_hdg`` are None until the first of each arrives."""

    t_pos: float | None = None
    x: float = 0.0
    y: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    t_hdg: float | None = None
    psi: float = 0.0
    r: float = 0.0


def lowpass_update_position(params: LowPassParams, state: LowPassState, t: float, north: float,
                            east: float) -> tuple[LowPassState, UpdateResult]:
    """Backward difference (x_k − x_{k−1})/Δt, then v ← v + α(v_raw − v), α = 1 − exp(−2π f_c Δt)."""
    t, north, east = float(t), float(north), float(east)
    if not math.isfinite(t + north + east):  # one test for the three (an infinity or a NaN spoils the sum)
        _finite("position", t, north, east)
    if state.t_pos is None:
        return replace(state, t_pos=t, x=north, y=east, vx=0.0, vy=0.0), UpdateResult.INITIALISED
    dt = t - state.t_pos
    if dt <= 0.0:
        return state, UpdateResult.STALE
    alpha = -math.expm1(-2.0 * math.pi * params.cutoff_hz * dt)
    vx = state.vx + alpha * ((north - state.x) / dt - state.vx)
    vy = state.vy + alpha * ((east - state.y) / dt - state.vy)
    return replace(state, t_pos=t, x=north, y=east, vx=vx, vy=vy), UpdateResult.ACCEPTED


def lowpass_update_heading(params: LowPassParams, state: LowPassState, t: float,
                           psi: float) -> tuple[LowPassState, UpdateResult]:
    """Backward difference wrap(ψ_k − ψ_{k−1})/Δt of the heading, then the same low-pass."""
    t, psi = float(t), float(psi)
    if not math.isfinite(t + psi):
        _finite("heading", t, psi)
    psi = wrap_angle(psi)
    if state.t_hdg is None:
        return replace(state, t_hdg=t, psi=psi, r=0.0), UpdateResult.INITIALISED
    dt = t - state.t_hdg
    if dt <= 0.0:
        return state, UpdateResult.STALE
    fc = params.cutoff_hz if params.rate_cutoff_hz is None else params.rate_cutoff_hz
    alpha = -math.expm1(-2.0 * math.pi * fc * dt)
    r = state.r + alpha * (wrap_angle(psi - state.psi) / dt - state.r)
    return replace(state, t_hdg=t, psi=psi, r=r), UpdateResult.ACCEPTED


def lowpass_estimate(params: LowPassParams, state: LowPassState, t: float) -> StateEstimate | None:
    """The last measured pose with the filtered rates (no extrapolation, no covariance)."""
    if state.t_pos is None or state.t_hdg is None:
        return None
    return _make_estimate(float(t), state.x, state.y, state.psi, state.vx, state.vy, state.r, None,
                          state.t_pos, state.t_hdg)


def check_noise_model(params: Any, positive: tuple[str, ...], densities: tuple[str, ...]) -> None:
    """The checks a filter's parameters share: ``positive`` names standard deviations (and the like) that must be
    positive and finite, ``densities`` spectral densities >= 0; ``gate_pos`` and ``gate_psi`` are positive
    chi-square thresholds or None, ``reset_after`` an integer >= 1. InputError names the first that is not."""
    for name in positive:
        v = getattr(params, name)
        if not (v > 0 and math.isfinite(v)):
            raise InputError(f"{name}: expected a positive number, got {v!r}")
    for name in densities:
        v = getattr(params, name)
        if not (v >= 0 and math.isfinite(v)):
            raise InputError(f"{name}: expected a spectral density >= 0, got {v!r}")
    for name in ("gate_pos", "gate_psi"):
        v = getattr(params, name)
        if v is not None and not v > 0:
            raise InputError(f"{name}: expected a positive chi-square threshold or None, got {v!r}")
    if not (isinstance(params.reset_after, int) and params.reset_after >= 1):
        raise InputError(f"reset_after: expected an integer >= 1, got {params.reset_after!r}")


def position_update(kernel: Callable, k: np.ndarray, state: Any, t: float, north: float, east: float,
                    sigma_north: float | None, sigma_east: float | None) -> tuple[Any, UpdateResult]:
    """A fix through a compiled filter's ``kernel(k, a, out, t, north, east, σ_n, σ_e) → result`` (σ NaN: the
    filter's own; result −1: a σ it refuses, 4: stale, ``out`` unused): the arguments checked and converted
    here, the new state of the same type as ``state`` around ``out``."""
    t, north, east = float(t), float(north), float(east)
    if not math.isfinite(t + north + east):  # one test for the three (an infinity or a NaN spoils the sum)
        _finite("position", t, north, east)
    sn = math.nan if sigma_north is None else float(sigma_north)
    se = math.nan if sigma_east is None else float(sigma_east)
    out = np.empty(state.a.shape[0])
    result = kernel(k, state.a, out, t, north, east, sn, se)
    if result < 0:
        _sigmas(sigma_north, sigma_east)
    return (state if result == 4 else type(state)(_readonly(out))), _RESULTS[result]


def heading_update(kernel: Callable, k: np.ndarray, state: Any, t: float, psi: float) -> tuple[Any, UpdateResult]:
    """A heading through a compiled filter's ``kernel(k, a, out, t, ψ) → result`` (ψ wrapped), as
    :func:`position_update`."""
    t, psi = float(t), float(psi)
    if not math.isfinite(t + psi):
        _finite("heading", t, psi)
    out = np.empty(state.a.shape[0])
    result = kernel(k, state.a, out, t, wrap_angle(psi))
    return (state if result == 4 else type(state)(_readonly(out))), _RESULTS[result]


class ArrayState:
    """A filter state that is one read-only float64 array ``a``, with its gate counts at the offsets
    ``_pos_counts`` and ``_hdg_counts`` (accepted, rejected, consecutive, resets, then the latest rejection's
    t, value, value; t NaN: none). Two states are equal when their arrays are."""

    __slots__ = ()
    a: np.ndarray
    _pos_counts: int
    _hdg_counts: int

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return bool(np.array_equal(self.a, other.a, equal_nan=True))

    __hash__ = None  # type: ignore[assignment]

    def _counts(self, i: int, values: int) -> GateCounts:
        accepted, rejected, consecutive, resets, t, *last = self.a[i:i + 7].tolist()
        return GateCounts(int(accepted), int(rejected), int(consecutive), int(resets),
                          None if math.isnan(t) else (t, *last[:values]))

    @property
    def pos_counts(self) -> GateCounts:
        return self._counts(self._pos_counts, 2)

    @property
    def hdg_counts(self) -> GateCounts:
        return self._counts(self._hdg_counts, 1)


# --------------------------------------------------------------------------------------------------------------
# Kalman filter


@dataclass(frozen=True)
class KalmanParams:
    """Noise model and gating of :class:`KalmanEstimator`.

    ``sigma_pos`` position noise (m, per axis), ``sigma_psi`` heading noise (rad); ``q_pos`` (m²/s³) and ``q_psi``
    (rad²/s³) the acceleration spectral densities; ``sigma_speed0`` (m/s) and ``sigma_rate0`` (rad/s) the
    initial velocity and yaw-rate uncertainty (the estimate starts at rest); ``gate_pos`` (chi-square, 2 dof;
    99.9 % by default) and ``gate_psi`` (1 dof) the Mahalanobis thresholds, None for no gating;
    ``reset_after`` consecutive rejections restart the estimate at the measurement.
    """

    sigma_pos: float = 1.0
    sigma_psi: float = math.radians(1.0)
    q_pos: float = 0.05
    q_psi: float = 0.01
    sigma_speed0: float = 1.0
    sigma_rate0: float = 0.3
    gate_pos: float | None = 13.82
    gate_psi: float | None = 10.83
    reset_after: int = 3
    _k: np.ndarray = field(init=False, repr=False, compare=False)  # the constants as the kernels read them

    def __post_init__(self) -> None:
        check_noise_model(self, ("sigma_pos", "sigma_psi", "sigma_speed0", "sigma_rate0"), ("q_pos", "q_psi"))
        object.__setattr__(self, "_k", _kalman_constants(self))
        # compile (or load from numba's cache) now, not on the loop's first tick
        s, _ = self.update_heading(self.update_position(KalmanState(), 0.0, 0.0, 0.0)[0], 0.0, 0.0)
        self.estimate(self.update_heading(self.update_position(s, 1.0, 0.0, 0.0)[0], 1.0, 0.0)[0], 1.5)

    def initial_state(self) -> KalmanState:
        return KalmanState()

    def update_position(self, state: KalmanState, t: float, north: float, east: float,
                        sigma_north: float | None = None,
                        sigma_east: float | None = None) -> tuple[KalmanState, UpdateResult]:
        """Predict (x, y, ẋ, ẏ) to t and update with the fix, unless it fails the gate; the fix's standard
        deviations north and east (m) are ``sigma_north``, ``sigma_east``, or ``sigma_pos`` where None."""
        return position_update(_kf_position, self._k, state, t, north, east, sigma_north, sigma_east)

    def update_heading(self, state: KalmanState, t: float, psi: float) -> tuple[KalmanState, UpdateResult]:
        """Predict (ψ, r) to t and update with the heading (innovation wrapped), unless it fails the gate."""
        return heading_update(_kf_heading, self._k, state, t, psi)

    def estimate(self, state: KalmanState, t: float) -> tuple[KalmanState, StateEstimate | None]:
        """The prediction to time ``t`` (not before the last measurement used) with its covariance; the state
        is unchanged (the filter predicts from its last measurements)."""
        a = state.a
        if math.isnan(a[_T_POS]) or math.isnan(a[_T_HDG]):
            return state, None
        t = float(t)
        rows, cov = np.empty((3, 3)), np.zeros((6, 6))
        age_pos, age_hdg = _kf_estimate(self._k, a, t, rows, cov)
        return state, StateEstimate(t, rows[0], rows[1], rows[2], cov, age_pos, age_hdg)

    def thrust(self, state: KalmanState, t: float, tau: np.ndarray) -> KalmanState:
        """The thrust commanded from ``t`` on: the constant-velocity filter does not use it."""
        return state


@dataclass(frozen=True, slots=True)
class GateCounts:
    """Measurements of one kind: accepted, rejected by the gate, the current run of consecutive rejections,
    the restarts that run has forced, and the latest rejected measurement (t, value…) of the current run,
    from which a restart takes its rate."""

    accepted: int = 0
    rejected: int = 0
    consecutive: int = 0
    resets: int = 0
    last_rejected: tuple[float, ...] | None = None


# Layout of KalmanState.a, the filter's memory as the compiled kernels read and write it: each two-state block is
# (value, rate, P_00, P_01, P_11); a time is NaN until its block is initialised; each kind's gate counts are
# (accepted, rejected, consecutive, resets, t, value, value) of the latest rejection (t NaN: none in this run).
_T_POS, _AX, _AY, _T_HDG, _HD, _POS_COUNTS, _HDG_COUNTS, _KF_LEN = 0, 1, 6, 11, 12, 17, 24, 31
# Layout of KalmanParams._k: the constants the kernels read (a gate of None is +inf)
_V0, _Q_POS, _GATE_POS, _RESET_AFTER, _VAR_PSI, _R0, _Q_PSI, _GATE_PSI, _VAR_POS = range(9)
_RESULTS = (UpdateResult.INITIALISED, UpdateResult.ACCEPTED, UpdateResult.REJECTED, UpdateResult.RESET,
            UpdateResult.STALE)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _empty_filter() -> np.ndarray:
    a = np.zeros(_KF_LEN)
    a[[_T_POS, _T_HDG, _POS_COUNTS + 4, _HDG_COUNTS + 4]] = math.nan
    return _readonly(a)


_EMPTY_FILTER = _empty_filter()


class KalmanState(ArrayState, msgspec.Struct, frozen=True, eq=False, gc=False):
    """The filter's memory, one read-only float64 array ``a`` (its layout is in this module's ``_AX`` and so on):
    the translational blocks (x, ẋ) and (y, ẏ) valid at ``t_pos``, the heading block (ψ, r) valid at ``t_hdg``
    (None until initialised), and the gate counters. Two states are equal when their arrays are."""

    a: np.ndarray = msgspec.field(default_factory=lambda: _EMPTY_FILTER)  # shared: it is read-only
    _pos_counts = _POS_COUNTS
    _hdg_counts = _HDG_COUNTS

    @property
    def t_pos(self) -> float | None:
        t = float(self.a[_T_POS])
        return None if math.isnan(t) else t

    @property
    def t_hdg(self) -> float | None:
        t = float(self.a[_T_HDG])
        return None if math.isnan(t) else t



@njit(cache=True)
def _kf_predict(a, i, dt, q):  # pragma: no cover - compiled
    """x ← F x, P ← F P Fᵀ + Q for the constant-velocity pair at a[i:i + 5] over dt, in place."""
    m, v, p00, p01, p11 = a[i], a[i + 1], a[i + 2], a[i + 3], a[i + 4]
    dt2 = dt * dt
    a[i] = m + v * dt
    a[i + 2] = p00 + 2.0 * dt * p01 + dt2 * p11 + q * dt2 * dt / 3.0
    a[i + 3] = p01 + dt * p11 + 0.5 * q * dt2
    a[i + 4] = p11 + q * dt


@njit(cache=True)
def _kf_correct(a, i, innovation, var):  # pragma: no cover - compiled
    """The Kalman update of the pair at a[i:i + 5] with a measurement of its value (H = [1, 0], noise variance
    var), in place."""
    m, v, p00, p01, p11 = a[i], a[i + 1], a[i + 2], a[i + 3], a[i + 4]
    s = p00 + var
    k0, k1 = p00 / s, p01 / s
    a[i] = m + k0 * innovation
    a[i + 1] = v + k1 * innovation
    a[i + 2] = p00 * var / s
    a[i + 3] = p01 * var / s
    a[i + 4] = p11 - p01 * p01 / s


@njit(cache=True)
def _kf_restart(a, i, value, rate, dt, var, rate_var0):  # pragma: no cover - compiled
    """The pair at a[i:i + 5] restarted at a measurement after a run of rejections: the textbook two-point start
    from the run's latest rejected measurement, ``dt`` earlier (rate = Δvalue/Δt, P = var·[[1, 1/Δt],
    [1/Δt, 2/Δt²]]), since the rate the filter had is what lost the track; at rest with ``rate_var0`` when there
    is none (dt NaN or not positive)."""
    if dt > 0.0:
        a[i], a[i + 1], a[i + 2], a[i + 3], a[i + 4] = value, rate / dt, var, var / dt, 2.0 * var / (dt * dt)
    else:
        a[i], a[i + 1], a[i + 2], a[i + 3], a[i + 4] = value, 0.0, var, 0.0, rate_var0


@njit(cache=True)
def count_gate(a, c, result, t, x, y):  # pragma: no cover - compiled
    """The gate counts at a[c:c + 7] after a measurement with ``result`` (an index into _RESULTS)."""
    if result == 2:  # rejected: one more in the run, which remembers its latest measurement
        a[c + 1] += 1.0
        a[c + 2] += 1.0
        a[c + 4], a[c + 5], a[c + 6] = t, x, y
        return
    if result == 3:  # reset
        a[c + 3] += 1.0
    else:
        a[c] += 1.0
    a[c + 2] = 0.0
    a[c + 4] = math.nan


@njit(cache=True)
def fix_variances(var_pos, sigma_n, sigma_e):  # pragma: no cover - compiled
    """A fix's noise variances north and east from its σ (NaN: ``var_pos``, the profile's); NaN for a σ that is
    not positive or whose square is not a positive finite number."""
    var_n = var_pos if math.isnan(sigma_n) else (sigma_n * sigma_n if sigma_n > 0.0 else math.nan)
    var_e = var_pos if math.isnan(sigma_e) else (sigma_e * sigma_e if sigma_e > 0.0 else math.nan)
    if not 0.0 < var_n < math.inf:
        var_n = math.nan
    if not 0.0 < var_e < math.inf:
        var_e = math.nan
    return var_n, var_e


@njit(cache=True)
def _kf_position(k, s, a, t, north, east, sigma_n, sigma_e):  # pragma: no cover - compiled
    """The state after the fix (t, north, east) with standard deviations sigma_n, sigma_e (NaN: the profile's)
    into ``a`` (a fresh array; left as it is when the fix is stale); returns the result, or −1 for a σ that
    is not positive and finite. (Writing into an array from the caller is cheaper than handing a new one back
    to Python.)"""
    var_n, var_e = fix_variances(k[_VAR_POS], sigma_n, sigma_e)
    if not (var_n > 0.0 and var_e > 0.0):
        return -1
    a[:] = s
    if math.isnan(s[_T_POS]):
        a[_T_POS] = t
        a[_AX], a[_AX + 1], a[_AX + 2], a[_AX + 3], a[_AX + 4] = north, 0.0, var_n, 0.0, k[_V0]
        a[_AY], a[_AY + 1], a[_AY + 2], a[_AY + 3], a[_AY + 4] = east, 0.0, var_e, 0.0, k[_V0]
        count_gate(a, _POS_COUNTS, 0, t, north, east)
        return 0
    dt = t - s[_T_POS]
    if dt < 0.0:
        return 4
    _kf_predict(a, _AX, dt, k[_Q_POS])
    _kf_predict(a, _AY, dt, k[_Q_POS])
    ix, iy = north - a[_AX], east - a[_AY]
    d2 = ix * ix / (a[_AX + 2] + var_n) + iy * iy / (a[_AY + 2] + var_e)
    c = _POS_COUNTS
    result = 1
    if d2 > k[_GATE_POS]:  # a gate of None is +inf
        if s[c + 2] + 1.0 < k[_RESET_AFTER]:
            a[:] = s
            count_gate(a, c, 2, t, north, east)
            return 2
        result = 3
        dt_last = t - s[c + 4]  # NaN without a rejection in this run: a start at rest
        _kf_restart(a, _AX, north, north - s[c + 5], dt_last, var_n, k[_V0])
        _kf_restart(a, _AY, east, east - s[c + 6], dt_last, var_e, k[_V0])
    else:
        _kf_correct(a, _AX, ix, var_n)
        _kf_correct(a, _AY, iy, var_e)
    a[_T_POS] = t
    count_gate(a, c, result, t, north, east)
    return result


@njit(cache=True)
def _kf_heading(k, s, a, t, psi):  # pragma: no cover - compiled
    """The state after the heading (t, ψ wrapped) into ``a``, as :func:`_kf_position`; returns the result."""
    var = k[_VAR_PSI]
    c = _HDG_COUNTS
    a[:] = s
    if math.isnan(s[_T_HDG]):
        a[_T_HDG] = t
        a[_HD], a[_HD + 1], a[_HD + 2], a[_HD + 3], a[_HD + 4] = psi, 0.0, var, 0.0, k[_R0]
        count_gate(a, c, 0, t, psi, 0.0)
        return 0
    dt = t - s[_T_HDG]
    if dt < 0.0:
        return 4
    _kf_predict(a, _HD, dt, k[_Q_PSI])
    innovation = wrap_compiled(psi - a[_HD])
    result = 1
    if innovation * innovation / (a[_HD + 2] + var) > k[_GATE_PSI]:
        if s[c + 2] + 1.0 < k[_RESET_AFTER]:
            a[:] = s
            count_gate(a, c, 2, t, psi, 0.0)
            return 2
        result = 3
        _kf_restart(a, _HD, psi, wrap_compiled(psi - s[c + 5]), t - s[c + 4], var, k[_R0])
    else:
        _kf_correct(a, _HD, innovation, var)
        a[_HD] = wrap_compiled(a[_HD])
    a[_T_HDG] = t
    count_gate(a, c, result, t, psi, 0.0)
    return result


@njit(cache=True)
def _kf_estimate(k, s, t, rows, cov):  # pragma: no cover - compiled
    """The prediction to t: p, ν, ṗ into the rows of ``rows`` (3, 3), the covariance of (x, y, ẋ, ẏ, ψ, r)
    into ``cov`` (6, 6); returns the ages of the position and the heading."""
    t_pos, t_hdg = s[_T_POS], s[_T_HDG]
    dt_pos = t - t_pos if t > t_pos else 0.0
    dt_hdg = t - t_hdg if t > t_hdg else 0.0
    a = s.copy()
    _kf_predict(a, _AX, dt_pos, k[_Q_POS])
    _kf_predict(a, _AY, dt_pos, k[_Q_POS])
    _kf_predict(a, _HD, dt_hdg, k[_Q_PSI])
    x, xd, y, yd = a[_AX], a[_AX + 1], a[_AY], a[_AY + 1]
    psi, r = wrap_compiled(a[_HD]), a[_HD + 1]
    c, sn = math.cos(psi), math.sin(psi)
    rows[0, 0], rows[0, 1], rows[0, 2] = x, y, psi
    rows[1, 0], rows[1, 1], rows[1, 2] = c * xd + sn * yd, -sn * xd + c * yd, r  # ν = Rᵀ(ψ) ṗ (1)
    rows[2, 0], rows[2, 1], rows[2, 2] = xd, yd, r
    cov[0, 0], cov[0, 2], cov[2, 0], cov[2, 2] = a[_AX + 2], a[_AX + 3], a[_AX + 3], a[_AX + 4]
    cov[1, 1], cov[1, 3], cov[3, 1], cov[3, 3] = a[_AY + 2], a[_AY + 3], a[_AY + 3], a[_AY + 4]
    cov[4, 4], cov[4, 5], cov[5, 4], cov[5, 5] = a[_HD + 2], a[_HD + 3], a[_HD + 3], a[_HD + 4]
    return dt_pos, dt_hdg


def _kalman_constants(params: "KalmanParams") -> np.ndarray:
    k = np.empty(9)
    k[_V0], k[_Q_POS], k[_RESET_AFTER] = params.sigma_speed0**2, params.q_pos, params.reset_after
    k[_GATE_POS] = math.inf if params.gate_pos is None else params.gate_pos
    k[_VAR_PSI], k[_R0], k[_Q_PSI] = params.sigma_psi**2, params.sigma_rate0**2, params.q_psi
    k[_GATE_PSI] = math.inf if params.gate_psi is None else params.gate_psi
    k[_VAR_POS] = params.sigma_pos**2
    return _readonly(k)


def kalman_update_position(params: KalmanParams, state: KalmanState, t: float, north: float, east: float,
                           sigma_north: float | None = None,
                           sigma_east: float | None = None) -> tuple[KalmanState, UpdateResult]:
    """:meth:`KalmanParams.update_position` as a function."""
    return params.update_position(state, t, north, east, sigma_north, sigma_east)


def kalman_update_heading(params: KalmanParams, state: KalmanState, t: float,
                          psi: float) -> tuple[KalmanState, UpdateResult]:
    """:meth:`KalmanParams.update_heading` as a function."""
    return params.update_heading(state, t, psi)


def kalman_estimate(params: KalmanParams, state: KalmanState, t: float) -> StateEstimate | None:
    """The estimate of :meth:`KalmanParams.estimate`."""
    return params.estimate(state, t)[1]


class EstimatorRunner:
    """Any estimator's parameters with its state carried between calls (the :class:`Estimator` interface)."""

    def __init__(self, params: EstimatorParams) -> None:
        self.params = params
        self.state = params.initial_state()

    def update_position(self, t: float, north: float, east: float, sigma_north: float | None = None,
                        sigma_east: float | None = None) -> UpdateResult:
        self.state, result = self.params.update_position(self.state, t, north, east, sigma_north, sigma_east)
        return result

    def update_heading(self, t: float, psi: float) -> UpdateResult:
        self.state, result = self.params.update_heading(self.state, t, psi)
        return result

    def estimate(self, t: float) -> StateEstimate | None:
        self.state, est = self.params.estimate(self.state, t)
        return est

    def thrust(self, t: float, tau: np.ndarray) -> None:
        self.state = self.params.thrust(self.state, t, tau)


class KalmanEstimator(EstimatorRunner):
    """Constant-velocity Kalman filter for (x, y, ẋ, ẏ, ψ, r) with innovation gating, carrying its state."""

    def __init__(self, params: KalmanParams | None = None) -> None:
        super().__init__(params if params is not None else KalmanParams())


class LowPassEstimator(EstimatorRunner):
    """The paper's velocity estimator (backward difference + first-order low-pass), carrying its state."""

    def __init__(self, params: LowPassParams | None = None) -> None:
        super().__init__(params if params is not None else LowPassParams())
