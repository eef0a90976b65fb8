"""Pose and velocity estimation from position fixes and headings (the paper's §5.2-§5.3, EQUATIONS.md §7).

Inputs are timestamped position fixes (NED metres; GPS at 0.5-10 Hz or a camera at 10 Hz, irregular, with
gaps) and headings (radians, clockwise from north, possibly at another rate). Both estimators give the pose
p = [x, y, ψ] and the body velocity

    ν = Rᵀ(ψ) ṗ                                                                                     (1)

through one small interface (:class:`Estimator`): ``update_position(t, north, east)``,
``update_heading(t, psi)`` and ``estimate(t)``, which returns a :class:`StateEstimate` (or None before a
position and a heading have both arrived). Each estimator's memory is one frozen state dataclass, and every
operation is also a pure function (state, input) → state, for the loop's step function and for replay.

:class:`LowPassEstimator` is the paper's method: a backward difference of consecutive fixes (and of consecutive
headings, wrapped) followed by a first-order low-pass filter, discretised exactly for the irregular step,
v ← v + (1 − exp(−2π f_c Δt)) (v_raw − v).

:class:`KalmanEstimator` is a constant-velocity Kalman filter with state (x, y, ẋ, ẏ, ψ, r): white acceleration
with spectral densities q_pos (m²/s³, per axis) and q_psi (rad²/s³), so for a step Δt each (position, rate)
pair has F = [[1, Δt], [0, 1]], Q = q [[Δt³/3, Δt²/2], [Δt²/2, Δt]]; measurements z = x, y (σ_pos, m) and
z = ψ (σ_psi, rad). With isotropic q and σ this model is exactly three independent two-state filters (x, ẋ),
(y, ẏ), (ψ, r), which is how it is computed (plain floats). The translational and heading parts keep their own
times, so position and heading may arrive at different rates and in either order; within one stream times
must not decrease (an older measurement is ignored as stale). Heading innovations are wrapped to (−π, π].

Gating: a fix whose innovation has squared Mahalanobis distance above ``gate_pos`` (chi-square, 2 dof) is
rejected and counted, as is a heading beyond ``gate_psi`` (1 dof): a one-fix GPS jump is not chased. After
``reset_after`` consecutive rejections the measurements are believed instead (the vessel did move, or the
filter was wrong): that block is re-initialised at the latest measurement, with the rate of the last two
rejected measurements (a two-point start), not the rate that lost the track. During a dropout the covariance simply grows with Δt, which also widens the gate.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Protocol

import numpy as np

from asvops.core.model import wrap_angle
from asvops.errors import InputError


class UpdateResult(str, Enum):
    """What an estimator did with one measurement."""

    INITIALISED = "initialised"  # the first of its kind: (re)started the estimate
    ACCEPTED = "accepted"
    REJECTED = "rejected"  # failed the innovation gate; the estimate is unchanged
    RESET = "reset"  # the reset_after-th consecutive rejection: the estimate restarts at it
    STALE = "stale"  # older than what the estimator already used; ignored


@dataclass(frozen=True, eq=False, slots=True)  # holds arrays: compared by identity
class StateEstimate:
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


class Estimator(Protocol):
    """The interface both estimators share."""

    def update_position(self, t: float, north: float, east: float) -> UpdateResult: ...

    def update_heading(self, t: float, psi: float) -> UpdateResult: ...

    def estimate(self, t: float) -> StateEstimate | None: ...


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise InputError(f"{name}: expected a finite number, got {v!r}")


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


class LowPassEstimator:
    """The paper's velocity estimator (backward difference + first-order low-pass), carrying its state."""

    def __init__(self, params: LowPassParams | None = None) -> None:
        self.params = params if params is not None else LowPassParams()
        self.state = LowPassState()

    def update_position(self, t: float, north: float, east: float) -> UpdateResult:
        self.state, result = lowpass_update_position(self.params, self.state, t, north, east)
        return result

    def update_heading(self, t: float, psi: float) -> UpdateResult:
        self.state, result = lowpass_update_heading(self.params, self.state, t, psi)
        return result

    def estimate(self, t: float) -> StateEstimate | None:
        return lowpass_estimate(self.params, self.state, t)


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

    def __post_init__(self) -> None:
        for name in ("sigma_pos", "sigma_psi", "sigma_speed0", "sigma_rate0"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise InputError(f"{name}: expected a positive standard deviation, got {v!r}")
        for name in ("q_pos", "q_psi"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise InputError(f"{name}: expected a spectral density >= 0, got {v!r}")
        for name in ("gate_pos", "gate_psi"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise InputError(f"{name}: expected a positive chi-square threshold or None, got {v!r}")
        if not (isinstance(self.reset_after, int) and self.reset_after >= 1):
            raise InputError(f"reset_after: expected an integer >= 1, got {self.reset_after!r}")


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


Axis = tuple[float, float, float, float, float]
"""One two-state block: (value, rate, P_00, P_01, P_11)."""

_EMPTY: Axis = (0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class KalmanState:
    """The filter's memory: the translational blocks ``ax`` (x, ẋ) and ``ay`` (y, ẏ) valid at ``t_pos``, the
    heading block ``hd`` (ψ, r) valid at ``t_hdg`` (None until initialised), and the gate counters."""

    t_pos: float | None = None
    ax: Axis = _EMPTY
    ay: Axis = _EMPTY
    t_hdg: float | None = None
    hd: Axis = _EMPTY
    pos_counts: GateCounts = field(default_factory=GateCounts)
    hdg_counts: GateCounts = field(default_factory=GateCounts)


def _predict(a: Axis, dt: float, q: float) -> Axis:
    """x ← F x, P ← F P Fᵀ + Q for the constant-velocity pair over dt."""
    m, v, p00, p01, p11 = a
    dt2 = dt * dt
    return (m + v * dt, v, p00 + 2.0 * dt * p01 + dt2 * p11 + q * dt2 * dt / 3.0, p01 + dt * p11 + 0.5 * q * dt2,
            p11 + q * dt)


def _correct(a: Axis, innovation: float, var: float) -> Axis:
    """The Kalman update of the pair with a measurement of its value, H = [1, 0], noise variance var."""
    m, v, p00, p01, p11 = a
    s = p00 + var
    k0, k1 = p00 / s, p01 / s
    return (m + k0 * innovation, v + k1 * innovation, p00 * var / s, p01 * var / s, p11 - p01 * p01 / s)


def _restart(value: float, t: float, previous: tuple[float, ...] | None, i: int, var: float, rate_var0: float,
             diff: Callable[[float, float], float] = operator.sub) -> Axis:
    """A block restarted at a measurement after a run of rejections: the textbook two-point start from the
    run's latest rejected measurement (rate = Δvalue/Δt, P = var·[[1, 1/Δt], [1/Δt, 2/Δt²]]), since the
    rate the filter had is what lost the track; at rest with ``rate_var0`` without one."""
    if previous is not None and t > previous[0]:
        dt = t - previous[0]
        return (value, diff(value, previous[i]) / dt, var, var / dt, 2.0 * var / (dt * dt))
    return (value, 0.0, var, 0.0, rate_var0)


def _counts_after(c: GateCounts, result: UpdateResult, rejected: tuple[float, ...] | None = None) -> GateCounts:
    if result is UpdateResult.REJECTED:
        return GateCounts(c.accepted, c.rejected + 1, c.consecutive + 1, c.resets, rejected)
    if result is UpdateResult.RESET:
        return GateCounts(c.accepted, c.rejected, 0, c.resets + 1)
    return GateCounts(c.accepted + 1, c.rejected, 0, c.resets)


def kalman_update_position(params: KalmanParams, state: KalmanState, t: float, north: float,
                           east: float) -> tuple[KalmanState, UpdateResult]:
    """Predict (x, y, ẋ, ẏ) to t and update with the fix, unless it fails the gate."""
    t, north, east = float(t), float(north), float(east)
    if not math.isfinite(t + north + east):  # one test for the three (an infinity or a NaN spoils the sum)
        _finite("position", t, north, east)
    var = params.sigma_pos**2
    v0 = params.sigma_speed0**2
    if state.t_pos is None:
        ax, ay = (north, 0.0, var, 0.0, v0), (east, 0.0, var, 0.0, v0)
        return replace(state, t_pos=t, ax=ax, ay=ay,
                       pos_counts=_counts_after(state.pos_counts, UpdateResult.INITIALISED)), UpdateResult.INITIALISED
    dt = t - state.t_pos
    if dt < 0.0:
        return state, UpdateResult.STALE
    ax, ay = _predict(state.ax, dt, params.q_pos), _predict(state.ay, dt, params.q_pos)
    ix, iy = north - ax[0], east - ay[0]
    d2 = ix * ix / (ax[2] + var) + iy * iy / (ay[2] + var)
    result = UpdateResult.ACCEPTED
    if params.gate_pos is not None and d2 > params.gate_pos:
        if state.pos_counts.consecutive + 1 < params.reset_after:
            counts = _counts_after(state.pos_counts, UpdateResult.REJECTED, (t, north, east))
            return replace(state, pos_counts=counts), UpdateResult.REJECTED
        result = UpdateResult.RESET
        last = state.pos_counts.last_rejected
        ax, ay = _restart(north, t, last, 1, var, v0), _restart(east, t, last, 2, var, v0)
    else:
        ax, ay = _correct(ax, ix, var), _correct(ay, iy, var)
    # the constructor, not dataclasses.replace: this is the loop's hot path
    return KalmanState(t, ax, ay, state.t_hdg, state.hd, _counts_after(state.pos_counts, result),
                       state.hdg_counts), result


def kalman_update_heading(params: KalmanParams, state: KalmanState, t: float,
                          psi: float) -> tuple[KalmanState, UpdateResult]:
    """Predict (ψ, r) to t and update with the heading (innovation wrapped), unless it fails the gate."""
    t, psi = float(t), float(psi)
    if not math.isfinite(t + psi):
        _finite("heading", t, psi)
    var = params.sigma_psi**2
    r0 = params.sigma_rate0**2
    psi = wrap_angle(psi)
    if state.t_hdg is None:
        return replace(state, t_hdg=t, hd=(psi, 0.0, var, 0.0, r0),
                       hdg_counts=_counts_after(state.hdg_counts, UpdateResult.INITIALISED)), UpdateResult.INITIALISED
    dt = t - state.t_hdg
    if dt < 0.0:
        return state, UpdateResult.STALE
    hd = _predict(state.hd, dt, params.q_psi)
    innovation = wrap_angle(psi - hd[0])
    result = UpdateResult.ACCEPTED
    if params.gate_psi is not None and innovation * innovation / (hd[2] + var) > params.gate_psi:
        if state.hdg_counts.consecutive + 1 < params.reset_after:
            counts = _counts_after(state.hdg_counts, UpdateResult.REJECTED, (t, psi))
            return replace(state, hdg_counts=counts), UpdateResult.REJECTED
        result = UpdateResult.RESET
        hd = _restart(psi, t, state.hdg_counts.last_rejected, 1, var, r0, lambda a, b: wrap_angle(a - b))
    else:
        hd = _correct(hd, innovation, var)
        hd = (wrap_angle(hd[0]),) + hd[1:]
    return KalmanState(state.t_pos, state.ax, state.ay, t, hd, state.pos_counts,
                       _counts_after(state.hdg_counts, result)), result


def kalman_estimate(params: KalmanParams, state: KalmanState, t: float) -> StateEstimate | None:
    """The prediction to time ``t`` (not before the last measurement used) with its covariance."""
    if state.t_pos is None or state.t_hdg is None:
        return None
    t = float(t)
    dt_pos = t - state.t_pos if t > state.t_pos else 0.0
    dt_hdg = t - state.t_hdg if t > state.t_hdg else 0.0
    ax = _predict(state.ax, dt_pos, params.q_pos)
    ay = _predict(state.ay, dt_pos, params.q_pos)
    hd = _predict(state.hd, dt_hdg, params.q_psi)
    _, _, x00, x01, x11 = ax
    _, _, y00, y01, y11 = ay
    _, _, h00, h01, h11 = hd
    cov = np.array(((x00, 0.0, x01, 0.0, 0.0, 0.0), (0.0, y00, 0.0, y01, 0.0, 0.0), (x01, 0.0, x11, 0.0, 0.0, 0.0),
                    (0.0, y01, 0.0, y11, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, h00, h01), (0.0, 0.0, 0.0, 0.0, h01, h11)))
    return _make_estimate(t, ax[0], ay[0], wrap_angle(hd[0]), ax[1], ay[1], hd[1], cov, state.t_pos, state.t_hdg)


class KalmanEstimator:
    """Constant-velocity Kalman filter for (x, y, ẋ, ẏ, ψ, r) with innovation gating, carrying its state."""

    def __init__(self, params: KalmanParams | None = None) -> None:
        self.params = params if params is not None else KalmanParams()
        self.state = KalmanState()

    def update_position(self, t: float, north: float, east: float) -> UpdateResult:
        self.state, result = kalman_update_position(self.params, self.state, t, north, east)
        return result

    def update_heading(self, t: float, psi: float) -> UpdateResult:
        self.state, result = kalman_update_heading(self.params, self.state, t, psi)
        return result

    def estimate(self, t: float) -> StateEstimate | None:
        return kalman_estimate(self.params, self.state, t)
