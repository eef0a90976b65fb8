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
