"""Dotted keys of a scenario or study (`plant.overrides.K_t`, `disturbance[0].value`): parsing,
getting and setting them in the TOML data, merging partial scenarios, and the keys whose values
are paths (relative to the file that gives them)."""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..model.params import available_sets
from .table import MISSING

#: `plant.fmu` values that name our FMUs rather than a file (heli3dof.sim.plant.BUILTIN agrees).
BUILTIN_FMUS = ("builtin", "builtin-fmi3")
#: Study-level name of the independently built PythonFMU plant (built on first use).
HELIPY = "helipy"
#: Keys whose values are paths, relative to the file that gives them (or the names above, or
#: the names of parameter sets).
PATH_KEYS = ("plant.fmu", "plant.parameters", "design.parameters", "controller.file", "controller.entry")
_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


def parse_key(key: str) -> list[tuple[str, int | None]]:
    """`disturbance[0].value` -> [("disturbance", 0), ("value", None)]; ValueError if malformed."""
    out: list[tuple[str, int | None]] = []
    for part in key.split("."):
        m = _SEGMENT.match(part)
        if not m:
            raise ValueError(f"'{part}' is not a key name (letters, digits, '_', optionally [index])")
        out.append((m.group(1), int(m.group(2)) if m.group(2) is not None else None))
    return out


def _walk(data: dict[str, Any], key: str, create: bool) -> tuple[Any, str | int]:
    """The container holding the last segment of `key`, and the last segment's name or index."""
    parts = parse_key(key)
    node: Any = data
    for n, (name, index) in enumerate(parts):
        last = n == len(parts) - 1
        if not isinstance(node, dict):
            raise KeyError(f"'{'.'.join(p for p, _ in parts[:n])}' is not a table")
        if index is None:
            if last:
                return node, name
            if name not in node:
                if not create:
                    raise KeyError(f"no key '{name}'")
                node[name] = {}
            node = node[name]
        else:
            entries = node.get(name)
            if not isinstance(entries, list) or index >= len(entries):
                count = len(entries) if isinstance(entries, list) else 0
                raise KeyError(f"the scenario has {count} [[{name}]] entries, no [{index}]")
            if last:
                return entries, index
            node = entries[index]
    raise KeyError("empty key")  # pragma: no cover - parse_key never returns nothing


def set_key(data: dict[str, Any], key: str, value: Any) -> None:
    """Set a dotted key (`plant.overrides.K_t`, `disturbance[0].value`), creating tables."""
    node, last = _walk(data, key, create=True)
    node[last] = value


def get_key(data: dict[str, Any], key: str, default: Any = MISSING) -> Any:
    try:
        node, last = _walk(data, key, create=False)
        return node[last]
    except (KeyError, IndexError):
        if default is MISSING:
            raise
        return default


def merge(data: dict[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """Merge a partial scenario into `data`: tables merge key by key, anything else is replaced."""
    for key, value in changes.items():
        if isinstance(value, Mapping) and isinstance(data.get(key), dict):
            merge(data[key], value)
        else:
            data[key] = copy.deepcopy(value)
    return data


def resolve_path_value(key: str, value: Any, here: Path) -> Any:
    """Paths given in the study are relative to the study file: make them absolute."""
    if key == "controller.entry":  # "file.py:Class" (a path) or "module:Class" (not a path)
        file, sep, name = value.rpartition(":") if isinstance(value, str) else ("", "", "")
        if not sep or not file.endswith(".py") or Path(file).is_absolute():
            return value
        return f"{(here / file).resolve()}:{name}"
    if not isinstance(value, str) or not value or Path(value).is_absolute():
        return value
    if key == "plant.fmu":
        if value in BUILTIN_FMUS:
            return value
        if value == HELIPY:
            from ..fmu.third_party import ensure_python_plant

            return str(ensure_python_plant())
    elif value in available_sets():
        return value
    return str((here / value).resolve())
