"""Running a study: many runs on a local process pool or on Dask, streamed to disk, resumable.

`run_batch(study, out, workers, backend)` runs every run of a `Study` (heli3dof.config.study) that
has no result on disk yet and writes, into `out/<study name>/`:

- `parts/*.jsonl`: the results, one file per finished task (up to `batch.group_size` runs),
  each written atomically (temporary file, then rename). A killed batch loses at most the
  tasks in flight; run again, it computes only the runs whose result is missing. A run's
  result is found by its key: a hash of its scenario, its inputs, the plant FMU's bytes, the
  recording interval and the package version, so a changed study or a rebuilt FMU is
  recomputed and nothing stale is reused.
- `summary.csv` (and `summary.parquet` with pyarrow): one row per run, in run order
  (heli3dof.studies.report); figures; `batch.json` (counts, timing, peak memory);
  `traces/<run id>.csv|.mat` when `[output].traces` asks.

Execution: the runs are cut into tasks of up to `group_size` consecutive runs (from the run
list, deterministically); a worker builds each run's scenario, designs its controller (cached:
runs that share a design share it), takes a plant FMU instance from its pool (reused across
runs by `FMUPlant.configure`: new start values and reset, bitwise as a fresh instance) and
advances the runs that share sample time, stop time and controller structure together with
`heli3dof.sim.master.run_loops`. A run's numbers do not depend on its group (the master's
guarantee), so results depend only on the study, never on worker count, backend or order.

Failures are results: a run whose scenario is invalid (a drawn mass <= 0), whose FMU is
missing or refuses a step, that diverges, raises, or exceeds `batch.timeout` is recorded with
its status and message, and the batch goes on. A group that exceeds its time is rerun one run
at a time so that only the slow run is marked; a worker that dies or hangs in native code is
replaced and its runs are retried alone.

Backends: `process` (default): worker processes (forked on Linux while this process has no other
thread, else spawned), one thread each, replaced every
`batch.recycle_after` tasks (those of a fresh folder start, and import what a task needs, while
the main process prepares the batch); `dask`: dask.distributed (optional extra `heli3dof[dask]`), a
LocalCluster of worker processes or an existing scheduler (`scheduler="tcp://host:8786"`);
`workers=0` with `process` runs everything in this process (for debugging).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import hashlib
import json
import logging
import math
import os
import re
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError, FMUError, Heli3DoFError
from ..version import __version__

if TYPE_CHECKING:  # imported where used: `heli3dof --help` stays light
    from ..config.study import Study

BACKENDS = ("process", "dask")
#: Statuses of a run. ok/diverged/error come from the master; the others from the batch.
STATUSES = ("ok", "diverged", "error", "exception", "timeout", "crashed")
#: Statuses that count as failures of the batch's machinery or of the plant (not outcomes).
FAILED = ("error", "exception", "timeout", "crashed")
#: Kept samples of one lockstep group, at most (bounds a worker's memory: ~0.6 kB per sample).
SAMPLE_BUDGET = 120_000
#: Seconds a hung worker gets beyond twice its task's total timeout before it is killed.
GRACE = 30.0
#: Dask: tasks, and runs, per dask task at most.
PER_SUBMIT = 2
RUNS_PER_SUBMIT = 32
SUMMARY = "summary.csv"
PARTS = "parts"
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


# --- tasks and their results ----------------------------------------------------------------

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
    native code is the process backend's business (it kills the worker)."""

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
        if self.seconds and self.seconds > 0:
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


# --- the worker side ------------------------------------------------------------------------

class _WorkerState(threading.local):
    """Per worker thread: plant instances by (FMU, variable map), designed loops, resolved FMUs."""

    def __init__(self) -> None:
        self.plants: dict[tuple[str, str], list[Any]] = {}
        self.loops: dict[Any, Any] = {}
        self.fmus: dict[tuple[str, str], Path] = {}

    def fmu(self, spec: str, base: Path) -> Path:
        from ..sim.plant import resolve_fmu

        key = (spec, str(base))
        if key not in self.fmus:
            self.fmus[key] = resolve_fmu(spec, base)
        return self.fmus[key]

    def take(self, path: Path, variables: dict[str, str], parameters: dict[str, float],
             inputs: list[float], name: str) -> Any:
        """A plant instance configured for a run (reused when one is free)."""
        from ..sim.plant import FMUPlant

        free = self.plants.setdefault((str(path), json.dumps(variables, sort_keys=True)), [])
        if free:
            plant = free.pop()
            try:
                plant.configure(parameters, inputs)
                return plant
            except Heli3DoFError:
                plant.close()
                raise
        return FMUPlant(path, parameters, variable_map=variables, initial_inputs=inputs, instance_name=name)

    def give_back(self, plant: Any, reusable: bool, limit: int) -> None:
        free = self.plants.setdefault((str(plant.path), json.dumps(plant.variable_map, sort_keys=True)), [])
        if reusable and len(free) < limit:
            free.append(plant)
        else:
            plant.close()

    def loop(self, scenario: Any) -> tuple[Any, tuple[Any, ...]]:
        """The scenario's designed blocks and their structure (what lockstep runs must share),
        built once per distinct controller and signals."""
        from ..experiment.build import build_loop
        from ..sim.compiled import compile_loop

        key = _loop_key(scenario)
        if key not in self.loops:
            if len(self.loops) >= 64:
                self.loops.pop(next(iter(self.loops)))
            loop = build_loop(scenario)
            self.loops[key] = (loop, compile_loop(loop).structure())
        return self.loops[key]


_STATE = _WorkerState()


def _loop_key(s: Any) -> tuple[Any, ...]:
    """Everything `build_loop` reads: the design inputs and every signal, but of the plant only
    what the blocks use (amplifier limit V_max, and g and L_a for a clay mass). Runs that differ
    only in the plant share their blocks (they are not changed by a run: the master compiles them)."""
    c, p = s.controller, s.plant.parameters
    return (tuple(sorted(c.design_parameters.values.items())), c.allow_negative_hover, c.sample_time,
            c.method, c.Q, c.R, c.derivative_time_constant, s.observer, s.compensation, s.elevation,
            s.travel, s.disturbances, s.excitations, s.sensor, s.max_angle, s.max_rate, s.stop_time,
            p["V_max"], p["g"], p["L_a"])


def _failure(status: str, message: str) -> dict[str, Any]:
    return {"status": status, "message": message, "metrics": None}


def _exception_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _max_rss_kb() -> int:
    """Peak resident set of this process, kB: VmHWM of its own memory map (Linux). Not ru_maxrss,
    which a process started by vfork + exec inherits from its parent's peak."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:  # pragma: no cover - not Linux
        pass
    try:
        import resource

        return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    except (ImportError, OSError):  # pragma: no cover
        return 0


@dataclass
class _Prepared:
    """A run ready to simulate."""

    row: dict[str, Any]
    scenario: Any = None
    loop: Any = None
    record_every: int = 1
    group_key: tuple[Any, ...] = ()


def run_task(study: Study, items: Sequence[tuple[int, str]], settings: Settings = Settings()) -> TaskResult:
    """Run the given runs of the study (in this process) and return one row per run. Never raises
    for a run's failure: the row says what happened."""
    start = time.perf_counter()
    prepared = [_prepare(study, index, key) for index, key in items]
    groups: dict[tuple[Any, ...], list[_Prepared]] = {}
    for p in prepared:
        if p.loop is not None:
            groups.setdefault(p.group_key, []).append(p)
    for members in groups.values():
        kept = members[0].loop.n_samples // members[0].record_every + 1
        size = max(1, min(study.batch.group_size, SAMPLE_BUDGET // kept))
        for i in range(0, len(members), size):
            _simulate(study, members[i:i + size], settings)
    rows = [p.row for p in prepared]
    wall = time.perf_counter() - start
    for row in rows:
        row["wall_time"] = wall / max(1, len(rows))
    return TaskResult(rows, wall, os.getpid(), _max_rss_kb())


def _prepare(study: Study, index: int, key: str) -> _Prepared:
    try:
        spec = study.run(index)
    except Exception as exc:
        return _Prepared({"key": key, "inputs": {}, **_failure("exception", _exception_text(exc))})
    row: dict[str, Any] = {"key": key, "run_id": spec.run_id, "inputs": spec.inputs}
    p = _Prepared(row)
    try:
        p.scenario = study.scenario(spec)
        p.loop, structure = _STATE.loop(p.scenario)
        ts = p.scenario.controller.sample_time
        interval = study.batch.record_interval
        p.record_every = 1 if interval is None else max(1, round(interval / ts))
        p.group_key = (ts, p.loop.n_samples, structure, p.record_every)
    except ConfigError as exc:  # e.g. a drawn value out of range, a missing FMU: say it without the file
        row.update(_failure("error", f"{exc.key} = {exc.value!r}; allowed: {exc.allowed}"))
        p.loop = None
    except Heli3DoFError as exc:
        row.update(_failure("error", str(exc)))
        p.loop = None
    except Exception as exc:
        row.update(_failure("exception", _exception_text(exc)))
        p.loop = None
    return p


def _simulate(study: Study, members: list[_Prepared], settings: Settings) -> None:
    """Run members in lockstep (each within its time); on a timeout or an unexpected exception,
    again one by one so that the culprit alone is marked."""
    timeout = study.batch.timeout
    if len(members) > 1:
        d = Deadline(timeout * len(members))
        try:
            with d:
                _lockstep(study, members, settings)
            if not d.fired:
                return
        except (RunTimeout, Exception):
            pass
    for m in members:
        d = Deadline(timeout)
        try:
            with d:
                _lockstep(study, [m], settings)
        except RunTimeout:
            pass
        except Exception as exc:
            m.row.update(_failure("exception", _exception_text(exc)))
        if d.fired:
            m.row.update(_failure("timeout", f"no result within batch.timeout = {timeout:g} s"))


def _lockstep(study: Study, members: list[_Prepared], settings: Settings) -> None:
    from ..sim.master import run_loops

    plants: list[Any] = []
    ready: list[_Prepared] = []
    recorders: list[Any] = []
    try:
        for n, m in enumerate(members):
            s = m.scenario
            try:
                path = _STATE.fmu(s.plant.fmu, study.scenario_file.parent)
                params = s.plant.parameters
                plant = _STATE.take(path, dict(s.plant.variables), dict(params.values),
                                    [params.u0, params.u0, 0.0, 0.0, 0.0], f"plant{n}")
            except Heli3DoFError as exc:
                m.row.update(_failure("error", str(exc)))
                continue
            plants.append(plant)
            ready.append(m)
        if not ready:
            return
        recorders = [_recorder(study, m, settings) for m in ready]
        results = run_loops(plants, [m.loop for m in ready], record_every=ready[0].record_every,
                            recorders=recorders)
    except BaseException:
        for plant in plants:
            plant.close()
        for recorder in recorders:
            getattr(recorder, "abort", lambda: None)()
        raise
    for m, plant, result in zip(ready, plants, results, strict=True):
        metrics = result.metrics.to_dict()
        m.row.update({"status": result.status, "message": result.message,
                      "metrics": {k: v for k, v in metrics.items() if k not in ("status", "message")}})
        _STATE.give_back(plant, result.status != "error", study.batch.group_size)


def _recorder(study: Study, m: _Prepared, settings: Settings) -> Any:
    """What a run keeps: nothing (its metrics come from the master on the fly, from one sample
    per `record_interval`), or its traces (every `output.interval`, the output signals)
    streamed into the trace folder."""
    from ..output.recording import FileRecorder, SummaryRecorder

    if not (settings.trace_dir and study.output.traces):
        return SummaryRecorder()
    run_id = m.row["run_id"]
    return FileRecorder(Path(settings.trace_dir), study.output.traces, m.loop.n_samples,
                        m.scenario.output.every, m.scenario.output.signals, stem=run_id,
                        info={"run_id": run_id})


# --- backends ---------------------------------------------------------------------------------

Done = Callable[[Task, TaskResult], None]


def _failed_rows(study: Study, task: Task, status: str, message: str) -> TaskResult:
    rows = []
    for index, key in task.items:
        spec = study.run(index)
        rows.append({"key": key, "run_id": spec.run_id, "inputs": spec.inputs, **_failure(status, message)})
    return TaskResult(rows)


def _singles(task: Task, next_id: Callable[[], int]) -> list[Task]:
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
    """End a worker told to stop: its exit handlers (the extracted FMU folders are removed), then
    out at once, without the interpreter's teardown of every module (about a second of the
    batch's wall time per worker on a loaded machine; the results are already sent)."""
    import atexit

    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(0)


def _forget_parent() -> None:
    """In a forked worker: drop the exit handlers it inherited (they would remove the main
    process's extracted FMUs) and the main process's plant instances and designs (a worker builds
    its own; the inherited ones are kept referenced, never finalised here)."""
    import atexit

    global _STATE
    atexit._clear()
    _INHERITED.append(_STATE)
    _STATE = _WorkerState()


_INHERITED: list[Any] = []


def _worker_main(conn: Any, study: Study, settings: Settings, forked: bool = False) -> None:
    """A pool worker: tasks in, results out, until told to stop or the main process goes away.
    It says when it is ready (its imports done, those of a task too: they are most of its
    start-up, paid while the main process prepares the batch). Ctrl-C is the
    main process's to handle (it stops the workers): a worker ignores it, so that an interrupt
    never becomes a run's recorded failure."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if forked:
        _forget_parent()
    _warm_up()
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
            result = _failed_rows(study, task, "exception", _exception_text(exc))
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
                retry.extend(_singles(task, self._next_id))
            else:
                done(task, _failed_rows(self.study, task, status, message))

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


def _warm_up() -> int:
    """Import what a task needs (most of a worker's start-up)."""
    import heli3dof.config.scenario_schema  # noqa: F401
    import heli3dof.experiment.build  # noqa: F401
    import heli3dof.output.recording  # noqa: F401
    import heli3dof.sim.master  # noqa: F401

    return os.getpid()


class DaskBackend:
    """dask.distributed: a LocalCluster of `workers` processes (one thread each), or the cluster
    of an existing scheduler. Tasks in flight are bounded (twice the workers), so memory stays
    flat whatever the number of runs."""

    name = "dask"

    def __init__(self, study: Study, settings: Settings, workers: int, scheduler: str | None) -> None:
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise Heli3DoFError("the dask backend needs the optional extra: pip install 'heli3dof[dask]' "
                                "(dask and distributed)") from None
        self.study, self.settings, self.scheduler = study, settings, scheduler
        self.workers = max(1, workers)
        self.cluster: Any = None
        self.client: Any = None
        self._ids = 10**9

    def __enter__(self) -> DaskBackend:
        from distributed import Client, LocalCluster

        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout="20s")
            except OSError as exc:
                raise Heli3DoFError(f"cannot reach the dask scheduler {self.scheduler}: {exc}") from None
            self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        else:
            import dask

            # As the process pool's workers: no statistical profiler (it samples every thread's
            # stack every 10 ms, taking the GIL from the runs), and glibc's own malloc tuning:
            # dask's nanny sets MALLOC_TRIM_THRESHOLD_, which also fixes the mmap threshold, so
            # every large array of a lockstep group is mapped and page-faulted afresh per task.
            with dask.config.set({"distributed.worker.profile.enabled": False,
                                  "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
                self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                            dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
            self.client.wait_for_workers(self.workers, timeout=300)
        self.client.run(_warm_up)  # the imports, on every worker, before `run` is timed
        return self

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self.client = self.cluster = None

    def _next_id(self) -> int:
        self._ids += 1
        return self._ids

    def run(self, tasks: Iterable[Task], done: Done) -> None:
        from distributed import as_completed

        study = self.client.scatter(self.study, broadcast=True, hash=False)
        pending = iter(tasks)
        retry: deque[Task] = deque()
        flight: dict[Any, list[Task]] = {}
        completed = as_completed()

        def submit() -> bool:
            """One dask task for up to PER_SUBMIT tasks (a dask task costs ~25 ms of scheduler and
            worker time on top of the runs: fewer, larger ones keep that small)."""
            pack: list[Task] = [retry.popleft()] if retry else []  # a retried run goes alone
            while not retry and len(pack) < PER_SUBMIT and sum(len(t.items) for t in pack) < RUNS_PER_SUBMIT:
                task = next(pending, None)
                if task is None:
                    break
                pack.append(task)
            if not pack:
                return False
            future = self.client.submit(run_tasks, study, [t.items for t in pack], self.settings, pure=False)
            flight[future] = pack
            completed.add(future)
            return True

        for _ in range(2 * self.workers):
            if not submit():
                break
        for future in completed:
            pack = flight.pop(future)
            try:
                results = future.result()
            except Exception as exc:  # the worker died (KilledWorker) or the cluster failed
                for task in pack:
                    if len(task.items) > 1:
                        retry.extend(_singles(task, self._next_id))
                    elif len(pack) > 1:
                        retry.append(task)  # perhaps another task of the pack killed the worker
                    else:
                        done(task, _failed_rows(self.study, task, "crashed",
                                                f"the dask task failed: {_exception_text(exc)}"))
            else:
                for task, result in zip(pack, results, strict=True):
                    done(task, result)
            future.release()
            while len(flight) < 2 * self.workers and submit():
                pass


def run_tasks(study: Study, tasks: Sequence[Sequence[tuple[int, str]]],
              settings: Settings) -> list[TaskResult]:
    """Several tasks in one call (the dask backend's unit of work)."""
    return [run_task(study, items, settings) for items in tasks]


# --- results on disk ------------------------------------------------------------------------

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


# --- the batch --------------------------------------------------------------------------------

@dataclass
class BatchOutcome:
    """What a batch did: counts by status, runs computed now, time, peak memory."""

    folder: Path
    runs: int
    computed: int
    reused: int
    statuses: dict[str, int]
    elapsed: float
    backend: str
    workers: int
    peak_rss_main_mb: float
    peak_rss_workers_mb: dict[int, float] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)
    compute_time: float = 0.0        # s: running the tasks, without starting the workers
    task_size: int = 0               # runs per task, at most (`task_size`)
    tasks: int = 0                   # tasks computed
    worker_busy_s: dict[int, float] = field(default_factory=dict)  # pid -> s spent in tasks
    worker_tasks: dict[int, int] = field(default_factory=dict)     # pid -> tasks done
    #: distinct failure reasons (`failure_reason`): (status, reason) -> (count, first run id, its
    #: message), in order of first sight
    failures: dict[tuple[str, str], tuple[int, str, str]] = field(default_factory=dict)

    @property
    def compute_runs_per_second(self) -> float:
        return self.computed / self.compute_time if self.compute_time > 0 else 0.0

    @property
    def failed(self) -> int:
        return sum(self.statuses.get(s, 0) for s in FAILED)

    @property
    def utilisation(self) -> float:
        """Time the workers spent in tasks over workers x compute time (1: every worker always busy)."""
        slots = self.workers * self.compute_time
        return sum(self.worker_busy_s.values()) / slots if slots > 0 else 0.0

    @property
    def runs_per_second(self) -> float:
        return self.computed / self.elapsed if self.elapsed > 0 else 0.0


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def prepare(study: Study) -> dict[int, str]:
    """Before any run: build what workers would otherwise race to build (the FMUs, the native
    lockstep helper), refuse plant FMUs that do not fit the plant interface (every problem
    listed), and return the digest of each cell's FMU ('missing' when it has none: those runs fail)."""
    from fmpy import read_model_description

    from ..sim.native import library
    from ..sim.plant import REQUIRED_INPUTS, check_interface, resolve_fmu

    library()
    digests: dict[str, str] = {}
    base = study.scenario_file.parent
    for spec, variables, cell in study.fmus():
        try:
            path = resolve_fmu(spec, base)
        except FMUError:
            digests[spec] = "missing"
            continue
        where = f"{study.file}: plant FMU {path} (first used by {study.cell_label(cell)})"
        try:
            md = read_model_description(str(path))
        except Exception as exc:
            raise FMUError(f"{where} is not a readable FMU: {exc}") from None
        check_interface(md, variables, REQUIRED_INPUTS, where)
        digests[spec] = _sha256(path)
    cells: dict[int, str] = {}
    for cell in range(study.n_cells):
        spec = study.cell_data(cell).get("plant", {}).get("fmu", "builtin")
        cells[cell] = digests.get(spec, "missing")
    return cells


def run_key(study: Study, index: int, fmu_digests: dict[int, str]) -> str:
    """The key of run `index`: what its result depends on, hashed."""
    spec = study.run(index)
    material = {"version": __version__, "engine": 1, "scenario_file": str(study.scenario_file),
                "data": spec.data, "inputs": spec.inputs, "record_interval": study.batch.record_interval,
                "fmu": fmu_digests.get(spec.cell, "missing")}
    return hashlib.sha256(json.dumps(material, sort_keys=True, default=str).encode()).hexdigest()


_NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.\d*|\.\d+|\d{2,})(?:[eE][-+]?\d+)?(?![\w.])")


def failure_reason(message: str) -> str:
    """A failure message with its run-specific numbers (a drawn value, a time) replaced by '#':
    the runs that failed for the same reason have the same one."""
    return _NUMBER.sub("#", message)


#: Tasks per worker the runs are cut into, at least (balance, and progress in small steps).
TASKS_PER_WORKER = 4


def task_size(runs: int, workers: int, group_size: int) -> int:
    """Runs per task: `runs` spread over at least TASKS_PER_WORKER tasks per worker, so that
    every worker gets work and the progress moves in small steps, but no more than
    `group_size` (the lockstep group, whose speed-up saturates there): 8 runs on 2 workers are
    8 tasks of 1; 200 runs, tasks of 16."""
    per_task = math.ceil(runs / (max(1, workers) * TASKS_PER_WORKER))
    return max(1, min(group_size, per_task))


#: Relative cost per step of a run on a plant FMU that is not ours (e.g. a PythonFMU plant: its
#: steps run Python code), for the order of the tasks.
FOREIGN_PLANT_COST = 10.0


def run_costs(study: Study) -> list[float]:
    """An estimate of each run's cost (its steps, more on a plant FMU that is not ours), so that
    the tasks can be sent longest first: a few slow runs then start at once on different workers
    instead of queueing behind each other at the end."""
    from ..config.keys import BUILTIN_FMUS

    per_cell = []
    for cell in range(study.n_cells):
        ts, stop = study.cell_sample_times[cell] if study.cell_sample_times else (1e-3, 1.0)
        plant = study.cell_data(cell).get("plant", {})
        fmu = plant.get("fmu", "builtin") if isinstance(plant, dict) else "builtin"
        per_cell.append(stop / ts * (1.0 if fmu in BUILTIN_FMUS else FOREIGN_PLANT_COST))
    return [per_cell[i // study.n_samples] for i in range(study.n_runs)]


def pool_size(runs: int, workers: int, group_size: int) -> int:
    """Worker processes for `runs` runs: `workers`, but no more than there are tasks."""
    return min(workers, max(1, math.ceil(runs / task_size(runs, workers, group_size))))


def longest_first(tasks: Iterable[Task], costs: Sequence[float]) -> list[Task]:
    """The tasks by decreasing estimated cost (ties keep their order)."""
    return sorted(tasks, key=lambda t: -sum(costs[i] for i, _ in t.items))


def _tasks(keys: Sequence[str], todo: Sequence[bool], size: int) -> Iterator[Task]:
    """Consecutive chunks of the run list (deterministic), each reduced to its runs still to do."""
    task_id = 0
    for start in range(0, len(keys), size):
        items = tuple((i, keys[i]) for i in range(start, min(start + size, len(keys))) if todo[i])
        if items:
            yield Task(task_id, items)
            task_id += 1


def run_batch(study: Study, out: Path, workers: int = 1, backend: str = "process",
              scheduler: str | None = None, progress: bool = True, retry_failed: bool = False,
              figures: bool | None = None) -> BatchOutcome:
    """Run what is missing of the study into `out/<study name>/`, then write the summary and figures."""
    from .report import write_figures, write_summary

    if backend not in BACKENDS:
        raise ConfigError(None, "backend", backend, "one of " + ", ".join(BACKENDS))
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < (1 if backend == "dask" else 0):
        allowed = ("a number of Dask workers >= 1" if backend == "dask"
                   else "a number of worker processes >= 1, or 0 to run every run in this process")
        raise ConfigError(None, "--workers", workers, allowed)
    start = time.perf_counter()
    folder = Path(out) / study.name
    try:
        folder.mkdir(parents=True, exist_ok=True)
        store = ResultStore(folder)
    except OSError as exc:
        raise Heli3DoFError(f"cannot write the results into {folder}: {exc}") from None
    settings = Settings(str(folder / "traces") if study.output.traces else None)
    # A fresh folder: every run is to do, so the pool is known already; its workers start (and
    # import what a task needs) while this process prepares the batch, instead of after it.
    early = (ProcessBackend(study, settings, pool_size(study.n_runs, workers, study.batch.group_size)).start()
             if backend == "process" and workers > 0 and study.n_runs > 0 and not store.index else None)
    try:
        digests = prepare(study)
        keys = [run_key(study, i, digests) for i in range(study.n_runs)]
        todo = [(store.status(k) is None) or (retry_failed and store.status(k) in FAILED) for k in keys]
        computed = sum(todo)
        if settings.trace_dir:
            Path(settings.trace_dir).mkdir(exist_ok=True)
        _copy_study(study, folder)
    except BaseException:
        if early is not None:
            early.__exit__()
        raise

    engine: Any
    if backend == "dask":
        engine = DaskBackend(study, settings, workers, scheduler)
    elif workers <= 0:
        engine = InlineBackend(study, settings)
    else:
        engine = early or ProcessBackend(study, settings,
                                         pool_size(computed, workers, study.batch.group_size))
    statuses: dict[str, int] = {}
    for k, t in zip(keys, todo, strict=True):
        if not t:
            s = store.status(k) or "?"
            statuses[s] = statuses.get(s, 0) + 1
    worker_rss: dict[int, float] = {}
    busy: dict[int, float] = {}
    task_count: dict[int, int] = {}
    failures: dict[tuple[str, str], tuple[int, str, str]] = {}

    def failure(row: dict[str, Any]) -> None:
        if row.get("status") in FAILED:
            message = str(row.get("message", ""))
            reason = (str(row["status"]), failure_reason(message))
            count, first, text = failures.get(reason, (0, str(row.get("run_id", "?")), message))
            failures[reason] = (count + 1, first, text)

    for k, t in zip(keys, todo, strict=True):
        if not t and store.status(k) in FAILED:
            failure(store.row(k) or {"status": store.status(k)})
    size = task_size(computed, workers if backend == "process" else max(1, workers), study.batch.group_size)
    bar = _progress(study, progress, len(keys), len(keys) - computed, statuses)

    def done(task: Task, result: TaskResult) -> None:
        store.write(task.items[0][0], result.rows)
        for row in result.rows:
            statuses[row["status"]] = statuses.get(row["status"], 0) + 1
            failure(row)
        if result.pid:
            worker_rss[result.pid] = max(worker_rss.get(result.pid, 0.0), result.max_rss_kb / 1024.0)
            busy[result.pid] = busy.get(result.pid, 0.0) + result.wall_time
            task_count[result.pid] = task_count.get(result.pid, 0) + 1
        if bar is not None:
            bar.set_postfix_str(_postfix(statuses), refresh=False)
            bar.update(len(result.rows))

    compute_time = 0.0
    try:
        if computed:
            with engine:
                started = time.perf_counter()
                engine.run(longest_first(_tasks(keys, todo, size), run_costs(study)), done)
                compute_time = time.perf_counter() - started
    finally:
        if early is not None:
            early.__exit__()  # a no-op once `with engine` has stopped it
        if bar is not None:
            bar.close()
    elapsed = time.perf_counter() - start
    try:
        files = write_summary(folder, study, keys, store)
    finally:
        store.close()
    if figures if figures is not None else study.output.figures:
        files += write_figures(folder, study)
    outcome = BatchOutcome(folder, len(keys), computed, len(keys) - computed, statuses, elapsed,
                           engine.name, getattr(engine, "workers", workers), _max_rss_kb() / 1024.0,
                           worker_rss, files, compute_time, size, sum(task_count.values()), busy, task_count,
                           failures)
    _write_info(folder, study, outcome)
    return outcome


def _postfix(statuses: dict[str, int]) -> str:
    failed = sum(statuses.get(s, 0) for s in FAILED)
    return f"failed={failed} diverged={statuses.get('diverged', 0)}"


def _progress(study: Study, enabled: bool, total: int, initial: int, statuses: dict[str, int]) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=study.name, unit="run", dynamic_ncols=True,
                postfix=_postfix(statuses), file=sys.stderr, mininterval=0.5)


def _copy_study(study: Study, folder: Path) -> None:
    from ..atomic import atomic_file

    text = study.file.read_bytes()
    if study.changes:  # the effective study: the file with the --set changes
        import tomli_w

        from ..config.overrides import describe

        text = (f"# the effective study: {study.file}\n# with --set {describe(study.changes)}\n\n"
                + tomli_w.dumps(dict(study.data))).encode()
    with atomic_file(folder / "study.toml", "wb") as f:
        f.write(text)


def _write_info(folder: Path, study: Study, o: BatchOutcome) -> None:
    """batch.json (with the study file's SHA-256 and the heli3dof version that made the folder),
    then the removal of what an earlier batch into this folder wrote and this one did not."""
    from ..output.results import write_json

    info = folder / "batch.json"
    try:
        previous = set(json.loads(info.read_text()).get("files", [])) if info.is_file() else set()
    except (OSError, ValueError, AttributeError):
        previous = set()
    files = [str(p.relative_to(folder)) for p in o.files if p.is_relative_to(folder)]
    write_json(info, {
        "study": study.name, "file": str(study.file), "description": study.description,
        "study_sha256": _sha256(study.file), "heli3dof_version": __version__,
        "runs": o.runs, "computed": o.computed, "reused": o.reused, "statuses": o.statuses,
        "failed": o.failed, "elapsed_s": o.elapsed, "runs_per_s": o.runs_per_second,
        "compute_s": o.compute_time, "compute_runs_per_s": o.compute_runs_per_second,
        "backend": o.backend, "workers": o.workers, "peak_rss_main_mb": o.peak_rss_main_mb,
        "peak_rss_workers_mb": {str(k): v for k, v in o.peak_rss_workers_mb.items()},
        "files": files,
        "task_size": o.task_size, "tasks": o.tasks,
        "worker_busy_s": {str(k): v for k, v in o.worker_busy_s.items()},
        "worker_tasks": {str(k): v for k, v in o.worker_tasks.items()},
        "worker_utilisation": o.utilisation,
        "failures": [{"status": st, "reason": reason, "count": n, "first_run": first, "first_message": text}
                     for (st, reason), (n, first, text) in o.failures.items()],
    })
    _remove_stale(folder, study, previous - set(files))


def _remove_stale(folder: Path, study: Study, stale: set[str]) -> None:
    """Remove the summary files and figures of an earlier batch that this one did not write
    (names from its batch.json, top level only) and the traces of runs this study does not have
    or in formats it does not ask for: the folder then holds one batch's outputs."""
    for name in stale:
        path = folder / name
        if Path(name).name == name and path.is_file():
            path.unlink()
    traces = folder / "traces"
    if traces.is_dir():
        ids = {study.run_id(c, s) for c in range(study.n_cells) for s in range(study.n_samples)}
        for path in traces.iterdir():
            stale_trace = path.suffix.lstrip(".") not in study.output.traces or path.stem not in ids
            if path.is_file() and stale_trace:
                path.unlink()


# --- command line -------------------------------------------------------------------------------

def add_batch_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of `heli3dof batch` (the CLI wires `batch_main` as the command)."""
    parser.add_argument("study", help="study file (.toml, see docs/batch.md)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                        help="worker processes (default: the CPU count; 0 with the process backend: "
                             "run in this process)")
    parser.add_argument("--backend", choices=BACKENDS, default="process",
                        help="process: a local process pool (default); dask: dask.distributed "
                             "(needs heli3dof[dask])")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="dask: the address of an existing scheduler (default: a LocalCluster)")
    parser.add_argument("--out", default="results", help="results folder (default: results); the study "
                                                         "writes into OUT/<study name>/")
    parser.add_argument("--retry-failed", action="store_true",
                        help="recompute runs recorded as error, exception, timeout or crashed")
    parser.add_argument("--no-figures", action="store_true", help="write the summary only")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    from ..config.overrides import add_set_argument

    add_set_argument(parser, "study (a study key such as monte_carlo.runs, or a key of the base scenario "
                             "such as stop_time, applied before [set] and the sweeps)")


def batch_main(args: argparse.Namespace) -> int:
    """`heli3dof batch`: 0 when every run has a result and none failed (diverged runs are results),
    1 when some failed (error, exception, timeout, crashed), 2 for a bad study (raised as
    Heli3DoFError for the CLI to print), 130 when interrupted (what is on disk is kept)."""
    from ..config.study_schema import load_study

    if args.scheduler and args.backend != "dask":
        raise ConfigError(None, "--scheduler", args.scheduler, "only with --backend dask")
    from ..config.overrides import parse_assignments

    study = load_study(args.study, parse_assignments(getattr(args, "set", None) or []))
    try:
        o = run_batch(study, Path(args.out), workers=args.workers, backend=args.backend,
                      scheduler=args.scheduler, progress=not args.quiet, retry_failed=args.retry_failed,
                      figures=False if args.no_figures else None)
    except KeyboardInterrupt:
        print(f"{study.name}: interrupted; finished runs are on disk, run the same command again to "
              "complete the study", file=sys.stderr)
        return 130
    counts = ", ".join(f"{n} {s}" for s, n in sorted(o.statuses.items()))
    print(f"{study.name}: {o.runs} runs ({counts}); {o.computed} computed now with {o.backend} x "
          f"{o.workers}, {o.reused} from disk, {o.elapsed:.1f} s ({o.runs_per_second:.1f} runs/s)")
    for (status, _), (n, first, text) in o.failures.items():
        print(f"  {n} {status}{' like' if n > 1 else ''}: run {first}: {text}")
    print(f"  summary: {o.folder / SUMMARY}")
    for path in o.files:
        if path.suffix in (".png", ".svg"):
            print(f"  figure: {path}")
    return 1 if o.failed else 0


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m heli3dof.studies.batch STUDY ...` (the same as `heli3dof batch`)."""
    parser = argparse.ArgumentParser(prog="python -m heli3dof.studies.batch", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_batch_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return batch_main(args)
    except Heli3DoFError as exc:
        print(f"heli3dof: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    # run the module's own copy (not __main__'s) so that workers and dask unpickle its functions
    from heli3dof.studies.batch import main as _main

    sys.exit(_main())
