"""The simulated "truth" vessel: the 3-DOF model of §1 with thruster lag, a constant current and a wind force.

The truth may differ from the profile the controller believes (other drag, other mass), so adaptation has
work to do. Used by ``asvops sim`` and by the mock vessel behind the mock serial devices.

With a constant, irrotational current v_c (NED, m/s) the model is written in the relative velocity
ν_r = ν − Rᵀ(ψ) v_c (Fossen 2011, §10.3):

    ṗ = R(ψ) ν_r + v_c,     M ν̇_r + C(ν_r) ν_r + D(ν_r) ν_r = B τ_actual + τ_wind
    τ̇_actual = (clip(τ_cmd, 0, τ_max) − τ_actual) / T_lag      (first-order thruster lag)

τ_wind is a constant force in NED (north N, east N) rotated into the body frame, plus a constant moment.

The RK4 runs in one numba-compiled kernel (nopython, cached) on plain float64 arrays: ``sim`` and the mock
call :func:`step` every control period, and the same integration in Python spends most of its time in the
interpreter. The kernel does the arithmetic in the order the Python version did (no fastmath, so numba does
not reorder it) and forms B τ with BLAS's gemv as numpy's ``B @ τ`` does (numba's np.dot calls scipy's BLAS):
where the two BLAS builds sum alike, as numpy's and scipy's OpenBLAS do, results are the Python version's to
the bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit

from asvops.core._checks import as_array
from asvops.core.model import RigidBody
from asvops.errors import InputError

# Layout of PlantParams._consts, the scalars the kernel reads: mass terms, the ten drag coefficients, the lag,
# the current, the wind and the RK4 substep bound.
_M_U, _M_V, _M_RV, _I_R, _DET = 0, 1, 2, 3, 4
_D = 5  # _consts[_D:_D + 10] = d
_LAG, _VN, _VE, _FN, _FE, _MN, _SUBSTEP = 15, 16, 17, 18, 19, 20, 21
_CONSTS_LEN = 22


@dataclass(frozen=True)
class PlantParams:
    """The truth vessel and its environment."""

    body: RigidBody
    d: np.ndarray  # the ten true drag coefficients
    B: np.ndarray
    tau_max: np.ndarray
    lag_s: float = 0.2  # thruster time constant T_lag; 0 means thrust follows the command at once
    current_ned: tuple[float, float] = (0.0, 0.0)  # m/s
    wind_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N, N, N·m (the moment is about down)
    max_substep_s: float = 0.05
    # the scalars above, B and τ_max as the kernel takes them: float64, C-contiguous, writeable (numba would
    # type anything else differently and compile again)
    _consts: np.ndarray = field(init=False, repr=False, compare=False)
    _B: np.ndarray = field(init=False, repr=False, compare=False)
    _tau_max: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        d = as_array(self.d, "d", (10,))
        B = as_array(self.B, "B", (3, None))
        tau_max = as_array(self.tau_max, "tau_max", (B.shape[1],))
        current = as_array(self.current_ned, "current_ned", (2,))
        wind = as_array(self.wind_ned, "wind_ned", (3,))
        if self.lag_s < 0 or not math.isfinite(self.lag_s):
            raise InputError(f"lag_s: expected a time constant >= 0, got {self.lag_s}")
        if not self.max_substep_s > 0:
            raise InputError(f"max_substep_s: expected > 0, got {self.max_substep_s}")
        body = self.body
        consts = np.empty(_CONSTS_LEN)
        consts[_M_U], consts[_M_V], consts[_M_RV], consts[_I_R] = body.m_u, body.m_v, body.m_rv, body.I_r
        consts[_DET] = body.m_v * body.I_r - body.m_rv**2  # det of M's sway-yaw block, > 0 (RigidBody checks)
        consts[_D:_D + 10] = d
        consts[_LAG] = self.lag_s
        consts[_VN:_VE + 1] = current
        consts[_FN:_MN + 1] = wind
        consts[_SUBSTEP] = self.max_substep_s
        object.__setattr__(self, "_consts", consts)
        object.__setattr__(self, "_B", np.array(B, order="C"))
        object.__setattr__(self, "_tau_max", np.array(tau_max))
        # compile (or load from numba's cache) here, not in the first control period
        step(self, initial_state(self, (0.0, 0.0, 0.0)), np.zeros(B.shape[1]), self.max_substep_s)


@dataclass(frozen=True)
class PlantState:
    """Pose p = [x, y, ψ] (NED), body velocity over ground ν, and the thrust each thruster is producing."""

    t: float
    p: np.ndarray
    nu: np.ndarray
    tau: np.ndarray = field(repr=False)


def initial_state(params: PlantParams, pose: tuple[float, float, float], t: float = 0.0) -> PlantState:
    """At rest (relative to the water) at ``pose`` (north m, east m, heading rad)."""
    p = np.array(pose, dtype=float)
    vn, ve = params._consts[_VN], params._consts[_VE]
    nu = np.array(_over_ground(p[2], 0.0, 0.0, 0.0, vn, ve))
    return PlantState(t, p, nu, np.zeros(params._B.shape[1]))


def step(params: PlantParams, state: PlantState, tau_cmd: np.ndarray, dt: float) -> PlantState:
    """Advance the truth by ``dt`` seconds under the thrust command ``tau_cmd`` (held), with RK4 substeps.

    Commands outside 0..τ_max (or NaN) are clipped as a real thruster would: it cannot push backwards. The lag
    is solved exactly, τ(t) = τ_cmd + (τ(0) − τ_cmd) e^(−t/T), so only the 6-state vessel is integrated.
    """
    if not 0 <= dt < math.inf:
        raise InputError(f"dt: expected a finite time >= 0, got {dt}")
    dt = float(dt)
    n = params._tau_max.shape[0]
    # fast path: arrays as the kernel was compiled for (what step returns, and a float64 command vector);
    # anything else is checked and converted once
    if _kernel_ready(tau_cmd, n):
        cmd = tau_cmd
    elif type(tau_cmd) is np.ndarray and tau_cmd.shape == (n,) and tau_cmd.dtype == np.float64:
        cmd = np.array(tau_cmd)  # read-only, as an allocation hands out its τ: a writeable copy, no checks
    else:
        cmd = _kernel_array(tau_cmd, "tau_cmd", n)
    p, nu, tau = state.p, state.nu, state.tau
    if not (_kernel_ready(p, 3) and _kernel_ready(nu, 3) and _kernel_ready(tau, n)):
        p, nu, tau = (_kernel_array(p, "state.p", 3), _kernel_array(nu, "state.nu", 3),
                      _kernel_array(tau, "state.tau", n))
    out = _advance(params._consts, params._B, params._tau_max, p, nu, tau, cmd, dt)
    return PlantState(state.t + dt, out[:3], out[3:6], out[6:])


def with_truth(params: PlantParams, **changes) -> PlantParams:
    """A copy with some truth parameters changed (drag, mass, current, wind, lag)."""
    return replace(params, **changes)


def _kernel_ready(a: object, n: int) -> bool:
    """Whether ``a`` can go to the kernel as it is: a float64 (n,) array, contiguous and writeable."""
    return (type(a) is np.ndarray and a.shape == (n,) and a.dtype == np.float64
            and (flags := a.flags).c_contiguous and flags.writeable)


def _kernel_array(value: object, name: str, n: int) -> np.ndarray:
    """``value`` as a fresh float64 (n,) array (a ShapeError naming ``name`` otherwise)."""
    return np.array(as_array(value, name, (n,), finite=False), order="C")


# ---------------------------------------------------------------------------------------------------------
# numba kernel


@njit(cache=True)
def _over_ground(psi, ur, vr, r, vn, ve):  # pragma: no cover - compiled
    """ν = ν_r + Rᵀ(ψ) v_c, the body velocity over ground from the one relative to the water."""
    c, s = math.cos(psi), math.sin(psi)
    return ur + c * vn + s * ve, vr - s * vn + c * ve, r


@njit(cache=True)
def _derivative(k, y, decay, net_cmd, net_gap, dy):  # pragma: no cover - compiled
    """dy = ẏ for y = (x, y, ψ, u_r, v_r, r), under B τ_actual + τ_wind with τ_actual's lag at ``decay``."""
    psi, ur, vr, r = y[2], y[3], y[4], y[5]
    c, s = math.cos(psi), math.sin(psi)
    # B τ_actual = B τ_cmd + e^(−t/T) B (τ(0) − τ_cmd), plus the wind force Rᵀ(ψ) [F_N, F_E] and its moment
    n0 = net_cmd[0] + decay * net_gap[0] + c * k[_FN] + s * k[_FE]
    n1 = net_cmd[1] + decay * net_gap[1] - s * k[_FN] + c * k[_FE]
    n2 = net_cmd[2] + decay * net_gap[2] + k[_MN]
    m_u, m_v, m_rv, I_r = k[_M_U], k[_M_V], k[_M_RV], k[_I_R]
    d = k[_D:_D + 10]
    aur, avr = abs(ur), abs(vr)
    # τ − C(ν_r)ν_r − D(ν_r)ν_r, written out: (3), (4)-(6)
    a = m_v * vr + m_rv * r
    b = m_u * ur
    f0 = n0 + a * r - (d[0] + d[5] * aur) * ur
    f1 = n1 - b * r - (d[1] + d[6] * avr) * vr - (d[2] + d[7] * avr) * r
    f2 = n2 - a * ur + b * vr - (d[3] + d[8] * avr) * vr - (d[4] + d[9] * avr) * r
    det = k[_DET]
    # ṗ = R(ψ) ν_r + v_c (1); ν̇_r = M⁻¹ [f0, f1, f2] (2), the sway-yaw block of M inverted by Cramer's rule
    dy[0] = c * ur - s * vr + k[_VN]
    dy[1] = s * ur + c * vr + k[_VE]
    dy[2] = r
    dy[3] = f0 / m_u
    dy[4] = (I_r * f1 - m_rv * f2) / det
    dy[5] = (m_v * f2 - m_rv * f1) / det


@njit(cache=True)
def _lag_decay(t, lag):  # pragma: no cover - compiled
    """e^(−t/T_lag), the part of τ(0) − τ_cmd still left after t; 0 without a lag."""
    return math.exp(-t / lag) if lag > 0 else 0.0


@njit(cache=True)
def _advance(k, B, tau_max, p, nu, tau, tau_cmd, dt):  # pragma: no cover - compiled
    """[p, ν, τ_actual] after ``dt`` under ``tau_cmd`` held, from [p, ν, τ_actual] now (see :func:`step`)."""
    n = tau_cmd.shape[0]
    lag = k[_LAG]
    cmd = np.empty(n)
    gap = np.empty(n)  # τ(0) − τ_cmd
    for i in range(n):
        x = tau_cmd[i]
        if not x > 0.0:  # NaN or negative: no thrust
            x = 0.0
        if x > tau_max[i]:
            x = tau_max[i]
        cmd[i] = x
        gap[i] = (x if lag == 0 else tau[i]) - x
    net_cmd = np.dot(B, cmd)  # BLAS gemv, as numpy's B @ τ: the same order of summation
    net_gap = np.dot(B, gap)
    vn, ve = k[_VN], k[_VE]
    c, s = math.cos(p[2]), math.sin(p[2])
    y = np.empty(6)  # (x, y, ψ, u_r, v_r, r): ν_r = ν − Rᵀ(ψ) v_c
    y[0], y[1], y[2] = p[0], p[1], p[2]
    y[3], y[4], y[5] = nu[0] - (c * vn + s * ve), nu[1] - (-s * vn + c * ve), nu[2]
    steps = max(1, math.ceil(dt / k[_SUBSTEP] - 1e-12))
    h = dt / steps
    k1, k2, k3, k4, yk = np.empty(6), np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    t = 0.0
    for _ in range(steps):  # classical RK4
        _derivative(k, y, _lag_decay(t, lag), net_cmd, net_gap, k1)
        for j in range(6):
            yk[j] = y[j] + 0.5 * h * k1[j]
        _derivative(k, yk, _lag_decay(t + 0.5 * h, lag), net_cmd, net_gap, k2)
        for j in range(6):
            yk[j] = y[j] + 0.5 * h * k2[j]
        _derivative(k, yk, _lag_decay(t + 0.5 * h, lag), net_cmd, net_gap, k3)
        for j in range(6):
            yk[j] = y[j] + h * k3[j]
        _derivative(k, yk, _lag_decay(t + h, lag), net_cmd, net_gap, k4)
        for j in range(6):
            y[j] = y[j] + (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        t += h
    out = np.empty(6 + n)
    out[0], out[1], out[2] = y[0], y[1], y[2]
    out[3], out[4], out[5] = _over_ground(y[2], y[3], y[4], y[5], vn, ve)
    decay = _lag_decay(dt, lag)
    for i in range(n):
        out[6 + i] = cmd[i] + gap[i] * decay
    return out
