"""The one clock that everything in the loop reads, as an interface the drivers take by injection.

Everything that waits or reads the time in the loop's threads (a reader waiting for bytes, a motor driver
waiting for an echo or its keep-alive, the loop waiting for its tick, pre-flight timeouts, reconnect
back-off) does it through a :class:`Clock`:

- ``now()``: seconds on this clock;
- ``condition()`` / ``event()``: a ``threading.Condition`` / ``threading.Event`` whose ``wait(timeout)``
  counts ``timeout`` in seconds of this clock;
- ``sleep(s)``, ``start_thread(target, name)``, ``join(thread, timeout)``;
- ``settle()``: return once every other thread of the run is idle at the current time (a no-op on the wall).

Two kinds exist. :class:`WallClock` is the monotonic clock, optionally scaled K× (``--clock wall`` with a
mock vessel sped up K×): real threads and real deadlines, as on the water. The lockstep clock
(:mod:`asvops.runtime.lockstep`) is a mock vessel's virtual time: it moves only when every thread of the run
is waiting on it, which is what makes a mock run deterministic at any pace and on any load.

This module is a leaf, like :mod:`asvops.errors`: devices and the runtime both import it.
"""

from __future__ import annotations

import threading
import time
from typing import Callable, Protocol

__all__ = ["Clock", "MONOTONIC", "WallClock"]


class Clock(Protocol):
    def now(self) -> float: ...

    def condition(self) -> threading.Condition: ...

    def event(self) -> threading.Event: ...

    def sleep(self, seconds: float) -> None: ...

    def start_thread(self, target: Callable[[], object], name: str) -> threading.Thread: ...

    def join(self, thread: threading.Thread | None, timeout: float) -> None: ...

    def settle(self) -> None: ...


class _ScaledCondition(threading.Condition):
    def __init__(self, scale: float) -> None:
        super().__init__()
        self._scale = scale

    def wait(self, timeout: float | None = None) -> bool:
        return super().wait(None if timeout is None else max(0.0, timeout) / self._scale)

    def wait_for(self, predicate, timeout: float | None = None):
        return super().wait_for(predicate, None if timeout is None else max(0.0, timeout) / self._scale)


class _ScaledEvent(threading.Event):
    def __init__(self, scale: float) -> None:
        super().__init__()
        self._scale = scale

    def wait(self, timeout: float | None = None) -> bool:
        return super().wait(None if timeout is None else max(0.0, timeout) / self._scale)


class WallClock:
    """``now()`` = K × (monotonic seconds since construction), or the monotonic clock itself (``origin=False``,
    what the drivers use on the water). Waits last ``timeout / K`` wall seconds."""

    def __init__(self, scale: float = 1.0, *, origin: bool = True, monotonic: Callable[[], float] = time.monotonic
                 ) -> None:
        if not scale > 0:
            raise ValueError(f"scale: expected > 0, got {scale}")
        self.scale = float(scale)
        self._mono = monotonic
        self._t0 = monotonic() if origin else 0.0

    def now(self) -> float:
        return (self._mono() - self._t0) * self.scale

    def from_monotonic(self, t: float) -> float:
        """A time of the monotonic clock (what the drivers stamp with on the wall) on this clock."""
        return (t - self._t0) * self.scale

    def to_monotonic(self, t: float) -> float:
        """The monotonic-clock seconds (time.monotonic) at clock time ``t``."""
        return self._t0 + t / self.scale

    def wall(self, seconds: float) -> float:
        """How long ``seconds`` of clock time last in wall time."""
        return seconds / self.scale

    def condition(self) -> threading.Condition:
        return threading.Condition() if self.scale == 1.0 else _ScaledCondition(self.scale)

    def event(self) -> threading.Event:
        return threading.Event() if self.scale == 1.0 else _ScaledEvent(self.scale)

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds / self.scale)

    def start_thread(self, target: Callable[[], object], name: str) -> threading.Thread:
        thread = threading.Thread(target=target, name=name, daemon=True)
        thread.start()
        return thread

    def join(self, thread: threading.Thread | None, timeout: float) -> None:
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout / self.scale)

    def settle(self) -> None:
        """Nothing to wait for: on the wall clock the other threads run when they run."""


#: The drivers' clock on the water: ``time.monotonic`` itself.
MONOTONIC = WallClock(origin=False)
