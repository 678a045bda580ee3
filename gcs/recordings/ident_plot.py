"""Figure 9 of the thesis for an identification: measured against modelled states."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cagetrack.ident import Identification, modelled_response


def plot_identification(ident: Identification, path: str | Path) -> None:
    """Write a PNG: heave, pitch rate, pitch and depth, measured and modelled (Figure 9).

    Uses matplotlib's Agg backend (no display needed).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = modelled_response(ident)
    t = r["t_s"]
    panels = [
        ("w_meas", "w_model", 1.0, "heave w (m/s)"),
        ("q_meas", "q_model", 1.0, "pitch rate q (rad/s)"),
        ("theta_meas", "theta_model", 180.0 / np.pi, "pitch theta (deg)"),
        ("depth_meas", "depth_model", 1.0, "depth z (m)"),
    ]
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 10), sharex=True)
    for ax, (meas, model, scale, label) in zip(axes, panels, strict=True):
        ax.plot(t, r[meas] * scale, lw=0.6, label="measured")
        ax.plot(t, r[model] * scale, lw=1.2, label="modelled")
        ax.set_ylabel(label)
        ax.grid(True)
    axes[0].set_title(f"Identification ({ident.method}): measured vs modelled vehicle")
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time (s)")
    axes[-1].invert_yaxis()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
