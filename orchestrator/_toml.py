"""TOML reading on every supported Python (tomllib from 3.11, tomli before), and the one way
the project reads its TOML files: errors name the file and what is wrong."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from .errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = ["read_toml", "tomllib"]


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """The content of a TOML file; ConfigError for a missing, unreadable or invalid one.

    `what` names the kind of file in the message, e.g. "scenario file (.toml)"."""
    file = Path(path)
    if not file.is_file():
        raise ConfigError(file, "file", str(file), f"an existing {what}")
    try:
        with open(file, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(file, "file", "(unparsable)", f"valid TOML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(file, "file", "(not UTF-8)", f"a UTF-8 TOML file ({exc})") from None
    except OSError as exc:
        raise ConfigError(file, "file", str(file), f"a readable {what} ({exc.strerror})") from None
