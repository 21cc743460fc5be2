"""Where a batch's tasks run: in this process (`InlineBackend`) or on worker processes
(`ProcessBackend`: forked on Linux while this process has no other thread, else spawned; a dead
or hung worker replaced and its runs retried alone); `heli3dof.studies.batch.run_batch` picks one."""

from __future__ import annotations

import contextlib
import math
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..errors import Heli3DoFError
from .tasks import GRACE, Done, Settings, Task, TaskResult
from .worker import exception_text, failure_row, forget_inherited_state, run_task

if TYPE_CHECKING:  # imported where used: `heli3dof --help` stays light
    from ..config.study import Study


BACKENDS = ("process", "dask")
#: Dask: tasks, and runs, per dask task at most.
PER_SUBMIT = 2
RUNS_PER_SUBMIT = 32
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def failed_rows(study: Study, task: Task, status: str, message: str) -> TaskResult:
    rows = []
    for index, key in task.items:
        spec = study.run(index)
        rows.append({"key": key, "run_id": spec.run_id, "inputs": spec.inputs,
                     **failure_row(status, message)})
    return TaskResult(rows)


def single_run_tasks(task: Task, next_id: Callable[[], int]) -> list[Task]:
    return [Task(next_id(), (item,)) for item in task.items]


class InlineBackend:
    """Everything in this process, one task after the other (`workers=0`)."""

    name = "inline"
    workers = 0

    def __init__(self, study: Study, settings: Settings) -> None:
        self.study, self.settings = study, settings

    def __enter__(self) -> InlineBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def run(self, tasks: Iterable[Task], done: Done) -> None:
        for task in tasks:
            done(task, run_task(self.study, task.items, self.settings))


def _quick_exit() -> None:
    """End a worker told to stop: the FMU folders it extracted are removed, then out at once,
    without the interpreter's teardown of every module (about a second of the batch's wall time
    per worker on a loaded machine; the results are already sent)."""
    from ..sim.plant import remove_extracted

    remove_extracted()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(0)


def _worker_main(conn: Any, study: Study, settings: Settings, forked: bool = False) -> None:
    """A pool worker: tasks in, results out, until told to stop or the main process goes away.
    It says when it is ready (its imports done, those of a task too: they are most of its
    start-up, paid while the main process prepares the batch). Ctrl-C is the
    main process's to handle (it stops the workers): a worker ignores it, so that an interrupt
    never becomes a run's recorded failure."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if forked:  # the main process's plant instances and designs are not this worker's
        forget_inherited_state()
    warm_up()
    try:
        conn.send(("ready", os.getpid()))
    except (BrokenPipeError, OSError):
        return
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            _quick_exit()
        try:
            result = run_task(study, task.items, settings)
        except Exception as exc:  # a bug: report it for every run of the task
            result = failed_rows(study, task, "exception", exception_text(exc))
        try:
            conn.send((task.task_id, result))
        except (BrokenPipeError, OSError):
            return


@dataclass
class _Slot:
    process: Any
    conn: Any
    task: Task | None = None
    started: float = 0.0
    count: int = 0
    ready: bool = False


@contextlib.contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Children inherit one BLAS/OpenMP thread each (as dask's nanny gives its workers)."""
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update({k: "1" for k in THREAD_ENV})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class ProcessBackend:
    """A pool of spawned worker processes, each with one task at a time; replaced after
    `recycle_after` tasks, killed past a task's hard deadline, replaced when it dies."""

    name = "process"

    def __init__(self, study: Study, settings: Settings, workers: int) -> None:
        import multiprocessing

        self.study, self.settings, self.workers = study, settings, max(1, workers)
        self.multiprocessing = multiprocessing
        self.slots: list[_Slot] = []
        self._ids = 10**9

    def _context(self) -> Any:
        """fork on Linux while this process has no other thread (a worker then starts with this
        process's imports done, in milliseconds instead of a fresh interpreter's ~0.3 s of CPU);
        else spawn (a progress bar's monitor thread, a user's threads: fork would copy their locks)."""
        if sys.platform == "linux" and threading.active_count() == 1:
            return self.multiprocessing.get_context("fork")
        return self.multiprocessing.get_context("spawn")

    def _start(self) -> _Slot:
        context = self._context()
        parent, child = context.Pipe()
        forked = context.get_start_method() == "fork"
        process = context.Process(target=_worker_main, args=(child, self.study, self.settings, forked),
                                  name="heli3dof-worker", daemon=True)
        with _single_threaded_children():
            process.start()
        child.close()
        return _Slot(process, parent)

    def start(self) -> ProcessBackend:
        """Start the workers without waiting for them: they import while this process prepares
        the batch (the FMUs, the run keys), so that their start-up is not paid after it."""
        if not self.slots:
            self.slots = [self._start() for _ in range(self.workers)]
        return self

    def __enter__(self) -> ProcessBackend:
        """Start the workers (unless `start` did) and wait until each is ready (so that `run`
        times computing only)."""
        self.start()
        for slot in self.slots:
            if not slot.conn.poll(300):
                raise Heli3DoFError("a batch worker process did not start within 300 s")
            try:
                slot.conn.recv()
            except (EOFError, OSError):
                self.__exit__()
                raise Heli3DoFError(f"a batch worker process died while starting (exit code "
                                    f"{slot.process.exitcode})") from None
            slot.ready = True
        return self

    def __exit__(self, *exc: object) -> None:
        for slot in self.slots:
            with contextlib.suppress(OSError, BrokenPipeError):
                slot.conn.send(None)
        for slot in self.slots:
            slot.process.join(timeout=5)
            if slot.process.is_alive():
                slot.process.kill()
                slot.process.join()
            slot.conn.close()
        self.slots = []

    def _replace(self, slot: _Slot, kill: bool) -> _Slot:
        if kill and slot.process.is_alive():
            slot.process.kill()
        elif not kill:
            with contextlib.suppress(OSError, BrokenPipeError):
                slot.conn.send(None)
        slot.process.join(timeout=10)
        if slot.process.is_alive():
            slot.process.kill()
            slot.process.join()
        slot.conn.close()
        fresh = self._start()
        self.slots[self.slots.index(slot)] = fresh
        return fresh

    def _next_id(self) -> int:
        self._ids += 1
        return self._ids

    @staticmethod
    def _died(slot: _Slot) -> str:
        slot.process.join(timeout=5)
        return f"the worker process died while running it (exit code {slot.process.exitcode})"

    def _hard_deadline(self, task: Task) -> float:
        timeout = self.study.batch.timeout
        return math.inf if timeout <= 0 else 2.0 * timeout * len(task.items) + GRACE

    def run(self, tasks: Iterable[Task], done: Done) -> None:
        from multiprocessing.connection import wait

        pending = iter(tasks)
        retry: deque[Task] = deque()
        exhausted = False

        def next_task() -> Task | None:
            nonlocal exhausted
            if retry:
                return retry.popleft()
            if exhausted:
                return None
            task = next(pending, None)
            exhausted = task is None
            return task

        def lost(slot: _Slot, status: str, message: str) -> None:
            task = slot.task
            assert task is not None
            slot.task = None
            if len(task.items) > 1:
                retry.extend(single_run_tasks(task, self._next_id))
            else:
                done(task, failed_rows(self.study, task, status, message))

        while True:
            for slot in list(self.slots):
                if slot.task is None:
                    task = next_task()
                    if task is None:
                        break
                    try:
                        slot.conn.send(task)
                    except (BrokenPipeError, OSError):
                        retry.appendleft(task)
                        self._replace(slot, kill=True)
                        continue
                    slot.task, slot.started = task, time.monotonic()
            busy = [s for s in self.slots if s.task is not None]
            if not busy:
                if not retry and exhausted:
                    return
                continue
            ready = wait([s.conn for s in busy] + [s.process.sentinel for s in busy], timeout=1.0)
            now = time.monotonic()
            for slot in busy:
                if slot.conn in ready:
                    try:
                        task_id, result = slot.conn.recv()
                    except (EOFError, OSError):
                        lost(slot, "crashed", self._died(slot))
                        self._replace(slot, kill=True)
                        continue
                    if task_id == "ready":  # a replacement worker has started
                        slot.ready = True
                        continue
                    task = slot.task
                    assert task is not None and task.task_id == task_id
                    slot.task = None
                    slot.count += 1
                    done(task, result)
                    if slot.count >= self.study.batch.recycle_after:
                        self._replace(slot, kill=False)
                elif slot.process.sentinel in ready:
                    lost(slot, "crashed", self._died(slot))
                    self._replace(slot, kill=True)
                elif slot.task is not None and now - slot.started > self._hard_deadline(slot.task):
                    limit = self._hard_deadline(slot.task)
                    lost(slot, "timeout", f"no result within {limit:g} s: the worker was stopped (the plant "
                                          "did not return)")
                    self._replace(slot, kill=True)


def warm_up() -> int:
    """Import what a task needs (most of a worker's start-up)."""
    import heli3dof.config.scenario_schema  # noqa: F401
    import heli3dof.experiment.build  # noqa: F401
    import heli3dof.output.recording  # noqa: F401
    import heli3dof.sim.master  # noqa: F401

    return os.getpid()
