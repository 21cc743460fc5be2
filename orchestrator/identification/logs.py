"""Logs for identification: a CSV log of a run (time, the two voltages, the three measured angles)
checked and read (`read_log`), and the recipe for logs from any plant FMU (`make_log`: an
excitation scenario run and written as CSV)."""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import ConfigError, Heli3DoFError
from ..model.params import ParameterSet, load_parameter_set
from .groups import ANGLES, IdentificationError, LogData

#: The roles of a log's columns and the names looked for by default (first match wins).
ROLES: dict[str, tuple[str, ...]] = {
    "time": ("time",),
    "V_f": ("V_f",),
    "V_b": ("V_b",),
    "elevation": ("elevation_meas", "elevation"),
    "pitch": ("pitch_meas", "pitch"),
    "travel": ("travel_meas", "travel"),
}
#: Disturbance torques: refused when present and not zero (the fit has no torque input).
TORQUES = ("w_d", "w_p", "w_t")
#: Signals a log of ours holds (what make_log writes).
LOG_SIGNALS = ("time", "V_f", "V_b", "elevation_meas", "pitch_meas", "travel_meas", "elevation", "pitch",
               "travel", "w_d", "w_p", "w_t")


class LogError(IdentificationError):
    """A log that cannot be used: the message names the file, the column, the line and the value."""


def _parse_columns(items: Sequence[str] | Mapping[str, str] | None) -> dict[str, str]:
    if items is None:
        return {}
    if isinstance(items, Mapping):
        pairs = list(items.items())
    else:
        pairs = []
        for item in items:
            if "=" not in item:
                raise ConfigError(None, "--column", item, "ROLE=COLUMN with ROLE one of " + ", ".join(ROLES)
                                  + " (e.g. --column elevation=eps_meas)")
            role, _, col = item.partition("=")
            pairs.append((role.strip(), col.strip()))
    out: dict[str, str] = {}
    for role, col in pairs:
        if role not in ROLES and role not in TORQUES:
            raise ConfigError(None, "--column", f"{role}={col}",
                              "ROLE=COLUMN with ROLE one of " + ", ".join((*ROLES, *TORQUES)))
        if not col:
            raise ConfigError(None, "--column", f"{role}=", "a column name after '='")
        out[role] = col
    return out


def read_log(path: str | Path, columns: Sequence[str] | Mapping[str, str] | None = None,
             name: str | None = None) -> LogData:
    """Read and check a CSV log: a header row of column names (quoted or not), one row per sample.

    `columns` maps roles (time, V_f, V_b, elevation, pitch, travel; w_d, w_p, w_t) to column
    names; by default `time`, `V_f`, `V_b` and `<angle>_meas` (else `<angle>`). Units: s, V, rad.
    """
    path = Path(path)
    mapping = _parse_columns(columns)
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise LogError(f"{path}: no such log file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise LogError(f"{path}: cannot read the log ({exc})") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise LogError(f"{path}: the log is empty; allowed: a CSV file with a header row of column names")
    header = [c.strip().strip('"').strip() for c in rows[0]]
    index = {c: i for i, c in enumerate(header)}
    chosen: dict[str, str] = {}
    missing = []
    for role, defaults in ROLES.items():
        wanted = (mapping[role],) if role in mapping else defaults
        found = next((c for c in wanted if c in index), None)
        if found is None:
            look = f"'{mapping[role]}' (from --column)" if role in mapping else \
                " or ".join(f"'{c}'" for c in defaults)
            missing.append(f"{role} (looked for {look})")
        else:
            chosen[role] = found
    if missing:
        raise LogError(f"{path}: the log lacks columns for " + "; ".join(missing)
                       + f". It has: {', '.join(header) or '(none)'}. Map a column with --column ROLE=NAME, "
                         "e.g. --column elevation=eps")
    for role in TORQUES:
        col = mapping.get(role, role)
        if col in index:
            chosen[role] = col
        elif role in mapping:
            raise LogError(f"{path}: no column '{col}' for {role} (from --column); "
                           f"it has: {', '.join(header)}")
    data = rows[1:]
    if len(data) < 3:
        raise LogError(f"{path}: {len(data)} data rows; allowed: a log of at least 3 samples")
    values: dict[str, np.ndarray] = {}
    for role, col in chosen.items():
        i = index[col]
        arr = np.empty(len(data))
        bad: list[tuple[int, str]] = []
        for k, row in enumerate(data):
            text = row[i].strip() if i < len(row) else ""
            try:
                v = float(text)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                bad.append((k, text))
            arr[k] = v
        if bad:
            k, text = bad[0]
            raise LogError(f"{path}: column '{col}' ({role}), line {k + 2}: value {text or '(empty)'!r}; "
                           f"allowed: a finite number ({len(bad)} such value{'s' if len(bad) > 1 else ''} "
                           "in the column; cut the log or fill the gap)")
        values[role] = arr
    t = values["time"]
    dt = np.diff(t)
    back = np.nonzero(dt <= 0.0)[0]
    if back.size:
        k = int(back[0])
        raise LogError(f"{path}: column '{chosen['time']}' (time), line {k + 3}: {float(t[k + 1])!r} s after "
                       f"{float(t[k])!r} s; allowed: strictly increasing times")
    h = float((t[-1] - t[0]) / (len(t) - 1))
    worst = int(np.argmax(np.abs(dt - h)))
    if abs(dt[worst] - h) > 1e-6 * h + 1e-12:
        raise LogError(f"{path}: column '{chosen['time']}' (time): the sample time varies ({dt.min():.6g} "
                       f"to {dt.max():.6g} s; line {worst + 3} is {dt[worst]:.6g} s after the one before); "
                       "allowed: a uniform sample time, the voltages held from one sample to the next "
                       "(resample the log)")
    for role in TORQUES:
        if role in values and np.any(values[role] != 0.0):
            k = int(np.nonzero(values[role] != 0.0)[0][0])
            value = float(values[role][k])
            raise LogError(f"{path}: column '{chosen[role]}' ({role}), line {k + 2}: {value!r} "
                           "N.m; allowed: 0 (identification needs runs without disturbance torques: the fit "
                           "has no torque input, a torque would be read as wrong parameters)")
    return LogData(name or path.name, t - t[0],
                   np.column_stack([values["V_f"], values["V_b"]]),
                   np.column_stack([values[a] for a in ANGLES]))


def make_log(scenario: str | Path, out: str | Path, *, fmu: str | Path | None = None,
             parameters: str | Path | ParameterSet | None = None,
             overrides: Mapping[str, float] | None = None,
             variables: Mapping[str, str] | None = None, seed: int | None = None,
             noise_std: float | Sequence[float] | None = None, stop_time: float | None = None) -> Path:
    """Run an excitation scenario (e.g. scenarios/identify-steps.toml) against a plant FMU and
    parameter set, and write its log as CSV (`LOG_SIGNALS`, every controller sample).

    `fmu`: 'builtin', 'builtin-fmi3' or the path of any plant FMU (with `variables` mapping the
    contract's names to its own); `parameters`: the plant's set (name, path or ParameterSet),
    `overrides` on top. The controller keeps the scenario's design set (a real experiment designs
    on the prior). `seed` and `noise_std` (rad) replace the sensor's.
    """
    from ..config.scenario_schema import load_scenario
    from ..experiment.run import run_scenario
    from ..output.results import write_csv

    sc = load_scenario(scenario)
    plant = sc.plant
    if parameters is not None:
        pset = parameters if isinstance(parameters, ParameterSet) else load_parameter_set(parameters)
        plant = replace(plant, parameters=pset.with_overrides(plant.overrides) if plant.overrides else pset)
    if overrides:
        plant = replace(plant, parameters=plant.parameters.with_overrides(overrides),
                        overrides={**plant.overrides, **overrides})
    if fmu is not None:
        spec = str(fmu)
        plant = replace(plant, fmu=spec if spec in ("builtin", "builtin-fmi3") else str(Path(spec).resolve()))
    if variables is not None:
        plant = replace(plant, variables=dict(variables))
    sensor = sc.sensor
    if seed is not None:
        sensor = replace(sensor, seed=int(seed))
    if noise_std is not None:
        std = (noise_std,) * 3 if isinstance(noise_std, (int, float)) else tuple(noise_std)
        sensor = replace(sensor, noise_std=tuple(float(s) for s in std))  # type: ignore[arg-type]
    sc = replace(sc, plant=plant, sensor=sensor)
    if stop_time is not None:
        sc = replace(sc, stop_time=float(stop_time))
    result = run_scenario(sc)
    if result.status != "ok":
        raise Heli3DoFError(f"{scenario}: the excitation run did not finish "
                            f"({result.status}: {result.message})")
    return write_csv(Path(out), result, LOG_SIGNALS)
