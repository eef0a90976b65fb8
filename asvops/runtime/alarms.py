"""Tracking and thrust-limit alarms, as dynamic positioning has them: pure, inside the step, so a replay
reproduces them.

Each tick with a trusted estimate (no hold), :func:`check_alarms` compares the tracking error, the estimate
minus the reference (north/east distance in metres, wrapped heading error in radians), with the mission's
limits, from ``settle_s`` after the plan starts:

- a **warning** when the error rises above ``warn_m`` (``warn_rad``); it clears, with hysteresis, when the
  error falls below ``clear_fraction`` of the limit, so a noisy error near the limit is one warning, not many;
- an **abort** when the error stays above ``abort_m`` (``abort_rad``) for ``abort_after_s``: one bad estimate
  is not a lost vessel, a second of it is. After thrust was held (inputs not trusted, a stalled loop) the vessel
  has drifted with nothing pushing it, which is not a failure to track: the abort re-arms once the error is
  back within the abort limits, or ``rearm_s`` after thrust resumed, whichever comes first (the warnings and
  the geofence still apply meanwhile);
- a **thrust-limit warning** when the demand τ_net has not been met (the allocation's residual above the
  step's threshold) for longer than ``saturation_s``: the vessel is asked for more than its thrusters give.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SETTLE_S = 5.0  # after the plan starts: the estimate and the reference settle onto each other
ABORT_AFTER_S = 1.0
CLEAR_FRACTION = 0.8
REARM_S = 30.0  # after a hold: time to bring a drifted vessel back before a large error aborts again


@dataclass(frozen=True)
class AlarmLimits:
    """The mission's alarm limits (``[limits]``); ``math.inf`` switches one off."""

    warn_m: float = math.inf
    abort_m: float = math.inf
    warn_rad: float = math.inf
    abort_rad: float = math.inf
    saturation_s: float = math.inf
    settle_s: float = SETTLE_S
    abort_after_s: float = ABORT_AFTER_S
    clear_fraction: float = CLEAR_FRACTION
    rearm_s: float = REARM_S


@dataclass(frozen=True, slots=True)
class AlarmState:
    """Which warnings are on, since when the error has been above an abort limit, since when the demand has
    gone unmet."""

    position_warning: bool = False
    heading_warning: bool = False
    saturation_warning: bool = False
    over_abort_since: float | None = None
    unmet_since: float | None = None
    disarmed_since: float | None = None  # thrust resumed after a hold at this time; the abort not yet re-armed


def after_hold(state: AlarmState, t: float) -> AlarmState:
    """The alarms when thrust resumes at ``t`` after a hold (see the module notes)."""
    return AlarmState(state.position_warning, state.heading_warning, state.saturation_warning, None, None, t)


NO_ALARMS = AlarmState()


def _warning(on: bool, value: float, limit: float, clear: float) -> bool:
    return value > limit if not on else value >= limit * clear


def check_alarms(limits: AlarmLimits, state: AlarmState, t: float, tr: float, distance_m: float,
                 heading_rad: float, unmet: bool) -> tuple[AlarmState, list[tuple[str, str]], str | None]:
    """The alarms after tick ``t`` (``tr`` s into the plan) with tracking error ``distance_m`` and
    ``heading_rad`` (absolute) and ``unmet`` (the demand exceeded what the thrusters give).

    Returns (state, events as (level, text), the abort reason or None)."""
    events: list[tuple[str, str]] = []
    if tr < limits.settle_s:
        return state, events, None
    heading_deg = math.degrees(heading_rad)

    pos = _warning(state.position_warning, distance_m, limits.warn_m, limits.clear_fraction)
    if pos != state.position_warning:
        events.append(("warning", f"tracking error {distance_m:.2f} m, above the warning limit {limits.warn_m:g} m")
                      if pos else ("info", f"tracking error back to {distance_m:.2f} m (warning limit "
                                           f"{limits.warn_m:g} m)"))
    hdg = _warning(state.heading_warning, heading_rad, limits.warn_rad, limits.clear_fraction)
    if hdg != state.heading_warning:
        warn_deg = math.degrees(limits.warn_rad)
        events.append(("warning", f"heading error {heading_deg:.1f}°, above the warning limit {warn_deg:g}°")
                      if hdg else ("info", f"heading error back to {heading_deg:.1f}° (warning limit {warn_deg:g}°)"))

    abort = None
    over = distance_m > limits.abort_m or heading_rad > limits.abort_rad
    disarmed = state.disarmed_since
    if disarmed is not None and (not over or t - disarmed >= limits.rearm_s):
        disarmed = None
    since = (state.over_abort_since if state.over_abort_since is not None else t) if over and disarmed is None \
        else None
    if since is not None and t - since >= limits.abort_after_s:
        if distance_m > limits.abort_m:
            abort = (f"tracking error {distance_m:.1f} m above the abort limit {limits.abort_m:g} m for "
                     f"{t - since:.1f} s")
        else:
            abort = (f"heading error {heading_deg:.1f}° above the abort limit {math.degrees(limits.abort_rad):g}° "
                     f"for {t - since:.1f} s")

    unmet_since = (state.unmet_since if state.unmet_since is not None else t) if unmet else None
    sat = unmet_since is not None and (state.saturation_warning or t - unmet_since > limits.saturation_s)
    if sat != state.saturation_warning:
        events.append(("warning", f"thrust limit: the demand has exceeded what the thrusters can give for "
                                  f"{t - unmet_since:.1f} s (limit {limits.saturation_s:g} s)")
                      if sat else ("info", "thrust limit: the demand is met again"))
    if (pos, hdg, sat, since, unmet_since, disarmed) == (state.position_warning, state.heading_warning,
                                                         state.saturation_warning, state.over_abort_since,
                                                         state.unmet_since, state.disarmed_since):
        return state, events, abort  # most ticks: nothing changed, nothing to make
    return AlarmState(pos, hdg, sat, since, unmet_since, disarmed), events, abort
