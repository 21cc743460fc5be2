"""Where a run's samples go while the master runs: the `Recorder` interface (the file recorders of
`heli3dof.output.recording` stream to disk) and `MemoryRecorder`, which keeps them in an array of
plain pages (`fresh_array`)."""

from __future__ import annotations

import mmap
from typing import Protocol

import numpy as np

from .loop import SIGNALS, Result


class Recorder(Protocol):
    """Where a run's samples go (`heli3dof.output.recording`): the master hands over every sample
    of a run, in order, in chunks; the recorder keeps what it wants (in memory, on disk)."""

    def add(self, start: int, rows: np.ndarray) -> None:
        """Samples `start, start + 1, ...` as rows of the columns of SIGNALS (a reused buffer:
        copy what is kept)."""
        ...

    def finish(self, status: str, message: str) -> Result:
        """The run has ended (status, message of Result): the Result, with what was kept."""
        ...

    # A recorder may say `wants_samples = False` (it keeps none): the master then skips them.
    # It may offer its own rows (`MemoryRecorder.rows_for`, then `commit` of how many were
    # written): the master then writes the samples there instead of calling `add`.


#: B: recorded arrays from this size on get their own memory map
FRESH_MAP_BYTES = 4 << 20


def fresh_array(shape: tuple[int, int]) -> np.ndarray:
    """An uninitialised float64 array; a large one in its own private anonymous memory map. numpy
    asks the kernel for transparent huge pages on large arrays (madvise), and on a machine whose
    huge pages are defragmented on demand (a VM's, typically) a first write then costs ~1.4 us
    per 248-byte row instead of ~0.09 with plain pages: more than the loop itself
    (benchmarks: fresh_memory_64)."""
    size = 8 * shape[0] * shape[1]
    if size < FRESH_MAP_BYTES:
        return np.empty(shape)
    memory = mmap.mmap(-1, size, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)  # not shared: no shmem
    return np.frombuffer(memory, dtype=np.float64).reshape(shape)


class MemoryRecorder:
    """Keeps every `every`-th sample and the last of `n` (sample indices from 0) in memory."""

    def __init__(self, n: int, every: int = 1) -> None:
        self.n, self.every = n, max(1, int(every))
        self.data: np.ndarray | None = None  # allocated at the first sample: every row kept
        self.count = 0

    def _allocate(self) -> np.ndarray:
        if self.data is None:
            kept = (self.n - 1) // self.every + 1 + (1 if (self.n - 1) % self.every else 0)
            self.data = fresh_array((kept, len(SIGNALS)))
        return self.data

    def rows_for(self, start: int, m: int) -> np.ndarray | None:
        """Where samples start ... start + m - 1 go when every one is kept (the master writes them
        there itself, saving a copy, then says with `commit` how many it wrote); None otherwise
        (then `add`)."""
        if self.every > 1:
            return None
        return self._allocate()[self.count:self.count + m]

    def commit(self, m: int) -> None:
        """The master has written m samples into the rows of `rows_for`."""
        self.count += max(0, m)

    def add(self, start: int, rows: np.ndarray) -> None:
        self._allocate()
        assert self.data is not None
        if self.every > 1:
            index = np.arange(start, start + len(rows))
            rows = rows[(index % self.every == 0) | (index == self.n - 1)]
        self.data[self.count:self.count + len(rows)] = rows
        self.count += len(rows)

    def finish(self, status: str, message: str) -> Result:
        data = np.zeros((0, len(SIGNALS))) if self.data is None else self.data[:self.count]
        self.data = None
        return Result(data, status, message)


