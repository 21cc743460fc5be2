"""A user's controller class named by a scenario (`controller.entry`): imported from a file
("/abs/path/pid.py:PID") or a module ("my_lab.controllers:PID") and built with `controller.args`.
Only called once the user has allowed the scenario's code to run (`--allow-code`)."""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import ConfigError

#: Modules imported from files, by path: a file is executed once per process.
_FILES: dict[str, Any] = {}


def load_class(entry: str, where: object) -> Any:
    """The class (or factory) named by `entry`; ConfigError naming the file and the name when it
    does not import or has no such attribute."""
    module_name, _, name = entry.rpartition(":")
    try:
        if module_name.endswith(".py"):
            module = _FILES.get(module_name)
            if module is None:
                path = Path(module_name)
                unique = f"heli3dof_user_{len(_FILES)}_{path.stem}"
                spec = importlib.util.spec_from_file_location(unique, path)
                if spec is None or spec.loader is None:
                    raise ImportError(f"cannot load {path}")
                module = importlib.util.module_from_spec(spec)
                sys.modules[spec.name] = module  # dataclasses and pickling look the module up
                spec.loader.exec_module(module)
                _FILES[module_name] = module
        else:
            module = importlib.import_module(module_name)
    except Exception as exc:  # the user's code may raise anything while it is imported
        raise ConfigError(where, "controller.entry", entry,
                          f"a module or .py file that imports ({type(exc).__name__}: {exc})") from None
    cls = getattr(module, name, None)
    if cls is None or not callable(cls):
        raise ConfigError(where, "controller.entry", entry,
                          f"a class of {module_name} ({Path(module_name).name} has no class {name!r})")
    return cls


def build_instance(entry: str, args: Mapping[str, Any], where: object) -> Any:
    """`entry`'s class built with `args` as keyword arguments."""
    cls = load_class(entry, where)
    try:
        return cls(**dict(args))
    except Exception as exc:
        raise ConfigError(where, "controller.args", dict(args),
                          f"keyword arguments that {getattr(cls, '__name__', entry)}(...) accepts "
                          f"({type(exc).__name__}: {exc})") from None
