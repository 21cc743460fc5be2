"""heli3dof: a 3DoF helicopter plant FMU driven by a Python co-simulation orchestrator.

The Python API (docs/api.md)::

    import heli3dof
    r = heli3dof.run("scenarios/paper-exact.toml", set={"disturbance.0.value": 0.3})
    r["elevation"], r.time, r.units, r.metrics, r.to_pandas(), r.save("results")
    d = heli3dof.design("scenarios/paper-exact.toml")   # d.K (u = +K x_e, the paper's sign), d.poles
    d.to_ss().servo_loop, d.margins()

Installed and imported as `heli3dof` (the source folder is orchestrator/). Its subpackages, in
the order the data flows (each imports only those before it; docs/development.md): `model`
(variable table, parameter sets, equations), `fmu` (building and reading the FMU), `controller`
(LQ servo and observer design), `blocks` (the discrete-time blocks), `sim` (the master loop, its
native kernel, the plant handle), `config` (scenario and study files), `output` (result files,
run folders, figures, SSP), `experiment` (a scenario's loop and its run), `studies` (batches) and
`identification`; `api` and `cli` on top.
"""

from __future__ import annotations

import sys as _sys
import typing as _typing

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

from .errors import ConfigError, DesignError, FMUError, Heli3DoFError  # noqa: E402

#: The API's other names and the modules that hold them, imported on first use (PEP 562): the
#: command (`heli3dof --help`, a Ctrl-C while it starts) does not pay for numpy and the design
#: code before it needs them.
_LAZY = {"Result": "api", "batch": "api", "build_fmu": "api", "design": "api", "identify": "api",
         "load_scenario": "api", "load_study": "api", "run": "api", "Scenario": "config.scenario",
         "Design": "controller.design"}

if _typing.TYPE_CHECKING:
    from .api import Result, batch, build_fmu, design, identify, load_scenario, load_study, run
    from .config.scenario import Scenario
    from .controller.design import Design


def __getattr__(name: str) -> object:
    if name not in _LAZY:
        raise AttributeError(f"module 'heli3dof' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
