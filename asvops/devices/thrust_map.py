"""Newtons ↔ motor command for one unidirectional thruster, from a monotone thrust-vs-duty curve.

A :class:`ThrustMap` is built from a table ``duty`` (fraction of full power, 0..1, strictly increasing, from 0 to
1) and ``thrust_n`` (the steady thrust measured at that duty, non-decreasing, from 0). A flat run at the start of
the table is the motor's own deadband (no thrust until the duty passes some value); ``deadband_n`` is a command
deadband on top of that: requested thrusts below it give a zero command, so the motor is not chattered at
thrusts it cannot make reliably.

Forward map (newtons → command): the smallest duty whose thrust reaches the request (the generalised inverse of
the curve, so flat runs are skipped), clamped to [0, 1]; negative, NaN and −∞ requests give 0, requests above
the curve's maximum (and +∞) give full power. Then duty → AX3500 counts (0..127) or hub per-mille (0..1000),
rounded to nearest. Inverse map (command → newtons): the curve itself, linear between table points.

Everything here is pure and vectorised: scalars in give Python scalars out, arrays in give arrays out.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from asvops.errors import InputError, ShapeError

#: Full scale of an AX3500 ``!Ann`` command: 0x7F = 100 %.
AX3500_FULL_SCALE = 127
#: Full scale of a hub ``$PASVT`` command: per-mille.
PERMILLE_FULL_SCALE = 1000


def _table(value: object, name: str) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.ndim != 1 or arr.shape[0] < 2:
        raise ShapeError(f"{name}: expected shape (n,) with n >= 2, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: contains NaN or infinity: {arr.tolist()}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ThrustMap:
    """The thrust curve of one thruster (see the module docstring).

    ``duty``: strictly increasing, ``duty[0] == 0``, ``duty[-1] == 1``. ``thrust_n``: same length,
    non-decreasing, ``thrust_n[0] == 0``, ``thrust_n[-1] > 0`` (newtons). ``deadband_n``: in
    ``[0, thrust_n[-1])``.
    """

    duty: np.ndarray
    thrust_n: np.ndarray
    deadband_n: float = 0.0

    def __post_init__(self) -> None:
        duty = _table(self.duty, "duty")
        thrust = _table(self.thrust_n, "thrust_n")
        if thrust.shape != duty.shape:
            raise ShapeError(f"thrust_n: expected shape {duty.shape} (the shape of duty), got {thrust.shape}")
        steps = np.diff(duty)
        if np.any(steps <= 0):
            i = int(np.flatnonzero(steps <= 0)[0])
            raise InputError(f"duty: expected strictly increasing values, got {duty[i]!r} then {duty[i + 1]!r} "
                             f"at index {i + 1}")
        if duty[0] != 0.0 or duty[-1] != 1.0:
            raise InputError(f"duty: expected the table to run from 0 to 1, got {duty[0]!r} .. {duty[-1]!r}")
        rises = np.diff(thrust)
        if np.any(rises < 0):
            i = int(np.flatnonzero(rises < 0)[0])
            raise InputError(f"thrust_n: expected non-decreasing values (a monotone curve), got {thrust[i]!r} "
                             f"then {thrust[i + 1]!r} at index {i + 1}")
        if thrust[0] != 0.0:
            raise InputError(f"thrust_n: expected 0 N at duty 0, got {thrust[0]!r}")
        if thrust[-1] <= 0.0:
            raise InputError(f"thrust_n: expected a positive thrust at full duty, got {thrust[-1]!r}")
        deadband = float(self.deadband_n)
        if not (0.0 <= deadband < thrust[-1]):
            raise InputError(f"deadband_n: expected a value in [0, {thrust[-1]!r}) N, got {self.deadband_n!r}")
        object.__setattr__(self, "duty", duty)
        object.__setattr__(self, "thrust_n", thrust)
        object.__setattr__(self, "deadband_n", deadband)
        # the tables as Python floats, for the scalar path the motor drivers take for every thruster every cycle
        object.__setattr__(self, "_duty", tuple(duty.tolist()))
        object.__setattr__(self, "_thrust", tuple(thrust.tolist()))

    @classmethod
    def linear(cls, tau_max_n: float, *, min_duty: float = 0.0, deadband_n: float = 0.0) -> ThrustMap:
        """The default curve: thrust proportional to duty above ``min_duty`` (the motor's deadband), reaching
        ``tau_max_n`` at full power."""
        if not (np.isfinite(tau_max_n) and tau_max_n > 0):
            raise InputError(f"tau_max_n: expected a positive finite thrust in N, got {tau_max_n!r}")
        if not (0.0 <= min_duty < 1.0):
            raise InputError(f"min_duty: expected a duty in [0, 1), got {min_duty!r}")
        if min_duty == 0.0:
            return cls(np.array([0.0, 1.0]), np.array([0.0, float(tau_max_n)]), deadband_n)
        return cls(np.array([0.0, min_duty, 1.0]), np.array([0.0, 0.0, float(tau_max_n)]), deadband_n)

    @property
    def tau_max_n(self) -> float:
        """The thrust at full power."""
        return float(self.thrust_n[-1])

    # newtons → command -------------------------------------------------------------------------------------

    def duty_for(self, thrust_n: object) -> float | np.ndarray:
        """Duty in [0, 1] for a requested thrust (clamped; below the deadband, negative or NaN → 0)."""
        if isinstance(thrust_n, (float, int)) and not isinstance(thrust_n, bool):
            return self._scalar_duty(float(thrust_n))
        t = np.asarray(thrust_n, dtype=np.float64)
        safe = np.where(np.isnan(t) | (t < self.deadband_n) | (t <= 0.0), 0.0, np.minimum(t, self.tau_max_n))
        # the smallest duty d with curve(d) >= t: first table index with thrust >= t, then interpolate back
        i = np.clip(np.searchsorted(self.thrust_n, safe, side="left"), 1, len(self.thrust_n) - 1)
        t0, t1 = self.thrust_n[i - 1], self.thrust_n[i]
        d0, d1 = self.duty[i - 1], self.duty[i]
        span = np.where(t1 > t0, t1 - t0, 1.0)
        frac = np.clip(np.where(t1 > t0, (safe - t0) / span, 1.0), 0.0, 1.0)
        # clipped to the segment so that rounding can never make the map non-monotone across table points
        d = np.clip(d0 + (d1 - d0) * frac, d0, d1)
        d = np.where(safe <= 0.0, 0.0, d)
        return float(d) if d.ndim == 0 else d

    def _scalar_duty(self, t: float) -> float:
        """:meth:`duty_for` of one Python float, step for step as the array path computes it (so the two give
        the same bits), without numpy's per-call overhead, which is most of a motor command's cost."""
        thrust, duty = self._thrust, self._duty
        safe = 0.0 if (t != t or t < self.deadband_n or t <= 0.0) else min(t, thrust[-1])
        if safe <= 0.0:
            return 0.0
        i = min(max(bisect_left(thrust, safe), 1), len(thrust) - 1)
        t0, t1, d0, d1 = thrust[i - 1], thrust[i], duty[i - 1], duty[i]
        frac = min(max((safe - t0) / (t1 - t0), 0.0), 1.0) if t1 > t0 else 1.0
        return min(max(d0 + (d1 - d0) * frac, d0), d1)

    def counts_for(self, thrust_n: object) -> int | np.ndarray:
        """AX3500 command value 0..127 (the ``nn`` of ``!Ann``) for a requested thrust."""
        return _quantise(self.duty_for(thrust_n), AX3500_FULL_SCALE)

    def permille_for(self, thrust_n: object) -> int | np.ndarray:
        """Hub command 0..1000 (per-mille of full power) for a requested thrust."""
        return _quantise(self.duty_for(thrust_n), PERMILLE_FULL_SCALE)

    # command → newtons -------------------------------------------------------------------------------------

    def thrust_for(self, duty: object) -> float | np.ndarray:
        """Thrust in N at a duty (clamped to [0, 1]; NaN → 0)."""
        d = np.asarray(duty, dtype=np.float64)
        d = np.where(np.isnan(d), 0.0, np.clip(d, 0.0, 1.0))
        t = np.interp(d, self.duty, self.thrust_n)
        return float(t) if np.ndim(t) == 0 else t

    def thrust_for_counts(self, counts: object) -> float | np.ndarray:
        """Thrust in N at an AX3500 command value (0..127, clamped)."""
        return self.thrust_for(np.asarray(counts, dtype=np.float64) / AX3500_FULL_SCALE)

    def thrust_for_permille(self, permille: object) -> float | np.ndarray:
        """Thrust in N at a hub per-mille command (0..1000, clamped)."""
        return self.thrust_for(np.asarray(permille, dtype=np.float64) / PERMILLE_FULL_SCALE)


def _quantise(duty: float | np.ndarray, full_scale: int) -> int | np.ndarray:
    if isinstance(duty, float):  # duty_for's scalar path: a finite duty in [0, 1]
        return min(max(math.floor(duty * full_scale + 0.5), 0), full_scale)
    q = np.floor(np.asarray(duty, dtype=np.float64) * full_scale + 0.5).astype(np.int64)
    q = np.clip(q, 0, full_scale)
    return int(q) if q.ndim == 0 else q


def _per_thruster(maps: Sequence[ThrustMap], thrust_n: object) -> np.ndarray:
    t = np.asarray(thrust_n, dtype=np.float64)
    if t.shape != (len(maps),):
        raise ShapeError(f"thrust_n: expected shape ({len(maps)},) (one per thruster map), got {t.shape}")
    return t


def counts_for(maps: Sequence[ThrustMap], thrust_n: object) -> np.ndarray:
    """AX3500 command values (int array) for one thrust per thruster."""
    t = _per_thruster(maps, thrust_n)
    return np.array([m.counts_for(x) for m, x in zip(maps, t)], dtype=np.int64)


def permille_for(maps: Sequence[ThrustMap], thrust_n: object) -> np.ndarray:
    """Hub per-mille commands (int array) for one thrust per thruster."""
    t = _per_thruster(maps, thrust_n)
    return np.array([m.permille_for(x) for m, x in zip(maps, t)], dtype=np.int64)
