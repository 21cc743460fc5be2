"""A study's unit of work: a task (a few consecutive runs of the study), what it returns, the
workers' settings, and the deadline that bounds a run's time."""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # imported where used: `heli3dof --help` stays light
    pass


#: Statuses of a run. ok/diverged/error/failed come from the master; the others from the batch
#: (the store keeps a status as its index here: new ones go at the end).
STATUSES = ("ok", "diverged", "error", "exception", "timeout", "crashed", "failed")
#: Statuses that count as failures of the batch's machinery, of the plant or of a user's
#: controller (`failed`), not outcomes of the experiment (`diverged` is one).
FAILED = ("error", "exception", "timeout", "crashed", "failed")
#: Kept samples of one lockstep group, at most (bounds a worker's memory: ~0.6 kB per sample).
SAMPLE_BUDGET = 120_000
#: Seconds a hung worker gets beyond twice its task's total timeout before it is killed.
GRACE = 30.0


@dataclass(frozen=True)
class Task:
    """Runs for one worker call: (run index, key) pairs."""

    task_id: int
    items: tuple[tuple[int, str], ...]


@dataclass
class TaskResult:
    """The rows of a task's runs, the task's wall time and the worker's peak memory."""

    rows: list[dict[str, Any]]
    wall_time: float = 0.0
    pid: int = 0
    max_rss_kb: int = 0


@dataclass(frozen=True)
class Settings:
    """What a worker needs besides the study."""

    trace_dir: str | None = None     # folder for per-run traces ([output].traces)


class RunTimeout(BaseException):
    """Raised in a worker thread whose run exceeded its time (BaseException: nothing swallows it)."""


class Deadline:
    """`with Deadline(seconds) as d:` raises RunTimeout in this thread once `seconds` have passed
    (0: never), between Python bytecodes, in any thread (dask runs tasks in worker threads).
    `d.fired` tells afterwards whether the time ran out, also when the exception was caught
    on the way (by a plant FMU written in Python, which then reports an error). A hang inside
    native code is the process backend's business (it kills the worker). A time beyond what the
    platform's timers can wait (`threading.TIMEOUT_MAX`: about 49.7 days on Windows, 292 years on
    Linux) is no limit, as 0 is."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.fired = False
        self._active = False
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None
        self._tid = 0

    def _fire(self) -> None:
        with self._lock:
            if self._active:
                self.fired = True
                exc = ctypes.py_object(RunTimeout)
                ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(self._tid), exc)

    def __enter__(self) -> Deadline:
        if 0 < self.seconds <= threading.TIMEOUT_MAX:
            self._tid, self._active = threading.get_ident(), True
            self._timer = threading.Timer(self.seconds, self._fire)
            self._timer.daemon = True
            self._timer.start()
        return self

    def __exit__(self, *exc: object) -> None:
        with self._lock:
            self._active = False
            if self.fired:  # clear it if it is still pending
                ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(self._tid), None)
        if self._timer is not None:
            self._timer.cancel()


#: What a backend calls when a task is done: (the task, its rows).
Done = Callable[[Task, TaskResult], None]
