"""``asvops profile``: look at a vessel profile before trusting it on the water."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from asvops import plots
from asvops.cli._console import out, print_json
from asvops.core.thrusters import capability_polar, positively_spans, reach
from asvops.profiles import Profile, load_profile

app = typer.Typer(help="Vessel profiles: check geometry and capability.", no_args_is_help=True)

_AXES = (
    ("surge_forward_N", (1.0, 0.0, 0.0)),
    ("surge_aft_N", (-1.0, 0.0, 0.0)),
    ("sway_starboard_N", (0.0, 1.0, 0.0)),
    ("sway_port_N", (0.0, -1.0, 0.0)),
    ("yaw_clockwise_Nm", (0.0, 0.0, 1.0)),
    ("yaw_anticlockwise_Nm", (0.0, 0.0, -1.0)),
)


def capability(profile: Profile) -> dict:
    """The numbers ``profile check`` reports, as plain data."""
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
        "max_pure": {name: reach(B, tau_max, np.array(u)) for name, u in _AXES},
    }


@app.command("check")
def check(
    profile: str = typer.Argument(..., help="A profile file, or the name of a shipped one (usna-sim, usna-tank, usna-openwater)."),
    plot: Path | None = typer.Option(None, "--plot", help="Write the capability polar to this PNG file."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of tables."),
) -> None:
    """Validate PROFILE and print B, the positive-span verdict, τ̄_net and the largest pure forces."""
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
    if plot is not None:
        out.print(f"Capability polar written to {report['plot']}")
