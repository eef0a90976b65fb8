"""Figures written to image files (matplotlib, no display needed). The library draws; the CLI decides where."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from asvops.errors import AsvopsError


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` (format from the suffix); an unwritable path is an AsvopsError."""
    out = Path(path)
    try:
        fig.savefig(out, dpi=110, bbox_inches="tight")
    except (OSError, ValueError) as exc:
        raise AsvopsError(f"cannot write the plot to {out}: {exc}") from None
    finally:
        _pyplot().close(fig)
    return out


def capability_polar(phi: np.ndarray, magnitude: np.ndarray, tau_bar_net: float, title: str, path: str | Path) -> Path:
    """The attainable horizontal force per direction at zero moment, with the τ̄_net circle.

    ``phi`` is measured from the bow, clockwise (NED), so the plot puts the bow up and starboard right.
    """
    plt = _pyplot()
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    closed = np.append(phi, phi[0])
    ax.plot(closed, np.append(magnitude, magnitude[0]), lw=2, label="attainable force at zero moment")
    ax.fill(closed, np.append(magnitude, magnitude[0]), alpha=0.15)
    ax.plot(np.linspace(0, 2 * np.pi, 361), np.full(361, tau_bar_net), "--", lw=1.5,
            label=f"τ̄_net = {tau_bar_net:.1f} (26)")
    ax.set_title(f"{title}\nforce capability (N), bow up, starboard right", pad=18)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, -0.18))
    return save(fig, path)


def sim_figures(result, title: str, path: str | Path) -> Path:
    """The paper's simulation figures (Figs. 4-9) on one sheet: desired vs actual pose, tracking errors,
    ‖τ_net‖ against τ̄_net, the allocation error, the thrusts against τ_max, and the drag estimates d̂."""
    from asvops.core.model import DRAG_NAMES

    plt = _pyplot()
    t = result.t
    fig, axes = plt.subplots(3, 2, figsize=(13, 11))
    ax = axes[0, 0]
    ax.plot(result.pose_d[:, 1], result.pose_d[:, 0], "--", label="desired")
    ax.plot(result.pose[:, 1], result.pose[:, 0], label="actual")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("track")
    ax.legend()
    ax = axes[0, 1]
    e = result.error
    ax.plot(t, e[:, 0] * 100, label="north (cm)")
    ax.plot(t, e[:, 1] * 100, label="east (cm)")
    ax.plot(t, np.degrees(e[:, 2]), label="heading (°)")
    ax.set_title("tracking error, actual − desired")
    ax.set_xlabel("t (s)")
    ax.legend()
    ax = axes[1, 0]
    ax.plot(t, np.linalg.norm(result.tau_net, axis=1), label="‖τ_net‖")
    ax.axhline(result.tau_bar_net, ls="--", color="k", label="τ̄_net (26)")
    ax.set_title("net force demanded against the isotropic bound")
    ax.set_xlabel("t (s)")
    ax.legend()
    ax = axes[1, 1]
    ax.semilogy(t, np.maximum(result.residual, 1e-16))
    ax.set_title("allocation error ‖Bτ − τ_net‖")
    ax.set_xlabel("t (s)")
    ax = axes[2, 0]
    for i in range(result.tau.shape[1]):
        ax.plot(t, result.tau[:, i], label=f"τ_{i + 1}")
    ax.axhline(float(np.max(result.tau_max)), ls="--", color="k", label="τ_max")
    ax.set_title("thrust per thruster (N)")
    ax.set_xlabel("t (s)")
    ax.legend(ncol=4, fontsize="small")
    ax = axes[2, 1]
    for j, name in enumerate(DRAG_NAMES):
        if np.any(np.nan_to_num(result.d_hat[:, j]) != 0):
            ax.plot(t, result.d_hat[:, j], label=name)
    ax.set_title("adaptive drag estimates d̂ (19)")
    ax.set_xlabel("t (s)")
    ax.legend(ncol=3, fontsize="small")
    fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path)


def _vectors(arrays: dict[str, np.ndarray] | None, name: str, n: int | None = None) -> np.ndarray | None:
    """Columns ``name.0`` … of a flattened topic as an (N, n) float array (n: as many as there are), or None
    if the topic or a column is missing or not numeric."""
    if arrays is None:
        return None
    count = 0
    while f"{name}.{count}" in arrays and (n is None or count < n):
        count += 1
    if count == 0 or (n is not None and count < n):
        return None
    cols = [arrays[f"{name}.{i}"] for i in range(count)]
    if any(c.dtype.kind not in "fiub" for c in cols):
        return None
    return np.column_stack([c.astype(np.float64) for c in cols])


def _unwrap(angle: np.ndarray) -> np.ndarray:
    """np.unwrap over the finite samples only (a NaN would spoil everything after it)."""
    out = np.array(angle, dtype=np.float64)
    ok = np.isfinite(out)
    out[ok] = np.unwrap(out[ok])
    return out


def _headings_deg(t_actual: np.ndarray | None, actual: np.ndarray | None, t_desired: np.ndarray | None,
                  desired: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Actual and desired heading in degrees, each unwrapped, the desired one moved by whole turns onto the
    actual one's branch (median offset over their common times), and both by whole turns so that the first
    actual heading reads as a compass heading in [0, 360)."""
    two_pi = 2 * np.pi
    a = None if actual is None else _unwrap(actual)
    d = None if desired is None else _unwrap(desired)
    if a is not None and d is not None:
        ok_a, ok_d = np.isfinite(a), np.isfinite(d)
        if ok_a.sum() >= 1 and ok_d.sum() >= 1:
            a_at_d = np.interp(t_desired[ok_d], t_actual[ok_a], a[ok_a])
            d = d + two_pi * np.round(np.median(a_at_d - d[ok_d]) / two_pi)
    first = next((x[np.isfinite(x)][0] for x in (a, d) if x is not None and np.isfinite(x).any()), None)
    if first is not None:
        shift = two_pi * np.floor(first / two_pi)
        a = None if a is None else a - shift
        d = None if d is None else d - shift
    return (None if a is None else np.degrees(a)), (None if d is None else np.degrees(d))


def _no_data(ax, what: str) -> None:
    ax.text(0.5, 0.5, f"no data\n({what})", ha="center", va="center", transform=ax.transAxes, color="0.45")
    ax.set_xticks([])
    ax.set_yticks([])


def field_figures(recording, path: str | Path, title: str | None = None) -> Path:
    """The paper's field-trial figures from a recording, on one sheet: desired against actual north, east and
    heading over time (``/control/reference`` p_d, ``/state/estimate`` p), the tracking error
    e_p = Rᵀ(ψ)(p − p_d) (EQUATIONS.md §3), the thrust asked of each thruster (``/motors/command`` tau_N), the
    adaptive drag estimates d̂ (19) with the coefficient names of :data:`asvops.core.model.DRAG_NAMES`, and the
    track on a local map (north up, east right, equal scales).

    Time is seconds since the recording's first message (the loop and the plan count time differently; log
    time is common to every topic); a dotted line marks the start of the plan. A panel whose topic is missing or
    empty says "no data" instead. ``title`` defaults to the mission, profile and start time of the metadata."""
    from asvops.core.model import DRAG_NAMES
    from asvops.recording import topics as T
    from asvops.recording.export import TIME_COLUMN, topic_arrays

    present = recording.topics()

    def read(topic: str) -> dict[str, np.ndarray] | None:
        return topic_arrays(recording, topic) if present.get(topic, ("", 0))[1] > 0 else None

    est, ref, trk, cmd, plan = (read(t) for t in (T.STATE_ESTIMATE, T.CONTROL_REFERENCE, T.CONTROL_TRACKING,
                                                   T.MOTORS_COMMAND, T.RUN_PLAN))
    p, p_d = _vectors(est, "p", 3), _vectors(ref, "p_d", 3)
    t_p = None if p is None else est[TIME_COLUMN]
    t_d = None if p_d is None else ref[TIME_COLUMN]
    e_p, d_hat = _vectors(trk, "e_p", 3), _vectors(trk, "d_hat")
    tau = _vectors(cmd, "tau_N")
    t_plan = float(plan[TIME_COLUMN][0]) if plan is not None else None
    start, end = getattr(recording, "start_ns", None), getattr(recording, "end_ns", None)
    t_end = (end - start) / 1e9 if start is not None and end is not None else 0.0

    plt = _pyplot()
    fig = plt.figure(figsize=(14, 14))
    grid = fig.add_gridspec(4, 2)
    ax_map = fig.add_subplot(grid[0:2, 1])
    timed = {"north": fig.add_subplot(grid[0, 0]), "east": fig.add_subplot(grid[1, 0]),
             "heading": fig.add_subplot(grid[2, 0]), "error": fig.add_subplot(grid[3, 0]),
             "thrust": fig.add_subplot(grid[2, 1]), "drag": fig.add_subplot(grid[3, 1])}

    def time_axis(ax, ylabel: str, name: str) -> None:
        ax.set_title(name)
        ax.set_ylabel(ylabel)
        ax.set_xlabel("t (s since the recording's first message)")
        if t_end > 0:
            ax.set_xlim(0.0, t_end)
        if t_plan is not None:  # named once, in the first panel
            ax.axvline(t_plan, ls=":", color="0.5", lw=1, label="plan start" if ax is timed["north"] else None)
        if ax.lines:
            ax.legend(fontsize="small", ncol=2 if len(ax.lines) <= 4 else 4)

    for k, axis in enumerate(("north", "east")):
        ax = timed[axis]
        if p_d is None and p is None:
            _no_data(ax, f"{T.CONTROL_REFERENCE}, {T.STATE_ESTIMATE}")
            continue
        if p_d is not None:
            ax.plot(t_d, p_d[:, k], "--", label="desired p_d")
        if p is not None:
            ax.plot(t_p, p[:, k], label="actual p")
        time_axis(ax, f"{axis} (m)", f"{axis}: desired and actual")

    ax = timed["heading"]
    if p_d is None and p is None:
        _no_data(ax, f"{T.CONTROL_REFERENCE}, {T.STATE_ESTIMATE}")
    else:
        psi, psi_d = _headings_deg(t_p, None if p is None else p[:, 2], t_d, None if p_d is None else p_d[:, 2])
        if psi_d is not None:
            ax.plot(t_d, psi_d, "--", label="desired ψ_d")
        if psi is not None:
            ax.plot(t_p, psi, label="actual ψ")
        time_axis(ax, "heading (°, clockwise from north)", "heading: desired and actual (unwrapped)")

    ax = timed["error"]
    if e_p is None:
        _no_data(ax, T.CONTROL_TRACKING)
    else:
        t = trk[TIME_COLUMN]
        ax.plot(t, e_p[:, 0] * 100, label="surge (cm)")
        ax.plot(t, e_p[:, 1] * 100, label="sway (cm)")
        ax.plot(t, np.degrees(e_p[:, 2]), label="heading (°)")
        ax.axhline(0.0, color="k", lw=0.5)
        time_axis(ax, "error", "tracking error e_p = Rᵀ(ψ)(p − p_d), body axes")

    ax = timed["thrust"]
    if tau is None:
        _no_data(ax, T.MOTORS_COMMAND)
    else:
        for i in range(tau.shape[1]):
            ax.plot(cmd[TIME_COLUMN], tau[:, i], lw=1, label=f"τ_{i + 1}")
        time_axis(ax, "thrust (N)", "thrust commanded per thruster")

    ax = timed["drag"]
    if d_hat is None:
        _no_data(ax, T.CONTROL_TRACKING)
    else:
        names = DRAG_NAMES if d_hat.shape[1] == len(DRAG_NAMES) else [f"d̂_{j}" for j in range(d_hat.shape[1])]
        for j, name in enumerate(names):
            ax.plot(trk[TIME_COLUMN], d_hat[:, j], lw=1, label=name)
        time_axis(ax, "coefficient (SI)", "adaptive drag estimates d̂ (19)")
        ax.legend(fontsize="small", ncol=5)

    ax = ax_map
    if p is None and p_d is None:
        _no_data(ax, f"{T.STATE_ESTIMATE}, {T.CONTROL_REFERENCE}")
    else:
        if p_d is not None:
            ax.plot(p_d[:, 1], p_d[:, 0], "--", label="reference")
        if p is not None:
            ax.plot(p[:, 1], p[:, 0], label="estimate")
        track = p if p is not None else p_d
        ok = np.all(np.isfinite(track[:, :2]), axis=1)
        if ok.any():
            first, last = track[ok][0], track[ok][-1]
            ax.plot(first[1], first[0], "o", color="tab:green", ms=8, label="start")
            ax.plot(last[1], last[0], "s", color="tab:red", ms=8, label="end")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3)
        ax.set_title("track: north up, east right")
        ax.legend(fontsize="small")

    if title is None:
        meta = getattr(recording, "metadata", {}) or {}
        parts = [meta.get(k) for k in ("mission", "profile", "start_time") if meta.get(k)]
        title = " · ".join(parts) if parts else Path(str(getattr(recording, "path", "recording"))).name
        if getattr(recording, "truncated", False):
            title += " (truncated recording)"
    fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path)


def reference_figure(times: np.ndarray, samples: dict[str, np.ndarray], title: str, path: str | Path) -> Path:
    """A planned reference over time: p_d, ṗ_d, p̈_d per axis, one column per planning method."""
    plt = _pyplot()
    methods = list(samples)
    fig, axes = plt.subplots(3, len(methods), figsize=(6 * len(methods), 9), squeeze=False)
    rows = (("pose: north m, east m, heading rad", 0), ("velocity", 3), ("acceleration", 6))
    for col, method in enumerate(methods):
        s = samples[method]
        for row, (label, off) in enumerate(rows):
            ax = axes[row, col]
            for k, axis in enumerate(("north", "east", "heading")):
                ax.plot(times[method], s[:, off + k], label=axis)
            ax.set_title(f"{method}: {label}")
            ax.set_xlabel("t (s)")
            ax.legend(fontsize="small")
    fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path)


def drag_fit_figure(fit, title: str, path: str | Path, *, speed_label: str = "speed u (m/s)",
                    force_label: str = "drag force (N)", linear_name: str = "X_u",
                    quadratic_name: str | None = "X_uu") -> Path:
    """Tow-tank data and both drag fits, like the paper's Fig. 14: the measured points (rows towed backwards
    shown mirrored, as they were fitted), the free quadratic a u² + b u + c and the physical model through the
    origin. ``fit`` is an :class:`asvops.core.drag.TowTankFit`."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    forward = ~fit.mirrored
    ax.plot(fit.speed[forward], fit.force[forward], "o", ms=4, label=f"measured ({int(forward.sum())})")
    if np.any(fit.mirrored):
        ax.plot(fit.speed[fit.mirrored], fit.force[fit.mirrored], "s", ms=4, mfc="none",
                label=f"measured at u < 0, mirrored ({int(fit.mirrored.sum())})")
    u = np.linspace(0.0, float(np.max(fit.speed)), 200)
    f, p = fit.free, fit.physical
    def signed(x: float) -> str:
        return f"{'−' if x < 0 else '+'} {abs(x):.3g}"

    ax.plot(u, f(u), "-", lw=2, label=f"free: {f.a:.3g} u² {signed(f.b)} u {signed(f.c)}  (R² {f.r2:.4f})")
    terms = f"{linear_name} = {p.linear:.3g}"
    if quadratic_name is not None and not p.fixed_quadratic:
        terms += f", {quadratic_name} = {p.quadratic:.3g}"
    ax.plot(u, p(u), "--", lw=2, label=f"physical: {terms}  (R² {p.r2:.4f})")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel(speed_label)
    ax.set_ylabel(force_label)
    ax.set_title(title)
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    return save(fig, path)
