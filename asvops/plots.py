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
