"""Result files: CSV (fmpy and spreadsheets), MAT (MATLAB), JSON (metrics). Every write is atomic:
the file is written under a temporary name in the same folder, then renamed (`os.replace`).

- CSV: the conventions of `fmpy.util.write_csv` / `read_csv`: a header of quoted signal names,
  `time` first, then one row per sample, each value the shortest decimal that reads back as the
  same double (`heli3dof.output.numbers`: the digits of Python's repr). No units (fmpy's reader has none;
  they are in the MAT and JSON files).
- MAT (`scipy.io.savemat`, MATLAB 5 format): one column vector per signal, named as the signal,
  plus a struct `units` (signal -> unit string) and a struct `info` (status, message, t_end).
- JSON: a small object of metrics and run information.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from heli3dof.atomic import atomic_file

from ..sim.loop import COLUMN, Result
from .numbers import csv_rows

#: rows formatted at a time (a few MB of text)
CSV_CHUNK = 16384

if TYPE_CHECKING:
    from ..config.scenario import Scenario
    from ..sim.metrics import Metrics


def _columns(result: Result, signals: Sequence[str] | None) -> list[str]:
    names = list(result.names) if signals is None else ["time", *(s for s in signals if s != "time")]
    unknown = [n for n in names if n not in COLUMN]
    if unknown:
        raise KeyError(f"unknown signals {unknown}")
    return names


def write_csv(path: Path, result: Result, signals: Sequence[str] | None = None) -> Path:
    """CSV of the signals (default all) as fmpy writes it; `fmpy.util.read_csv` reads it back."""
    names = _columns(result, signals)
    data = result.data[:, [COLUMN[n] for n in names]]
    with atomic_file(path) as f:
        f.write(",".join(f'"{n}"' for n in names) + "\n")
        for start in range(0, len(data), CSV_CHUNK):
            f.write(csv_rows(data[start:start + CSV_CHUNK]))
    return Path(path)


def write_mat(path: Path, result: Result, signals: Sequence[str] | None = None,
              info: Mapping[str, Any] | None = None) -> Path:
    """MAT file: one column vector per signal, struct `units`, struct `info` (status, message, t_end...)."""
    names = _columns(result, signals)
    content: dict[str, Any] = {n: result[n].reshape(-1, 1) for n in names}
    content["units"] = {n: result.units[n] for n in names}
    content["info"] = {"status": result.status, "message": result.message, "t_end": result.t_end,
                       **(info or {})}
    import scipy.io  # only for MAT files (its import costs a tenth of a second)

    with atomic_file(path, "wb") as f:
        scipy.io.savemat(f, content, long_field_names=True, do_compression=True, oned_as="column")
    return Path(path)


def _plain(value: Any) -> Any:
    """JSON-ready: NaN and infinities become None, numpy scalars Python numbers."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: Path, content: Mapping[str, Any]) -> Path:
    """A small JSON object (indented, NaN as null)."""
    with atomic_file(path) as f:
        json.dump(_plain(content), f, indent=2, allow_nan=False)
        f.write("\n")
    return Path(path)


def write_run(folder: Path, result: Result, formats: Sequence[str], signals: Sequence[str] | None = None,
              summary: Mapping[str, Any] | None = None, title: str = "",
              scenario_file: Path | None = None) -> list[Path]:
    """All files of one run into `folder`: `signals.csv`, `signals.mat`, `metrics.json` (`summary`),
    `run.png` / `run.svg` (see `heli3dof.output.plots.plot_run`) for the `formats` asked, plus a copy
    of the scenario file as `scenario.toml`. Returns the paths written."""
    folder = Path(folder)
    written: list[Path] = []
    if "csv" in formats:
        written.append(write_csv(folder / "signals.csv", result, signals))
    if "mat" in formats:
        written.append(write_mat(folder / "signals.mat", result, signals, {"title": title}))
    if "json" in formats:
        written.append(write_json(folder / "metrics.json", summary or {}))
    for fmt in ("png", "svg"):
        if fmt in formats:
            from .plots import plot_run  # matplotlib only when a figure is asked for

            written.append(plot_run(result, folder / f"run.{fmt}", title))
    if scenario_file is not None:
        text = Path(scenario_file).read_bytes()
        with atomic_file(folder / "scenario.toml", "wb") as f:
            f.write(text)
        written.append(folder / "scenario.toml")
    return written


def scenario_title(scenario: Scenario) -> str:
    """The title of a scenario's figures and files."""
    return f"{scenario.name}: {scenario.description}" if scenario.description else scenario.name


def write_scenario_run(out: Path, scenario: Scenario, result: Result, metrics: Metrics,
                       wall_time: float, streamed: bool = False, into: Path | None = None) -> Path:
    """The files of a scenario's run into `out/<scenario name>/` (as `write_run`), the JSON holding
    the scenario's name, description and file, the metrics and the wall-clock time (s), the
    effective scenario as `scenario.toml`, and last `run.json` (`run_folder.write_run_record`).
    Files and figure hold every `output.every`-th sample; the metrics are those of the full run.
    The folder never mixes two runs: the files go into a temporary sibling that replaces it when
    complete (`run_folder.replace_folder`), or, with `into`, into the caller's temporary folder
    (`heli3dof run` streams the signal files there while the run goes: `streamed`, and `result`
    then holds every `output.every`-th sample). Returns the folder."""
    from .run_folder import replace_folder, write_run_record

    folder = Path(out) / scenario.name
    every = 1 if streamed else scenario.output.every
    recorded = result if every == 1 else Result(result.data[::every], result.status, result.message)
    summary = {"scenario": scenario.name, "description": scenario.description,
               "file": str(scenario.file) if scenario.file else None,
               "set": {k: v for k, v in scenario.changes.items()},
               "compensation": scenario.compensation, **metrics.to_dict(), "limits": metrics.limits(),
               "wall_time": wall_time}
    formats = scenario.output.formats
    if streamed:
        formats = tuple(f for f in formats if f not in ("csv", "mat", "parquet"))
    elif "parquet" in formats:
        raise ValueError("write_scenario_run: parquet signal files are written while the run goes "
                         "(run_scenario with a folder)")
    from ..config.effective import effective_toml

    def write(target: Path) -> None:
        write_run(target, recorded, formats, scenario.output.signals, summary, title=scenario_title(scenario))
        text = effective_toml(scenario)  # the scenario that ran: the file, or the file with --set changes
        with atomic_file(target / "scenario.toml", "wb") as f:
            f.write(text)
        write_run_record(target, scenario.name, scenario.file)

    if into is not None:
        write(Path(into))
    else:
        with replace_folder(folder) as tmp:
            write(tmp)
    return folder
