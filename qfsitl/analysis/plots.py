"""PNG plots in the paper's style: reference dotted, ideal dashed, actual solid.

One figure per flat output (x, y, z, ψ) and an overview with all four. ``others`` adds runs
to compare (e.g. Fig. 2's run without the yaw compensator, dash-dotted). Under each position
axis a small panel shows the error against the ideal response (actual − ideal) in mm, where
the millimetres the main panel cannot show are visible.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from qfsitl.analysis.timeseries import Columns, columns_of

if TYPE_CHECKING:
    import matplotlib.pyplot as plt


def _pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend, imported when the first plot is drawn: a run
    that flies does not wait for it at start-up, and the plots' forked child and the parent
    import it side by side (``qfsitl.runtime.output.write_results``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot

    return matplotlib.pyplot

OUTPUTS = (("x", "x [m]", 1.0), ("y", "y [m]", 1.0), ("z", "z [m]", 1.0),
           ("psi", "ψ [deg]", 180.0 / np.pi))


def _fixed_margins(fig: plt.Figure, top_in: float = 0.35, hspace: float = 0.12) -> None:
    """Margins in inches instead of ``tight_layout``, which draws each figure once more to
    measure it: half the time of the plots, the time a run's files take after its flight."""
    h = fig.get_figheight()
    fig.subplots_adjust(left=0.1, right=0.98, top=1.0 - top_in / h, bottom=0.5 / h,
                        hspace=hspace)


def plotted_signals(rows: np.ndarray) -> np.ndarray:
    """Every curve ``plot_run`` draws, as columns (n × s) of rows laid out as ``COLUMNS``:
    actual, reference, ideal and actual − ideal of each output. A long run's plots are drawn
    from the rows holding each bucket's extremes of these (``qfsitl.analysis.decimate``)."""
    c = columns_of(rows)
    out = []
    for name, _, _ in OUTPUTS:
        out += [c[name], c[f"{name}_ref"]]
        if f"{name}_ideal" in c:
            out += [c[f"{name}_ideal"], c[name] - c[f"{name}_ideal"]]
    return np.column_stack(out)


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


def _has_error(cols: Columns, name: str) -> bool:
    return f"{name}_ideal" in cols


def _draw_error(ax: plt.Axes, cols: Columns, name: str, others: Mapping[str, Columns],
                label: str) -> None:
    """actual − ideal in mm; the y-range follows the main run (others may leave it)."""
    err_mm = (cols[name] - cols[f"{name}_ideal"]) * 1000.0
    ax.axhline(0.0, color="tab:blue", lw=0.8, ls="--")
    ax.plot(cols["t"], err_mm, "-", color="tab:red", lw=0.9, label=f"{label} − ideal")
    for (olabel, oc), color in zip(others.items(), ("tab:green", "tab:purple", "tab:orange"),
                                   strict=False):
        if f"{name}_ideal" in oc:
            ax.plot(oc["t"], (oc[name] - oc[f"{name}_ideal"]) * 1000.0, "-.", color=color,
                    lw=0.8, label=f"{olabel} − ideal")
    lim = float(np.max(np.abs(err_mm))) if err_mm.size else 1.0
    lim = max(lim * 1.15, 1.0)
    ax.set_ylim(-lim, lim)
    ax.set_ylabel("err [mm]", fontsize=8)
    ax.tick_params(labelsize=8)
    ax.grid(True, alpha=0.3)


def _clear_curves(*axes: plt.Axes) -> None:
    """Remove the curves and the legend of ``axes``, their limits to follow the next curves:
    x, y and z are drawn on one figure in turn, whose ticks (a quarter of a figure's
    drawing time) are made once, not once a figure; the PNGs are the same, pixel for pixel
    (``tests/test_plots.py``)."""
    for ax in axes:
        for line in list(ax.lines):
            line.remove()
        legend = ax.get_legend()
        if legend is not None:
            legend.remove()
        ax.relim()
        ax.set_autoscale_on(True)


def plot_file(out_dir: str | Path, name: str) -> Path:
    """Where ``plot_run`` writes the figure ``name`` (an output's, or ``overview``)."""
    return Path(out_dir) / f"{name}.png"


def plot_files(out_dir: str | Path) -> list[Path]:
    """Every figure ``plot_run`` writes, in its order: per axis, then the overview."""
    return [plot_file(out_dir, name) for name, _, _ in OUTPUTS] + [
        plot_file(out_dir, "overview")]


def plot_run(cols: Columns, out_dir: str | Path, *, title: str = "",
             others: Mapping[str, Columns] | None = None, label: str = "actual",
             per_axis: bool = True, overview: bool = True) -> list[Path]:
    """Write x.png, y.png, z.png, psi.png (unless not ``per_axis``) and overview.png (unless
    not ``overview``) into ``out_dir``."""
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    others = others or {}
    paths = []
    panels: tuple[Any, Any, Any] | None = None  # the figure x, y and z are drawn on in turn
    for name, ylabel, scale in OUTPUTS if per_axis else ():
        if _has_error(cols, name):
            if panels is None:
                fig, (ax, eax) = plt.subplots(2, 1, figsize=(8, 4.2), sharex=True,
                                              gridspec_kw={"height_ratios": [3, 1.2]})
                eax.set_xlabel("t [s]")
                _fixed_margins(fig)
                panels = fig, ax, eax
            else:
                fig, ax, eax = panels
                _clear_curves(ax, eax)
            _draw_error(eax, cols, name, others, label)
        else:
            fig, ax = plt.subplots(figsize=(8, 3.2))
            ax.set_xlabel("t [s]")
            _fixed_margins(fig)
        _draw(ax, cols, name, scale, others, label)
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title} — {name}" if title else name)
        ax.legend(loc="best", fontsize=8)
        p = plot_file(out, name)
        fig.savefig(p, dpi=110)
        if panels is None or fig is not panels[0]:
            plt.close(fig)
        paths.append(p)
    if panels is not None:
        plt.close(panels[0])
    if not overview:
        return paths
    ratios: list[float] = []
    for name, _, _ in OUTPUTS:
        ratios += [3.0, 1.2] if _has_error(cols, name) else [3.0]
    fig, axes = plt.subplots(len(ratios), 1, figsize=(9, 2.0 + 0.85 * sum(ratios)),
                             sharex=True, gridspec_kw={"height_ratios": ratios})
    i = 0
    for name, ylabel, scale in OUTPUTS:
        _draw(axes[i], cols, name, scale, others, label)
        axes[i].set_ylabel(ylabel)
        i += 1
        if _has_error(cols, name):
            _draw_error(axes[i], cols, name, others, label)
            i += 1
    axes[0].legend(loc="best", fontsize=8, ncol=4)
    axes[-1].set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    _fixed_margins(fig, top_in=0.6 if title else 0.3, hspace=0.25)
    p = plot_file(out, "overview")
    fig.savefig(p, dpi=100)
    plt.close(fig)
    paths.append(p)
    return paths


def plot_normalised(runs: Mapping[str, tuple[Columns, Mapping[str, float]]], path: str | Path,
                    *, title: str = "") -> Path:
    """Fig. 3's test of linearity: x, y, z of each run as (value − the reference's start) ÷
    the axis's amplitude, as ``qfsitl.compose.paper.normalised_mismatch`` measures them
    (``runs``: label → (columns, amplitude in m per axis)); a linearised loop draws one curve
    whatever the amplitude."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    styles = ("-", (0, (4, 2)), "-.")
    for ax, name in zip(axes, ("x", "y", "z"), strict=True):
        for i, (label, (cols, amps)) in enumerate(runs.items()):
            a = amps[name] or 1.0
            start = cols[f"{name}_ref"][0]
            if i == 0:
                ax.plot(cols["t"], (cols[f"{name}_ref"] - start) / a, ":", color="k", lw=1.2,
                        label="reference")
                ax.plot(cols["t"], (cols[f"{name}_ideal"] - start) / a, "--",
                        color="tab:blue", lw=1.2, label="ideal")
            ax.plot(cols["t"], (cols[name] - start) / a, linestyle=styles[i % len(styles)],
                    color=("tab:red", "tab:green", "tab:purple")[i % 3], lw=1.0,
                    label=f"{label} (÷ {a:g} m)")
        ax.set_ylabel(f"{name} ÷ amplitude")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8, ncol=2)
    axes[-1].set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
