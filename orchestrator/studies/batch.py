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

import hashlib
import json
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError, FMUError, Heli3DoFError
from ..version import __version__
from .backends import BACKENDS, InlineBackend, ProcessBackend
from .dask_backend import DaskBackend
from .schedule import longest_first, make_tasks, pool_size, run_costs, task_size
from .store import ResultStore
from .tasks import FAILED, Settings, Task, TaskResult
from .worker import max_rss_kb

if TYPE_CHECKING:  # imported where used: `heli3dof --help` stays light
    from ..config.study import Study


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
    #: per metric of `[report].metrics` that ranks, the worst runs' (run id, value, status, limits),
    #: worst first (`heli3dof.studies.report.worst_runs`)
    worst: dict[str, list[tuple[str, str, str, str]]] = field(default_factory=dict)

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
    listed), and return the digest of each cell's FMU ('missing' when it has none: those runs fail),
    with that of its controller's file when it has one."""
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
        data = study.cell_data(cell)
        spec = data.get("plant", {}).get("fmu", "builtin")
        controller = _controller_digest(data.get("controller", {}), base)
        cells[cell] = digests.get(spec, "missing") + (f" controller {controller}" if controller else "")
    return cells


def _controller_digest(table: Any, base: Path) -> str:
    """The digest of the file a cell's controller comes from (a state space's .npz/.mat, a Python
    class's .py), so that a changed file recomputes its runs; "" for the LQ servo or a module."""
    if not isinstance(table, dict):
        return ""
    name = table.get("file") if table.get("type") == "state-space" else None
    if table.get("type") == "python" and isinstance(table.get("entry"), str):
        file = table["entry"].rpartition(":")[0]
        name = file if file.endswith(".py") else None
    if not isinstance(name, str):
        return ""
    path = Path(name) if Path(name).is_absolute() else base / name
    return _sha256(path) if path.is_file() else "missing"


def run_key(study: Study, index: int, fmu_digests: dict[int, str]) -> str:
    """The key of run `index`: what its result depends on, hashed."""
    spec = study.run(index)
    material = {"version": __version__, "engine": 1, "metrics": METRICS_VERSION,
                "scenario_file": str(study.scenario_file),
                "data": spec.data, "inputs": spec.inputs, "record_interval": study.batch.record_interval,
                "fmu": fmu_digests.get(spec.cell, "missing")}
    return hashlib.sha256(json.dumps(material, sort_keys=True, default=str).encode()).hexdigest()


#: What a stored row's metrics are: 2 since the tracking, whole-run and stop figures (a row of an
#: older store has other columns; its key differs, so a resumed batch computes the run again
#: rather than mixing the two in one summary).
METRICS_VERSION = 2

_NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.\d*|\.\d+|\d{2,})(?:[eE][-+]?\d+)?(?![\w.])")


def failure_reason(message: str) -> str:
    """A failure message with its run-specific numbers (a drawn value, a time) replaced by '#':
    the runs that failed for the same reason have the same one."""
    return _NUMBER.sub("#", message)


def run_batch(study: Study, out: Path, workers: int = 1, backend: str = "process",
              scheduler: str | None = None, progress: bool = True, retry_failed: bool = False,
              figures: bool | None = None, allow_code: bool = False) -> BatchOutcome:
    """Run what is missing of the study into `out/<study name>/`, then write the summary and figures.
    A study whose runs name Python code (`controller.type = "python"`) runs only with `allow_code`."""
    from .report import write_figures, write_summary, write_worst

    if not allow_code and (entries := study.code_entries()):
        raise ConfigError(study.file, "controller.entry", entries[0],
                          "a controller class runs only with --allow-code (heli3dof.batch(..., "
                          "allow_code=True)): the study names Python code, which every worker imports and "
                          "runs")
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
                engine.run(longest_first(make_tasks(keys, todo, size), run_costs(study)), done)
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
    worst_file, worst = write_worst(folder, study)
    files += [worst_file] if worst_file else []
    if figures if figures is not None else study.output.figures:
        files += write_figures(folder, study)
    outcome = BatchOutcome(folder, len(keys), computed, len(keys) - computed, statuses, elapsed,
                           engine.name, getattr(engine, "workers", workers), max_rss_kb() / 1024.0,
                           worker_rss, files, compute_time, size, sum(task_count.values()), busy, task_count,
                           failures, worst)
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
