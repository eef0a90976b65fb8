"""The simulated "truth" vessel: the 3-DOF model of §1 with thruster lag, a constant current and a wind force.

The truth may differ from the profile the controller believes (other drag, other mass), so adaptation has
work to do. Used by ``asvops sim`` and by the mock vessel behind the mock serial devices.

With a constant, irrotational current v_c (NED, m/s) the model is written in the relative velocity
ν_r = ν − Rᵀ(ψ) v_c (Fossen 2011, §10.3):

    ṗ = R(ψ) ν_r + v_c,     M ν̇_r + C(ν_r) ν_r + D(ν_r) ν_r = B τ_actual + τ_wind
    τ̇_actual = (clip(τ_cmd, 0, τ_max) − τ_actual) / T_lag      (first-order thruster lag)

τ_wind is a constant force in NED (north N, east N) rotated into the body frame, plus a constant moment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from asvops.core._checks import as_array
from asvops.core.model import RigidBody
from asvops.errors import InputError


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
    d_tuple: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        as_array(self.d, "d", (10,))
        B = as_array(self.B, "B", (3, None))
        as_array(self.tau_max, "tau_max", (B.shape[1],))
        if self.lag_s < 0 or not math.isfinite(self.lag_s):
            raise InputError(f"lag_s: expected a time constant >= 0, got {self.lag_s}")
        if not self.max_substep_s > 0:
            raise InputError(f"max_substep_s: expected > 0, got {self.max_substep_s}")
        object.__setattr__(self, "d_tuple", tuple(float(x) for x in self.d))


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
    nu = _over_ground(p[2], np.zeros(3), params.current_ned)
    return PlantState(t, p, nu, np.zeros(np.asarray(params.B).shape[1]))


def _over_ground(psi: float, nu_r: np.ndarray, current: tuple[float, float]) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    vn, ve = current
    return np.array([nu_r[0] + c * vn + s * ve, nu_r[1] - s * vn + c * ve, nu_r[2]])


def _derivative(params: PlantParams, y: tuple, net: tuple) -> tuple:
    """ẏ for y = (x, y, ψ, u_r, v_r, r) under the body force ``net`` = B τ_actual + τ_wind (plain floats)."""
    body = params.body
    psi, ur, vr, r = y[2], y[3], y[4], y[5]
    c, s = math.cos(psi), math.sin(psi)
    vn, ve = params.current_ned
    d = params.d_tuple
    aur, avr = abs(ur), abs(vr)
    # τ − C(ν_r)ν_r − D(ν_r)ν_r, written out: (3), (4)-(6)
    a = body.m_v * vr + body.m_rv * r
    b = body.m_u * ur
    f0 = net[0] + a * r - (d[0] + d[5] * aur) * ur
    f1 = net[1] - b * r - (d[1] + d[6] * avr) * vr - (d[2] + d[7] * avr) * r
    f2 = net[2] - a * ur + b * vr - (d[3] + d[8] * avr) * vr - (d[4] + d[9] * avr) * r
    det = body.m_v * body.I_r - body.m_rv**2
    return (c * ur - s * vr + vn, s * ur + c * vr + ve, r, f0 / body.m_u,
            (body.I_r * f1 - body.m_rv * f2) / det, (body.m_v * f2 - body.m_rv * f1) / det)


def step(params: PlantParams, state: PlantState, tau_cmd: np.ndarray, dt: float) -> PlantState:
    """Advance the truth by ``dt`` seconds under the thrust command ``tau_cmd`` (held), with RK4 substeps.

    Commands outside 0..τ_max (or NaN) are clipped as a real thruster would: it cannot push backwards. The lag
    is solved exactly, τ(t) = τ_cmd + (τ(0) − τ_cmd) e^(−t/T), so only the 6-state vessel is integrated.
    """
    if not dt >= 0:
        raise InputError(f"dt: expected >= 0, got {dt}")
    n = state.tau.shape[0]
    cmd = np.array(tau_cmd, dtype=float)
    if cmd.shape != (n,):
        raise InputError(f"tau_cmd: expected shape ({n},), got {cmd.shape}")
    cmd[cmd != cmd] = 0.0  # NaN: no thrust
    np.clip(cmd, 0.0, params.tau_max, out=cmd)
    lag = params.lag_s
    tau0 = cmd if lag == 0 else state.tau
    net_cmd = (params.B @ cmd).tolist()
    net_gap = (params.B @ (tau0 - cmd)).tolist()
    fn, fe, mn = params.wind_ned
    c, s = math.cos(state.p[2]), math.sin(state.p[2])
    vn, ve = params.current_ned
    p, nu = state.p.tolist(), state.nu.tolist()
    y = (p[0], p[1], p[2], nu[0] - (c * vn + s * ve), nu[1] - (-s * vn + c * ve), nu[2])
    steps = max(1, math.ceil(dt / params.max_substep_s - 1e-12))
    h = dt / steps

    def force(t: float, psi: float) -> tuple:
        decay = math.exp(-t / lag) if lag > 0 else 0.0
        cw, sw = math.cos(psi), math.sin(psi)
        return (net_cmd[0] + decay * net_gap[0] + cw * fn + sw * fe,
                net_cmd[1] + decay * net_gap[1] - sw * fn + cw * fe,
                net_cmd[2] + decay * net_gap[2] + mn)

    t = 0.0
    for _ in range(steps):
        k1 = _derivative(params, y, force(t, y[2]))
        y2 = tuple(a + 0.5 * h * b for a, b in zip(y, k1))
        k2 = _derivative(params, y2, force(t + 0.5 * h, y2[2]))
        y3 = tuple(a + 0.5 * h * b for a, b in zip(y, k2))
        k3 = _derivative(params, y3, force(t + 0.5 * h, y3[2]))
        y4 = tuple(a + h * b for a, b in zip(y, k3))
        k4 = _derivative(params, y4, force(t + h, y4[2]))
        y = tuple(a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4))
        t += h
    tau = cmd + (tau0 - cmd) * (math.exp(-dt / lag) if lag > 0 else 0.0)
    p_new = np.array(y[:3])
    return PlantState(state.t + dt, p_new, _over_ground(y[2], y[3:6], params.current_ned), tau)


def with_truth(params: PlantParams, **changes) -> PlantParams:
    """A copy with some truth parameters changed (drag, mass, current, wind, lag)."""
    return replace(params, **changes)
