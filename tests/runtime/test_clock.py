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
