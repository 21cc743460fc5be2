"""A regular (not editable) install: the wheel built from the checkout carries everything a run
needs (the FMU sources, parameter sets, scenarios, the native kernel's sources and header), and
`heli3dof.run('scenarios/paper-exact.toml')` works from another folder with nothing but it."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_runs_the_paper_experiment_from_another_folder(tmp_path: Path) -> None:
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "-w", str(wheels), str(ROOT)], check=True, capture_output=True, timeout=300)
    (wheel,) = wheels.glob("heli3dof-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    # every module of the source folder (pyproject lists the subpackages by hand: this is the check)
    modules = {"heli3dof/" + p.relative_to(ROOT / "orchestrator").as_posix()
               for p in (ROOT / "orchestrator").rglob("*.py")}
    assert modules <= names, f"{wheel.name} lacks {sorted(modules - names)}"
    for needed in ("heli3dof/sim/native/kernel.c", "heli3dof/sim/native/lockstep.h",
                   "heli3dof/sim/native/CMakeLists.txt",
                   "heli3dof/_data/fmu_src/model.c", "heli3dof/_data/fmu_src/variables.toml",
                   "heli3dof/_data/models/nominal.toml", "heli3dof/_data/scenarios/paper-exact.toml"):
        assert needed in names, f"{wheel.name} lacks {needed}"
    assert not any(n.startswith("orchestrator/") for n in names)
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site),
                    str(wheel)], check=True, capture_output=True, timeout=300)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    # the installed copy comes first on the path (the development venv's dependencies after it)
    env = {**os.environ, "PYTHONPATH": str(site), "HELI3DOF_BUILD": str(tmp_path / "build")}
    code = ("import heli3dof; r = heli3dof.run('scenarios/paper-exact.toml'); "
            "print(heli3dof.__file__); print(r.status, r.metrics.elevation_dip)")
    out = subprocess.run([sys.executable, "-c", code], cwd=elsewhere, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    where, result = out.stdout.split("\n")[:2]
    assert Path(where).is_relative_to(site)
    status, dip = result.split()
    assert status == "ok" and abs(float(dip) - 0.0365) < 1e-3  # the paper experiment, exact compensation
