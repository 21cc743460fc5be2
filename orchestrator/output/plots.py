"""Figures (matplotlib, PNG or SVG by the file's extension), written atomically.

Figures are made with matplotlib's object API (`Figure`, rendered by the Agg canvas), never
through pyplot: no global state, no display needed, nothing to close.

- `plot_run`: one run, three panels: angles with their references (rad), motor voltages, the
  compensation voltage and any voltage excitation (V), estimated and applied wind torque w_d (N m).
- `plot_estimates`, `plot_elevations`, `plot_front_voltage`: the paper-style comparisons of
  several runs on one axis: estimated disturbance (paper Fig. 3 and 5), elevation with and
  without compensation (Fig. 4 and 6), front motor voltage (Fig. 7).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib as mpl
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ..atomic import atomic_write
from ..sim.loop import Result

Runs = Sequence[tuple[str, Result]]

#: Colours of the runs in a comparison, in order (matplotlib's tab10, colour-blind friendly order).
COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#7f7f7f")
STYLE: Any = {"axes.grid": True, "grid.alpha": 0.35, "axes.spines.top": False, "axes.spines.right": False,
         "font.size": 10, "axes.titlesize": 11, "legend.fontsize": 9, "legend.framealpha": 0.9}


def save(fig: Figure, path: Path) -> Path:
    """Write the figure (format from the extension: .png at 150 dpi, .svg)."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    atomic_write(path, lambda tmp: fig.savefig(tmp, format=fmt, dpi=150))
    return path


def _finish(ax: Axes, ylabel: str, outside: bool = False) -> None:
    ax.set_ylabel(ylabel)
    if outside:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    else:
        ax.legend(loc="best")


def plot_run(result: Result, path: Path, title: str = "") -> Path:
    """The three panels of one run (angles, voltages, disturbance)."""
    t = result["time"]
    with mpl.rc_context(STYLE):
        fig = Figure(figsize=(10, 8), layout="constrained")
        axes = fig.subplots(3, 1, sharex=True)
        ax = axes[0]
        ax.plot(t, result["elevation"], color=COLOURS[0], label="elevation ε")
        ax.plot(t, result["elevation_ref"], color=COLOURS[0], ls="--", lw=1, label="ε reference")
        ax.plot(t, result["travel"], color=COLOURS[2], label="travel λ")
        ax.plot(t, result["travel_ref"], color=COLOURS[2], ls="--", lw=1, label="λ reference")
        ax.plot(t, result["pitch"], color=COLOURS[4], lw=1, label="pitch ρ")
        _finish(ax, "angle [rad]", outside=True)
        ax = axes[1]
        ax.plot(t, result["V_f"], color=COLOURS[0], label="front $V_f$")
        ax.plot(t, result["V_b"], color=COLOURS[1], ls="--", label="back $V_b$")
        ax.plot(t, result["V_comp"], color=COLOURS[2], lw=1, label="compensation (per motor)")
        if result["V_f_exc"].any() or result["V_b_exc"].any():
            ax.plot(t, result["V_f_exc"], color=COLOURS[3], lw=0.8, label="excitation, front")
            ax.plot(t, result["V_b_exc"], color=COLOURS[5], lw=0.8, ls="--", label="excitation, back")
        _finish(ax, "voltage [V]", outside=True)
        ax = axes[2]
        ax.plot(t, result["w_d"], color="0.3", ls="--", lw=1.2, label="applied $w_d$")
        ax.plot(t, result["w_d_est"], color=COLOURS[1], lw=1, label="estimated $\\hat{w}_d$")
        _finish(ax, "disturbance $w_d$ [N·m]", outside=True)
        axes[-1].set_xlabel("time [s]")
        status = "" if result.status == "ok" else f"  [{result.status}]"
        fig.suptitle((title or "run") + status)
        return save(fig, path)


#: Why the estimate and the voltages chatter (printed under those figures).
QUANTISATION_NOTE = ("The chatter in the estimate and the voltages is the encoders' quantisation "
                     "(4096 counts per revolution: 1.53 mrad steps on elevation and pitch) amplified by the "
                     "observer and servo gains; sensor.quantise = false removes it.")


def _comparison(runs: Runs, signal: str, path: Path, title: str, ylabel: str,
                applied: str | None = None, reference: str | None = None, note: str = "") -> Path:
    with mpl.rc_context(STYLE):
        fig = Figure(figsize=(8, 4.2), layout="constrained")
        ax = fig.subplots()
        if applied is not None and runs:
            _, first = runs[0]
            ax.plot(first["time"], first[applied], color="0.2", ls="--", lw=1.2, label="applied")
        if reference is not None and runs:
            _, first = runs[0]
            ax.plot(first["time"], first[reference], color="0.2", ls=":", lw=1.2, label="reference")
        for i, (label, r) in enumerate(runs):
            ax.plot(r["time"], r[signal], color=COLOURS[i % len(COLOURS)], lw=1.1, label=label)
        ax.set_xlabel("time [s]")
        ax.set_title(title)
        _finish(ax, ylabel)
        if note:
            fig.set_layout_engine("constrained", rect=(0.0, 0.06, 1.0, 0.94))
            fig.text(0.01, 0.01, note, fontsize=7.5, color="0.35", wrap=True)
        return save(fig, path)


def plot_estimates(runs: Runs, path: Path, title: str = "Estimated disturbance") -> Path:
    """Estimated w_d of several runs with the applied torque (paper Fig. 3 and 5)."""
    return _comparison(runs, "w_d_est", path, title, "estimated disturbance $\\hat{w}_d$ [N·m]",
                       applied="w_d", note=QUANTISATION_NOTE)


def plot_elevations(runs: Runs, path: Path, title: str = "Elevation angle") -> Path:
    """Elevation of several runs, e.g. with and without compensation (paper Fig. 4 and 6)."""
    return _comparison(runs, "elevation", path, title, "elevation ε [rad]", reference="elevation_ref")


def plot_front_voltage(runs: Runs, path: Path, title: str = "Front motor voltage") -> Path:
    """Front motor voltage V_f (after the amplifier limit) of several runs (paper Fig. 7)."""
    return _comparison(runs, "V_f", path, title, "front motor voltage $V_f$ [V]", note=QUANTISATION_NOTE)
