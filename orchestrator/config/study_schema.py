"""Study files: the TOML schema of many runs of one scenario, read and validated into a `Study`
(every key documented in `docs/batch.md`). Every cell of the matrix is validated as a scenario
(`heli3dof.config.scenario_schema.scenario_from_dict`), and a bad value is reported against the
study key that set it: `ConfigError` naming the file, the dotted key, the value and what is
allowed."""

from __future__ import annotations

import copy
import json
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from .._toml import read_toml
from ..errors import ConfigError, Heli3DoFWarning
from ..model.variables import load_table, parameter_names
from .keys import PATH_KEYS, get_key, merge, parse_key, resolve_path_value, set_key
from .scenario import NAME_PATTERN, Scenario
from .scenario_schema import scenario_from_dict
from .study import (
    DEFAULT_METRICS,
    DESIGN_MODES,
    DISTRIBUTIONS,
    FIGURE_FORMATS,
    MAX_RUNS,
    METRICS_ALLOWED,
    TRACE_FORMATS,
    WIDE_SPREAD,
    Axis,
    BatchSettings,
    Draw,
    MonteCarlo,
    OutputSettings,
    ReportSettings,
    Study,
    flatten_table,
)
from .table import Table, is_number

#: Top-level keys of a study file: a `--set` key starting with one changes the study, any other
#: key changes the base scenario of every run.
STUDY_KEYS = ("name", "description", "base", "scenario", "set", "matrix", "case", "monte_carlo", "batch",
              "output", "report")


def load_study(path: str | Path, changes: Mapping[str, Any] | None = None) -> Study:
    """Read and validate a study file (see docs/batch.md), with `changes` (dotted key -> value):
    keys of the study schema (`monte_carlo.runs`) change the file, other keys (`stop_time`,
    `disturbance.0.value`) change the base scenario, before [set], [matrix] and the cases."""
    from .scenario_schema import find_scenario

    file = find_scenario(path, "study")
    data = read_toml(file, "study file (.toml)")
    return study_from_dict(data, file.resolve(), changes)


def study_from_dict(data: dict[str, Any], file: Path, given: Mapping[str, Any] | None = None) -> Study:
    """Validate the content of a study file; `file` names it and is the base of its paths;
    `given`: the changes of `load_study`."""
    from .overrides import apply, from_working_folder, normalise_key

    given = from_working_folder(given or {}, (*PATH_KEYS, "base", *(f"set.{k}" for k in PATH_KEYS)))
    try:
        study_changes = {k: v for k, v in (given or {}).items()
                         if parse_key(normalise_key(k))[0][0] in STUDY_KEYS}
    except ValueError as exc:
        raise ConfigError(f"{file} --set", "key", list(given or {}), f"dotted keys ({exc})") from None
    base_changes = {k: v for k, v in (given or {}).items() if k not in study_changes}
    if study_changes:
        data = apply(data, study_changes, where=f"{file} --set")
    here = file.parent
    top = Table(file, "", data)
    name = top.string("name", file.stem, allowed="a name of letters, digits, '.', '_', '-'")
    if not NAME_PATTERN.match(name):
        raise top.fail("name", name, "a name of letters, digits, '.', '_', '-' (it names the output folder)")
    description = top.string("description", "")
    base, scenario_file = _base(top, file)
    if base_changes:
        base = apply(base, base_changes, where=f"{file} --set (base scenario)")
    changes = top.table("set")
    _resolve_paths(changes.data, here, file, "set.")
    merge(base, changes.data)
    axes = [*_matrix(top, here, file), *_cases(top, here, file)]
    mc = _monte_carlo(top.table("monte_carlo"), axes) if top.has("monte_carlo") else None
    if not top.has("monte_carlo"):
        top.read.append("monte_carlo")
    batch = _batch(top.table("batch"))
    output = _output(top.table("output"))
    study = Study(name, description, file, scenario_file, base, tuple(axes), mc, batch, output,
                  _report(top.table("report"), [a.key for a in axes], mc, output.traces))
    top.done()
    if study.n_runs > MAX_RUNS:  # every run's key and summary row is held in memory at the end
        key, value = ("monte_carlo.runs", study.n_samples) if mc else ("matrix", f"{study.n_runs} runs")
        raise ConfigError(file, key, value, f"a study of at most {MAX_RUNS:,} runs (cells x "
                                            f"monte_carlo.runs; here {study.n_cells:,} cells): split it into "
                                            "several studies")
    study = replace(study, data=data, changes=dict(given or {}))
    study = _validate_cells(study, bool(changes.data))
    if mc:
        _warn_wide(mc, file)
    return study


def _base(top: Table, file: Path) -> tuple[dict[str, Any], Path]:
    if top.has("base") and top.has("scenario"):
        raise top.fail("scenario", "(a table)", "either `base` (a scenario file) or an inline [scenario] "
                                                "table, not both")
    if top.has("scenario"):
        table = top.table("scenario")
        if not isinstance(table.data, dict) or not table.data:
            raise top.fail("scenario", table.data, "a table of scenario keys (docs/scenarios.md)")
        table.read.extend(table.data)
        return copy.deepcopy(table.data), file
    spec = top.string("base", allowed="the path of a scenario file (relative to the study file), or an "
                                      "inline [scenario] table")
    path = Path(spec) if Path(spec).is_absolute() else file.parent / spec
    if not path.is_file():
        raise top.fail("base", spec, f"an existing scenario file relative to the study file (no file {path})")
    return read_toml(path, "scenario file (.toml)"), path.resolve()


def _resolve_paths(changes: dict[str, Any], here: Path, file: Path, prefix: str) -> None:
    """In a partial scenario, make the path keys absolute (in place)."""
    for key in PATH_KEYS:
        try:
            value = get_key(changes, key)
        except (KeyError, IndexError):
            continue
        try:
            set_key(changes, key, resolve_path_value(key, value, here))
        except Exception as exc:  # e.g. HeliPy cannot be built: report against the study key
            raise ConfigError(file, prefix + key, value, f"a plant FMU that can be had ({exc})") from None


def _matrix(top: Table, here: Path, file: Path) -> list[Axis]:
    table = top.table("matrix")
    axes = []
    for key, values in flatten_table(table.data):
        source = f"matrix.{key}"
        table.read.append(key.split(".")[0])
        try:
            parse_key(key)
        except ValueError as exc:
            raise ConfigError(file, source, values, f"a dotted scenario key ({exc})") from None
        if key == "case" or key in ("name", "description"):
            raise ConfigError(file, source, values, "a scenario key other than name, description (and "
                                                    "'case', which names the [[case]] axis)")
        if not isinstance(values, list) or not values:
            raise ConfigError(file, source, values, "a non-empty list of values for the key")
        resolved = [resolve_path_value(key, v, here) for v in values] if key in PATH_KEYS else values
        labels = tuple(v if isinstance(v, str) else json.dumps(v, sort_keys=True) for v in values)
        if len(set(labels)) != len(labels):
            raise ConfigError(file, source, values, "a list of distinct values")
        axes.append(Axis(key, tuple(resolved), labels, source, tuple(values)))
    return axes


def _cases(top: Table, here: Path, file: Path) -> list[Axis]:
    entries = top.tables("case", "an array of tables [[case]] with a name and a `set` table")
    if not entries:
        return []
    names, changes = [], []
    for i, t in enumerate(entries):
        name = t.string("name", allowed="a name of letters, digits, '.', '_', '-'")
        if not NAME_PATTERN.match(name) or name in names:
            raise t.fail("name", name, "a unique name of letters, digits, '.', '_', '-'")
        t.string("description", "")
        s = t.table("set")
        _resolve_paths(s.data, here, file, f"case[{i}].set.")
        t.done()
        names.append(name)
        changes.append(copy.deepcopy(s.data))
    return [Axis("case", tuple(changes), tuple(names), "case", tuple(names))]


def _distribution(t: Table) -> tuple[str, float, float]:
    kind = t.string("distribution", choices=DISTRIBUTIONS)
    if kind == "normal":
        return kind, t.number("mean", 0.0), t.number("std", ge=0.0)
    low = t.number("low")
    return kind, low, t.number("high", ge=low)


def _key_list(t: Table, name: str, allowed: str) -> list[str]:
    """An optional list of dotted scenario keys, each checked to parse."""
    keys = t.raw(name, [], allowed)
    if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
        raise t.fail(name, keys, allowed)
    for key in keys:
        try:
            parse_key(key)
        except ValueError as exc:
            raise t.fail(name, keys, f"a list of dotted scenario keys ({exc})") from None
    return keys


def _monte_carlo(t: Table, axes: Sequence[Axis]) -> MonteCarlo:
    runs = t.integer("runs", ge=1)
    seed = t.integer("seed", 0, ge=0)
    design = t.string("design", "nominal", choices=DESIGN_MODES)
    reseed_raw = _key_list(t, "reseed", "a list of dotted integer scenario keys (e.g. 'sensor.seed')")
    known = [p for p in parameter_names() if p != "model"]
    draws: list[Draw] = []
    taken = {a.key for a in axes} | set(reseed_raw)
    for d in t.tables("draw"):
        name = d.string("name", allowed="a name of letters, digits, '.', '_', '-'")
        if not NAME_PATTERN.match(name) or any(x.name == name for x in draws):
            raise d.fail("name", name, "a unique name of letters, digits, '.', '_', '-'")
        allowed = f"a list of plant parameters, from {', '.join(known)}"
        params = d.raw("parameters", [], allowed)
        if not isinstance(params, list) or not all(isinstance(p, str) and p in known for p in params):
            raise d.fail("parameters", params, allowed)
        keys = _key_list(d, "keys", "a list of dotted numeric scenario keys (e.g. 'disturbance[0].value')")
        if not params and not keys:
            raise d.fail("parameters", params, "at least one target: plant `parameters` or scenario `keys`")
        kind, a, b = _distribution(d)
        relative = d.boolean("relative", True)
        d.done()
        draw = Draw(name, tuple(params), tuple(keys), kind, a, b, relative)
        for target in draw.targets():
            if target in taken:
                is_parameter = target.startswith("plant.overrides.")
                raise d.fail("parameters" if is_parameter else "keys", params if is_parameter else keys,
                             f"targets that no other draw, `reseed` or [matrix] key sets ({target} is "
                             "set twice)")
            taken.add(target)
        draws.append(draw)
    t.done()
    return MonteCarlo(runs, seed, design, tuple(draws), tuple(reseed_raw))


def _batch(t: Table) -> BatchSettings:
    group = t.integer("group_size", 16, ge=1)
    if group > 256:
        raise t.fail("group_size", group, "an integer from 1 to 256")
    interval = t.number("record_interval", gt=0.0, unit="s") if t.has("record_interval") else None
    t.read.append("record_interval")
    timeout = t.number("timeout", 600.0, ge=0.0, unit="s (0: none)")
    recycle = t.integer("recycle_after", 500, ge=1)
    t.done()
    return BatchSettings(group, interval, timeout, recycle)


def _string_list(t: Table, name: str, default: Sequence[str], choices: Sequence[str]) -> tuple[str, ...]:
    allowed = "a list from " + ", ".join(f"'{c}'" for c in choices)
    v = t.raw(name, list(default), allowed)
    if not isinstance(v, list) or not all(isinstance(x, str) and x in choices for x in v):
        raise t.fail(name, v, allowed)
    return tuple(dict.fromkeys(v))


def _output(t: Table) -> OutputSettings:
    traces = _string_list(t, "traces", (), TRACE_FORMATS)
    figures = t.boolean("figures", True)
    formats = _string_list(t, "figure_formats", ("png",), FIGURE_FORMATS)
    t.done()
    return OutputSettings(traces, figures, formats)


def _report(t: Table, axis_keys: Sequence[str], mc: MonteCarlo | None,
            traces: Sequence[str] = ()) -> ReportSettings:
    from ..sim.metrics import is_metric

    allowed = "a list of metric names: " + METRICS_ALLOWED
    metrics = t.raw("metrics", list(DEFAULT_METRICS), allowed)
    if not isinstance(metrics, list) or not all(isinstance(x, str) and is_metric(x) for x in metrics):
        raise t.fail("metrics", metrics, allowed)
    metrics = tuple(dict.fromkeys(metrics))
    columns = list(axis_keys)
    if mc:
        columns += [d.column for d in mc.draws] + [x for d in mc.draws for x in d.targets()]
    allowed = "two input columns of the summary: " + (", ".join(columns) or "(the study has none)")
    pair = t.raw("map", None, allowed)
    if pair is not None and (not isinstance(pair, list) or len(pair) != 2 or pair[0] == pair[1]
                             or not all(isinstance(c, str) and c in columns for c in pair)):
        raise t.fail("map", pair, allowed)
    allowed = "an input column of the summary: " + (", ".join(columns) or "(the study has none)")
    by = t.raw("by", None, allowed)
    if by is not None and (not isinstance(by, str) or by not in columns):
        raise t.fail("by", by, allowed)
    responses = _responses(t, traces)
    t.done()
    return ReportSettings(metrics, (pair[0], pair[1]) if pair else None, by, responses)


def _responses(t: Table, traces: Sequence[str]) -> tuple[str, ...]:
    """[report].responses: signals to draw over time for every run, from the CSV traces."""
    from ..sim.loop import SIGNALS

    allowed = "a list of signal names (" + ", ".join(n for n in SIGNALS if n != "time") + ")"
    names = t.raw("responses", [], allowed)
    if not isinstance(names, list) or not all(isinstance(n, str) and n in SIGNALS and n != "time"
                                              for n in names):
        raise t.fail("responses", names, allowed)
    if names and "csv" not in traces:
        raise t.fail("responses", names, "responses drawn from the runs' traces: set output.traces = "
                                         "[\"csv\"] (and the base scenario's output.signals holds them)")
    return tuple(dict.fromkeys(names))


# --- validating every cell ------------------------------------------------------------------

def _culprit(study: Study, cell: int, key: str, has_set: bool) -> str | None:
    """The study key that set scenario key `key` in `cell` (None: it comes from the base)."""
    def covers(k: str) -> bool:
        return key == k or key.startswith(k + ".") or key.startswith(k + "[") or k.startswith(key + ".")

    for axis, i in zip(study.axes, study.cell_values(cell), strict=True):
        if axis.key == "case":
            for k, _ in flatten_table(axis.values[i]):
                if covers(k):
                    return f"case[{i}].set.{k}"
        elif covers(axis.key):
            return axis.source
    if has_set:
        return "set"
    return None


def _validate_cells(study: Study, has_set: bool) -> Study:
    """Build every cell's scenario (refusing bad ones against the study key that made them bad)
    and record the nominal value of every draw target per cell."""
    nominals: list[tuple[float, ...]] = []
    times: list[tuple[float, float]] = []
    mc = study.monte_carlo
    for cell in range(study.n_cells):
        data = study.cell_data(cell)
        scenario = _check_cell(study, cell, data, has_set)
        ts = scenario.controller.sample_time
        times.append((ts, scenario.stop_time))
        interval = study.batch.record_interval
        if interval is not None:
            every = round(interval / ts)
            if every < 1 or abs(every * ts - interval) > 1e-9 * interval:
                raise ConfigError(study.file, "batch.record_interval", interval,
                                  f"a multiple of the controller sample time ({ts:g} s in "
                                  f"{study.cell_label(cell)})")
        values: list[float] = []
        if mc:
            for i, d in enumerate(mc.draws):
                for p in d.parameters:
                    values.append(float(scenario.plant.parameters[p]))
                    _check_draw_range(study, cell, i, d, p, values[-1])
                for k in d.keys:
                    v = get_key(data, k, None)
                    if not is_number(v):
                        raise ConfigError(study.file, f"monte_carlo.draw[{i}].keys", list(d.keys),
                                          f"numeric keys of the scenario ({k} is {v!r} in "
                                          f"{study.cell_label(cell)})")
                    values.append(float(v))
            for k in mc.reseed:
                probe = copy.deepcopy(data)
                try:
                    set_key(probe, k, 1)
                except KeyError as exc:
                    raise ConfigError(study.file, "monte_carlo.reseed", list(mc.reseed),
                                      f"integer keys of the scenario ({k}: {exc.args[0]})") from None
                _check_cell(study, cell, probe, has_set, f"monte_carlo.reseed ({k})")
        nominals.append(tuple(values))
    return replace(study, nominals=tuple(nominals), cell_sample_times=tuple(times))


def _check_draw_range(study: Study, cell: int, i: int, d: Draw, parameter: str, nominal: float) -> None:
    """Refuse a draw whose range takes `parameter` outside the FMU's range of it (a mass or a
    thrust factor <= 0: `high = -2` for -200 %), naming the end of the range that does."""
    row = next(v for v in load_table() if v.name == parameter)
    unit = f" {row.unit}" if row.unit else ""
    for key, x in d.extremes():
        value = nominal * (1.0 + x) if d.relative else nominal + x
        if (row.min is not None and value < row.min) or (row.max is not None and value > row.max):
            law = f"{nominal:g}{unit} x (1 + draw)" if d.relative else f"{nominal:g}{unit} + draw"
            reach = " (mean -+ 3 std)" if d.distribution == "normal" else ""
            raise ConfigError(study.file, f"monte_carlo.draw[{i}].{key}", d.b if key != "low" else d.a,
                              f"a range that keeps {parameter} = {law} within [{row.min:g}, "
                              f"{row.max:g}]{unit}, the plant's range{reach}: this one reaches "
                              f"{value:g}{unit} in {study.cell_label(cell)}")


def _warn_wide(mc: MonteCarlo, file: Path) -> None:
    """A warning for a relative draw wider than +-50 % (`high = 10` is +1000 %, not 10 %)."""
    for i, d in enumerate(mc.draws):
        (_, low), (_, high) = d.extremes()
        spread = max(abs(low), abs(high))
        if d.relative and spread > WIDE_SPREAD:
            ends = f"mean -+ 3 std = {low:g} .. {high:g}" if d.distribution == "normal" else \
                f"low = {d.a:g}, high = {d.b:g}"
            warnings.warn(f"{file}: monte_carlo.draw[{i}] ({d.name}) is relative ({ends}): it changes "
                          f"its targets by up to {spread * 100:g} %; a percentage is written as a fraction "
                          "(0.1 for 10 %)", Heli3DoFWarning, stacklevel=2)


def _blame_the_command_line(study: Study, exc: ConfigError) -> None:
    """Raise `exc` against the `--set` change of the base scenario that set its key, or that its
    rule ties it to (`output.interval` a multiple of `controller.sample_time`); else return."""
    from .overrides import covers, describe, normalise_key, tied_to

    given = {k: v for k, v in study.changes.items() if parse_key(normalise_key(k))[0][0] not in STUDY_KEYS}
    if any(covers(normalise_key(k), exc.key) for k in given):
        raise ConfigError(f"{study.file} --set", exc.key, exc.value, exc.allowed) from None
    tied = tied_to(exc.allowed, given)
    if tied:
        raise ConfigError(study.file, exc.key, exc.value, f"{exc.allowed} (the base scenario's key, every "
                                                          f"run); the rule ties it to --set "
                                                          f"{describe(tied)}") from None


def _check_cell(study: Study, cell: int, data: dict[str, Any], has_set: bool,
                source: str | None = None) -> Scenario:
    try:
        return scenario_from_dict(data, study.scenario_file)
    except ConfigError as exc:
        if exc.key == "plant.fmu" and isinstance(exc.value, str):
            # a missing plant FMU fails that cell's runs, not the study: check the rest of the cell
            probe = copy.deepcopy(data)
            set_key(probe, "plant.fmu", "builtin")
            return _check_cell(study, cell, probe, has_set, source)
        where = source or _culprit(study, cell, exc.key, False)
        if where is None:
            _blame_the_command_line(study, exc)
            where = "set" if has_set else None
        if where is None and study.axes:  # a consequence of the cell's values together (e.g. hover < 0)
            varying = [a.source for a in study.axes if len(a.values) > 1] or [a.source for a in study.axes]
            where = varying[0] if len(varying) == 1 else "matrix"
        if where is None:
            raise
        raise ConfigError(study.file, where, exc.value,
                          f"{exc.allowed} (scenario key '{exc.key}' in {study.cell_label(cell)})") from None
