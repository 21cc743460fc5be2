"""A batch's results on disk: one JSON-lines part per finished task, written atomically, found
again by run key (what makes a batch resumable), and the summary in run order."""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .tasks import FAILED, STATUSES

if TYPE_CHECKING:  # imported where used: `heli3dof --help` stays light
    pass


SUMMARY = "summary.csv"
PARTS = "parts"


class ResultStore:
    """The rows on disk (`parts/*.jsonl`), indexed by run key: where each row is (file, offset) and
    its status, not the row itself, so memory grows by ~0.25 kB per run whatever the metrics."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder) / PARTS
        self.folder.mkdir(parents=True, exist_ok=True)
        self.files: list[Path] = []
        self.index: dict[str, tuple[int, int, int]] = {}   # key -> (file, offset, status code)
        self._rank: dict[str, tuple[bool, int]] = {}
        self._open: dict[int, Any] = {}
        for path in sorted(self.folder.glob("*.jsonl")):
            if path.name.startswith("."):
                with contextlib.suppress(OSError):  # a temporary file of a killed batch
                    path.unlink()
                continue
            self._add(path)
        self._rank.clear()

    def _add(self, path: Path, lines: Sequence[bytes] | None = None) -> None:
        """Index the rows of a part file; of two rows of one key, the better (not failed, newer)."""
        number = len(self.files)
        self.files.append(path)
        if lines is None:
            with open(path, "rb") as f:
                lines = f.readlines()
        mtime = path.stat().st_mtime_ns
        offset = 0
        for line in lines:
            try:
                row = json.loads(line)
                key, status = str(row["key"]), str(row["status"])
            except (ValueError, KeyError, TypeError):
                offset += len(line)
                continue
            rank = (status not in FAILED, mtime)
            if key not in self.index or rank >= self._rank.get(key, rank):
                code = STATUSES.index(status) if status in STATUSES else len(STATUSES)
                self.index[key] = (number, offset, code)
                self._rank[key] = rank
            offset += len(line)

    def status(self, key: str) -> str | None:
        entry = self.index.get(key)
        if entry is None:
            return None
        return STATUSES[entry[2]] if entry[2] < len(STATUSES) else "unknown"

    def row(self, key: str) -> dict[str, Any] | None:
        entry = self.index.get(key)
        if entry is None:
            return None
        number, offset, _ = entry
        f = self._open.get(number)
        if f is None:
            if len(self._open) >= 8:
                self._open.pop(next(iter(self._open))).close()
            f = self._open[number] = open(self.files[number], "rb")  # closed by close()
        f.seek(offset)
        return dict(json.loads(f.readline()))

    def close(self) -> None:
        for f in self._open.values():
            f.close()
        self._open.clear()

    def write(self, first_run: int, rows: Sequence[dict[str, Any]]) -> Path:
        from ..atomic import atomic_file

        lines = [(json.dumps(_plain(row), sort_keys=True, allow_nan=False) + "\n").encode() for row in rows]
        digest = hashlib.sha256("\n".join(r["key"] for r in rows).encode()).hexdigest()[:12]
        path = self.folder / f"{first_run:07d}-{digest}.jsonl"
        with atomic_file(path, "wb") as f:
            for line in lines:
                f.write(line)
        for key in [r["key"] for r in rows]:  # a retried run's new row wins
            self._rank.pop(key, None)
            self.index.pop(key, None)
        self._add(path, lines)
        for key in [r["key"] for r in rows]:
            self._rank.pop(key, None)
        return path


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        return _plain(value.item())
    return value
