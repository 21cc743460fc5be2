"""Where the project's folders are.

From a source checkout (`pip install -e .`, or running in the tree) everything is in the tree:
`fmu_src/`, `models/`, `scenarios/`, and builds go to `build/`. A regular `pip install .` carries
`fmu_src/`, `models/` and `scenarios/` inside the package (`heli3dof/_data/`) and builds into a
per-user cache folder (`$HELI3DOF_BUILD`, default `~/.cache/heli3dof/build`), since site-packages
may not be writable. A wheel (`python -m build`) carries the built FMUs (`heli3dof/_data/fmu/`)
and the native kernel besides: it needs neither a C compiler nor CMake.
"""

import os
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
#: True when running from the source tree (editable install or checkout).
IN_TREE = (PACKAGE.parent / "fmu_src" / "variables.toml").is_file()
#: The folder holding fmu_src/, models/ and scenarios/.
ROOT = PACKAGE.parent if IN_TREE else PACKAGE / "_data"
FMU_SRC = ROOT / "fmu_src"
MODELS = ROOT / "models"
SCENARIOS = ROOT / "scenarios"
if "HELI3DOF_BUILD" in os.environ:
    BUILD = Path(os.environ["HELI3DOF_BUILD"]).resolve()
elif IN_TREE:
    BUILD = ROOT / "build"
else:
    BUILD = Path.home() / ".cache" / "heli3dof" / "build"
FMU_BUILD = BUILD / "fmu"
#: the FMUs a wheel carries (`python -m build` builds them into it; a checkout has none)
FMU_SHIPPED = PACKAGE / "_data" / "fmu"
RESULTS = Path("results").resolve() if not IN_TREE else ROOT / "results"
