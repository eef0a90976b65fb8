"""A model-aided observer: an extended Kalman filter that predicts with the vessel's model and the thrust the loop
commanded, and corrects with the fixes and headings (EQUATIONS.md §1 and §7; Fossen 2011, §11.3).

State z = [x, y, ψ, u, v, r, b_N, b_E, b_M]: the pose p (NED), the body velocity over ground ν, and a slowly
varying bias b, a force in NED (N) and a moment (N·m). Between measurements z follows

    ṗ = R(ψ) ν,     M ν̇ + C(ν)ν + D(ν)ν = B τ_applied + Rᵀ(ψ) [b_N, b_E]ᵀ ⊕ b_M,     ḃ = w_b            (1), (2)

with M, D the profile's (nominal) mass and drag, τ_applied the thrust the loop commanded (clipped to 0..τ_max)
through a first-order thruster lag of the profile's time constant, and w_b white noise (a random walk). The
bias takes up what the model does not know that varies slowly: a current, a wind, a drag or a mass that is off.
What varies fast and is not modelled is white acceleration noise on ν (``q_accel`` m²/s³ on u and v, ``q_yaw``
rad²/s³ on r). The mean is integrated by RK4 (the truth plant's own compiled right-hand side,
:mod:`asvops.core.plant`, with the bias in the place of its wind), the covariance by Φ = I + A h + (A h)²/2 on
the Jacobian A of that right-hand side (central differences), over substeps of at most ``max_substep_s``.

Measurements: a fix measures (x, y) with the receiver's σ north and east (or the profile's); a heading measures
ψ (innovation wrapped). Gating, stale handling and restarts follow :mod:`asvops.core.estimation`'s Kalman
filter: a fix beyond ``gate_pos`` (χ², 2 dof) or a heading beyond ``gate_psi`` (1 dof) is rejected; after
``reset_after`` rejections in a row the position (or heading) and its rate restart at the measurement with a
two-point start; a measurement older than the last one of its kind is stale and ignored. The filter starts
once a fix and a heading have both arrived, at rest, with the bias at zero.

What it must not do: use the adaptive controller's drag estimate d̂ in its predictions. The controller learns
d̂ from the errors e_ν = ν̂ − Rᵀṗ_d; if ν̂ came from a model with d̂ in it, a wrong d̂ would predict a
velocity that agrees with itself, the fixes would be explained away by a bias, and adaptation would be fed
its own guess back: a wrong model hidden by a loop that confirms it. So the observer's model is fixed (the
profile's mass and drag, which a person calibrated and can read); whatever is wrong with it shows as the bias
b (recorded in the estimate), where it can be seen, and the fixes, not the model, have the last word on where
the vessel is: a bias is never fed into the controller, only the pose and velocity.

The thrust enters through :meth:`ModelObserverParams.thrust`, which the step calls with the command it sends
(zeros while holding): the observer predicts with what the thrusters were told, not with what the allocator
would have liked. Everything is a pure function of (params, state, input) on one read-only state array, so
``replay --rerun`` reproduces it bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import msgspec
import numpy as np
from numba import njit

from asvops.core._checks import as_array
from asvops.core.estimation import (ArrayState, StateEstimate, UpdateResult, _readonly, check_noise_model, count_gate,
                                    fix_variances, heading_update, position_update)
from asvops.core.model import RigidBody, wrap_compiled
from asvops.core.plant import _FE, _FN, _LAG, _MN, PlantParams, _derivative

# Layout of ModelObserverState.a. Times are NaN until set; each kind's gate counts are (accepted, rejected,
# consecutive, resets, t, value, value) of the run's latest rejection (t NaN: none).
_T = 0  # the time the state is valid at; NaN until the filter has started
_Z = 1  # z (9,)
_P = 10  # P (9, 9), row-major
_F_CMD, _F_ACT = 91, 94  # B τ commanded (body: N, N, N·m), and what the thrusters produce at _T (the lag)
_T_FIX, _FIX_N, _FIX_E, _VAR_N, _VAR_E = 97, 98, 99, 100, 101  # the last fix used (before the start: the latest)
_T_PSI, _PSI = 102, 103  # the last heading used
_POS_COUNTS, _HDG_COUNTS = 104, 111
_LEN = 118

# Layout of ModelObserverParams._k: the truth plant's constants (mass, drag, lag, no current, the bias as its
# wind), then the observer's own.
_PLANT_LEN = 22
_VAR_PSI, _V0, _R0, _QA, _QY, _QBF, _QBM, _B0F, _B0M, _GATE_POS, _GATE_PSI, _RESET_AFTER, _VAR_POS, _H = range(
    _PLANT_LEN, _PLANT_LEN + 14)
_K_LEN = _PLANT_LEN + 14


@dataclass(frozen=True, eq=False)  # holds arrays: compared by identity
class ModelObserverParams:
    """The model observer's vessel (the profile's ``body``, drag ``d``, ``B``, ``tau_max`` and thruster
    ``lag_s``) and its noise model: ``sigma_pos`` (m) and ``sigma_psi`` (rad) measurement noise; ``q_accel``
    (m²/s³, surge and sway) and ``q_yaw`` (rad²/s³) the unmodelled acceleration; ``q_bias_force`` (N²/s) and
    ``q_bias_moment`` ((N·m)²/s) the bias's random walk; ``sigma_speed0`` (m/s), ``sigma_rate0`` (rad/s),
    ``sigma_bias_force0`` (N) and ``sigma_bias_moment0`` (N·m) the start's uncertainty; ``gate_pos``,
    ``gate_psi`` (None: no gating) and ``reset_after`` as the Kalman filter's."""

    body: RigidBody
    d: np.ndarray
    B: np.ndarray
    tau_max: np.ndarray
    lag_s: float = 0.0
    sigma_pos: float = 1.0
    sigma_psi: float = math.radians(1.0)
    q_accel: float = 0.002
    q_yaw: float = 0.005
    q_bias_force: float = 1.0
    q_bias_moment: float = 1.0
    sigma_speed0: float = 1.0
    sigma_rate0: float = 0.3
    sigma_bias_force0: float = 10.0
    sigma_bias_moment0: float = 10.0
    gate_pos: float | None = 13.82
    gate_psi: float | None = 10.83
    reset_after: int = 3
    max_substep_s: float = 0.05
    _k: np.ndarray = field(init=False, repr=False)
    _B: np.ndarray = field(init=False, repr=False)
    _tau_max: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        check_noise_model(self, ("sigma_pos", "sigma_psi", "sigma_speed0", "sigma_rate0", "sigma_bias_force0",
                                 "sigma_bias_moment0", "max_substep_s"),
                          ("q_accel", "q_yaw", "q_bias_force", "q_bias_moment"))
        # the plant checks the model and lays out its constants; no current (the bias takes it), no wind yet
        plant = PlantParams(self.body, self.d, self.B, self.tau_max, self.lag_s, max_substep_s=self.max_substep_s)
        k = np.empty(_K_LEN)
        k[:_PLANT_LEN] = plant._consts
        k[_VAR_PSI], k[_V0], k[_R0] = self.sigma_psi**2, self.sigma_speed0**2, self.sigma_rate0**2
        k[_QA], k[_QY], k[_QBF], k[_QBM] = self.q_accel, self.q_yaw, self.q_bias_force, self.q_bias_moment
        k[_B0F], k[_B0M] = self.sigma_bias_force0**2, self.sigma_bias_moment0**2
        k[_GATE_POS] = math.inf if self.gate_pos is None else self.gate_pos
        k[_GATE_PSI] = math.inf if self.gate_psi is None else self.gate_psi
        k[_RESET_AFTER], k[_VAR_POS], k[_H] = self.reset_after, self.sigma_pos**2, self.max_substep_s
        object.__setattr__(self, "_k", _readonly(k))
        object.__setattr__(self, "_B", _readonly(np.array(plant._B)))
        object.__setattr__(self, "_tau_max", _readonly(np.array(plant._tau_max)))
        # compile (or load from numba's cache) now, not on the loop's first tick
        s = self.update_heading(self.update_position(ModelObserverState(), 0.0, 0.0, 0.0)[0], 0.0, 0.0)[0]
        s = self.thrust(s, 0.1, np.asarray(self.tau_max, float))
        s = self.update_heading(self.update_position(s, 0.2, 0.0, 0.0)[0], 0.2, 0.0)[0]
        self.estimate(s, 0.3)

    def initial_state(self) -> ModelObserverState:
        return ModelObserverState()

    def update_position(self, state: ModelObserverState, t: float, north: float, east: float,
                        sigma_north: float | None = None,
                        sigma_east: float | None = None) -> tuple[ModelObserverState, UpdateResult]:
        """Predict to t with the model and correct with the fix (σ north and east in m; ``sigma_pos`` where
        None), unless it fails the gate."""
        return position_update(_position, self._k, state, t, north, east, sigma_north, sigma_east)

    def update_heading(self, state: ModelObserverState, t: float,
                       psi: float) -> tuple[ModelObserverState, UpdateResult]:
        """Predict to t with the model and correct with the heading (innovation wrapped), unless it fails the
        gate."""
        return heading_update(_heading, self._k, state, t, psi)

    def estimate(self, state: ModelObserverState,
                 t: float) -> tuple[ModelObserverState, StateEstimate | None]:
        """The state predicted to ``t`` (which it keeps: the thrust commanded next starts from there), and the
        estimate there, with the covariance of (x, y, ẋ, ẏ, ψ, r)."""
        if math.isnan(state.a[_T]):
            return state, None
        t = float(t)
        rows, cov, a = np.empty((3, 3)), np.empty((6, 6)), np.empty(_LEN)
        moved, age_pos, age_hdg = _estimate(self._k, state.a, a, t, rows, cov)
        new = ModelObserverState(_readonly(a)) if moved else state
        return new, StateEstimate(t, rows[0], rows[1], rows[2], cov, age_pos, age_hdg)

    def thrust(self, state: ModelObserverState, t: float, tau: np.ndarray) -> ModelObserverState:
        """The thrust the thrusters are told from ``t`` on (N per thruster, clipped to 0..τ_max as they do)."""
        tau = np.asarray(tau, dtype=np.float64)
        if tau.shape != self._tau_max.shape:
            as_array(tau, "tau", self._tau_max.shape)  # raises the ShapeError naming the argument
        a = np.empty(_LEN)
        _thrust(self._k, self._B, self._tau_max, state.a, a, float(t), tau)
        return ModelObserverState(_readonly(a))


class ModelObserverState(ArrayState, msgspec.Struct, frozen=True, eq=False, gc=False):
    """The observer's memory, one read-only float64 array ``a`` (this module's ``_Z``, ``_P`` and so on give
    its layout). Two states are equal when their arrays are."""

    a: np.ndarray = msgspec.field(default_factory=lambda: _EMPTY)  # shared: it is read-only
    _pos_counts = _POS_COUNTS
    _hdg_counts = _HDG_COUNTS

    @property
    def started(self) -> bool:
        return not math.isnan(self.a[_T])

    @property
    def z(self) -> np.ndarray:
        """[x, y, ψ, u, v, r, b_N, b_E, b_M]."""
        return self.a[_Z:_Z + 9]

    @property
    def P(self) -> np.ndarray:
        return self.a[_P:_P + 81].reshape(9, 9)

    @property
    def bias(self) -> np.ndarray:
        """The bias force north and east (N) and moment (N·m): what the model does not explain."""
        return self.a[_Z + 6:_Z + 9]


def _empty() -> np.ndarray:
    a = np.zeros(_LEN)
    a[[_T, _T_FIX, _T_PSI, _POS_COUNTS + 4, _HDG_COUNTS + 4]] = math.nan
    return _readonly(a)


_EMPTY = _empty()


# --------------------------------------------------------------------------------------------------------------
# numba kernels


@njit(cache=True)
def _rhs(kp, z, decay, f_cmd, f_gap, out):  # pragma: no cover - compiled
    """ż for z (9,): the plant's right-hand side with the bias as its wind (kp: the plant constants, a scratch
    copy whose wind slots this sets), and ḃ = 0."""
    kp[_FN], kp[_FE], kp[_MN] = z[6], z[7], z[8]
    _derivative(kp, z, decay, f_cmd, f_gap, out)
    out[6], out[7], out[8] = 0.0, 0.0, 0.0


@njit(cache=True)
def _sandwich(A, X, AX, out):  # pragma: no cover - compiled
    """out = A X Aᵀ (symmetric: X is), with AX (A's rows × X's columns) as scratch; ``out`` may be X itself."""
    n, m = A.shape
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(m):
                s += A[i, k] * X[k, j]
            AX[i, j] = s
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for k in range(m):
                s += AX[i, k] * A[j, k]
            out[i, j] = s
            out[j, i] = s


@njit(cache=True)
def _decay(t, lag):  # pragma: no cover - compiled
    return math.exp(-t / lag) if lag > 0 else 0.0


@njit(cache=True)
def _predict(k, a, t_to):  # pragma: no cover - compiled
    """Advance the state array ``a`` (in place) from a[_T] to t_to: RK4 for the mean, Φ P Φᵀ + Q for P."""
    dt = t_to - a[_T]
    if not dt > 0.0:
        return
    steps = max(1, math.ceil(dt / k[_H] - 1e-12))
    h = dt / steps
    lag = k[_LAG]
    kp = k[:_PLANT_LEN].copy()
    z = a[_Z:_Z + 9].copy()
    P = a[_P:_P + 81].copy().reshape(9, 9)
    f_cmd = a[_F_CMD:_F_CMD + 3].copy()
    f_gap = a[_F_ACT:_F_ACT + 3] - f_cmd  # what the lag has still to close
    k1, k2, k3, k4, zk = np.empty(9), np.empty(9), np.empty(9), np.empty(9), np.empty(9)
    A = np.empty((9, 9))
    fp, fm = np.empty(9), np.empty(9)
    Phi = np.empty((9, 9))
    T = np.empty((9, 9))
    q = np.zeros(9)
    q[3], q[4], q[5], q[6], q[7], q[8] = k[_QA] * h, k[_QA] * h, k[_QY] * h, k[_QBF] * h, k[_QBF] * h, k[_QBM] * h
    tl = 0.0  # time since the start of the prediction, for the lag
    for _ in range(steps):
        d0 = _decay(tl, lag)
        # the Jacobian A = ∂ż/∂z at the substep's start, by central differences
        for j in range(9):
            eps = 1e-6 * max(1.0, abs(z[j]))
            zk[:] = z
            zk[j] = z[j] + eps
            _rhs(kp, zk, d0, f_cmd, f_gap, fp)
            zk[j] = z[j] - eps
            _rhs(kp, zk, d0, f_cmd, f_gap, fm)
            for i in range(9):
                A[i, j] = (fp[i] - fm[i]) / (2.0 * eps)
        # Φ = I + A h + (A h)²/2
        for i in range(9):
            for j in range(9):
                s = 0.0
                for m in range(9):
                    s += A[i, m] * A[m, j]
                Phi[i, j] = A[i, j] * h + 0.5 * h * h * s
            Phi[i, i] += 1.0
        # P ← Φ P Φᵀ + Q h
        _sandwich(Phi, P, T, P)
        for i in range(9):
            P[i, i] += q[i]
        # RK4 for the mean
        dm, d1 = _decay(tl + 0.5 * h, lag), _decay(tl + h, lag)
        _rhs(kp, z, d0, f_cmd, f_gap, k1)
        for j in range(9):
            zk[j] = z[j] + 0.5 * h * k1[j]
        _rhs(kp, zk, dm, f_cmd, f_gap, k2)
        for j in range(9):
            zk[j] = z[j] + 0.5 * h * k2[j]
        _rhs(kp, zk, dm, f_cmd, f_gap, k3)
        for j in range(9):
            zk[j] = z[j] + h * k3[j]
        _rhs(kp, zk, d1, f_cmd, f_gap, k4)
        for j in range(9):
            z[j] = z[j] + (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        tl += h
    z[2] = wrap_compiled(z[2])
    a[_Z:_Z + 9] = z
    a[_P:_P + 81] = P.reshape(81)
    d = _decay(dt, lag)
    for i in range(3):
        a[_F_ACT + i] = f_cmd[i] + f_gap[i] * d
    a[_T] = t_to


@njit(cache=True)
def _start(k, a):  # pragma: no cover - compiled
    """Start the filter (in place) once a fix and a heading have both arrived: at rest, no bias."""
    if not (math.isnan(a[_T]) and not math.isnan(a[_T_FIX]) and not math.isnan(a[_T_PSI])):
        return
    a[_T] = max(a[_T_FIX], a[_T_PSI])
    z = (a[_FIX_N], a[_FIX_E], a[_PSI], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    var = (a[_VAR_N], a[_VAR_E], k[_VAR_PSI], k[_V0], k[_V0], k[_R0], k[_B0F], k[_B0F], k[_B0M])
    for i in range(9):
        a[_Z + i] = z[i]
        for j in range(9):
            a[_P + 9 * i + j] = var[i] if i == j else 0.0
    for i in range(3):
        a[_F_ACT + i] = a[_F_CMD + i]  # at rest: what the lag would still close is not known; none


@njit(cache=True)
def _correct(a, H_idx, innovation, R):  # pragma: no cover - compiled
    """The EKF update (in place) with a measurement of the state's entries ``H_idx`` (1 or 2 of them), their
    ``innovation`` and noise variances ``R`` (a diagonal); P ← P − K S Kᵀ, symmetrised."""
    n = len(H_idx)
    S = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            S[i, j] = a[_P + 9 * H_idx[i] + H_idx[j]]
        S[i, i] += R[i]
    Si = np.empty((n, n))
    if n == 1:
        Si[0, 0] = 1.0 / S[0, 0]
    else:  # 2 × 2, by its adjugate
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        Si[0, 0], Si[0, 1], Si[1, 0], Si[1, 1] = S[1, 1] / det, -S[0, 1] / det, -S[1, 0] / det, S[0, 0] / det
    PHt = np.empty((9, n))
    for i in range(9):
        for j in range(n):
            PHt[i, j] = a[_P + 9 * i + H_idx[j]]
    K = np.zeros((9, n))
    for i in range(9):
        for j in range(n):
            for m in range(n):
                K[i, j] += PHt[i, m] * Si[m, j]
    for i in range(9):
        s = 0.0
        for j in range(n):
            s += K[i, j] * innovation[j]
        a[_Z + i] += s
    P = a[_P:_P + 81].copy().reshape(9, 9)
    for i in range(9):
        for j in range(i, 9):
            s = 0.0
            for m in range(n):
                s += K[i, m] * PHt[j, m]  # K S Kᵀ = (P Hᵀ S⁻¹)(H P) = K (P Hᵀ)ᵀ
            v = P[i, j] - s
            a[_P + 9 * i + j] = v
            a[_P + 9 * j + i] = v
    a[_Z + 2] = wrap_compiled(a[_Z + 2])


@njit(cache=True)
def _restart_block(a, i_val, i_rate, value, rate, var, rate_var):  # pragma: no cover - compiled
    """Restart one (value, rate) pair of entries: the given values, their variances, no correlations."""
    for i in (i_val, i_rate):
        for j in range(9):
            a[_P + 9 * i + j] = 0.0
            a[_P + 9 * j + i] = 0.0
    a[_Z + i_val], a[_Z + i_rate] = value, rate
    a[_P + 10 * i_val], a[_P + 10 * i_rate] = var, rate_var


@njit(cache=True)
def _position(k, s, a, t, north, east, sigma_n, sigma_e):  # pragma: no cover - compiled
    """The state after the fix into ``a`` (σ NaN: the profile's); returns the result (an index into _RESULTS),
    or −1 for a σ that is not positive and finite."""
    var_n, var_e = fix_variances(k[_VAR_POS], sigma_n, sigma_e)
    if not (var_n > 0.0 and var_e > 0.0):
        return -1
    if t < s[_T_FIX]:
        return 4
    a[:] = s
    c = _POS_COUNTS
    if math.isnan(a[_T]):  # not started: keep the latest fix, start if a heading is there too
        result = 0 if math.isnan(a[_T_FIX]) else 1
        a[_T_FIX], a[_FIX_N], a[_FIX_E], a[_VAR_N], a[_VAR_E] = t, north, east, var_n, var_e
        count_gate(a, c, result, t, north, east)
        _start(k, a)
        return result
    _predict(k, a, t)  # a fix a little older than the state (it came in after the tick began) is used now
    ix, iy = north - a[_Z], east - a[_Z + 1]
    p00, p01, p11 = a[_P] + var_n, a[_P + 1], a[_P + 10] + var_e
    det = p00 * p11 - p01 * p01
    d2 = (p11 * ix * ix - 2.0 * p01 * ix * iy + p00 * iy * iy) / det
    result = 1
    if d2 > k[_GATE_POS]:
        if s[c + 2] + 1.0 < k[_RESET_AFTER]:
            a[:] = s
            count_gate(a, c, 2, t, north, east)
            return 2
        result = 3
        # the two-point start from the run's latest rejected fix; at rest without one
        dt = t - s[c + 4]
        psi = a[_Z + 2]
        cs, sn = math.cos(psi), math.sin(psi)
        if dt > 0.0:
            xd, yd = (north - s[c + 5]) / dt, (east - s[c + 6]) / dt
            u, v = cs * xd + sn * yd, -sn * xd + cs * yd
            vu, vv = 2.0 * var_n / (dt * dt), 2.0 * var_e / (dt * dt)
        else:
            u, v, vu, vv = 0.0, 0.0, k[_V0], k[_V0]
        _restart_block(a, 0, 3, north, u, var_n, vu)
        _restart_block(a, 1, 4, east, v, var_e, vv)
    else:
        _correct(a, np.array([0, 1]), np.array([ix, iy]), np.array([var_n, var_e]))
    a[_T_FIX], a[_FIX_N], a[_FIX_E], a[_VAR_N], a[_VAR_E] = t, north, east, var_n, var_e
    count_gate(a, c, result, t, north, east)
    return result


@njit(cache=True)
def _heading(k, s, a, t, psi):  # pragma: no cover - compiled
    """The state after the heading (ψ wrapped) into ``a``; returns the result."""
    if t < s[_T_PSI]:
        return 4
    a[:] = s
    c = _HDG_COUNTS
    var = k[_VAR_PSI]
    if math.isnan(a[_T]):
        result = 0 if math.isnan(a[_T_PSI]) else 1
        a[_T_PSI], a[_PSI] = t, psi
        count_gate(a, c, result, t, psi, 0.0)
        _start(k, a)
        return result
    _predict(k, a, t)
    innovation = wrap_compiled(psi - a[_Z + 2])
    result = 1
    if innovation * innovation / (a[_P + 20] + var) > k[_GATE_PSI]:
        if s[c + 2] + 1.0 < k[_RESET_AFTER]:
            a[:] = s
            count_gate(a, c, 2, t, psi, 0.0)
            return 2
        result = 3
        dt = t - s[c + 4]
        if dt > 0.0:
            _restart_block(a, 2, 5, psi, wrap_compiled(psi - s[c + 5]) / dt, var, 2.0 * var / (dt * dt))
        else:
            _restart_block(a, 2, 5, psi, 0.0, var, k[_R0])
    else:
        _correct(a, np.array([2]), np.array([innovation]), np.array([var]))
    a[_T_PSI], a[_PSI] = t, psi
    count_gate(a, c, result, t, psi, 0.0)
    return result


@njit(cache=True)
def _estimate(k, s, out, t, rows, cov):  # pragma: no cover - compiled
    """The state predicted to t into ``out`` (unless it is there already), with p, ν, ṗ in ``rows`` and the
    covariance of (x, y, ẋ, ẏ, ψ, r) in ``cov``; returns whether it moved and the ages of the last fix and
    heading."""
    a = s
    moved = t > s[_T]
    if moved:
        out[:] = s
        a = out
        _predict(k, a, t)
    x, y, psi, u, v, r = a[_Z], a[_Z + 1], a[_Z + 2], a[_Z + 3], a[_Z + 4], a[_Z + 5]
    c, sn = math.cos(psi), math.sin(psi)
    rows[0, 0], rows[0, 1], rows[0, 2] = x, y, psi
    rows[1, 0], rows[1, 1], rows[1, 2] = u, v, r
    rows[2, 0], rows[2, 1], rows[2, 2] = c * u - sn * v, sn * u + c * v, r  # ṗ = R(ψ) ν (1)
    # J = ∂(x, y, ẋ, ẏ, ψ, r)/∂z, then cov = J P Jᵀ
    J = np.zeros((6, 9))
    J[0, 0] = 1.0
    J[1, 1] = 1.0
    J[2, 2], J[2, 3], J[2, 4] = -sn * u - c * v, c, -sn
    J[3, 2], J[3, 3], J[3, 4] = c * u - sn * v, sn, c
    J[4, 2] = 1.0
    J[5, 5] = 1.0
    _sandwich(J, a[_P:_P + 81].copy().reshape(9, 9), np.empty((6, 9)), cov)
    age_pos = t - a[_T_FIX] if t > a[_T_FIX] else 0.0
    age_hdg = t - a[_T_PSI] if t > a[_T_PSI] else 0.0
    return moved, age_pos, age_hdg


@njit(cache=True)
def _thrust(k, B, tau_max, s, a, t, tau):  # pragma: no cover - compiled
    """The state predicted to t into ``a``, from where B clip(τ, 0, τ_max) is commanded."""
    a[:] = s
    if not math.isnan(a[_T]):
        _predict(k, a, t)
    n = tau.shape[0]
    for i in range(3):
        f = 0.0
        for j in range(n):
            x = tau[j]
            if not x > 0.0:  # NaN or negative: no thrust, as the plant
                x = 0.0
            if x > tau_max[j]:
                x = tau_max[j]
            f += B[i, j] * x
        a[_F_CMD + i] = f
        if not k[_LAG] > 0.0:
            a[_F_ACT + i] = f
