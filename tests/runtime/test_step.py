"""The pure step: safety decisions, determinism, and the adaptation guard."""

import dataclasses
import math

import numpy as np
import pytest

from asvops.profiles import load_mission
from asvops.runtime.config import plan_mission, step_params
from asvops.runtime.step import Fix, HeadingFix, Inputs, initial_step_state, step


@pytest.fixture(scope="module")
def setup():
    mission = load_mission("paper-sim-move")
    profile = mission.profile()
    start = np.zeros(3)
    ref = plan_mission(profile, mission.waypoints_ned(), [w.hold_s for w in mission.waypoints], start)
    params = step_params(profile, mission, ref, t_start=100.0)
    # these tests feed one heading value over and over, which a real compass never does: no frozen check here
    params = dataclasses.replace(params, max_frozen_heading_s=math.inf)
    return profile, mission, params


def run_ticks(params, profile, inputs_at, ticks):
    state = initial_step_state(params, profile.drag)
    outs = []
    for t in ticks:
        state, out = step(params, state, inputs_at(t), t)
        outs.append(out)
    return state, outs


def still(t):
    return Inputs((Fix(t, 0.0, 0.0, 1, 10, 1.0),), (HeadingFix(t, 0.0),))


def test_waits_for_inputs_with_zero_thrust(setup):
    profile, _, params = setup
    state = initial_step_state(params, profile.drag)
    state, out = step(params, state, Inputs(), 100.0)
    assert out.hold and np.all(out.tau == 0) and out.control is None
    state, out = step(params, state, still(100.1), 100.1)
    assert out.hold is None and out.control is not None
    assert any("resumed" in text for _, text in out.events)


def test_stale_position_zeroes_thrust_within_one_cycle_and_resumes(setup):
    profile, _, params = setup
    ticks = 100.0 + np.arange(0, 120) * 0.1

    def gps_gap(t):  # fixes stop between t = 103 and 108; headings keep coming
        fixes = () if 103.0 <= t < 108.0 else (Fix(t, 0.0, 0.0, 1, 10, 1.0),)
        return Inputs(fixes, (HeadingFix(t, 0.0),))

    _, outs = run_ticks(params, profile, gps_gap, ticks)
    held = np.array([o.hold is not None for o in outs])
    t = np.array([o.t for o in outs])
    limit = params.max_position_age_s
    # last fix at 102.9: thrust must be zero from the first tick past 102.9 + limit, and never before
    assert not np.any(held[(t > 100.05) & (t <= 102.9 + limit - 1e-9)])
    assert np.all(held[(t > 102.9 + limit + 1e-9) & (t < 108.0)])
    assert not np.any(held[t >= 108.0])
    for o in outs:
        if o.hold:
            assert np.all(o.tau == 0) and not o.adapted
    texts = [text for o in outs for _, text in o.events]
    assert any("position is" in x and "old" in x for x in texts) and any("resumed" in x for x in texts)


def test_stale_heading(setup):
    profile, _, params = setup
    ticks = 100.0 + np.arange(0, 40) * 0.1
    _, outs = run_ticks(params, profile,
                        lambda t: Inputs((Fix(t, 0.0, 0.0, 1, 10, 1.0),), () if t > 101.0 else (HeadingFix(t, 0.0),)),
                        ticks)
    assert outs[-1].hold and "heading" in outs[-1].hold and np.all(outs[-1].tau == 0)


@pytest.mark.parametrize("fix, why", [
    (dict(quality=0), "quality"), (dict(satellites=2), "satellites"), (dict(hdop=9.0), "HDOP"),
])
def test_low_quality_fixes_are_rejected_and_said(setup, fix, why):
    profile, _, params = setup
    params = dataclasses.replace(params, requirements=dataclasses.replace(params.requirements, min_satellites=4,
                                                                         max_hdop=5.0))
    state = initial_step_state(params, profile.drag)
    state, _ = step(params, state, still(100.0), 100.0)
    bad = dict(t=100.1, north=50.0, east=50.0, quality=1, satellites=10, hdop=1.0) | fix
    state, out = step(params, state, Inputs((Fix(**bad),), (HeadingFix(100.1, 0.0),)), 100.1)
    assert out.fixes_rejected == 1 and any(why in text for _, text in out.events)
    assert abs(out.estimate.p[0]) < 1.0  # the bad fix did not move the estimate
    # a position that only ever comes in bad becomes stale, and the hold names the fix problem
    for k in range(2, 40):
        t = 100.0 + 0.1 * k
        state, out = step(params, state, Inputs((Fix(**(bad | {"t": t})),), (HeadingFix(t, 0.0),)), t)
    assert out.hold and why in out.hold


def test_geofence_and_time_limit_abort(setup):
    profile, _, params = setup
    state = initial_step_state(params, profile.drag)
    state, out = step(params, state, Inputs((Fix(100.0, 500.0, 0.0),), (HeadingFix(100.0, 0.0),)), 100.0)
    assert out.abort and "geofence" in out.abort and np.all(out.tau == 0)
    state = initial_step_state(params, profile.drag)
    t = 100.0 + params.time_limit_s + 1.0
    state, out = step(params, state, still(t), t)
    assert out.abort and "time limit" in out.abort


def test_the_step_is_deterministic(setup):
    profile, _, params = setup
    rng = np.random.default_rng(1)
    noise = rng.normal(0, 0.05, (200, 3))
    ticks = 100.0 + np.arange(200) * 0.1

    def inputs(t):
        k = int(round((t - 100.0) / 0.1))
        return Inputs((Fix(t, noise[k, 0], noise[k, 1]),), (HeadingFix(t, noise[k, 2]),))

    s1, a = run_ticks(params, profile, inputs, ticks)
    fresh = dataclasses.replace(params, allocator=type(params.allocator)(profile.B, 0.0, profile.tau_max))
    s2, b = run_ticks(fresh, profile, inputs, ticks)
    for x, y in zip(a, b):
        assert np.array_equal(x.tau, y.tau) and np.array_equal(x.control.tau_net, y.control.tau_net)
    assert np.array_equal(s1.controller.d_hat, s2.controller.d_hat)


def test_adaptation_freezes_while_the_demand_is_unattainable(setup):
    profile, _, params = setup
    params = dataclasses.replace(params, estimator=dataclasses.replace(params.estimator, gate_pos=None))
    state = initial_step_state(params, profile.drag)
    state, _ = step(params, state, still(100.0), 100.0)
    # 40 m off the reference: the demand is far outside the attainable set
    state, out = step(params, state, Inputs((Fix(100.1, 40.0, 0.0),), (HeadingFix(100.1, 0.0),)), 100.1)
    assert out.allocation.residual > 1.0
    assert not out.adapted and np.array_equal(state.controller.d_hat, profile.drag)
    assert math.isfinite(out.allocation.residual)


def test_a_hold_is_one_event_however_its_age_grows(setup):
    profile, _, params = setup
    ticks = 100.0 + np.arange(0, 120) * 0.1

    def gps_gap(t):
        fixes = () if 103.0 <= t < 108.0 else (Fix(t, 0.0, 0.0, 1, 10, 1.0),)
        return Inputs(fixes, (HeadingFix(t, 0.0),))

    _, outs = run_ticks(params, profile, gps_gap, ticks)
    texts = [text for o in outs for _, text in o.events]
    assert sum("thrust zeroed: position is" in x for x in texts) == 1, texts
    assert sum("resumed (was: position is" in x for x in texts) == 1, texts


def test_a_frozen_compass_zeroes_thrust_after_its_limit_and_resumes_when_it_moves(setup):
    profile, _, params = setup
    params = dataclasses.replace(params, max_frozen_heading_s=2.0)
    ticks = 100.0 + np.arange(0, 150) * 0.1
    rng = np.random.default_rng(4)
    jitter = {round(t, 6): float(rng.normal(0.0, 0.002)) for t in ticks}

    def compass(t):  # a live compass jitters; between 103 and 109 it repeats 0.01 rad exactly
        psi = 0.01 if 103.0 <= t < 109.0 else jitter[round(t, 6)]
        return Inputs((Fix(t, 0.0, 0.0, 1, 10, 1.0),), (HeadingFix(t, psi),))

    _, outs = run_ticks(params, profile, compass, ticks)
    t = np.array([o.t for o in outs])
    frozen = np.array([o.hold is not None and "compass frozen" in o.hold for o in outs])
    # identical readings from 103.0 on: held from the first tick more than 2 s later, until it moves at 109
    assert not np.any(frozen[t <= 105.0 + 1e-9])
    assert np.all(frozen[(t > 105.05) & (t < 109.0 - 1e-9)])
    assert not np.any(frozen[t >= 109.0 - 1e-9])
    assert all(np.all(o.tau == 0) for o, f in zip(outs, frozen) if f)


def test_repeated_headings_hold_only_with_a_finite_limit(setup):
    profile, mission, params = setup
    assert profile.safety.max_frozen_heading_s == 5.0  # the profile's default
    _, outs = run_ticks(params, profile, still, 100.0 + np.arange(0, 80) * 0.1)
    assert all(o.hold is None for o in outs[1:])
    limited = dataclasses.replace(params, max_frozen_heading_s=5.0)
    _, outs = run_ticks(limited, profile, still, 100.0 + np.arange(0, 80) * 0.1)
    assert outs[-1].hold is not None and "compass frozen" in outs[-1].hold


class _SpyEstimator:
    """The step's estimator, recording the σ it is handed with each fix."""

    def __init__(self, inner):
        self.inner, self.sigmas, self.thrusts = inner, [], []

    def initial_state(self):
        return self.inner.initial_state()

    def update_position(self, state, t, north, east, sigma_north=None, sigma_east=None):
        self.sigmas.append((sigma_north, sigma_east))
        return self.inner.update_position(state, t, north, east, sigma_north, sigma_east)

    def update_heading(self, state, t, psi):
        return self.inner.update_heading(state, t, psi)

    def estimate(self, state, t):
        return self.inner.estimate(state, t)

    def thrust(self, state, t, tau):
        self.thrusts.append((t, np.array(tau)))
        return self.inner.thrust(state, t, tau)


def test_a_fix_is_weighted_by_the_receivers_sigma_else_by_the_profiles_times_hdop(setup):
    profile, _, params = setup
    spy = _SpyEstimator(params.estimator)
    p = dataclasses.replace(params, estimator=spy, sigma_pos_m=0.8)
    fixes = [Fix(100.0, 0.0, 0.0, 1, 10, 1.5, 0.02, 0.03),  # GST: the receiver's own σ
             Fix(100.1, 0.0, 0.0, 1, 10, 1.5),  # no GST: 0.8 m × HDOP 1.5
             Fix(100.2, 0.0, 0.0, 1, 10, None),  # no HDOP either: the profile's σ
             Fix(100.3, 0.0, 0.0, 1, 10, 2.0, 0.5, None)]  # half a GST is none
    state = initial_step_state(p, profile.drag)
    for fix in fixes:
        state, out = step(p, state, Inputs((fix,), (HeadingFix(fix.t, 0.0),)), fix.t)
    assert spy.sigmas == [(0.02, 0.03), (pytest.approx(1.2), pytest.approx(1.2)), (0.8, 0.8),
                          (pytest.approx(1.6), pytest.approx(1.6))]
    # the thrust the estimator is told is what the thrusters got, zeros while holding included
    assert [t for t, _ in spy.thrusts] == [f.t for f in fixes]
    assert np.array_equal(spy.thrusts[-1][1], out.tau)


def test_every_record_of_a_cycle_is_frozen(setup):
    profile, _, params = setup
    state = initial_step_state(params, profile.drag)
    for t in (100.0, 100.1, 100.2):
        state, out = step(params, state, still(t), t)
    records = [state, state.estimator, out, still(100.2), still(100.2).fixes[0], still(100.2).headings[0],
               out.estimate, out.reference, out.control, out.allocation]
    for record in records:
        name = type(record).__struct_fields__[0]
        with pytest.raises(AttributeError):
            setattr(record, name, getattr(record, name))
    assert out.allocation.tau.flags.writeable is False  # and the arrays it hands out cannot be written either
