"""Tracking and thrust-limit alarms: settling, hysteresis, the abort delay, and the step and sim using them."""

import math

import numpy as np
import pytest

from asvops.profiles import load_mission
from asvops.runtime.alarms import NO_ALARMS, AlarmLimits, check_alarms
from asvops.sim import SimOptions, simulate

LIMITS = AlarmLimits(warn_m=2.0, abort_m=5.0, warn_rad=math.radians(10), abort_rad=math.radians(40),
                     saturation_s=3.0, settle_s=5.0, abort_after_s=1.0, clear_fraction=0.8)


def run(distances, headings_deg=None, unmet=None, dt=0.1, limits=LIMITS):
    """Feed a series of errors through the alarms from t = 0 (plan start): (events with t, abort t and text)."""
    state, events = NO_ALARMS, []
    n = len(distances)
    headings_deg = headings_deg if headings_deg is not None else [0.0] * n
    unmet = unmet if unmet is not None else [False] * n
    for k in range(n):
        t = k * dt
        state, ev, abort = check_alarms(limits, state, t, t, distances[k], math.radians(headings_deg[k]), unmet[k])
        events += [(round(t, 3), level, text) for level, text in ev]
        if abort is not None:
            return events, (round(t, 3), abort)
    return events, None


def test_nothing_before_the_settling_time_even_far_off():
    events, abort = run([50.0] * 49)  # 4.9 s: still settling
    assert events == [] and abort is None


def test_a_warning_once_with_hysteresis_then_cleared():
    # settle, then the error hovers around the warning limit: 2.1, 1.9, 2.1, 1.9 … one warning, not many
    d = [0.0] * 60 + [2.1, 1.9] * 20 + [1.5] * 5
    events, abort = run(d)
    assert abort is None
    assert [(lvl, txt.split(",")[0]) for _, lvl, txt in events] == [("warning", "tracking error 2.10 m"),
                                                                  ("info", "tracking error back to 1.50 m (warning limit 2 m)")]
    assert events[0][0] == 6.0 and events[1][0] == 10.0


def test_heading_warning_is_separate_from_position():
    events, _ = run([0.0] * 80, headings_deg=[0.0] * 60 + [12.0] * 20)
    assert [(lvl, txt.split(",")[0]) for _, lvl, txt in events] == [("warning", "heading error 12.0°")]


def test_abort_only_after_the_error_stays_beyond_the_limit_for_the_delay():
    # one second-long spike of 0.9 s above the abort limit is not an abort; a sustained one is, after 1 s
    spike = [0.0] * 60 + [6.0] * 9 + [1.0] * 10
    events, abort = run(spike)
    assert abort is None
    sustained = [0.0] * 60 + [6.0] * 20
    events, abort = run(sustained)
    assert abort is not None and abort[0] == 7.0
    assert "tracking error 6.0 m above the abort limit 5 m for 1.0 s" in abort[1]
    _, abort = run([0.0] * 60 + [0.0] * 20, headings_deg=[0.0] * 60 + [45.0] * 20)
    assert abort is not None and "heading error 45.0° above the abort limit 40°" in abort[1]


def test_thrust_limit_warning_after_a_sustained_unmet_demand():
    # 2.5 s unmet, then met: no warning; then 4 s unmet: a warning once it has lasted more than 3 s; then met
    unmet = [False] * 50 + [True] * 20 + [False] * 20 + [True] * 32 + [False] * 4
    events, _ = run([0.0] * len(unmet), unmet=unmet, dt=0.125)
    assert [(t, lvl) for t, lvl, _ in events] == [(11.25 + 3.125, "warning"), (15.25, "info")]
    assert events[0][2].startswith("thrust limit: the demand has exceeded what the thrusters can give for 3.1 s")
    assert events[1][2] == "thrust limit: the demand is met again"


def test_mission_defaults_are_derived_from_the_tolerance():
    m = load_mission("mill-creek")  # tolerance 3 m, 10°
    assert (m.warn_error_m, m.abort_error_m, m.warn_error_deg, m.abort_error_deg) == (9.0, 30.0, 30.0, 100.0)
    assert m.saturation_warn_s == 10.0


def test_a_current_beyond_the_vessel_aborts_a_sim_on_the_tracking_limit():
    mission = load_mission("mill-creek")
    profile = mission.profile()
    result = simulate(profile, mission, SimOptions(current_ned=(3.0, 0.0)))
    assert result.abort is not None and result.abort.startswith("tracking error")
    assert np.all(result.tau[-1] == 0.0)  # the aborting tick commands zero
    assert any("thrust limit" in text for _, _, text in result.events)
    calm = simulate(profile, mission)
    assert calm.abort is None and calm.within_tolerance and not [e for e in calm.events if e[1] != "info"]


def test_alarm_limits_in_the_mission_are_validated(tmp_path):
    from asvops.errors import ConfigError
    from asvops.profiles import parse_mission
    import tomllib
    from pathlib import Path
    src = Path(load_mission("tank-setpoint").source)
    doc = tomllib.loads(src.read_text())
    doc["limits"] = dict(doc["limits"], warn_error_m=1.0, abort_error_m=0.5)
    with pytest.raises(ConfigError, match=r"abort_error_m: got 0\.5; expected metres, >= warn_error_m \(1\)"):
        parse_mission(doc, str(src))
    doc["limits"] = dict(doc["limits"], warn_error_m=0.2, abort_error_m=0.5)
    m = parse_mission(doc, str(src))
    assert (m.warn_error_m, m.abort_error_m, m.warn_error_deg) == (0.2, 0.5, 15.0)


def test_after_a_hold_the_abort_waits_until_the_vessel_is_back_or_the_rearm_time():
    import dataclasses

    from asvops.runtime.alarms import after_hold

    limits = dataclasses.replace(LIMITS, rearm_s=20.0)
    state = after_hold(NO_ALARMS, 10.0)  # thrust resumed at 10 s, the vessel 6 m off (abort limit 5 m)
    for k in range(200):  # 20 s at 6 m: disarmed, no abort; the warning still comes
        t = 10.0 + 0.1 * k
        state, events, abort = check_alarms(limits, state, t, t, 6.0, 0.0, False)
        assert abort is None
    assert state.position_warning
    state, _, abort = check_alarms(limits, state, 30.0, 30.0, 6.0, 0.0, False)
    assert abort is None and state.disarmed_since is None  # re-armed after rearm_s…
    state, _, abort = check_alarms(limits, state, 31.0, 31.0, 6.0, 0.0, False)
    assert abort is not None  # …and a second later the error is still beyond the limit
    # back within the limit before the re-arm time: armed again at once
    state = after_hold(NO_ALARMS, 10.0)
    state, _, _ = check_alarms(LIMITS, state, 12.0, 12.0, 4.0, 0.0, False)
    assert state.disarmed_since is None
    for t in (13.0, 14.1):
        state, _, abort = check_alarms(LIMITS, state, t, t, 6.0, 0.0, False)
    assert abort is not None
