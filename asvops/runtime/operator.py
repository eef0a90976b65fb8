"""The operator's side of joystick mode: keys → a demanded net force, station keeping, stop.

Commercial DP and ArduPilot's boats both have it: the operator drives the vessel through the same thrust
allocation as the autopilot, so no key can ask for more than the thrusters give or fire an opposing pair. The
demand is in the body frame (surge forward, sway to starboard, yaw clockwise: the paper's τ_net), changed in
steps of a tenth of τ̄_net (26) and clamped per axis to the largest pure force or moment the thrusters can give.

:class:`Operator` is shared by the thread that reads the keys (:meth:`press`) and the loop (:meth:`poll`, once a
tick); it never blocks either for longer than a dictionary update.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

MANUAL, HOLD, STOP = "manual", "hold", "stop"

KEYS = {  # key → (axis, sign): 0 surge, 1 sway, 2 yaw
    "w": (0, +1), "s": (0, -1), "d": (1, +1), "a": (1, -1), "e": (2, +1), "q": (2, -1),
}
HELP = "w/s surge, a/d sway, q/e yaw, space zero, h hold here, x stop"


@dataclass(frozen=True)
class OperatorCommand:
    """What the loop does this tick: ``mode`` manual (``demand`` is τ_net), hold (station keeping, asked for the
    ``hold_count``-th time: a new count means hold *here*, now) or stop."""

    mode: str
    demand: tuple[float, float, float]
    hold_count: int


class Operator:
    """The joystick's state. ``step`` is the change per key press (N, and N·m for yaw); ``limits`` (3, 2): per
    axis the largest (negative, positive) pure force the thrusters can give, which the demand never exceeds."""

    def __init__(self, step: float, limits: np.ndarray) -> None:
        self.step = float(step)
        self.limits = np.asarray(limits, dtype=np.float64).reshape(3, 2)
        self._lock = threading.Lock()
        self._demand = [0.0, 0.0, 0.0]
        self._mode = MANUAL
        self._holds = 0
        self.last_key = ""

    def press(self, key: str) -> None:
        """One key (case-insensitive); unknown keys are ignored."""
        k = key.lower()
        with self._lock:
            self.last_key = key
            if self._mode == STOP:
                return
            if k in KEYS:
                axis, sign = KEYS[k]
                low, high = self.limits[axis]
                # a press leaves station keeping for manual, from a zero demand (no jump to an old one)
                if self._mode == HOLD:
                    self._mode, self._demand = MANUAL, [0.0, 0.0, 0.0]
                value = self._demand[axis] + sign * self.step
                self._demand[axis] = float(min(max(value, -low), high))
            elif k == " ":
                self._mode, self._demand = MANUAL, [0.0, 0.0, 0.0]
            elif k == "h":
                self._mode, self._demand = HOLD, [0.0, 0.0, 0.0]
                self._holds += 1
            elif k in ("x", "\x03"):  # x, or Ctrl-C arriving as a key in raw mode
                self._mode, self._demand = STOP, [0.0, 0.0, 0.0]

    def stop(self) -> None:
        self.press("x")

    def poll(self) -> OperatorCommand:
        with self._lock:
            return OperatorCommand(self._mode, (self._demand[0], self._demand[1], self._demand[2]), self._holds)
