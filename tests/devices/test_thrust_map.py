"""Thrust map: newtons ↔ duty ↔ AX3500 counts / hub per-mille, monotone, clamped, with deadbands."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from asvops.devices.thrust_map import ThrustMap, counts_for, permille_for
from asvops.errors import InputError, ShapeError

# a trolling-motor-like table: nothing below 8 % duty, then a convex rise to 133 N
TROLLING = ThrustMap(duty=[0.0, 0.08, 0.25, 0.5, 0.75, 1.0], thrust_n=[0.0, 0.0, 12.0, 45.0, 90.0, 133.0])


def test_linear_default_maps_ends_and_middle():
    m = ThrustMap.linear(100.0)
    assert m.tau_max_n == 100.0
    assert m.duty_for(50.0) == pytest.approx(0.5)
    assert m.counts_for(0.0) == 0 and m.counts_for(100.0) == 127
    assert m.permille_for(50.0) == 500 and m.permille_for(100.0) == 1000
    assert m.counts_for(50.0) == 64  # 63.5 rounds up
    assert m.thrust_for_counts(127) == pytest.approx(100.0)
    assert m.thrust_for_permille(250) == pytest.approx(25.0)


def test_scalars_give_python_scalars_and_arrays_give_arrays():
    m = ThrustMap.linear(10.0)
    assert isinstance(m.counts_for(3.0), int) and isinstance(m.duty_for(3.0), float)
    out = m.counts_for(np.array([0.0, 5.0, 10.0]))
    assert isinstance(out, np.ndarray) and out.tolist() == [0, 64, 127]


@pytest.mark.parametrize("bad", [-1.0, -1e-12, math.nan, -math.inf])
def test_negative_and_nan_give_zero_command(bad):
    for m in (ThrustMap.linear(50.0), TROLLING):
        assert m.duty_for(bad) == 0.0 and m.counts_for(bad) == 0 and m.permille_for(bad) == 0


def test_clamp_above_maximum():
    assert TROLLING.counts_for(500.0) == 127
    assert TROLLING.permille_for(math.inf) == 1000
    assert TROLLING.thrust_for(7.0) == pytest.approx(133.0)
    assert TROLLING.thrust_for(-3.0) == 0.0 and TROLLING.thrust_for(math.nan) == 0.0
    assert TROLLING.thrust_for_counts(400) == pytest.approx(133.0)


def test_motor_deadband_is_skipped_by_the_forward_map():
    # a tiny thrust needs just over the 8 % where the motor starts to push
    assert TROLLING.duty_for(1e-6) == pytest.approx(0.08, abs=1e-6)
    assert TROLLING.duty_for(12.0) == pytest.approx(0.25)
    assert TROLLING.duty_for(0.0) == 0.0
    m = ThrustMap.linear(100.0, min_duty=0.1)
    assert m.duty_for(50.0) == pytest.approx(0.1 + 0.9 * 0.5)
    assert m.thrust_for(0.05) == 0.0


def test_command_deadband_zeroes_small_requests():
    m = ThrustMap.linear(100.0, deadband_n=2.0)
    assert m.counts_for(1.99) == 0 and m.permille_for(1.99) == 0
    assert m.permille_for(2.0) == 20
    assert m.counts_for(np.array([1.0, 3.0])).tolist() == [0, 4]


def test_flat_top_uses_smallest_duty_reaching_the_thrust():
    m = ThrustMap(duty=[0.0, 0.9, 1.0], thrust_n=[0.0, 100.0, 100.0])
    assert m.duty_for(100.0) == pytest.approx(0.9)
    assert m.duty_for(1000.0) == pytest.approx(0.9)


@pytest.mark.parametrize("duty, thrust, arg", [
    ([0.0, 0.5, 0.4, 1.0], [0, 1, 2, 3], "duty"),        # not increasing
    ([0.0, 0.5, 0.5, 1.0], [0, 1, 2, 3], "duty"),        # repeated
    ([0.1, 1.0], [0, 3], "duty"),                        # must start at 0
    ([0.0, 0.9], [0, 3], "duty"),                        # must end at 1
    ([0.0, 0.5, 1.0], [0, 5, 4], "thrust_n"),            # not monotone
    ([0.0, 1.0], [1, 4], "thrust_n"),                    # thrust at zero duty
    ([0.0, 1.0], [0, 0], "thrust_n"),                    # no thrust at all
    ([0.0, math.nan, 1.0], [0, 1, 2], "duty"),
    ([0.0, 1.0], [0, math.inf], "thrust_n"),
])
def test_validation_names_the_argument(duty, thrust, arg):
    with pytest.raises(InputError, match=f"^{arg}:"):
        ThrustMap(duty, thrust)


def test_shape_and_deadband_validation():
    with pytest.raises(ShapeError, match="^thrust_n:"):
        ThrustMap([0.0, 0.5, 1.0], [0.0, 1.0])
    with pytest.raises(ShapeError, match="^duty:"):
        ThrustMap([[0.0, 1.0]], [0.0, 1.0])
    with pytest.raises(InputError, match="^deadband_n:"):
        ThrustMap.linear(10.0, deadband_n=10.0)
    with pytest.raises(InputError, match="^tau_max_n:"):
        ThrustMap.linear(0.0)
    with pytest.raises(InputError, match="^min_duty:"):
        ThrustMap.linear(10.0, min_duty=1.0)


def test_frozen_and_tables_read_only():
    m = ThrustMap.linear(10.0)
    with pytest.raises(AttributeError):
        m.deadband_n = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        m.duty[0] = 0.5


def test_per_thruster_helpers():
    maps = [ThrustMap.linear(100.0), ThrustMap.linear(50.0), TROLLING]
    assert counts_for(maps, [100.0, 25.0, -4.0]).tolist() == [127, 64, 0]
    assert permille_for(maps, [10.0, 50.0, 133.0]).tolist() == [100, 1000, 1000]
    with pytest.raises(ShapeError, match="thrust_n"):
        counts_for(maps, [1.0, 2.0])


# ---- properties -----------------------------------------------------------------------------------------


@st.composite
def thrust_maps(draw):
    # duty points on a 1 % grid (a measured table); neither near-vertical nor near-flat segments
    inner = sorted(draw(st.sets(st.integers(1, 99), max_size=6)))
    duty = [0.0, *(k / 100 for k in inner), 1.0]
    # flat runs (a motor deadband, a saturated top) or real rises; not 1e-7 N slopes, which no table has
    rise = st.one_of(st.just(0.0), st.floats(0.01, 50.0))
    rises = draw(st.lists(rise, min_size=len(duty) - 1, max_size=len(duty) - 1))
    if sum(rises) <= 1e-3:
        rises[-1] = 1.0
    thrust = np.concatenate(([0.0], np.cumsum(rises)))
    deadband = draw(st.floats(0.0, 0.5)) * thrust[-1]
    return ThrustMap(duty, thrust, deadband)


any_thrust = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=200, deadline=None)
@given(thrust_maps(), any_thrust, any_thrust)
def test_forward_maps_are_monotone_and_in_range(m, a, b):
    lo, hi = sorted((0.0 if math.isnan(a) else a, 0.0 if math.isnan(b) else b))
    assert 0.0 <= m.duty_for(lo) <= m.duty_for(hi) <= 1.0
    assert 0 <= m.counts_for(lo) <= m.counts_for(hi) <= 127
    assert 0 <= m.permille_for(lo) <= m.permille_for(hi) <= 1000


@settings(max_examples=200, deadline=None)
@given(thrust_maps(), st.floats(0.0, 1.0))
def test_inverse_round_trip(m, frac):
    t = m.deadband_n + frac * (m.tau_max_n - m.deadband_n)
    if t <= 0.0:
        return
    assert m.thrust_for(m.duty_for(t)) == pytest.approx(t, rel=1e-9, abs=1e-9 * m.tau_max_n)
    # quantised: within half a step of the curve's local slope
    max_slope = np.max(np.diff(m.thrust_n) / np.diff(m.duty))
    assert abs(m.thrust_for_counts(m.counts_for(t)) - t) <= 0.5 / 127 * max_slope + 1e-9
    assert abs(m.thrust_for_permille(m.permille_for(t)) - t) <= 0.5 / 1000 * max_slope + 1e-9


@settings(max_examples=100, deadline=None)
@given(thrust_maps(), st.floats(0.0, 1.0))
def test_duty_round_trip_where_strictly_increasing(m, d):
    t = m.thrust_for(d)
    if t < m.deadband_n or t <= 0.0:
        assert m.duty_for(t) == 0.0 or t >= m.deadband_n
        return
    # the forward map picks the smallest duty with that thrust: never above d, same thrust
    back = m.duty_for(t)
    assert back <= d + 1e-9
    assert m.thrust_for(back) == pytest.approx(t, rel=1e-9, abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(thrust_maps(), st.floats(0.0, 1.0))
def test_below_deadband_is_zero(m, frac):
    t = frac * m.deadband_n
    if t < m.deadband_n:
        assert m.counts_for(t) == 0 and m.permille_for(t) == 0


@given(thrust_maps(), st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0])),
                         min_size=1, max_size=20))
@settings(max_examples=200, deadline=None)
def test_the_scalar_path_gives_the_array_paths_bits(m, thrusts):
    # the drivers command each thruster with a scalar (its own fast path); the vectorised path is the reference
    probes = thrusts + list(m.thrust_n) + [m.deadband_n, np.nextafter(m.deadband_n, -1.0), m.tau_max_n]
    arr = np.array(probes, dtype=np.float64)
    duties, counts, permille = m.duty_for(arr), m.counts_for(arr), m.permille_for(arr)
    for i, x in enumerate(probes):
        d = m.duty_for(float(x))
        assert type(d) is float and d == duties[i] and math.copysign(1.0, d) == math.copysign(1.0, duties[i]), x
        assert m.counts_for(x) == counts[i] and type(m.counts_for(x)) is int, x
        assert m.permille_for(np.float64(x)) == permille[i], x
