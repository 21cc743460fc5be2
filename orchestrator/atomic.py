"""Files that appear whole or not at all: each is written under a temporary name in its own folder
(created with the umask's permissions), then renamed over the target (`os.replace`); on an error
the temporary file is removed and the target is left as it was."""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any


def temporary_file(path: Path) -> tuple[int, str]:
    """A new file beside `path` with the same extension, created with the umask's permissions
    (tempfile.mkstemp would make it private, and the rename would keep that)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(100):
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.{secrets.token_hex(4)}.tmp{path.suffix}")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), str(tmp)
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {path}")


@contextmanager
def atomic_file(path: Path, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file beside `path`; on success it replaces `path`, on error it is removed."""
    fd, tmp = temporary_file(Path(path))
    try:
        with os.fdopen(fd, mode) as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write(path: Path, write: Callable[[str], None]) -> None:
    """Call `write(tmp_path)` for a temporary path beside `path`, then rename it to `path`.

    For writers that want a file name (e.g. matplotlib's `savefig`). The temporary name keeps
    the extension of `path`.
    """
    path = Path(path)
    fd, tmp = temporary_file(path)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
