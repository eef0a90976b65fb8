"""Adaptive tracking control, the paper's §3-§4: the law (15)/(20) and the projected drag update (19).

Errors are actual minus desired (EQUATIONS.md §3, which fixes the printed sign slip of (10)):

    e_p = Rᵀ(ψ) (p − p_d),  third entry wrapped to (−π, π]
    e_ν = ν − Rᵀ(ψ) ṗ_d
    e   = e_ν + K_p e_p                                                              (13)

Control law (20), i.e. (15) with D(ν)ν replaced by V(ν) d̂, for diagonal gains K_p, K:

    τ_net = C(ν)ν + V(ν) d̂ − M [ S(r)Rᵀṗ_d − K_p S(r) e_p − Rᵀp̈_d + K_p e_ν ] − e_p − K e

With d̂ = d this gives the closed loop M ė = −e_p − K e, and W = ½ e_pᵀe_p + ½ eᵀMe has
Ẇ = −e_pᵀK_p e_p − eᵀK e ≤ 0. The drag estimate follows (19):

    d̂̇ = Proj_[0, d̄]( −Γ Vᵀ(ν) e ),  Γ diagonal ≥ 0

integrated once per control period by explicit Euler and clipped to [0, d̄] (the clip is what Proj does to a
step that would overshoot a bound). Adaptation can be frozen per call, e.g. while the allocation cannot meet
τ_net or while the measurements are stale (§4: adapting through saturation winds d̂ up).

The state of the controller is only d̂ (:class:`ControllerState`); :func:`control_step` is a pure function of
(params, state, inputs), so a control cycle can be replayed bit for bit. :class:`AdaptiveController` is a thin
convenience that carries the state between calls. The arithmetic is plain float maths: one call costs a few
microseconds, most of it building the output arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np
from numba import njit

from asvops.core._checks import as_array
from asvops.core.model import RigidBody, wrap_angle
from asvops.errors import InputError, ShapeError



def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _floats3(x: Any, name: str) -> tuple[float, float, float]:
    """Three finite floats from a length-3 array or sequence, or an error naming ``name``."""
    try:
        a, b, c = x.tolist() if isinstance(x, np.ndarray) else x
        a, b, c = float(a), float(b), float(c)
    except (TypeError, ValueError):
        raise ShapeError(f"{name}: expected shape (3,), got {np.shape(x)}") from None
    if not math.isfinite(a + b + c):
        raise InputError(f"{name}: contains NaN or infinity: {x!r}")
    return a, b, c


@njit(cache=True)
def _law(dx, dy, psi, ep2, u, v, r, xd1, yd1, psid1, xd2, yd2, psid2, dt, adapt, f, dh, out, d_next
         ):  # pragma: no cover - compiled
    """The law (20) and, if ``adapt``, the update (19), compiled: ``f`` is ControllerParams._packed, ``dh`` d̂;
    writes [τ_net, e_p, e_ν, e] into the rows of ``out`` (4, 3) and the next d̂ into ``d_next`` (10,). The
    arithmetic is in plain float maths, in the order written (numba keeps it: no fastmath)."""
    m_u, m_v, m_rv, I_r = f[0], f[1], f[2], f[3]
    kp0, kp1, kp2, k0, k1, k2 = f[4], f[5], f[6], f[7], f[8], f[9]
    c, s = math.cos(psi), math.sin(psi)
    # e_p = Rᵀ(ψ)(p − p_d), heading error wrapped (§3)
    ep0, ep1 = c * dx + s * dy, -s * dx + c * dy  # ep2 wrapped by the caller
    # Rᵀṗ_d, Rᵀp̈_d
    w0, w1, w2 = c * xd1 + s * yd1, -s * xd1 + c * yd1, psid1
    a0, a1, a2 = c * xd2 + s * yd2, -s * xd2 + c * yd2, psid2
    # e_ν = ν − Rᵀṗ_d;  e = e_ν + K_p e_p  (13)
    en0, en1, en2 = u - w0, v - w1, r - w2
    e0, e1, e2 = en0 + kp0 * ep0, en1 + kp1 * ep1, en2 + kp2 * ep2
    # bracket = S(r)Rᵀṗ_d − K_p S(r) e_p − Rᵀp̈_d + K_p e_ν, with S(r)w = [−r w1, r w0, 0]
    b0 = -r * w1 + kp0 * r * ep1 - a0 + kp0 * en0
    b1 = r * w0 - kp1 * r * ep0 - a1 + kp1 * en1
    b2 = -a2 + kp2 * en2
    # C(ν)ν (3)
    ca, cb = m_v * v + m_rv * r, m_u * u
    # V(ν)d̂ (9)
    au, av = abs(u), abs(v)
    avv, avr = av * v, av * r
    vd0 = dh[0] * u + dh[5] * au * u
    vd1 = dh[1] * v + dh[2] * r + dh[6] * avv + dh[7] * avr
    vd2 = dh[3] * v + dh[4] * r + dh[8] * avv + dh[9] * avr
    # τ_net (20)
    t0 = -ca * r + vd0 - m_u * b0 - ep0 - k0 * e0
    t1 = cb * r + vd1 - (m_v * b1 + m_rv * b2) - ep1 - k1 * e1
    t2 = ca * u - cb * v + vd2 - (m_rv * b1 + I_r * b2) - ep2 - k2 * e2

    out[0, 0], out[0, 1], out[0, 2] = t0, t1, t2
    out[1, 0], out[1, 1], out[1, 2] = ep0, ep1, ep2
    out[2, 0], out[2, 1], out[2, 2] = en0, en1, en2
    out[3, 0], out[3, 1], out[3, 2] = e0, e1, e2
    if adapt:
        # Vᵀ(ν) e, component by component of the regressor (9)
        vte = (u * e0, v * e1, r * e1, v * e2, r * e2, au * u * e0, avv * e1, avr * e1, avv * e2, avr * e2)
        for j in range(10):
            dj, gj, bj = dh[j], f[10 + j], f[20 + j]
            rate = -gj * vte[j]
            # Proj (19): no motion out of [0, d̄] from a bound; the clip catches an Euler overshoot
            if (rate > 0.0 and dj >= bj) or (rate < 0.0 and dj <= 0.0):
                rate = 0.0
            nj = dj + dt * rate
            d_next[j] = 0.0 if nj < 0.0 else (bj if nj > bj else nj)


@dataclass(frozen=True, eq=False)  # holds arrays: compared by identity
class ControllerParams:
    """Fixed parameters of the adaptive tracking law (20) and the update (19).

    ``K_p`` (3,) and ``K`` (3,) are the diagonals of the positive gain matrices K_p (1/s) and K (N·s/m, N·m·s);
    ``Gamma`` (10,) the diagonal of the adaptation gain Γ (≥ 0; 0 switches adaptation off for a coefficient);
    ``d_bar`` (10,) the upper bounds d̄ ≥ 0 of the drag coefficients, in :data:`asvops.core.model.DRAG_NAMES`
    order.
    """

    body: RigidBody
    K_p: np.ndarray
    K: np.ndarray
    Gamma: np.ndarray
    d_bar: np.ndarray
    _packed: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        K_p = _readonly(as_array(self.K_p, "K_p", (3,)).copy())
        K = _readonly(as_array(self.K, "K", (3,)).copy())
        Gamma = _readonly(as_array(self.Gamma, "Gamma", (10,)).copy())
        d_bar = _readonly(as_array(self.d_bar, "d_bar", (10,)).copy())
        if np.any(K_p <= 0):
            raise InputError(f"K_p: gains must be positive, got {K_p.tolist()}")
        if np.any(K <= 0):
            raise InputError(f"K: gains must be positive, got {K.tolist()}")
        if np.any(Gamma < 0):
            raise InputError(f"Gamma: adaptation gains must be >= 0, got {Gamma.tolist()}")
        if np.any(d_bar < 0):
            raise InputError(f"d_bar: drag bounds must be >= 0, got {d_bar.tolist()}")
        object.__setattr__(self, "K_p", K_p)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "Gamma", Gamma)
        object.__setattr__(self, "d_bar", d_bar)
        b = self.body
        packed = np.concatenate(([b.m_u, b.m_v, b.m_rv, b.I_r], K_p, K, Gamma, d_bar))  # what _law reads
        object.__setattr__(self, "_packed", _readonly(packed))
        # compile (or load from numba's cache) now, not on the loop's first tick
        _law(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1, True, self._packed,
             _readonly(np.zeros(10)), np.empty((4, 3)), np.empty(10))


@dataclass(frozen=True, slots=True)
class ControllerState:
    """Everything the controller remembers between cycles: the drag estimate d̂ (10,), within [0, d̄]."""

    d_hat: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "d_hat", _readonly(as_array(self.d_hat, "d_hat", (10,)).copy()))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ControllerState):
            return NotImplemented
        return bool(np.array_equal(self.d_hat, other.d_hat))

    def __hash__(self) -> int:
        return hash(self.d_hat.tobytes())


def _trusted_state(d_hat: np.ndarray) -> ControllerState:
    """A ControllerState around an already checked, read-only d̂ (skips the copy and checks: the hot path)."""
    state = object.__new__(ControllerState)
    object.__setattr__(state, "d_hat", d_hat)
    return state


def initial_state(params: ControllerParams, d_hat0: Any) -> ControllerState:
    """A state with d̂(0) = ``d_hat0`` (10,), which must lie in [0, d̄]."""
    d0 = as_array(d_hat0, "d_hat0", (10,))
    if np.any(d0 < 0) or np.any(d0 > params.d_bar):
        raise InputError(f"d_hat0: expected 0 <= d_hat0 <= d_bar = {params.d_bar.tolist()}, got {d0.tolist()}")
    return ControllerState(d0.copy())


class ControlOutput(msgspec.Struct, frozen=True, eq=False, gc=False):  # holds arrays: compared by identity
    """One control cycle: the net force τ_net (3,) (N, N, N·m), the errors e_p, e_ν, e (3,) of (13), the drag
    estimate d̂ (10,) *after* this cycle's update (the one the next cycle uses), and whether it adapted."""

    tau_net: np.ndarray
    e_p: np.ndarray
    e_nu: np.ndarray
    e: np.ndarray
    d_hat: np.ndarray
    adapted: bool


def control_step(params: ControllerParams, state: ControllerState, p: Any, nu: Any, ref: Any, dt: float,
                 freeze: bool = False) -> tuple[ControllerState, ControlOutput]:
    """One cycle of the adaptive tracking law: (state, inputs) → (next state, output). Pure.

    ``p`` = [x, y, ψ] (NED, m, rad), ``nu`` = [u, v, r] (body), ``ref`` any object with ``p_d``, ``p_d_dot`` and
    ``p_d_ddot`` (each (3,), inertial), e.g. a :class:`asvops.core.trajectory.ReferenceSample`. τ_net is computed
    with the current d̂ by (20); then d̂ ← clip(d̂ + dt·Proj(−Γ Vᵀ(ν) e), 0, d̄) by (19), unless ``freeze``.
    """
    try:  # the loop's own estimate and reference: (3,) float arrays, unpacked at once (the hot path)
        x, y, psi = p.tolist()
        u, v, r = nu.tolist()
        xd, yd, psid = ref.p_d.tolist()
        xd1, yd1, psid1 = ref.p_d_dot.tolist()
        xd2, yd2, psid2 = ref.p_d_ddot.tolist()
        fast = type(x) is float and type(xd2) is float and math.isfinite(x + y + psi + u + v + r + xd + yd + psid
                                                                         + xd1 + yd1 + psid1 + xd2 + yd2 + psid2)
    except (AttributeError, TypeError, ValueError):
        fast = False
    if not fast:  # anything else is checked and converted, with the argument named in the error
        x, y, psi = _floats3(p, "p")
        u, v, r = _floats3(nu, "nu")
        xd, yd, psid = _floats3(ref.p_d, "p_d")
        xd1, yd1, psid1 = _floats3(ref.p_d_dot, "p_d_dot")
        xd2, yd2, psid2 = _floats3(ref.p_d_ddot, "p_d_ddot")
    if type(dt) is not float:
        dt = float(dt)
    if not (dt >= 0.0 and math.isfinite(dt)):
        raise InputError(f"dt: expected a finite time step >= 0 s, got {dt!r}")
    adapt = not freeze and dt > 0.0
    out = np.empty((4, 3))
    d_next = np.empty(10)  # always a fresh writable array: one compiled signature, whatever the call
    _law(x - xd, y - yd, psi, wrap_angle(psi - psid), u, v, r, xd1, yd1, psid1, xd2, yd2, psid2, dt, adapt,
         params._packed, state.d_hat, out, d_next)
    next_state = _trusted_state(_readonly(d_next)) if adapt else state
    rows = _readonly(out)  # τ_net, e_p, e_ν, e: one allocation, its rows the outputs
    return next_state, ControlOutput(rows[0], rows[1], rows[2], rows[3], next_state.d_hat, adapt)


class AdaptiveController:
    """The adaptive tracking controller (20), (19), carrying d̂ between calls.

    ``update`` advances the internal :class:`ControllerState`; ``state`` can be read (and assigned) at any time,
    so the same cycle can be re-run from a saved state with :func:`control_step`.
    """

    def __init__(self, body: RigidBody, K_p: Any, K: Any, Gamma: Any, d_bar: Any, d_hat0: Any) -> None:
        self.params = ControllerParams(body=body, K_p=K_p, K=K, Gamma=Gamma, d_bar=d_bar)
        self._state = initial_state(self.params, d_hat0)

    @property
    def state(self) -> ControllerState:
        return self._state

    @state.setter
    def state(self, value: ControllerState) -> None:
        if not isinstance(value, ControllerState):
            raise InputError(f"state: expected a ControllerState, got {type(value).__name__}")
        self._state = value

    @property
    def d_hat(self) -> np.ndarray:
        return self._state.d_hat

    def reset(self, d_hat0: Any) -> None:
        """Start again from d̂ = ``d_hat0``."""
        self._state = initial_state(self.params, d_hat0)

    def update(self, p: Any, nu: Any, ref: Any, dt: float, freeze: bool = False) -> ControlOutput:
        """One control cycle (see :func:`control_step`); keeps the updated d̂."""
        self._state, out = control_step(self.params, self._state, p, nu, ref, dt, freeze)
        return out
