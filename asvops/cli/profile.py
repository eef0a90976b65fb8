"""``asvops profile``: look at a vessel profile before trusting it on the water."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.markup import escape

from asvops.catalog import complete_profile
from asvops.cli._console import out, print_json

if TYPE_CHECKING:  # numpy, scipy and the profile loader are imported where they are used: --help starts at once
    from asvops.profiles import Profile

app = typer.Typer(help="Vessel profiles: check geometry and capability.", no_args_is_help=True)


def capability(profile: Profile) -> dict:
    """The numbers ``profile check`` reports, as plain data."""
    import numpy as np

    from asvops.capability import single_failure_report
    from asvops.core.thrusters import PURE_AXES, positively_spans, reach

    B, tau_max = profile.B, profile.tau_max
    return {
        "profile": profile.name,
        "source": profile.source,
        "thrusters": [
            {"name": t.name, "alpha_deg": t.alpha_deg, "r_m": t.r_m, "theta_deg": t.theta_deg, "tau_max_N": t.tau_max_n}
            for t in profile.thrusters
        ],
        "B": B.tolist(),
        "positive_span": positively_spans(B, tau_max),
        "tau_bar_net": profile.tau_bar_net,
        "max_pure": {name: reach(B, tau_max, np.array(u)) for name, u in PURE_AXES},
        "single_failure": single_failure_report(profile),
    }


_FAILURE_COLUMNS = (("surge_forward_N", "fwd"), ("surge_aft_N", "aft"), ("sway_starboard_N", "stbd"),
                    ("sway_port_N", "port"), ("yaw_clockwise_Nm", "cw"), ("yaw_anticlockwise_Nm", "acw"))


def _print_single_failures(report: dict) -> None:
    from rich import box
    from rich.table import Table

    sf = report["single_failure"]
    table = Table(title="Single failures: what is left", box=box.SIMPLE_HEAVY, pad_edge=False, collapse_padding=True,
                  caption="τ̄_net (26), N; largest pure surge fwd/aft, sway stbd/port (N), yaw cw/acw (N·m)")
    table.add_column("failure", no_wrap=True)
    table.add_column("lost", no_wrap=True)
    table.add_column("spans")
    table.add_column("τ̄_net", justify="right")
    for _, head in _FAILURE_COLUMNS:
        table.add_column(head, justify="right")
    for case in sf["thrusters"] + sf["controllers"]:
        table.add_row(escape(case["name"]), escape(", ".join(case["lost"])),
                      "yes" if case["positive_span"] else "[red]NO[/]", f"{case['tau_bar_net']:.2f}",
                      *(f"{case['max_pure'][key]:.1f}" for key, _ in _FAILURE_COLUMNS))
    out.print(table)
    worst = sf["worst"]
    if worst["positive_span"]:
        out.print(f"worst single failure: {escape(worst['name'])}: τ̄_net [bold]{worst['tau_bar_net']:.2f}[/] N "
                  f"of {sf['intact_tau_bar_net']:.2f} N")
    else:
        out.print(f"worst single failure: {escape(worst['name'])} [red]leaves the vessel unable to positively span "
                  "R³[/] (Assumption 4)")
        broken = [c["name"] for c in sf["thrusters"] + sf["controllers"] if not c["positive_span"]]
        if len(broken) > 1:
            out.print(f"single failures that break the span: {escape(', '.join(broken))}")


@app.command("check")
def check(
    profile: str = typer.Argument(..., metavar="PROFILE", autocompletion=complete_profile, help="A profile file, or the name of a shipped one (usna-sim, usna-tank, usna-openwater)."),
    plot: Path | None = typer.Option(None, "--plot", help="Write the capability polar to this PNG file."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of tables."),
) -> None:
    """Validate PROFILE and print B, the positive-span verdict, τ̄_net, the largest pure forces and what is left
    after each single thruster or motor-controller failure."""
    from rich.table import Table

    from asvops import plots
    from asvops.core.thrusters import capability_polar
    from asvops.profiles import load_profile

    prof = load_profile(profile)
    report = capability(prof)
    if plot is not None:
        phi, mags = capability_polar(prof.B, prof.tau_max)
        report["plot"] = str(plots.capability_polar(phi, mags, prof.tau_bar_net, prof.name, plot))
    if as_json:
        print_json(report)
        return

    out.print(f"[bold]{escape(prof.name)}[/]  ({escape(str(prof.source))})")
    if prof.description:
        out.print(prof.description, markup=False)
    table = Table(title="Thrusters and B (columns B_i = force x, force y, moment)")
    for col in ("thruster", "α (°)", "r (m)", "θ (°)", "τ_max (N)", "B x", "B y", "B n (m)"):
        table.add_column(col, justify="right")
    for i, t in enumerate(prof.thrusters):
        bx, by, bn = prof.B[:, i]
        table.add_row(escape(t.name), f"{t.alpha_deg:g}", f"{t.r_m:g}", f"{t.theta_deg:g}", f"{t.tau_max_n:g}",
                      f"{bx:+.4f}", f"{by:+.4f}", f"{bn:+.4f}")
    out.print(table)
    verdict = "[green]yes[/]" if report["positive_span"] else "[red]NO[/]"
    out.print(f"Positively spans R³ (Assumption 4): {verdict}")
    out.print(f"τ̄_net (26), isotropic capability: [bold]{report['tau_bar_net']:.3f}[/] N")
    pure = Table(title="Largest pure force or moment (LP)")
    pure.add_column("axis")
    pure.add_column("value", justify="right")
    for name, value in report["max_pure"].items():
        unit = "N·m" if name.endswith("Nm") else "N"
        pure.add_row(name.rsplit("_", 1)[0].replace("_", " "), f"{value:.2f} {unit}")
    out.print(pure)
    _print_single_failures(report)
    if plot is not None:
        out.print(f"Capability polar written to {report['plot']}")
