"""heli3dof: a 3DoF helicopter plant FMU driven by a Python co-simulation orchestrator.

The Python API (docs/api.md)::

    import heli3dof
    r = heli3dof.run("scenarios/paper-exact.toml", set={"disturbance.0.value": 0.3})
    r["elevation"], r.time, r.units, r.metrics, r.to_pandas(), r.save("results")
    d = heli3dof.design("scenarios/paper-exact.toml")   # d.K (u = +K x_e, the paper's sign), d.poles
    d.to_ss().servo_loop, d.margins()

Installed and imported as `heli3dof` (the source folder is orchestrator/). Its subpackages, in
the order the data flows (each imports only those before it; README, "What is here"): `model`
(variable table, parameter sets, equations), `fmu` (building and reading the FMU), `controller`
(LQ servo and observer design), `blocks` (the discrete-time blocks), `sim` (the master loop, its
native kernel, the plant handle), `config` (scenario and study files), `output` (result files,
run folders, figures, SSP), `experiment` (a scenario's loop and its run), `studies` (batches) and
`identification`; `api` and `cli` on top.
"""

from __future__ import annotations

import sys as _sys

from .version import __version__

# One copy of the package: it is `heli3dof` (the folder orchestrator/ is its source). Imported a
# second time under the folder's name (from the checkout's root), its classes and caches would
# be distinct from the first copy's.
for _name in ("heli3dof", "orchestrator"):
    _other = _sys.modules.get(_name)
    if _name != __name__ and _other is not None and getattr(_other, "__file__", None) == __file__:
        raise ImportError(f"this package is already imported as '{_name}'; import it as 'heli3dof' only "
                          "(the folder orchestrator/ is the package heli3dof)")

__all__ = [
    "ConfigError", "Design", "DesignError", "FMUError", "Heli3DoFError", "Result", "Scenario", "__version__",
    "batch", "build_fmu", "design", "identify", "load_scenario", "load_study", "run",
]

from .api import Result, batch, build_fmu, design, identify, load_scenario, load_study, run  # noqa: E402
from .config.scenario import Scenario  # noqa: E402
from .controller.design import Design  # noqa: E402
from .errors import ConfigError, DesignError, FMUError, Heli3DoFError  # noqa: E402
