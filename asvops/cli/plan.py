"""``asvops plan``: the mission's trajectory, leg by leg, with both planning methods side by side."""

from __future__ import annotations

import math
from pathlib import Path

import typer

from asvops.catalog import complete_mission, complete_profile
from asvops.cli._console import out, print_json

METHODS = ("paper", "feasible")


def plan(
    mission: str = typer.Argument(..., metavar="MISSION", autocompletion=complete_mission,
                                  help="A mission file, or a shipped mission."),
    profile: str | None = typer.Option(None, "--profile", autocompletion=complete_profile, help="Use this vessel profile instead of the mission's."),
    plot: Path | None = typer.Option(None, "--plot", help="Write the reference over time to this PNG."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Plan MISSION from its start pose with the paper's bound (30) and the feasible method (Remark 4.10)."""
    import numpy as np  # here, not at the top: --help and completion start without numpy and the planner
    from rich.table import Table

    from asvops import plots
    from asvops.core.model import wrap_angle
    from asvops.profiles import load_mission, load_profile
    from asvops.runtime.config import plan_mission

    m = load_mission(mission)
    prof = load_profile(profile) if profile else m.profile()
    start = np.array([m.start[0], m.start[1], math.radians(m.start[2])])
    refs = {meth: plan_mission(prof, m.waypoints_ned(), [w.hold_s for w in m.waypoints], start, meth)
            for meth in METHODS}
    legs = []
    for k in range(len(m.waypoints)):
        first = refs[METHODS[0]].legs[k]
        d = first.end - first.start
        entry = {"leg": k + 1, "distance_m": float(math.hypot(d[0], d[1])),
                 "heading_change_deg": math.degrees(wrap_angle(float(d[2]))), "tau_bar_net": prof.tau_bar_net}
        for meth in METHODS:
            leg = refs[meth].legs[k]
            entry[meth] = {"ts": leg.t_s, "a": leg.a.tolist(), "duration_s": leg.duration,
                           "peak_speed_mps": leg.peak_speed, "peak_yaw_rate_degps": math.degrees(leg.peak_yaw_rate)}
        legs.append(entry)
    report = {"mission": m.name, "profile": prof.name, "tau_bar_net": prof.tau_bar_net,
              "safety_factor": prof.safety_factor, "legs": legs,
              "total_s": {meth: refs[meth].duration for meth in METHODS}}
    if plot is not None:
        times, samples = {}, {}
        for meth in METHODS:
            ts = np.linspace(0.0, refs[meth].duration, 600)
            times[meth] = ts
            samples[meth] = np.array([refs[meth].evaluate(float(t)) for t in ts])
        report["plot"] = str(plots.reference_figure(times, samples, f"{m.name} on {prof.name}", plot))
    if as_json:
        print_json(report)
        return
    table = Table(title=f"asvops plan: {m.name} on {prof.name}\nτ̄_net = {prof.tau_bar_net:.2f} N, s = {prof.safety_factor:g}")
    table.add_column("leg", no_wrap=True)
    for col in ("method", "t_s s", "a m/s²", "a_ψ rad/s²", "v̂ m/s", "r̂ °/s", "T s"):
        table.add_column(col, justify="right")
    for entry in legs:
        label = f"{entry['leg']}: {entry['distance_m']:.1f} m, {entry['heading_change_deg']:+.0f}°"
        for meth in METHODS:
            e = entry[meth]
            a = e["a"]
            table.add_row(label, meth, f"{e['ts']:.2f}", f"{math.hypot(a[0], a[1]):.4f}", f"{abs(a[2]):.5f}",
                          f"{e['peak_speed_mps']:.3f}", f"{e['peak_yaw_rate_degps']:.2f}", f"{e['duration_s']:.1f}")
            label = ""
    out.print(table)
    out.print("mission time with holds: " + ", ".join(f"{meth} {report['total_s'][meth]:.1f} s" for meth in METHODS))
    if "plot" in report:
        out.print(f"plot written to {report['plot']}")
