"""Changes to a scenario or study given as dotted keys: `--set KEY=VALUE` and `set={...}` in Python.

A key is a dotted path of the file's schema (`stop_time`, `observer.poles`,
`plant.overrides.K_t`); an entry of an array of tables is named by its index, as
`disturbance.0.value` or `disturbance[0].value`. A value on the command line is parsed as a TOML
value (`0.3`, `true`, `[-8, -9]`, `"text"`); a bare word that is not TOML (`quanser-catalog`) is
taken as a string. The changed content is then validated like the file itself.
"""

from __future__ import annotations

import argparse
import copy
import re
from collections.abc import Iterable, Mapping
from typing import Any

from .._toml import tomllib
from ..errors import ConfigError
from .keys import parse_key, set_key

_INDEX = re.compile(r"\.(\d+)(?=\.|$)")


def normalise_key(key: str) -> str:
    """`disturbance.0.value` -> `disturbance[0].value` (the form of the validation messages)."""
    return _INDEX.sub(r"[\1]", key.strip())


def parse_value(text: str) -> Any:
    """A command-line value as TOML (`0.3`, `true`, `[1, 2]`, `"s"`, `{a = 1}`); else the text itself."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_assignments(items: Iterable[str], option: str = "--set") -> dict[str, Any]:
    """`["a.b=1", ...]` -> `{"a.b": 1}`; ConfigError for an item without `=` or a malformed key."""
    out: dict[str, Any] = {}
    for item in items:
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise ConfigError(option, item, item, "KEY=VALUE, KEY a dotted key of the file's schema "
                                                  "(e.g. disturbance.0.value=0.3)")
        out[key.strip()] = parse_value(text.strip())
    return out


def apply(data: Mapping[str, Any], changes: Mapping[str, Any], where: object = "--set") -> dict[str, Any]:
    """A deep copy of `data` with each dotted key of `changes` set (tables created as needed).

    ConfigError naming the key when it cannot be set (a malformed key, an index past the
    entries of an array of tables, a key below a value that is not a table)."""
    out = copy.deepcopy(dict(data))
    for raw, value in changes.items():
        key = normalise_key(raw)
        try:
            parse_key(key)
            set_key(out, key, copy.deepcopy(value))
        except (KeyError, ValueError) as exc:
            reason = exc.args[0] if exc.args else str(exc)
            raise ConfigError(where, key, value, f"a dotted key that fits the file ({reason})") from None
    return out


def describe(changes: Mapping[str, Any]) -> str:
    """`a.b=1, c='x'` for messages and file headers."""
    return ", ".join(f"{normalise_key(k)}={v!r}" for k, v in changes.items())


def add_set_argument(parser: argparse.ArgumentParser, schema: str) -> None:
    """The option `--set KEY=VALUE`, repeatable, of the commands `run`, `design` and `batch`."""
    parser.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                        help=f"change one key of the {schema} before it is validated, as if the file said "
                             "it: a dotted key (stop_time, observer.poles, disturbance.0.value, "
                             "plant.overrides.K_t), a TOML value (0.3, true, [-8, -9], \"text\"; a bare word "
                             "is a string); repeatable")
