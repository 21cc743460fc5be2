"""The summary table of a study and its figures.

`summary.csv` (and `summary.parquet` when pyarrow is installed): one row per run, in run order,
with the columns `run`, `run_id`, `cell`, `sample`, the run's inputs (one column per swept key,
`case`, and with Monte Carlo `seed`, `draw.<name>` and each drawn value under its scenario key),
`status`, `message`, `limits` (the stops a run lay on and the time saturated, in words; empty if
none) and the figures of `heli3dof.sim.metrics` that the study's runs have (`figure_columns`:
the disturbance figures when a cell has a disturbance, the whole-run figures, and each reference
change's, `elevation_rise_time` ...; empty for a run that never ran).
Numbers are written as Python's shortest round-trip repr, so the file is read back bit for bit
and two batches that computed the same numbers write the same bytes. Nothing that depends on
the machine (wall time, worker) is in it; that is in `batch.json` and the `parts/`.

Figures (PNG/SVG, matplotlib's object API as `heli3dof.output.plots`), for the common questions:

- `<metric>-vs-<key>`: a metric over a numeric swept key, one line per combination of the other
  keys (with Monte Carlo: the median and a 10-90 % band over the samples);
- `<metric>-by-<key>`: a metric per value of a non-numeric key (compensation mode, case),
  grouped bars by `[report].by` (Monte Carlo: median with 10-90 % whiskers);
- `<metric>-distribution`: histograms over the Monte Carlo samples, one per cell;
- `map-<metric>`: the robustness map of the first metric over two inputs (`[report].map`,
  default: the first two draws, or the first two numeric keys), one panel per value of
  `[report].by`, on one colour scale; failed or diverged runs are marked x, runs that lay on a
  stop with a triangle (off the colour scale).

A figure the study's runs do not have (a `[report].metrics` name without its column) is left out.

`worst.csv`: per metric of `[report].metrics` that grows worse as it grows, the `WORST_COUNT`
worst runs (`worst_runs`): diverged runs first, then runs that lay on a stop, then runs that
saturated (their figures describe a response bounded by the rig, not the loop's), then by the
figure, largest first (a settling time never reached first of all).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..atomic import atomic_file, atomic_write
from ..config.study import Study
from ..output.numbers import number
from ..sim.metrics import AXES, DISTURBANCE_FIGURES, SCALARS, STEP_FIGURES, parse_step_column, step_column

if TYPE_CHECKING:
    from .store import ResultStore

FIXED = ("run", "run_id", "cell", "sample")
#: After the inputs: which controller ran (`ControllerSpec.describe`: lq-servo, state-space FILE,
#: python FILE:CLASS, tracking).
CONTROLLER = "controller"
RESULT = ("status", "message", "limits")
MAX_SERIES = 8
#: Rows per Parquet row group (what the writer holds at once).
PARQUET_BLOCK = 1024
#: Runs per metric in worst.csv.
WORST_COUNT = 5
UNITS = {"t_end": "s", "onset": "s", "peak_elevation_deviation": "rad", "peak_time": "s",
         "elevation_dip": "rad", "settling_band": "rad", "settling_time": "s", "final_w_d_est": "N·m",
         "final_w_d": "N·m", "peak_voltage": "V", "time_saturated": "s",
         "max_elevation_deviation": "rad", "max_elevation_deviation_time": "s", "max_travel_deviation": "rad",
         "max_travel_deviation_time": "s", "max_pitch": "rad", "max_pitch_time": "s", "time_on_stop": "s",
         "time_on_eps_min": "s", "time_on_eps_max": "s", "time_on_rho_min": "s", "time_on_rho_max": "s"}
#: The units of a reference change's figures.
STEP_UNITS = {"start": "s", "initial": "rad", "final": "rad", "rise_time": "s", "settling_band": "rad",
              "settling_time": "s", "overshoot": "%", "steady_state_error": "rad", "rms_error": "rad",
              "peak_pitch": "rad", "peak_voltage": "V", "time_saturated": "s", "time_on_stop": "s"}


#: Metrics in words, for axis labels.
METRIC_WORDS = {"peak_elevation_deviation": "peak elevation deviation", "peak_time": "time of the peak",
                "elevation_dip": "elevation dip", "settling_band": "settling band",
                "settling_time": "settling time",
                "final_w_d_est": "final w_d estimate", "final_w_d": "final applied w_d",
                "peak_voltage": "peak |motor voltage|", "time_saturated": "time at the voltage limit",
                "t_end": "end of the run", "onset": "disturbance onset",
                "max_elevation_deviation": "largest |elevation error|",
                "max_elevation_deviation_time": "time of the largest |elevation error|",
                "max_travel_deviation": "largest |travel error|",
                "max_travel_deviation_time": "time of the largest |travel error|",
                "max_pitch": "largest |pitch|", "max_pitch_time": "time of the largest |pitch|",
                "time_on_stop": "time on a stop", "time_on_eps_min": "time on the lower elevation stop",
                "time_on_eps_max": "time on the upper elevation stop",
                "time_on_rho_min": "time on the lower pitch stop",
                "time_on_rho_max": "time on the upper pitch stop"}
STEP_WORDS = {"start": "start", "initial": "from", "final": "to", "rise_time": "rise time (10-90 %)",
              "settling_band": "settling band", "settling_time": "settling time (2 %)",
              "overshoot": "overshoot", "steady_state_error": "steady-state error",
              "rms_error": "RMS tracking error", "peak_pitch": "peak |pitch|",
              "peak_voltage": "peak |motor voltage|", "time_saturated": "time at the voltage limit",
              "time_on_stop": "time on a stop"}
#: The metrics a worst-case list ranks (larger is worse; a steady-state error by its size).
WORSE_WHEN_LARGER = {"peak_elevation_deviation", "elevation_dip", "settling_time", "peak_voltage",
                     "time_saturated", "max_elevation_deviation", "max_travel_deviation", "max_pitch",
                     "time_on_stop", "time_on_eps_min", "time_on_eps_max", "time_on_rho_min",
                     "time_on_rho_max", "rise_time", "overshoot", "steady_state_error", "rms_error",
                     "peak_pitch"}
#: Scenario keys in words, with their units.
KEY_WORDS = {"stop_time": ("stop time", "s"), "controller.sample_time": ("controller sample time", "s"),
             "controller.method": ("LQ design method", ""), "compensation.mode": ("compensation mode", ""),
             "observer.poles": ("observer poles", "1/s"), "observer.method": ("observer method", ""),
             "observer.enabled": ("observer on", ""), "sensor.noise_std": ("encoder noise, std", "rad"),
             "sensor.quantise": ("encoder quantisation", ""),
             "reference.elevation": ("elevation reference", "rad"),
             "reference.travel": ("travel reference", "rad"), "plant.fmu": ("plant FMU", ""),
             "plant.parameters": ("plant parameter set", ""),
             "design.parameters": ("design parameter set", ""),
             "case": ("case", ""), "seed": ("Monte Carlo seed", "")}
_INPUT_WORDS = {"w_d": "wind torque w_d", "w_p": "pitch torque w_p", "w_t": "travel torque w_t",
                "both": "voltage excitation, both motors", "V_f": "voltage excitation, front", "V_b":
                "voltage excitation, back"}
_FIELD_WORDS = {"value": "size", "time": "time", "mass": "clay mass", "amplitude": "amplitude",
                "duration": "duration", "slope": "slope", "start": "start", "stop": "stop", "rate": "rate",
                "mean": "mean", "f0": "start frequency", "f1": "end frequency", "bit_time": "bit time"}
_FIELD_UNITS = {"time": "s", "mass": "kg", "duration": "s", "start": "s", "stop": "s", "rate": "1/s",
                "f0": "Hz", "f1": "Hz", "bit_time": "s"}


def metric_label(metric: str) -> str:
    """`elevation dip [rad]`, `travel settling time (2 %) [s]`, `elevation step 2: overshoot [%]`."""
    step = parse_step_column(metric)
    if step is not None:
        axis, k, figure = step
        return f"{axis}{f' step {k}:' if k > 1 else ''} {STEP_WORDS[figure]} [{STEP_UNITS[figure]}]"
    words = METRIC_WORDS.get(metric, metric.replace("_", " "))
    return f"{words} [{UNITS[metric]}]" if metric in UNITS else words


def key_label(study: Study, key: str) -> str:
    """A summary column in words with its unit: `wind torque w_d step size [N·m]`,
    `plant K_t [N/V]`, `drawn mass: relative change of plant M_f, M_b (0.1 = +10 %)`."""
    from ..config.keys import get_key
    from ..model.variables import load_table

    if key in KEY_WORDS:
        words, unit = KEY_WORDS[key]
        return f"{words} [{unit}]" if unit else words
    units = {v.name: v.unit or "" for v in load_table()}
    for prefix, who in (("plant.overrides.", "plant"), ("design.overrides.", "design")):
        if key.startswith(prefix):
            name = key[len(prefix):]
            return f"{who} {name} [{units[name]}]" if units.get(name) else f"{who} {name}"
    mc = study.monte_carlo
    if mc is not None and key.startswith("draw."):
        draw = next((d for d in mc.draws if d.column == key), None)
        if draw is not None:
            targets = ", ".join(t.replace("plant.overrides.", "") for t in draw.targets())
            if draw.relative:
                return f"drawn {draw.name}: relative change of {targets} (0.1 = +10 %)"
            return f"drawn {draw.name}: change of {targets}"
    for table, unit in (("disturbance", "N·m"), ("excitation", "V")):
        if key.startswith(table + "["):
            entry_key, _, field = key.rpartition(".")
            entry = get_key(study.base, entry_key, {})
            entry = entry if isinstance(entry, dict) else {}
            channel = entry.get("input", "w_d" if table == "disturbance" else "both")
            kind = entry.get("type", "")
            field_unit = _FIELD_UNITS.get(field, unit)
            words = f"{_INPUT_WORDS.get(channel, channel)} {kind} {_FIELD_WORDS.get(field, field)}"
            return f"{' '.join(words.split())} [{field_unit}]"
    return key


def figure_columns(study: Study) -> list[str]:
    """The figures of the study's runs, as the first sample of each cell has them: the scalar
    figures of `heli3dof.sim.metrics` (the disturbance figures only when a cell has a disturbance),
    then each reference change's (`step_column`), as many per axis as the cell with the most."""
    from ..experiment.build import scenario_metrics_spec

    disturbed, counts = False, dict.fromkeys(AXES, 0)
    for cell in range(study.n_cells):
        try:
            scenario = study.scenario(study.run(cell * study.n_samples))
            changes = scenario_metrics_spec(scenario).changes
        except Exception:  # noqa: BLE001 - a cell that cannot be built has no figures (its runs fail)
            continue
        disturbed = disturbed or bool(scenario.disturbances)
        for axis in AXES:
            counts[axis] = max(counts[axis], sum(c.axis == axis for c in changes))
    scalars = [m for m in SCALARS if disturbed or m not in DISTURBANCE_FIGURES]
    return scalars + [step_column(axis, k, f) for axis in AXES for k in range(1, counts[axis] + 1)
                      for f in STEP_FIGURES]


def columns(study: Study, figures: Sequence[str] | None = None) -> list[str]:
    """The summary's columns, in order (`figures`: `figure_columns(study)`, computed if not given)."""
    return [*FIXED, *study.input_columns(), CONTROLLER, *RESULT,
            *(figure_columns(study) if figures is None else figures)]


def _text(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return number(v) if math.isfinite(v) else ""
    return str(v)


def summary_rows(study: Study, keys: Sequence[str], store: ResultStore,
                 figures: Sequence[str]) -> Iterator[list[Any]]:
    """The summary's rows in run order (values, None where empty), the `figures` columns last."""
    inputs = study.input_columns()
    controllers: dict[int, str | None] = {}
    for index, key in enumerate(keys):
        cell, sample = divmod(index, study.n_samples)
        row = store.row(key) or {"status": "missing", "message": "no result", "inputs": {}}
        given = row.get("inputs") or {}
        metrics = row.get("metrics") or {}
        if cell not in controllers:
            controllers[cell] = _controller(study, cell)
        yield [index, study.run_id(cell, sample), cell, sample, *(given.get(c) for c in inputs),
               controllers[cell], row.get("status"), row.get("message", ""), row.get("limits", ""),
               *(metrics.get(m) for m in figures)]


def _controller(study: Study, cell: int) -> str | None:
    """Which controller the cell's runs use (the controller is not drawn), None if the cell's
    scenario is not valid (its runs say why)."""
    from ..errors import Heli3DoFError

    try:
        return study.scenario(study.run(cell * study.n_samples)).controller.describe()
    except Heli3DoFError:
        return None


def write_summary(folder: Path, study: Study, keys: Sequence[str], store: ResultStore) -> list[Path]:
    """`summary.csv`, and `summary.parquet` when pyarrow is there; streamed, row by row."""
    path = Path(folder) / "summary.csv"
    figures = figure_columns(study)
    header = columns(study, figures)
    with atomic_file(path) as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        for values in summary_rows(study, keys, store, figures):
            writer.writerow([_text(v) for v in values])
    written = [path]
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return written
    written.append(_write_parquet(Path(folder) / "summary.parquet", study, keys, store, header, figures))
    return written


def worst_runs(data: dict[str, list[str]], metric: str, count: int = WORST_COUNT) -> list[int]:
    """The `count` worst runs (indices into the summary `data`, read by `read_summary`) by
    `metric` (one of WORSE_WHEN_LARGER, or a reference change's figure of it), worst first:
    diverged runs, then runs that lay on a stop (longest first), then runs that saturated (longest
    first), then the others; within each by the figure, largest first (a steady-state error by
    its size; a settling or rise time never reached before any number; runs without the figure
    last). Runs that failed (no figures) are not ranked."""
    values = numbers(data.get(metric, [""] * len(data["run"])))
    step = parse_step_column(metric)
    if (step[2] if step else metric) == "steady_state_error":
        values = np.abs(values)
    never = (step[2] if step else metric) in ("settling_time", "rise_time")
    on_stop, saturated = numbers(data["time_on_stop"]), numbers(data["time_saturated"])

    def key(i: int) -> tuple[float, ...]:
        v = values[i]
        if math.isnan(v):
            figure = (1.0, math.inf) if never else (0.0, -math.inf)
        else:
            figure = (1.0, float(v))
        stop, sat = on_stop[i] if on_stop[i] > 0 else 0.0, saturated[i] if saturated[i] > 0 else 0.0
        return (data["status"][i] == "diverged", stop > 0, stop, sat > 0, sat, *figure)

    ranked = [i for i in range(len(data["run"])) if data["status"][i] in ("ok", "diverged")]
    return sorted(ranked, key=key, reverse=True)[:count]


def write_worst(folder: Path, study: Study) -> tuple[Path | None, dict[str, list[tuple[str, str, str, str]]]]:
    """`worst.csv` (the module docstring) from the summary; (its path or None when no metric of
    `[report].metrics` ranks, per metric the worst runs' (run id, value, status, limits) as text)."""
    data = read_summary(Path(folder) / "summary.csv")
    ranked = [m for m in study.report.metrics if m in data and
              ((parse_step_column(m) or ("", 0, m))[2] in WORSE_WHEN_LARGER)]
    if not ranked:
        return None, {}
    worst = {m: worst_runs(data, m) for m in ranked}
    inputs = study.input_columns()
    path = Path(folder) / "worst.csv"
    with atomic_file(path) as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["metric", "rank", "run", "run_id", *inputs, "status", "limits", "value"])
        for metric, runs in worst.items():
            for rank, i in enumerate(runs, start=1):
                writer.writerow([metric, rank, data["run"][i], data["run_id"][i],
                                 *(data[c][i] for c in inputs), data["status"][i], data["limits"][i],
                                 data[metric][i]])
    return path, {m: [(data["run_id"][i], data[m][i], data["status"][i], data["limits"][i]) for i in runs]
                  for m, runs in worst.items()}


def _arrow_types(study: Study, figures: Sequence[str]) -> dict[str, Any]:
    import pyarrow as pa

    types: dict[str, Any] = {"run": pa.int64(), "run_id": pa.string(), "cell": pa.int64(),
                             "sample": pa.int64(), CONTROLLER: pa.string(), "status": pa.string(),
                             "message": pa.string(), "limits": pa.string()}
    for axis in study.axes:
        values = [] if axis.key == "case" else list(axis.values)
        if values and all(isinstance(v, bool) for v in values):
            types[axis.key] = pa.bool_()
        elif axis.numeric and all(isinstance(v, int) for v in values):
            types[axis.key] = pa.int64()
        elif axis.numeric:
            types[axis.key] = pa.float64()
        else:
            types[axis.key] = pa.string()
    for name in study.input_columns():
        types.setdefault(name, pa.int64() if name == "seed" else pa.float64())
    for name in figures:
        types[name] = pa.float64()
    return types


def _write_parquet(path: Path, study: Study, keys: Sequence[str], store: ResultStore,
                   header: list[str], figures: Sequence[str]) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    types = _arrow_types(study, figures)
    schema = pa.schema([(name, types[name]) for name in header])

    def convert(name: str, v: Any) -> Any:
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            return None
        t = types[name]
        if t == pa.float64():
            return float(v)
        if t == pa.int64():
            return int(v)
        if t == pa.string():
            return str(v)
        return v

    def write(tmp: str) -> None:
        with pq.ParquetWriter(tmp, schema) as writer:
            block: list[list[Any]] = []
            for values in summary_rows(study, keys, store, figures):
                block.append([convert(n, v) for n, v in zip(header, values, strict=True)])
                if len(block) == PARQUET_BLOCK:
                    writer.write_table(_table(block, header, schema))
                    block = []
            if block or not keys:
                writer.write_table(_table(block, header, schema))

    atomic_write(path, write)
    return path


def _table(block: list[list[Any]], header: list[str], schema: Any) -> Any:
    import pyarrow as pa

    return pa.table({name: [row[i] for row in block] for i, name in enumerate(header)}, schema=schema)


# --- reading back -------------------------------------------------------------------------------

def read_summary(path: Path) -> dict[str, list[str]]:
    """The CSV summary as columns of text."""
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader)
        cols: dict[str, list[str]] = {name: [] for name in header}
        for row in reader:
            for name, v in zip(header, row, strict=True):
                cols[name].append(v)
    return cols


def numbers(values: Sequence[str]) -> np.ndarray:
    """Text to floats (empty: NaN)."""
    return np.array([float(v) if v not in ("", "true", "false") else math.nan for v in values])


# --- figures ------------------------------------------------------------------------------------

def _suptitle(fig: Any, text: str) -> None:
    """A figure title wrapped to the figure's width."""
    import textwrap

    fig.suptitle(textwrap.fill(text, width=max(40, int(fig.get_figwidth() * 8.5))))


def write_figures(folder: Path, study: Study) -> list[Path]:
    """Every figure that fits the study (see the module docstring); the paths written."""
    import matplotlib as mpl
    from matplotlib.figure import Figure

    from ..output.plots import COLOURS, STYLE, save

    data = read_summary(Path(folder) / "summary.csv")
    if not data["run"]:
        return []
    ok = np.array([s == "ok" for s in data["status"]])
    mc = study.monte_carlo is not None
    numeric = [a.key for a in study.axes if a.numeric and len(a.values) > 1]
    categorical = [a.key for a in study.axes if not a.numeric and len(a.values) > 1]
    by = study.report.by if study.report.by else (categorical[0] if categorical else None)
    written: list[Path] = []
    formats = study.output.figure_formats
    metrics = [m for m in study.report.metrics if m in data]  # the figures the study's runs have
    if not metrics:
        return []
    stopped = numbers(data["time_on_stop"]) > 0  # lay on a stop: off the map's colour scale

    def out(stem: str, fig: Any) -> None:
        for fmt in formats:
            written.append(save(fig, Path(folder) / f"{stem}.{fmt}"))

    def label_of(keys: Sequence[str], i: int) -> str:
        return ", ".join(f"{key_label(study, k)} = {data[k][i]}" for k in keys) or "all runs"

    def groups(keys: Sequence[str]) -> dict[str, np.ndarray]:
        out_: dict[str, list[int]] = {}
        for i in range(len(data["run"])):
            out_.setdefault(label_of(keys, i), []).append(i)
        return {k: np.array(v) for k, v in out_.items()}

    def spread(values: np.ndarray) -> tuple[float, float, float]:
        v = values[np.isfinite(values)]
        if v.size == 0:
            return math.nan, math.nan, math.nan
        return float(np.median(v)), float(np.quantile(v, 0.1)), float(np.quantile(v, 0.9))

    ylabel = metric_label

    def name_of(key: str) -> str:
        return key_label(study, key)

    samples = f"the {study.n_samples} Monte Carlo samples" if mc else ""

    def pooled(keys: Sequence[str]) -> str:
        """What a figure's statistic is taken over: the samples and the swept keys not shown."""
        what = [x for x in (samples, *(name_of(k) for k in keys)) if x]
        if not what:
            return ""
        stat = "median, 10-90 %" if mc else "median"
        return f" ({stat} over {' and '.join(what)})"

    with mpl.rc_context(STYLE):
        # metric over each numeric swept key
        for key in numeric:
            x_all = numbers(data[key])
            others = [a.key for a in study.axes if a.key != key and len(a.values) > 1]
            fig = Figure(figsize=(10, 3.2 * len(metrics)), layout="constrained")
            axes = np.atleast_1d(fig.subplots(len(metrics), 1, sharex=True))
            for ax, metric in zip(axes, metrics, strict=True):
                y_all = numbers(data[metric])
                y_all[~ok] = math.nan
                for n, (label, idx) in enumerate(list(groups(others).items())[:MAX_SERIES]):
                    xs = np.unique(x_all[idx])
                    stats = np.array([spread(y_all[idx][x_all[idx] == x]) for x in xs])
                    colour = COLOURS[n % len(COLOURS)]
                    ax.plot(xs, stats[:, 0], marker="o", ms=3.5, color=colour, label=label)
                    if mc:
                        ax.fill_between(xs, stats[:, 1], stats[:, 2], color=colour, alpha=0.18, lw=0)
                ax.set_ylabel(ylabel(metric))
            axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
            axes[-1].set_xlabel(name_of(key))
            fixed = f"; one line per {', '.join(name_of(k) for k in others)}" if others else ""
            _suptitle(fig, f"{study.name} (simulated): metrics over {name_of(key)}{fixed}" + pooled([]))
            out(f"metrics-vs-{_slug(key)}", fig)
        # metric per value of each non-numeric key
        for key in categorical:
            hue = by if by is not None and by != key else None
            x_labels = list(dict.fromkeys(data[key]))
            hues = list(dict.fromkeys(data[hue])) if hue else [""]
            fig = Figure(figsize=(max(6.0, 0.9 * len(x_labels) * max(1, len(hues)) + 3.5),
                                  3.0 * len(metrics)), layout="constrained")
            axes = np.atleast_1d(fig.subplots(len(metrics), 1, sharex=True))
            width = 0.8 / len(hues)
            for ax, metric in zip(axes, metrics, strict=True):
                y_all = numbers(data[metric])
                y_all[~ok] = math.nan
                for h, hv in enumerate(hues[:MAX_SERIES]):
                    bars: list[tuple[float, float, float]] = []
                    for xv in x_labels:
                        sel = np.array([data[key][i] == xv and (not hue or data[hue][i] == hv)
                                        for i in range(len(y_all))])
                        bars.append(spread(y_all[sel]))
                    s = np.array(bars)
                    pos = np.arange(len(x_labels)) + (h - (len(hues) - 1) / 2) * width
                    err = np.vstack([s[:, 0] - s[:, 1], s[:, 2] - s[:, 0]]) if mc else None
                    ax.bar(pos, s[:, 0], width * 0.92, yerr=err, capsize=3 if mc else 0,
                           color=COLOURS[h % len(COLOURS)], label=f"{name_of(hue)} = {hv}" if hue else None)
                ax.set_ylabel(ylabel(metric))
            if hue:
                axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
            axes[-1].set_xticks(np.arange(len(x_labels)), [tick_label(x) for x in x_labels])
            axes[-1].set_xlabel(name_of(key))
            rest = [a.key for a in study.axes if a.key not in (key, hue) and len(a.values) > 1]
            _suptitle(fig, f"{study.name} (simulated): metrics by {name_of(key)}" + pooled(rest))
            out(f"metrics-by-{_slug(key)}", fig)
        # distributions over the Monte Carlo samples
        if mc:
            cells = groups([a.key for a in study.axes if len(a.values) > 1])
            fig = Figure(figsize=(8, 3.0 * len(metrics)), layout="constrained")
            axes = np.atleast_1d(fig.subplots(len(metrics), 1))
            for ax, metric in zip(axes, metrics, strict=True):
                y_all = numbers(data[metric])
                finite = y_all[ok & np.isfinite(y_all)]
                bins = np.histogram_bin_edges(finite, bins=30) if finite.size else 10
                for n, (label, idx) in enumerate(list(cells.items())[:MAX_SERIES]):
                    v = y_all[idx][ok[idx] & np.isfinite(y_all[idx])]
                    failed, stops = int((~ok[idx]).sum()), int((ok[idx] & stopped[idx]).sum())
                    extra = ", ".join(x for x in (f"{failed} not ok" if failed else "",
                                                  f"{stops} on a stop" if stops else "") if x)
                    extra = f" ({extra})" if extra else ""
                    ax.hist(v, bins=bins, histtype="step", lw=1.4, color=COLOURS[n % len(COLOURS)],
                            label=f"{label}{extra}")
                ax.set_xlabel(ylabel(metric))
                ax.set_ylabel("runs")
                ax.legend(loc="best")
            _suptitle(fig, f"{study.name} (simulated): distributions over {study.n_samples} Monte Carlo "
                         "samples")
            out("distributions", fig)
        # robustness map
        pair = study.report.map
        if pair is None and mc and study.monte_carlo and len(study.monte_carlo.draws) >= 2:
            pair = (study.monte_carlo.draws[0].column, study.monte_carlo.draws[1].column)
        elif pair is None and len(numeric) >= 2:
            pair = (numeric[0], numeric[1])
        if pair is not None:
            metric = metrics[0]
            x_all, y_all, z_all = numbers(data[pair[0]]), numbers(data[pair[1]]), numbers(data[metric])
            panels = list(dict.fromkeys(data[by])) if by and by not in pair else [None]
            free = ok & ~stopped
            finite = z_all[free & np.isfinite(z_all)]
            vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
            fig = Figure(figsize=(4.6 * len(panels) + 1.2, 4.4), layout="constrained")
            axes = np.atleast_1d(fig.subplots(1, len(panels), sharex=True, sharey=True))
            mappable = None
            for ax, panel in zip(axes, panels, strict=True):
                sel = (np.ones(len(z_all), bool) if panel is None or by is None
                       else np.array([v == panel for v in data[by]]))
                good, bad = sel & free & np.isfinite(z_all), sel & ~(ok & np.isfinite(z_all))
                on_stop = sel & ok & stopped & np.isfinite(z_all)
                mappable = ax.scatter(x_all[good], y_all[good], c=z_all[good], cmap="viridis", vmin=vmin,
                                      vmax=vmax, s=22 if mc else 90, marker="o" if mc else "s")
                if bad.any():
                    ax.scatter(x_all[bad], y_all[bad], marker="x", color="#d62728", s=30,
                               label=f"not ok ({int(bad.sum())})")
                if on_stop.any():
                    ax.scatter(x_all[on_stop], y_all[on_stop], marker="^", color="#d62728", s=30,
                               label=f"on a stop ({int(on_stop.sum())})")
                if bad.any() or on_stop.any():
                    ax.legend(loc="upper right")
                ax.set_title(f"{name_of(by)} = {panel}" if panel is not None and by else ylabel(metric))
            fig.supxlabel(name_of(pair[0]), fontsize=10)
            axes[0].set_ylabel(name_of(pair[1]))
            if mappable is not None:
                fig.colorbar(mappable, ax=list(axes), label=ylabel(metric))
            hidden = [a.key for a in study.axes if a.key not in (*pair, by) and len(a.values) > 1]
            mixed = " and ".join(name_of(k) for k in hidden)
            note = f" (each point one run; {mixed} mixed)" if hidden else ""
            _suptitle(fig, f"{study.name} (simulated): {ylabel(metric)} over {name_of(pair[0])} x "
                         f"{name_of(pair[1])}{note}")
            out(f"map-{_slug(metric)}", fig)
        if study.report.responses:
            fig = responses_figure(Path(folder), study, data, by)
            if fig is not None:
                out("responses", fig)
    return written


#: The reference each recorded angle is drawn against in `responses_figure`.
REFERENCE_OF = {"elevation": "elevation_ref", "travel": "travel_ref"}


def responses_figure(folder: Path, study: Study, data: dict[str, list[str]], by: str | None) -> Any:
    """The runs' responses side by side: one column of panels per value of `by` (e.g. the case:
    the controllers), one row per signal of `[report].responses`, every run's trace
    (`traces/<run id>.csv`) as a thin line and the reference dashed; runs not ok in red. None
    when no trace is there."""
    from fmpy.util import read_csv
    from matplotlib.figure import Figure

    from ..output.plots import COLOURS
    from ..sim.loop import SIGNALS

    names = list(study.report.responses)
    palette = [c for c in COLOURS if c != "#d62728"]  # red marks the runs not ok
    groups: dict[str, list[int]] = {}
    for i in range(len(data["run"])):
        groups.setdefault(data[by][i] if by else "all runs", []).append(i)
    traces = {i: folder / "traces" / f"{data['run_id'][i]}.csv" for i in range(len(data["run"]))}
    if not any(p.is_file() for p in traces.values()):
        return None
    fig = Figure(figsize=(4.8 * len(groups) + 0.8, 2.6 * len(names) + 0.6), layout="constrained")
    axes = np.array(fig.subplots(len(names), len(groups), sharex=True, sharey="row", squeeze=False))
    for col, (group, members) in enumerate(groups.items()):
        shown = 0
        for i in members:
            if not traces[i].is_file():
                continue
            trace = read_csv(str(traces[i]))
            bad = data["status"][i] != "ok" or bool(data["limits"][i])
            for row, name in enumerate(names):
                if name not in (trace.dtype.names or ()):
                    continue
                ax = axes[row, col]
                ax.plot(trace["time"], trace[name], lw=0.6, alpha=0.9 if bad else 0.35,
                        color="#d62728" if bad else palette[col % len(palette)])
                ref = REFERENCE_OF.get(name)
                if shown == 0 and ref in (trace.dtype.names or ()):
                    ax.plot(trace["time"], trace[ref], color="k", lw=1.0, ls="--", label="reference")
            shown += 1
        axes[0, col].set_title(f"{key_label(study, by)} = {group} ({shown} runs)" if by else f"{shown} runs")
    for row, name in enumerate(names):
        unit = SIGNALS[name].replace("N.m", "N·m")
        axes[row, 0].set_ylabel(f"{name.replace('_', ' ')} [{unit}]")
        if name in REFERENCE_OF:
            axes[row, 0].legend(loc="best", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    samples = f", {study.n_samples} Monte Carlo samples each" if study.monte_carlo else ""
    _suptitle(fig, f"{study.name} (simulated): responses{samples}; runs not ok or at a limit in red")
    return fig


def tick_label(value: str) -> str:
    """A summary value as a tick label: a table's keys and values one per line (`{}`: "none")."""
    if not value.startswith("{"):
        return value
    try:
        table = json.loads(value)
    except ValueError:
        return value
    if not isinstance(table, dict):
        return value
    lines = [f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}" for k, v in table.items()]
    return "\n".join(lines) or "none"


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "-" for c in text).strip("-")
