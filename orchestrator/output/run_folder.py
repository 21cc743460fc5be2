"""One run per folder: a run's files are written into a temporary sibling folder that takes the
place of the run folder only when it is complete.

`replace_folder(folder)` is a context manager giving the temporary folder (`.<name>.<pid>.<hex>.tmp`
beside `folder`). When the block ends without an error the temporary folder becomes `folder` and
the previous one is removed; on an error or an interrupt the temporary folder is removed and the
previous folder stays as it was. So a re-run, a run with fewer output formats or an interrupted
run never leaves files of two runs in one folder. The swap is one `renameat2(RENAME_EXCHANGE)`
on Linux (atomic even under SIGKILL), two renames elsewhere; SIGINT and SIGTERM arriving during
the swap and the removal of the previous folder are held until both are done.

A folder is only ever replaced when it is a run folder: it holds `run.json` (written by
`write_run_record`), or only the files an earlier version wrote without one. Anything else is
refused with a message, so a scenario named like one of the user's own folders never deletes it.
"""

from __future__ import annotations

import ctypes
import datetime as dt
import hashlib
import json
import os
import re
import secrets
import shutil
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any

from ..errors import Heli3DoFError
from ..version import __version__

RECORD = "run.json"
#: The files of a run folder written before run.json existed (a folder of only these is replaced).
LEGACY_FILES = frozenset({"signals.csv", "signals.mat", "metrics.json", "run.png", "run.svg",
                          "scenario.toml"})
_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def is_run_folder(folder: Path) -> bool:
    """True for a folder a run made (it holds run.json, or only the files of an older version's run)."""
    names = {p.name for p in Path(folder).iterdir()}
    return RECORD in names or names <= LEGACY_FILES


@contextmanager
def replace_folder(folder: Path) -> Iterator[Path]:
    """Yield a new empty folder beside `folder`; on success it replaces `folder` (see the module)."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise Heli3DoFError(f"{folder} is a file, not a run folder; remove it or choose another --out")
    if folder.is_dir() and not is_run_folder(folder):
        raise Heli3DoFError(f"{folder} exists and holds files that are not a heli3dof run's (no {RECORD}); "
                            "it is not replaced: remove it, rename the scenario or choose another --out")
    make_folder(folder.parent)
    _remove_abandoned(folder)
    tmp = folder.with_name(f".{folder.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    old: Path | None = None
    tmp.mkdir()
    try:
        yield tmp
        # a signal held here is raised as the block ends: after the swap and after the previous
        # folder (now under the temporary name) is gone, so an interrupt leaves no half of it
        with _held_signals():
            old = _swap(tmp, folder)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        if old is None:  # not swapped: the temporary folder still holds the new files
            shutil.rmtree(tmp, ignore_errors=True)
        raise


def make_folder(folder: Path, what: str = "a folder for the results (--out)") -> Path:
    """`folder` and its parents created as needed; Heli3DoFError naming a file found on the way."""
    folder = Path(folder)
    for path in (folder, *folder.parents):
        if path.exists():
            if not path.is_dir():
                raise Heli3DoFError(f"{path} is a file, not a folder; allowed: {what}")
            break
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def write_run_record(folder: Path, name: str, scenario_file: Path | None,
                     extra: dict[str, Any] | None = None) -> Path:
    """`folder/run.json`: which scenario (name, file, SHA-256 of its bytes) and which heli3dof
    version made the folder, when (UTC), and the files beside it. Write it last."""
    file = Path(scenario_file).resolve() if scenario_file is not None else None
    record = {
        "scenario": name,
        "scenario_file": str(file) if file else None,
        "scenario_sha256": hashlib.sha256(file.read_bytes()).hexdigest() if file else None,
        "heli3dof_version": __version__,
        "written_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "files": sorted(p.name for p in Path(folder).iterdir() if p.name != RECORD),
        **(extra or {}),
    }
    path = Path(folder) / RECORD
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path


def _swap(new: Path, folder: Path) -> Path | None:
    """Put `new` in the place of `folder`; where the previous folder now is (to delete), or None."""
    if not folder.exists():
        os.rename(new, folder)
        return None
    if _exchange(new, folder):
        return new  # the temporary name now holds the previous folder
    old = new.with_name(new.name + ".old")
    os.rename(folder, old)
    try:
        os.rename(new, folder)
    except BaseException:
        os.rename(old, folder)
        raise
    return old


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2); False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    renameat2.restype = ctypes.c_int
    return int(renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)) == 0


@contextmanager
def _held_signals() -> Iterator[None]:
    """SIGINT and SIGTERM are noted, not acted on, inside the block; delivered again after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []

    def note(signum: int, frame: FrameType | None) -> None:
        received.append(signum)

    previous = {sig: signal.signal(sig, note) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for signum in dict.fromkeys(received):
            signal.raise_signal(signum)


def _remove_abandoned(folder: Path) -> None:
    """Remove temporary folders of `folder` left by processes that no longer run (killed hard)."""
    pattern = re.compile(rf"^\.{re.escape(folder.name)}\.(\d+)\.[0-9a-f]{{8}}\.tmp(\.old)?$")
    for path in folder.parent.glob(f".{folder.name}.*.tmp*"):
        match = pattern.match(path.name)
        if match is None or not path.is_dir():
            continue
        try:
            os.kill(int(match.group(1)), 0)
        except ProcessLookupError:
            shutil.rmtree(path, ignore_errors=True)
        except OSError:
            continue
