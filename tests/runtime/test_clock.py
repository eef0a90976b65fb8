"""The loop's clock and the tick-phase aligner."""

import math

import numpy as np
import pytest

from asvops.clock import WallClock
from asvops.runtime.clock import PhaseAligner


def test_loop_clock_scales_and_maps_back_to_monotonic():
    now = [100.0]
    clock = WallClock(4.0, monotonic=lambda: now[0])
    now[0] = 102.5
    assert clock.now() == pytest.approx(10.0)
    assert clock.to_monotonic(clock.now()) == pytest.approx(102.5)
    assert clock.wall(8.0) == pytest.approx(2.0)


def waits(arrivals, anchor, period):
    """How long each arrival waits for the next tick anchor + k·T (brute force over k)."""
    out = []
    for a in arrivals:
        k = math.ceil((a - anchor) / period - 1e-12)
        out.append(anchor + k * period - a)
    return np.array(out)


@pytest.mark.parametrize("seed", range(200))
def test_aligned_ticks_follow_every_fix_by_the_margin(seed):
    rng = np.random.default_rng(seed)
    period = float(rng.choice([0.02, 0.1, 0.25, 1.0]))
    fix_period = period * int(rng.integers(1, 6))  # a GPS rate that divides the loop rate
    margin = period / 8
    spread = rng.uniform(0, period / 8)
    phase = rng.uniform(0, fix_period)
    anchor = rng.uniform(-10, 10)
    arrivals = 50.0 + phase + fix_period * np.arange(8) + rng.uniform(0, spread, 8)
    aligner = PhaseAligner(period, margin)
    for a in arrivals:
        aligner.observe(a)
    shift = aligner.shift(anchor) or 0.0
    assert abs(shift) <= period / 2
    w = waits(arrivals, anchor + shift, period)
    assert np.all(w >= margin - 1e-9), (w, margin)
    assert np.all(w <= 2 * margin + spread + 1e-9), (w, margin, spread)
    assert aligner.shift(anchor + shift) is None  # locked: no further moves on the same arrivals


def test_an_already_good_phase_is_left_alone():
    aligner = PhaseAligner(0.1, 0.0125)
    for k in range(8):
        aligner.observe(k * 0.1 - 0.015)  # 15 ms before each tick: inside [margin, 2·margin]
    assert aligner.shift(0.0) is None


def test_fixes_that_do_not_cluster_leave_the_schedule_alone():
    aligner = PhaseAligner(0.1, 0.0125)
    for k in range(8):
        aligner.observe(k * 0.25)  # 4 Hz GPS, 10 Hz loop: phases 0 and 50 ms
    assert aligner.shift(0.03) is None


def test_too_few_fixes_give_no_shift_and_bad_arguments_are_refused():
    aligner = PhaseAligner(0.1, 0.01)
    aligner.observe(0.05)
    aligner.observe(0.15)
    assert aligner.shift(0.0) is None
    with pytest.raises(ValueError):
        PhaseAligner(0.1, 0.05)


@pytest.mark.parametrize("seed", range(100))
def test_one_late_arrival_does_not_hold_the_punctual_fixes_back(seed):
    # a hiccup: one read late by more than the margin (up to half a period). Following it would put every tick
    # of the window that late after the punctual fixes (what the 10 Hz latency bench showed: waits of 26-37 ms)
    rng = np.random.default_rng(seed)
    period = float(rng.choice([0.02, 0.1, 0.25]))
    margin = period / 8
    spread = rng.uniform(0, margin / 2)
    late = rng.uniform(margin + spread + 1e-3 * period, period / 2)
    arrivals = 50.0 + rng.uniform(0, period) + period * np.arange(8) + rng.uniform(0, spread, 8)
    hiccup = int(rng.integers(0, 8))
    arrivals[hiccup] += late
    aligner = PhaseAligner(period, margin)
    for a in arrivals:
        aligner.observe(a)
    anchor = rng.uniform(-10, 10)
    shift = aligner.shift(anchor) or 0.0
    punctual = np.delete(arrivals, hiccup)
    w = waits(punctual, anchor + shift, period)
    assert np.all(w >= margin - 1e-9) and np.all(w <= 2 * margin + spread + 1e-9), (w, margin, spread, late)


@pytest.mark.parametrize("seed", range(50))
def test_two_arrivals_as_late_move_the_ticks_with_them(seed):
    # the receiver's phase moved: the first late fix alone is taken for a hiccup, the second is followed
    rng = np.random.default_rng(seed)
    period = float(rng.choice([0.02, 0.1, 0.25]))
    margin = period / 8
    step = rng.uniform(margin + 1e-3 * period, period / 5)
    arrivals = 50.0 + rng.uniform(0, period) + period * np.arange(8)
    arrivals[6:] += step
    aligner = PhaseAligner(period, margin)
    for a in arrivals:
        aligner.observe(a)
    anchor = rng.uniform(-10, 10)
    w = waits(arrivals[6:], anchor + (aligner.shift(anchor) or 0.0), period)
    assert np.all(w >= margin - 1e-9) and np.all(w <= 2 * margin + 1e-9), (w, margin, step)


def test_fixes_at_the_far_end_of_the_margin_are_moved_back_inside_the_early_window():
    # 24 ms before each tick (margin 12.5 ms): they start it at once (early = 37.5 ms), but jitter of a few ms
    # more would not have, had the band reached 2·margin as the early window once did (the loop's T/4)
    aligner = PhaseAligner(0.1, 0.0125)
    assert aligner.early == pytest.approx(0.0375)
    for k in range(8):
        aligner.observe(k * 0.1 - 0.024)
    shift = aligner.shift(0.0)
    assert shift == pytest.approx(-0.0115)
    assert waits([k * 0.1 - 0.024 for k in range(8)], shift, 0.1) == pytest.approx(np.full(8, 0.0125))


def test_two_fixes_are_enough_when_asked_and_neither_is_taken_for_a_hiccup():
    aligner = PhaseAligner(0.1, 0.0125, min_fixes=2)
    aligner.observe(0.050)
    aligner.observe(0.170)  # 20 ms later in phase than the first: the ticks follow the later one
    assert aligner.shift(0.0) == pytest.approx(-0.0175)  # ticks at 82.5 ms (mod 100): 12.5 ms after 70
