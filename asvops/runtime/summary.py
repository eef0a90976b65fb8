"""One summary of tracking errors, for ``run mission``, ``sim`` and ``replay log`` alike.

The errors are rows e_k = (north m, east m, heading rad) of "pose minus reference", one per tick at
``rate_hz``: the estimate minus the reference for the loop and a replay (what the loop can know), the truth
minus the reference for ``sim``. The heading error is wrapped to (−π, π].

- max: max_k |e_k| per axis; RMS: sqrt(mean_k e_k²) per axis;
- final: |mean of e_k over the last :data:`FINAL_WINDOW_S` seconds| per axis (at least one tick), so that one
  noisy fix does not decide it; ``within_tolerance`` compares its horizontal norm with the mission's
  tolerance in metres and its heading with the tolerance in degrees.

Headings are reported in degrees (for people), positions in metres. Non-finite rows (a recording with nulls)
propagate as NaN, as numpy does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from asvops.core.model import wrap_angle

__all__ = ["FINAL_WINDOW_S", "TrackingErrors", "final_ticks", "tracking_errors"]

FINAL_WINDOW_S = 5.0
AXES = ("north", "east", "heading")
_SCALE = (1.0, 1.0, 180.0 / math.pi)


def final_ticks(rate_hz: float) -> int:
    """How many ticks the final error averages: FINAL_WINDOW_S at ``rate_hz`` (at least one)."""
    return max(1, int(round(FINAL_WINDOW_S * rate_hz))) if rate_hz > 0 and math.isfinite(rate_hz) else 1


@dataclass(frozen=True)
class TrackingErrors:
    """Max, RMS and final |error| per axis ({north, east, heading}: m, m, degrees); ``final_mean`` is the
    signed final mean (m, m, rad)."""

    max_abs_error: dict
    rms_error: dict
    final_abs_error: dict
    final_mean: tuple[float, float, float]

    def within(self, tolerance_m: float, tolerance_deg: float) -> bool:
        n, e, _ = self.final_mean
        return bool(math.hypot(n, e) <= tolerance_m and self.final_abs_error["heading"] <= tolerance_deg)

    def as_dict(self) -> dict:
        return {"max_abs_error": self.max_abs_error, "rms_error": self.rms_error,
                "final_abs_error": self.final_abs_error}


def tracking_errors(errors, rate_hz: float) -> TrackingErrors | None:
    """The summary of ``errors`` (shape (n, 3): north m, east m, heading rad) at ``rate_hz``; None when n = 0."""
    e = np.array(errors, dtype=np.float64).reshape(-1, 3)
    if len(e) == 0:
        return None
    e[:, 2] = [wrap_angle(x) if math.isfinite(x) else x for x in e[:, 2].tolist()]
    last = e[-final_ticks(rate_hz):].mean(axis=0)
    return TrackingErrors(
        max_abs_error={a: float(np.max(np.abs(e[:, i]))) * _SCALE[i] for i, a in enumerate(AXES)},
        rms_error={a: float(np.sqrt(np.mean(e[:, i] ** 2))) * _SCALE[i] for i, a in enumerate(AXES)},
        final_abs_error={a: float(abs(last[i])) * _SCALE[i] for i, a in enumerate(AXES)},
        final_mean=(float(last[0]), float(last[1]), float(last[2])))
