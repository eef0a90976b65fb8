"""The loop's clock: monotonic seconds, optionally scaled K× faster (a mock vessel run with ``--speed K``).

Every timestamp of a run (arrivals, ticks, deadlines, the recording's log times) is on this one clock, so a
scaled run is the same run, only sooner.
"""

from __future__ import annotations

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

    def wall(self, seconds: float) -> float:
        """How long ``seconds`` of clock time last in wall time."""
        return seconds / self.scale

    def wait_until(self, t: float, stop: threading.Event) -> bool:
        """Sleep until clock time ``t`` or until ``stop`` is set (True when stopped)."""
        left = self.wall(t - self.now())
        if left <= 0:
            return stop.is_set()
        return stop.wait(left)
