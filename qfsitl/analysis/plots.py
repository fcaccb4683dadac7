"""PNG plots in the paper's style: reference dotted, ideal dashed, actual solid.

One figure per flat output (x, y, z, ψ) and an overview with all four. ``others`` adds runs
to compare (e.g. Fig. 2's run without the yaw compensator, dash-dotted).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from qfsitl.analysis.timeseries import Columns

OUTPUTS = (("x", "x [m]", 1.0), ("y", "y [m]", 1.0), ("z", "z [m]", 1.0),
           ("psi", "ψ [deg]", 180.0 / np.pi))


def _draw(ax: plt.Axes, cols: Columns, name: str, scale: float,
          others: Mapping[str, Columns], label: str) -> None:
    t = cols["t"]
    ax.plot(t, cols[f"{name}_ref"] * scale, ":", color="k", lw=1.2, label="reference")
    if f"{name}_ideal" in cols:
        ax.plot(t, cols[f"{name}_ideal"] * scale, "--", color="tab:blue", lw=1.2, label="ideal")
    ax.plot(t, cols[name] * scale, "-", color="tab:red", lw=1.0, label=label)
    for (olabel, oc), color in zip(others.items(), ("tab:green", "tab:purple", "tab:orange"),
                                   strict=False):
        ax.plot(oc["t"], oc[name] * scale, "-.", color=color, lw=1.0, label=olabel)
    ax.grid(True, alpha=0.3)


def plot_run(cols: Columns, out_dir: str | Path, *, title: str = "",
             others: Mapping[str, Columns] | None = None, label: str = "actual") -> list[Path]:
    """Write x.png, y.png, z.png, psi.png and overview.png into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    others = others or {}
    paths = []
    for name, ylabel, scale in OUTPUTS:
        fig, ax = plt.subplots(figsize=(8, 3.2))
        _draw(ax, cols, name, scale, others, label)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title} — {name}" if title else name)
        ax.legend(loc="best", fontsize=8)
        fig.tight_layout()
        p = out / f"{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for ax, (name, ylabel, scale) in zip(axes, OUTPUTS, strict=True):
        _draw(ax, cols, name, scale, others, label)
        ax.set_ylabel(ylabel)
    axes[0].legend(loc="best", fontsize=8, ncol=4)
    axes[-1].set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    p = out / "overview.png"
    fig.savefig(p, dpi=100)
    plt.close(fig)
    paths.append(p)
    return paths
