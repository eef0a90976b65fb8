"""The dashboard and its plain lines: mission time, named drag coefficients, lateness never negative, and never a
NaN, whatever the loop has or has not measured yet."""

from __future__ import annotations

import math

from rich.console import Console

from asvops.cli.run import _dashboard, _plain
from asvops.core.model import DRAG_NAMES
from asvops.runtime.loop import Status


def render(status: Status) -> str:
    console = Console(width=140, record=True, file=open("/dev/null", "w"))
    console.print(_dashboard(status))
    return console.export_text()


def test_before_anything_is_measured_there_are_dashes_not_nan():
    for text in (render(Status()), _plain(Status())):
        assert "nan" not in text.lower()
    assert "pre-flight" in render(Status()) and _plain(Status()).startswith("pre-flight")


def test_a_non_finite_error_is_a_dash():
    s = Status(error=(math.nan, 1.0, math.inf), pose=(0.0, 0.0, 0.0), mission_t=3.0)
    for text in (render(s), _plain(s)):
        assert "nan" not in text.lower() and "inf" not in text.lower() and "—" in text


def test_mission_time_the_named_coefficients_and_lateness():
    s = Status(t=96.9, mission_t=72.1, d_hat=tuple(float(i) for i in range(10)), jitter_ms=-3.0, step_us=400.0,
               step_cpu_us=100.0, tau_bar_net=2.6)
    text = render(s)
    assert "t =    72.1 s" in text and "96.9" not in text  # the mission's time, not the loop clock's
    for name, value in zip(DRAG_NAMES, range(10)):
        assert f"{name} {value:.2f}" in text
    assert "late 0.00 ms" in text and "-3" not in text
    assert "step 100 µs CPU (400 µs wall" in text
    assert _plain(s).startswith("t=   72.1s")
