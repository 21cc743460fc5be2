"""Plant FMUs built by other tools, for plant-swapping studies.

`build_python_plant` packages `models/third_party/pythonfmu_heli.py` (HeliPy: the contract's
equations written independently in Python, own integrator, own variable names, one extra
parameter) as an FMI 2.0 Co-Simulation FMU with PythonFMU (the optional extra
`heli3dof[thirdparty]`). It runs inside the importing Python process, so it loads wherever the
orchestrator runs. `ensure_python_plant` builds it into `build/third_party/` when it is missing
or older than its script. `PYTHON_PLANT_VARIABLES` is the `[plant.variables]` map that fits it
to the plant interface.

Built at test or demo time, never committed: `python -m heli3dof.fmu.third_party [--out DIR]`.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

from ..errors import FMUError
from ..paths import BUILD, MODELS

SCRIPT = MODELS / "third_party" / "pythonfmu_heli.py"
OUT = BUILD / "third_party"
NAME = "HeliPy.fmu"

#: Contract name -> HeliPy variable name (the `[plant.variables]` of a scenario using it).
PYTHON_PLANT_VARIABLES: dict[str, str] = {
    "V_f": "u_front", "V_b": "u_back", "w_d": "tau_wind", "w_p": "tau_pitch", "w_t": "tau_travel",
    "elevation": "eps", "pitch": "rho", "travel": "lam",
    "elevation_rate": "eps_dot", "pitch_rate": "rho_dot", "travel_rate": "lam_dot",
    "g": "gravity", "K_t": "thrust_gain", "M_f": "mass_front", "M_b": "mass_back", "M_w": "mass_counter",
    "L_a": "arm_body", "L_h": "arm_rotor", "L_w": "arm_counter", "V_max": "volt_limit", "tau_m": "motor_lag",
    "b_e": "fric_elev", "b_p": "fric_pitch", "b_t": "fric_travel",
    "eps0": "eps_start", "rho0": "rho_start", "lambda0": "lam_start",
}


def build_python_plant(out: Path = OUT, drag_travel: float = 0.0, name: str = NAME) -> Path:
    """Package HeliPy into `out/name` (atomically) and return its path; `drag_travel` is the default
    of the extra parameter (N m s^2/rad^2; 0 gives the contract's plant)."""
    try:
        from pythonfmu import FmuBuilder
    except ImportError:
        raise FMUError("building the PythonFMU plant needs the optional extra: "
                       "pip install 'heli3dof[thirdparty]' (pythonfmu)") from None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    target = out / name
    newargs = {"drag_travel": float(drag_travel)} if drag_travel != 0.0 else None
    with tempfile.TemporaryDirectory(prefix="heli3dof-pythonfmu-") as tmp:
        script = Path(tmp) / SCRIPT.name  # a private copy: the builder imports it as a module
        shutil.copy2(SCRIPT, script)
        built = FmuBuilder.build_FMU(script, dest=Path(tmp) / name, newargs=newargs)
        sys.modules.pop(SCRIPT.stem, None)
        if str(Path(tmp)) in sys.path:
            sys.path.remove(str(Path(tmp)))
        staged = out / f".{name}.{os.getpid()}.tmp"
        shutil.copyfile(built, staged)
        os.replace(staged, target)
    return target


def ensure_python_plant(out: Path = OUT) -> Path:
    """The HeliPy FMU in `out`, built when missing or older than its script."""
    target = Path(out) / NAME
    if not target.is_file() or target.stat().st_mtime < SCRIPT.stat().st_mtime:
        build_python_plant(out)
    return target


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m heli3dof.fmu.third_party", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(OUT), help=f"output folder (default: {OUT})")
    parser.add_argument("--drag-travel", type=float, default=0.0,
                        help="default of the extra parameter drag_travel, N m s^2/rad^2 (default 0)")
    args = parser.parse_args(argv)
    print(build_python_plant(Path(args.out), args.drag_travel))
    return 0


if __name__ == "__main__":
    sys.exit(main())
