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
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from .._toml import tomllib
from ..errors import ConfigError
from .keys import PATH_KEYS, parse_key, set_key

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


def from_working_folder(changes: Mapping[str, Any], keys: Iterable[str] = PATH_KEYS) -> dict[str, Any]:
    """`changes` with the file paths among the values of `keys` (`plant.fmu=colleague.fmu`,
    `plant.parameters=sets/mine.toml`) made absolute against the working folder: a path typed on
    the command line, or handed to the API, is where the user is, not beside the scenario file.
    Names (`builtin`, `helipy`, `nominal`) stay as they are."""
    wanted = {normalise_key(k) for k in keys}
    out = dict(changes)
    for raw, value in changes.items():
        if normalise_key(raw) not in wanted or not isinstance(value, str) or not value:
            continue
        if not Path(value).is_absolute() and (Path(value).suffix in (".fmu", ".toml") or os.sep in value
                                              or "/" in value):
            out[raw] = str((Path.cwd() / value).resolve())
    return out


def covers(changed: str, key: str) -> bool:
    """A change of `changed` sets `key` (the key itself or a key below it)."""
    return key == changed or key.startswith(changed + ".") or key.startswith(changed + "[")


def tied_to(allowed: str, changes: Mapping[str, Any]) -> dict[str, Any]:
    """The changes whose key a rule names in its `allowed` text ("a multiple of
    controller.sample_time"): a key the user did not write fails because of one they did."""
    out = {}
    for raw, value in changes.items():
        key = normalise_key(raw)
        if re.search(rf"(?<![\w.\[]){re.escape(key)}(?![\w\[])", allowed):
            out[key] = value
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
