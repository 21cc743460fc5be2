"""The wheel carries what a checkout builds on first use: the plant FMUs (every platform whose
toolchain is present where the wheel is made) and the native kernel of this platform, so that
the wheel installs and runs without a C compiler or CMake. `python -m build` (or `pip wheel .`)
makes it; the sdist holds the sources only and builds them when a wheel is made from it.

The metadata is in pyproject.toml; this file only adds the build step and marks the wheel as
one of this platform (its binaries are ctypes libraries: any Python 3, no ABI tag).
An editable install (`pip install -e .`, `make`) skips the step: a checkout builds into build/.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

from setuptools import Distribution, setup
from setuptools.command.bdist_wheel import bdist_wheel
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent

#: Run with the source tree imported as `heli3dof` (its folder is orchestrator/): builds both
#: FMUs into argv[1] and the native kernel as argv[2], with heli3dof's own build code.
BUILD = """
import importlib.util, sys
from pathlib import Path
root = Path(sys.argv[3])
spec = importlib.util.spec_from_file_location(
    "heli3dof", root / "orchestrator" / "__init__.py", submodule_search_locations=[str(root / "orchestrator")])
module = importlib.util.module_from_spec(spec)
sys.modules["heli3dof"] = module
spec.loader.exec_module(module)
from heli3dof.errors import Heli3DoFError
from heli3dof.fmu.build import build_fmus
from heli3dof.fmu.platforms import select
from heli3dof.sim.native import build_library
try:
    platforms, skipped = select(None)
    build_fmus(Path(sys.argv[1]), platforms=platforms)
    build_library(Path(sys.argv[2]), Path(sys.argv[1]).parent / "native-cmake")
except Heli3DoFError as exc:
    sys.exit(f"heli3dof: making the wheel compiles the plant FMUs and the native kernel "
             f"(a C compiler and CMake): {exc}")
print(f"heli3dof: the FMUs carry {', '.join(p.name for p in platforms)}", file=sys.stderr)
for name, reason in skipped.items():
    print(f"heli3dof: skipped {name}: {reason}", file=sys.stderr)
"""


class BuildWithBinaries(build_py):
    """build_py, then the FMUs into heli3dof/_data/fmu/ and the kernel into heli3dof/sim/native/."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        package = Path(self.build_lib) / "heli3dof"
        with tempfile.TemporaryDirectory(prefix="heli3dof-wheel-") as work:
            fmus = Path(work) / "fmu"
            env = {**os.environ, "HELI3DOF_BUILD": str(Path(work) / "build")}
            subprocess.run([sys.executable, "-c", BUILD, str(fmus), str(package / "sim" / "native" /
                            "libheli_lockstep.so"), str(ROOT)], check=True, env=env)
            target = package / "_data" / "fmu"
            target.mkdir(parents=True, exist_ok=True)
            for fmu in sorted(fmus.glob("*.fmu")):
                fmu.replace(target / fmu.name)


class WithBinaries(Distribution):
    """The package holds binaries: installed into platlib, in a wheel of this platform."""

    def has_ext_modules(self) -> bool:
        return True


class PlatformWheel(bdist_wheel):
    """A wheel for this platform, for any Python 3 (the binaries are loaded with ctypes: no
    Python ABI)."""

    def get_tag(self) -> tuple[str, str, str]:
        return "py3", "none", super().get_tag()[2]


setup(distclass=WithBinaries, cmdclass={"build_py": BuildWithBinaries, "bdist_wheel": PlatformWheel})
