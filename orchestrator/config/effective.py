"""The effective scenario of a run as a TOML file: the file as given, or its content with the
`--set` changes applied and its paths made absolute (the run folder's `scenario.toml`)."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import TYPE_CHECKING

from .keys import set_key
from .overrides import describe

if TYPE_CHECKING:
    from .scenario import Scenario


def effective_toml(scenario: Scenario) -> bytes:
    """The scenario as a TOML file: the file's bytes when nothing was changed, else its content
    with the changes applied (paths made absolute), under a comment naming the file and changes."""
    import tomli_w

    from .keys import PATH_KEYS, get_key, resolve_path_value

    if scenario.file is not None and not scenario.changes:
        return Path(scenario.file).read_bytes()
    data = copy.deepcopy(dict(scenario.data))
    here = Path(scenario.file).parent if scenario.file is not None else Path.cwd()
    for key in PATH_KEYS:
        value = get_key(data, key, None)
        if value is not None:
            set_key(data, key, resolve_path_value(key, value, here))
    origin = str(scenario.file) if scenario.file is not None else "a scenario given as a dict"
    header = f"# the effective scenario: {origin}"
    if scenario.changes:
        header += f"\n# with --set {describe(scenario.changes)}"
    return (header + "\n\n" + tomli_w.dumps(data)).encode()
