"""heli3dof: a 3DoF helicopter plant FMU driven by a Python co-simulation orchestrator.

The Python API (docs/api.md)::

    import heli3dof
    r = heli3dof.run("scenarios/paper-exact.toml", set={"disturbance.0.value": 0.3})
    r["elevation"], r.time, r.units, r.metrics, r.to_pandas(), r.save("results")
    d = heli3dof.design("scenarios/paper-exact.toml")   # d.K (u = +K x_e, the paper's sign), d.poles
    d.to_ss().servo_loop, d.margins()

Installed and imported as `heli3dof` (the source folder is orchestrator/). The submodules
`heli3dof.design`, `.batch` and `.identify` are reached with `from heli3dof.design import ...`
(the package attributes of those names are the API functions).
"""

from __future__ import annotations

import sys as _sys
import types as _types

__version__ = "0.1.0"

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

#: API functions with the names of submodules: the first import of such a submodule would rebind
#: the package's attribute to the module; the package's class keeps the function.
_FUNCTIONS = ("design", "batch", "identify")


class _Package(_types.ModuleType):
    """The package module, whose API functions keep their names (see _FUNCTIONS)."""

    def __setattr__(self, name: str, value: object) -> None:
        if name in _FUNCTIONS and isinstance(value, _types.ModuleType) and callable(self.__dict__.get(name)):
            return
        super().__setattr__(name, value)


_sys.modules[__name__].__class__ = _Package

from .api import Result, batch, build_fmu, design, identify, load_scenario, load_study, run  # noqa: E402
from .design import Design  # noqa: E402
from .errors import ConfigError, DesignError, FMUError, Heli3DoFError  # noqa: E402
from .scenario import Scenario  # noqa: E402
