"""`heli3dof demo`: the main job of the README.

For now it builds the plant FMUs, prints the FMI 2 FMU's interface and runs a short open-loop
simulation with fmpy (hover voltage, then the paper's 0.647 N.m wind torque), writing a CSV and a
figure. The closed-loop paper experiment replaces it once the co-simulation master lands.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from fmpy import dump, simulate_fmu
from fmpy.util import write_csv

from .fmu_build import ensure_fmus
from .params import load_parameter_set


def run_demo(out: Path) -> None:
    """Build, describe and simulate the plant open loop; results into `out`."""
    out.mkdir(parents=True, exist_ok=True)
    fmus = ensure_fmus()
    dump(str(fmus[2]))
    u0 = load_parameter_set("nominal").u0
    signals = np.array([(0.0, u0, u0, 0.0, 0.0, 0.0), (1.0, u0, u0, 0.647, 0.0, 0.0),
                        (3.0, u0, u0, 0.647, 0.0, 0.0)],
                       dtype=[(n, float) for n in ("time", "V_f", "V_b", "w_d", "w_p", "w_t")])
    result = simulate_fmu(str(fmus[2]), stop_time=3.0, output_interval=0.01, input=signals,
                          output=["elevation", "pitch", "travel", "elevation_rate"])
    csv = out / "open_loop.csv"
    write_csv(str(csv), result)
    print(f"open loop, hover voltage {u0:.4f} V, 0.647 N.m wind torque from t = 1 s:")
    print(f"  elevation at 3 s: {result['elevation'][-1]:.4f} rad (falls without control)")
    print(f"  results: {csv}")
    _plot(result, out / "open_loop.png")


def _plot(result: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(result["time"], result["elevation"], label="elevation")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("angle [rad]")
    ax.set_title("Open loop: hover voltage, wind torque step at t = 1 s")
    ax.grid(True)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"  figure: {path}")
