"""Every figure asvops draws, inspected as a matplotlib Figure (the ``build_*`` functions of asvops.plots): each
axis that shows tick labels is labelled with its unit in parentheses or brackets, the time panels of a figure
share one time axis, legends sit outside the data, and headings are drawn in degrees."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from asvops import plots
from asvops.core.drag import fit_tow_tank
from asvops.core.thrusters import capability_polar
from asvops.profiles import load_profile
from asvops.recording import Recorder, open_recording
from asvops.recording import topics as T
from asvops.sim import SimResult

UNIT = re.compile(r"\([^)]+\)|\[[^\]]+\]")
T0 = 1_800_000_000_000_000_000


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plots._pyplot().close("all")


def _shown(axis) -> bool:
    return axis.get_visible() and any(t.get_visible() and t.get_text() for t in axis.get_ticklabels())


def all_axes(fig) -> list:
    """The figure's axes and their insets (a colour bar drawn beside its panel)."""
    return [a for ax in fig.axes for a in (ax, *ax.child_axes)]


def assert_labelled(fig) -> None:
    """Every axis with visible tick labels has a label naming its unit, "(…)" or "[…]"."""
    fig.canvas.draw()  # tick labels get their text when drawn
    missing = []
    for ax in all_axes(fig):
        if getattr(ax, "no_data", False):
            continue
        for which, axis, label in (("x", ax.xaxis, ax.get_xlabel()), ("y", ax.yaxis, ax.get_ylabel())):
            if _shown(axis) and not UNIT.search(label or ""):
                missing.append(f"{ax.get_title() or ax.get_label()!r} {which}: {label!r}")
    assert not missing, "axes without a unit in their label: " + "; ".join(missing)


def assert_legends_outside(fig) -> None:
    """No legend box overlaps the data area of its own axes."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        legend = ax.get_legend()
        if legend is None:
            continue
        box, data = legend.get_window_extent(renderer), ax.get_window_extent(renderer)
        overlap_x = min(box.x1, data.x1) - max(box.x0, data.x0)
        overlap_y = min(box.y1, data.y1) - max(box.y0, data.y0)
        assert overlap_x <= 1 or overlap_y <= 1, f"the legend of {ax.get_title()!r} lies on its data"


def time_axes(fig) -> list:
    return [ax for ax in fig.axes if ax.get_xlabel().startswith("t (")]


def assert_one_time_axis(axes) -> None:
    assert len(axes) >= 2
    group = axes[0].get_shared_x_axes()
    for ax in axes[1:]:
        assert group.joined(axes[0], ax), f"{ax.get_title()!r} has its own time axis"
    assert len({ax.get_xlim() for ax in axes}) == 1


def by_ylabel(fig, text: str):
    found = [ax for ax in fig.axes if text in ax.get_ylabel()]
    assert found, f"no panel with {text!r} in its y label: {[ax.get_ylabel() for ax in fig.axes]}"
    return found[0]


# ------------------------------------------------------------------------------------------------ capability

def test_capability_polar_is_labelled():
    prof = load_profile("usna-sim")
    phi, mags = capability_polar(prof.B, prof.tau_max)
    fig = plots.build_capability_polar(phi, mags, prof.tau_bar_net, prof.name)
    assert_labelled(fig)
    ax = fig.axes[0]
    assert "(°)" in ax.get_xlabel() and "(N)" in ax.get_ylabel()
    assert_legends_outside(fig)


# ------------------------------------------------------------------------------------------------ simulation

def fake_sim(n: int = 400, n_thr: int = 6, heading_error: float = 0.1) -> SimResult:
    t = np.linspace(0.0, 40.0, n)
    pose_d = np.column_stack((0.5 * t, -0.2 * t, np.full(n, 3.0)))  # a heading near +172°, radians
    pose = pose_d + np.column_stack((0.03 * np.sin(t), 0.02 * np.cos(t), np.full(n, heading_error)))
    tau = np.abs(np.sin(np.outer(t, np.arange(1, n_thr + 1)) / 10)) * 20
    d_hat = np.zeros((n, 10))
    d_hat[:, 1] = 10 + t / 40
    d_hat[:, 5] = 24.0
    d_hat[:, 3] = 1e-17 * t  # rounding noise: not drawn
    return SimResult(t=t, pose=pose, pose_d=pose_d, estimate=pose + 0.01, tau_net=np.ones((n, 3)) * 5,
                     achieved=np.ones((n, 3)) * 5, tau=tau, residual=np.full(n, 1e-12), saturated=np.zeros(n, bool),
                     solve_time_s=np.full(n, 1e-4), d_hat=d_hat, hold=np.zeros(n, bool), tau_bar_net=30.0,
                     tau_max=np.full(n_thr, 25.0), wall_s=0.1)


def test_sim_figures_labelled_one_time_axis_heading_in_degrees():
    result = fake_sim()
    fig = plots.build_sim_figures(result, "test")
    assert_labelled(fig)
    assert_legends_outside(fig)
    axes = time_axes(fig)
    assert len(axes) == 6  # position error, heading error, net force, allocation error, thrust, d̂
    assert_one_time_axis(axes)
    ax = by_ylabel(fig, "heading error (°)")
    assert np.allclose(ax.lines[0].get_ydata(), math.degrees(0.1))
    pos = by_ylabel(fig, "position error")
    assert "(cm)" in pos.get_ylabel()  # errors under a metre read in centimetres
    assert np.max(np.abs(pos.lines[0].get_ydata())) == pytest.approx(3.0, rel=0.01)
    # the thrust is one heat map with its colour bar in newtons, not six lines
    thrust = by_ylabel(fig, "thruster")
    assert not thrust.lines and thrust.collections
    assert any("(N)" in ax.get_ylabel() for ax in all_axes(fig) if ax.get_label() in ("<colorbar>", "inset_axes"))
    # the drag estimates: the legend names each coefficient with its unit; rounding noise is left out
    drag = by_ylabel(fig, "d̂")
    labels = [line.get_label() for line in drag.lines if not line.get_label().startswith("_")]
    assert any(label.startswith("Y_v: ") and "N·s/m" in label for label in labels)
    assert any(label.startswith("X_uu: ") and "N·s²/m²" in label for label in labels)
    assert not any(label.startswith("N_v") for label in labels)
    # the track names truth and estimate for what they are
    track = by_ylabel(fig, "north (m)")
    names = {line.get_label() for line in track.lines}
    assert {"reference p_d", "truth (simulated vessel)"} <= names and any("estimate" in n for n in names)


def test_sim_figures_with_bounds_draw_fractions_of_the_bound():
    bound = np.array([10, 20, 5, 5, 40, 36, 160, 10, 10, 20.0])
    fig = plots.build_sim_figures(fake_sim(), "test", drag_bound=bound)
    drag = by_ylabel(fig, "d̂")
    assert "bound" in drag.get_ylabel()
    y = {line.get_label().split(":")[0]: line.get_ydata() for line in drag.lines}
    assert np.allclose(y["X_uu"], 24.0 / 36.0)


def test_real_sim_figures(tmp_path):
    from asvops.profiles import load_mission
    from asvops.sim import SimOptions, simulate

    m = load_mission("tank-setpoint")
    prof = m.profile()
    result = simulate(prof, m, SimOptions(extra_time_s=0.0))
    fig = plots.build_sim_figures(result, "tank", drag_bound=prof.drag_bound)
    assert_labelled(fig)
    assert_one_time_axis(time_axes(fig))
    out = plots.sim_figures(result, "tank", tmp_path / "s.png")
    assert out.stat().st_size > 50_000


# ------------------------------------------------------------------------------------------------ plans

def plan_samples():
    times, samples = {}, {}
    for method, duration in (("paper", 300.0), ("feasible", 200.0)):
        t = np.linspace(0.0, duration, 200)
        s = np.zeros((200, 9))
        s[:, 0], s[:, 1] = 0.1 * t, -0.05 * t
        s[:, 2] = np.linspace(0.0, math.pi / 2, 200)  # a quarter turn, in radians
        s[:, 3], s[:, 4] = 0.1, -0.05
        s[:, 5] = (math.pi / 2) / duration
        times[method], samples[method] = t, s
    return times, samples


def test_reference_figure_labelled_shared_time_and_degrees():
    times, samples = plan_samples()
    fig = plots.build_reference_figure(times, samples, "test")
    assert_labelled(fig)
    assert_legends_outside(fig)
    assert_one_time_axis(fig.axes)  # both columns, every row: one time axis
    assert fig.axes[0].get_xlim()[1] >= 300.0  # the shorter plan is drawn on the longer one's axis
    head = by_ylabel(fig, "heading")
    assert "(°)" in head.get_ylabel()
    assert np.max(head.lines[0].get_ydata()) == pytest.approx(90.0)
    rate = by_ylabel(fig, "yaw rate")
    assert "(°/s)" in rate.get_ylabel()
    assert rate.lines[0].get_ydata()[0] == pytest.approx(90.0 / 300.0)
    # no panel mixes metres and radians: each row is one quantity with one unit
    ylabels = [ax.get_ylabel() for ax in fig.axes if ax.get_ylabel()]
    assert len(ylabels) == 6 and all(UNIT.search(label) for label in ylabels)


def test_reference_figure_of_a_real_plan():
    from asvops.profiles import load_mission
    from asvops.runtime.config import plan_mission

    m = load_mission("mill-creek")
    prof = m.profile()
    start = np.array([m.start[0], m.start[1], math.radians(m.start[2])])
    times, samples = {}, {}
    for method in ("paper", "feasible"):
        ref = plan_mission(prof, m.waypoints_ned(), [w.hold_s for w in m.waypoints], start, method)
        times[method] = np.linspace(0.0, ref.duration, 100)
        samples[method] = np.array([ref.evaluate(float(t)) for t in times[method]])
    fig = plots.build_reference_figure(times, samples, "mill-creek")
    assert_labelled(fig)
    assert_one_time_axis(fig.axes)


# ------------------------------------------------------------------------------------------------ recordings

def write(path, messages):
    rec = Recorder(path, metadata={"mission": "plot-test", "mode": "test"}, fsync=False, clock=lambda: T0)
    for m in messages:
        assert rec.write(*m)
    rec.close(T.run_summary(1.0, "done", 0))
    return path


def test_field_figures_synthetic_headings_in_degrees(tmp_path):
    msgs = []
    for i in range(60):
        t = T0 + i * 10**8
        psi = 0.5 + 0.01 * i  # radians
        msgs.append((T.CONTROL_REFERENCE, t, T.reference(i * 0.1, [i * 0.1, 0.0, 0.5], [1, 0, 0], [0, 0, 0],
                                                          "leg 1 of 1", 0)))
        msgs.append((T.STATE_ESTIMATE, t, T.state_estimate(i * 0.1, [i * 0.1, 0.01, psi], [1, 0, 0], None, 0.1, 0.1)))
        msgs.append((T.MOCK_TRUTH, t, {"t": i * 0.1, "p": [i * 0.1, 0.0, psi + 0.002], "nu": [1, 0, 0]}))
        msgs.append((T.CONTROL_TRACKING, t, T.tracking(i * 0.1, [0.02, 0.01, psi - 0.5], [0] * 3, [0] * 3,
                                                       [1, 2, 3], np.full(10, 0.5), True, None)))
        msgs.append((T.MOTORS_COMMAND, t, T.motor_command(i * 0.1, [1.0, 0.0, 2.0, 0.5], [1, 0, 2, 1], "rabbit", i)))
    rec = open_recording(write(tmp_path / "h.mcap", msgs))
    fig = plots.build_field_figures(rec)
    assert_labelled(fig)
    assert_legends_outside(fig)
    assert_one_time_axis(time_axes(fig))
    head = by_ylabel(fig, "heading, clockwise from north (°)")
    lines = {line.get_label(): line.get_ydata() for line in head.lines}
    assert np.allclose(lines["estimate ψ̂"], np.degrees(0.5 + 0.01 * np.arange(60)))
    assert np.allclose(lines["truth (mock vessel)"], np.degrees(0.502 + 0.01 * np.arange(60)))
    err = by_ylabel(fig, "heading error (°)")
    assert np.allclose(err.lines[0].get_ydata(), np.degrees(0.01 * np.arange(60)))
    pos = by_ylabel(fig, "position error (cm)")
    assert np.allclose(pos.lines[0].get_ydata(), 2.0)


def test_field_figures_of_a_real_run(mock_run):
    fig = plots.build_field_figures(open_recording(mock_run))
    assert_labelled(fig)
    assert_legends_outside(fig)
    axes = time_axes(fig)
    assert len(axes) == 8  # north, east, heading, position error, heading error, force, thrust, d̂
    assert_one_time_axis(axes)
    thrust = by_ylabel(fig, "thruster")
    assert thrust.collections and len(thrust.lines) <= 1  # a heat map (and the plan-start mark), not six lines
    north = by_ylabel(fig, "north (m)")
    names = {line.get_label() for line in north.lines}
    assert {"reference p_d", "estimate p̂", "truth (mock vessel)"} <= names
    drag = by_ylabel(fig, "d̂")
    assert "bound" in drag.get_ylabel()  # the profile is attached to the recording: d̂ / d̄


def test_field_figures_missing_topics_still_labelled(tmp_path):
    rec = open_recording(write(tmp_path / "bare.mcap", [(T.EVENTS, T0, T.log_message(T0, "info", "hello"))]))
    fig = plots.build_field_figures(rec)
    assert_labelled(fig)
    assert all(getattr(ax, "no_data", False) for ax in fig.axes)


# ------------------------------------------------------------------------------------------------ drag fits

def test_drag_fit_figure_labelled_legend_outside():
    rng = np.random.default_rng(1)
    u = np.concatenate((np.linspace(0.1, 1.6, 20), -np.linspace(0.2, 1.0, 5)))
    force = np.sign(u) * 24 * u * u + rng.normal(0, 0.5, u.size)
    fit = fit_tow_tank(u, force)
    fig = plots.build_drag_fit_figure(fit, "surge", speed_label="surge speed u (m/s)", force_label="drag force (N)")
    assert_labelled(fig)
    assert_legends_outside(fig)
    legend = " ".join(t.get_text() for t in fig.axes[0].get_legend().get_texts())
    assert "N·s²/m²" in legend  # the coefficients with their units
