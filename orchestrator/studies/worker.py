"""The worker side of a batch: a task's runs built, designed (cached), stepped together where they
share a loop structure (`heli3dof.sim.master.run_loops`), and their results or failures, on
plant FMU instances a worker keeps and reuses."""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError, Heli3DoFError
from .tasks import SAMPLE_BUDGET, Deadline, RunTimeout, Settings, TaskResult

if TYPE_CHECKING:  # imported where used: `heli3dof --help` stays light
    from ..config.study import Study


class WorkerState(threading.local):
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

        if scenario.controller.type == "python":  # an object of the user's keeps its state: one per run
            loop = build_loop(scenario)
            return loop, compile_loop(loop).structure()
        key = _loop_key(scenario)
        if key not in self.loops:
            if len(self.loops) >= 64:
                self.loops.pop(next(iter(self.loops)))
            loop = build_loop(scenario)
            self.loops[key] = (loop, compile_loop(loop).structure())
        return self.loops[key]


_STATE = WorkerState()
#: The states a forked worker inherited from the main process (its plant instances and designs):
#: kept referenced, never finalised in the worker.
_INHERITED: list[WorkerState] = []


def forget_inherited_state() -> None:
    """In a forked worker: a fresh worker state of its own; the inherited one is kept referenced."""
    global _STATE
    _INHERITED.append(_STATE)
    _STATE = WorkerState()


def _loop_key(s: Any) -> tuple[Any, ...]:
    """Everything `build_loop` reads: the design inputs and every signal, but of the plant only
    what the blocks use (amplifier limit V_max, g and L_a for a clay mass, and the stops the
    figures measure). Runs that differ only in the plant share their blocks (they are not changed
    by a run: the master compiles them)."""
    c, p = s.controller, s.plant.parameters
    return (tuple(sorted(c.design_parameters.values.items())), c.allow_negative_hover, c.sample_time,
            c.method, c.Q, c.R, c.derivative_time_constant, c.hold_integrators_on_stop, c.motors_off_at,
            c.delay_samples, c.type, c.linear, c.pitch_limit, c.voltage_margin, c.stop_margin, s.observer,
            s.compensation, s.elevation, s.travel, s.disturbances, s.excitations, s.sensor, s.max_angle,
            s.max_rate, s.stop_time, p["V_max"], p["g"], p["L_a"], p["eps_min"], p["eps_max"], p["rho_min"],
            p["rho_max"])


def failure_row(status: str, message: str) -> dict[str, Any]:
    return {"status": status, "message": message, "limits": "", "metrics": None}


def exception_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def max_rss_kb() -> int:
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
    return TaskResult(rows, wall, os.getpid(), max_rss_kb())


def _prepare(study: Study, index: int, key: str) -> _Prepared:
    try:
        spec = study.run(index)
    except Exception as exc:
        return _Prepared({"key": key, "inputs": {}, **failure_row("exception", exception_text(exc))})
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
        row.update(failure_row("error", f"{exc.key} = {exc.value!r}; allowed: {exc.allowed}"))
        p.loop = None
    except Heli3DoFError as exc:
        row.update(failure_row("error", str(exc)))
        p.loop = None
    except Exception as exc:
        row.update(failure_row("exception", exception_text(exc)))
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
            m.row.update(failure_row("exception", exception_text(exc)))
        if d.fired:
            m.row.update(failure_row("timeout", f"no result within batch.timeout = {timeout:g} s"))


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
                m.row.update(failure_row("error", str(exc)))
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
        # every number under its summary column (a reference change's figures flattened)
        m.row.update({"status": result.status, "message": result.message, "limits": result.metrics.limits(),
                      "metrics": result.metrics.flat()})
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


def run_tasks(study: Study, tasks: Sequence[Sequence[tuple[int, str]]],
              settings: Settings) -> list[TaskResult]:
    """Several tasks in one call (the dask backend's unit of work)."""
    return [run_task(study, items, settings) for items in tasks]

