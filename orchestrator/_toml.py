"""TOML reading on every supported Python (tomllib from 3.11, tomli before), and the one way
the project reads its TOML files: errors name the file and what is wrong."""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

from .errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = ["TOMLSyntaxError", "read_toml", "tomllib"]


class TOMLSyntaxError(ConfigError):
    """A file that is not valid TOML: `file:line:column: not valid TOML: <what TOML expected>`."""

    def __init__(self, file: Path, exc: Exception) -> None:
        text = str(exc)
        # tomllib: "Expected ']' at the end of a table declaration (at line 2, column 10)"
        where = re.search(r"\s*\(at line (\d+), column (\d+)\)\s*$", text)
        position = f":{where.group(1)}:{where.group(2)}" if where else ""
        what = text[:where.start()] if where else re.sub(r"\s*\(at end of document\)\s*$", "", text)
        if where is None and "end of document" in text:
            what += " (at the end of the file)"
        super().__init__(file, "file", "(not valid TOML)", what,
                         message=f"{file}{position}: not valid TOML: {what}")
        self.line = int(where.group(1)) if where else None
        self.column = int(where.group(2)) if where else None


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """The content of a TOML file; ConfigError for a missing, unreadable or invalid one.

    `what` names the kind of file in the message, e.g. "scenario file (.toml)"."""
    file = Path(path)
    if not file.is_file():
        problem = "a folder, not a file" if file.is_dir() else "no such file"
        raise ConfigError(file, "file", str(file), f"an existing {what}",
                          message=f"{file}: {problem}; allowed: an existing {what}")
    try:
        with open(file, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise TOMLSyntaxError(file, exc) from None
    except UnicodeDecodeError as exc:
        raise ConfigError(file, "file", "(not UTF-8)", f"a UTF-8 TOML file ({exc})") from None
    except OSError as exc:
        raise ConfigError(file, "file", str(file), f"a readable {what} ({exc.strerror})") from None
