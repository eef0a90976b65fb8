"""The loop's clock: monotonic seconds, optionally scaled K× faster (a mock vessel run with ``--speed K``).

Every timestamp of a run (arrivals, ticks, deadlines, the recording's log times) is on this one clock, so a
scaled run is the same run, only sooner.
"""

from __future__ import annotations

import math
import threading
import time


class LoopClock:
    """``now()`` = K × (monotonic seconds since construction); ``wait_until(t, event)`` sleeps on it."""

    def __init__(self, scale: float = 1.0, *, monotonic=time.monotonic) -> None:
        if not scale > 0:
            raise ValueError(f"scale: expected > 0, got {scale}")
        self.scale = float(scale)
        self._mono = monotonic
        self._t0 = monotonic()

    def now(self) -> float:
        return (self._mono() - self._t0) * self.scale

    def to_monotonic(self, t: float) -> float:
        """The monotonic-clock seconds (time.monotonic) at clock time ``t``."""
        return self._t0 + t / self.scale

    def wall(self, seconds: float) -> float:
        """How long ``seconds`` of clock time last in wall time."""
        return seconds / self.scale

    def wait_until(self, t: float, stop: threading.Event) -> bool:
        """Sleep until clock time ``t`` or until ``stop`` is set (True when stopped)."""
        left = self.wall(t - self.now())
        if left <= 0:
            return stop.is_set()
        return stop.wait(left)


class PhaseAligner:
    """Where to put the loop's ticks so that a GPS fix waits as little as possible before it is used.

    The ticks stay on a fixed-period deadline schedule t_k = A + k·T; only the anchor A moves, and only when the
    fixes' arrival phase calls for it. With the last ``window`` arrival times a_i, their phases
    φ_i = (a_i − A) mod T have a circular mean c and deviations d_i = wrap(φ_i − c) ∈ [−T/2, T/2). The latest
    arrival phase is c + max d_i, and the tick belongs ``margin`` after it: p* = c + max d_i + margin. The tick
    (phase 0) is accepted anywhere in [p*, p* + margin]; outside, :meth:`shift` returns δ = wrap(p*), the move of
    A that puts it at p*. Fixes whose phases do not cluster (a GPS rate that does not divide the loop rate,
    spread > T/4) leave the schedule alone.
    """

    def __init__(self, period: float, margin: float, window: int = 8, min_fixes: int = 3) -> None:
        if not (period > 0 and margin >= 0 and margin < period / 4):
            raise ValueError(f"period {period!r}, margin {margin!r}: expected period > 0 and 0 ≤ margin < period/4")
        self.period = float(period)
        self.margin = float(margin)
        self.min_fixes = int(min_fixes)
        self._arrivals: list[float] = []
        self._window = int(window)

    def observe(self, arrival: float) -> None:
        self._arrivals.append(float(arrival))
        del self._arrivals[:-self._window]

    def shift(self, anchor: float) -> float | None:
        """The anchor move δ (clock s) that puts the ticks ``margin`` after the latest fix phase, or None."""
        if len(self._arrivals) < self.min_fixes:
            return None
        T = self.period
        phi = [(a - anchor) % T for a in self._arrivals]
        w = 2.0 * math.pi / T
        c = math.atan2(sum(math.sin(w * p) for p in phi), sum(math.cos(w * p) for p in phi)) / w
        d = [(p - c + T / 2) % T - T / 2 for p in phi]
        if max(d) - min(d) > T / 4:
            return None
        delta = (c + max(d) + self.margin + T / 2) % T - T / 2
        eps = 1e-9 * T  # rounding: a schedule just moved must count as in place
        if -self.margin - eps <= delta <= eps:
            return None
        return delta
