"""Where the loop's ticks go: :class:`PhaseAligner`. The clocks themselves are :mod:`asvops.clock` (the wall,
optionally K× faster) and :mod:`asvops.runtime.lockstep` (a mock vessel's virtual time)."""

from __future__ import annotations

import math


class PhaseAligner:
    """Where to put the loop's ticks so that a GPS fix waits as little as possible before it is used.

    The ticks stay on a fixed-period deadline schedule t_k = A + k·T; only the anchor A moves, and only when the
    fixes' arrival phase calls for it. With the last ``window`` arrival times a_i, their phases
    φ_i = (a_i − A) mod T have a circular mean c and deviations d_i = wrap(φ_i − c) ∈ [−T/2, T/2). The latest
    arrival phase is c + max d_i, and the tick belongs ``margin`` after it: p* = c + max d_i + margin. The tick
    (phase 0) is accepted anywhere in [p*, p* + margin/2]; outside, :meth:`shift` returns δ = wrap(p*), the move
    of A that puts it at p*. Fixes whose phases do not cluster (a GPS rate that does not divide the loop rate,
    spread > T/4) leave the schedule alone.

    One arrival alone later than all the others by more than ``margin`` is left out of max d_i and of the
    spread: a hiccup (a busy machine, a slow read) misses its own tick but does not hold the ticks late for the
    whole window. A second arrival as late (the receiver's phase really moved) moves the ticks with them.

    A fix that arrives within :attr:`early` = 3·margin before a tick starts that tick at once (the loop's
    ``_wait_for_tick``). The punctual fixes sit margin to 2.5·margin before the tick (a late arrival followed,
    up to margin, and the accepted band), so half a margin is left for their jitter: with the edges equal, a
    schedule at the band's end made every fix jittering past it wait out most of the margin again.
    """

    def __init__(self, period: float, margin: float, window: int = 8, min_fixes: int = 3) -> None:
        if not (period > 0 and margin >= 0 and margin < period / 4):
            raise ValueError(f"period {period!r}, margin {margin!r}: expected period > 0 and 0 ≤ margin < period/4")
        self.period = float(period)
        self.margin = float(margin)
        self.early = 3.0 * self.margin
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
        d = sorted((p - c + T / 2) % T - T / 2 for p in phi)
        # a lone late arrival (see the class docstring); of two, either may be the late one
        if len(d) > 2 and d[-1] - d[-2] > self.margin:
            d.pop()
        if d[-1] - d[0] > T / 4:
            return None
        delta = (c + d[-1] + self.margin + T / 2) % T - T / 2
        eps = 1e-9 * T  # rounding: a schedule just moved must count as in place
        if -self.margin / 2 - eps <= delta <= eps:
            return None
        return delta
