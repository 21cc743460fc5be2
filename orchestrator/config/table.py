"""A TOML table being read: typed getters whose errors name the file, the dotted key, the value
and what is allowed, and that refuse the keys nobody read (`done`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import ConfigError


class _Missing:
    def __repr__(self) -> str:
        return "(missing)"


MISSING: Any = _Missing()


def is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class Table:
    """One TOML table: typed getters that remember which keys were read; `done()` refuses the rest."""

    def __init__(self, file: Path, prefix: str, data: object, what: str = "a table") -> None:
        if not isinstance(data, dict):
            raise ConfigError(file, prefix.rstrip(".") or "file", data, what)
        self.file, self.prefix, self.data = file, prefix, data
        self.read: list[str] = []

    def key(self, name: str) -> str:
        return self.prefix + name

    def fail(self, name: str, value: object, allowed: str) -> ConfigError:
        return ConfigError(self.file, self.key(name), value, allowed)

    def has(self, name: str) -> bool:
        return name in self.data

    def tables(self, name: str, allowed: str = "") -> list[Table]:
        """The tables of an array of tables `[[name]]` (optional), each reading its keys as
        `name[i].key` under this table's prefix."""
        full = self.key(name)
        entries = self.raw(name, [], allowed or f"an array of tables [[{full}]]")
        if not isinstance(entries, list):
            raise self.fail(name, entries, f"an array of tables [[{full}]] (double brackets)")
        return [Table(self.file, f"{full}[{i}].", entry, f"a table of key = value ([[{full}]])")
                for i, entry in enumerate(entries)]

    def raw(self, name: str, default: Any, allowed: str) -> Any:
        self.read.append(name)
        if name in self.data:
            return self.data[name]
        if default is MISSING:
            raise self.fail(name, MISSING, f"required: {allowed}")
        return default

    def number(self, name: str, default: Any = MISSING, gt: float | None = None,
               ge: float | None = None, unit: str = "") -> float:
        bound = f" > {gt:g}" if gt is not None else f" >= {ge:g}" if ge is not None else ""
        allowed = f"a finite number{bound}{(' ' + unit) if unit else ''}"
        v = self.raw(name, default, allowed)
        if v is default:  # a default is valid as it is (math.inf: no limit)
            return float(v)
        if not is_number(v) or (gt is not None and not v > gt) or (ge is not None and not v >= ge):
            raise self.fail(name, v, allowed)
        return float(v)

    def integer(self, name: str, default: Any = MISSING, ge: int | None = None) -> int:
        allowed = "an integer" + (f" >= {ge}" if ge is not None else "")
        v = self.raw(name, default, allowed)
        if not isinstance(v, int) or isinstance(v, bool) or (ge is not None and v < ge):
            raise self.fail(name, v, allowed)
        return v

    def boolean(self, name: str, default: Any = MISSING) -> bool:
        v = self.raw(name, default, "true or false")
        if not isinstance(v, bool):
            raise self.fail(name, v, "true or false")
        return v

    def string(self, name: str, default: Any = MISSING, choices: Sequence[str] | None = None,
               allowed: str = "a string") -> str:
        if choices is not None:
            allowed = "one of " + ", ".join(f"'{c}'" for c in choices)
        v = self.raw(name, default, allowed)
        if not isinstance(v, str) or (choices is not None and v not in choices):
            raise self.fail(name, v, allowed)
        return v

    def numbers(self, name: str, default: Any = MISSING, length: int | None = None,
                ge: float | None = None, gt: float | None = None, unit: str = "") -> tuple[float, ...]:
        bound = f" > {gt:g}" if gt is not None else f" >= {ge:g}" if ge is not None else ""
        count = f"{length} " if length is not None else ""
        allowed = f"a list of {count}finite numbers{bound}{(' ' + unit) if unit else ''}"
        v = self.raw(name, default, allowed)
        if (not isinstance(v, (list, tuple)) or (length is not None and len(v) != length)
                or not all(is_number(x) for x in v)
                or (ge is not None and not all(x >= ge for x in v))
                or (gt is not None and not all(x > gt for x in v))):
            raise self.fail(name, v, allowed)
        return tuple(float(x) for x in v)

    def table(self, name: str) -> Table:
        self.read.append(name)
        return Table(self.file, self.key(name) + ".", self.data.get(name, {}),
                      f"a table [{self.key(name)}] of key = value")

    def done(self) -> None:
        """Refuse the keys nobody asked for."""
        for name, value in self.data.items():
            if name not in self.read:
                known = ", ".join(sorted(set(self.read))) or "(none)"
                where = f"[{self.prefix.rstrip('.')}]" if self.prefix else "the top level"
                raise self.fail(name, value, f"a known key of {where}: {known}")
