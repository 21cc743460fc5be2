"""`heli3dof identify`: from logged runs to an identified parameter set (see docs/identification.md).

- `read_log(path, columns)`: a CSV log (time, V_f, V_b and the three angles) checked and read;
- `identify(logs, prior, ...)`: the fit of `heli3dof.identification.fit` and the identified set;
- `parameters_from_groups(groups, prior)`: the groups mapped back to plant parameters;
- `write_parameter_set(path, ident)`: `models/<name>.toml`, a normal parameter set with a comment
  block and an `[identification]` table saying where the values came from;
- `plot_fit(ident, path)`: measured against fitted angles;
- `make_log(scenario, out, ...)`: the recipe for logs: an excitation scenario run against any
  plant FMU and parameter set, written as CSV.

Mapping back: motion shows only ratios of torques to inertias, so a common factor on every mass
and on K_t is invisible. The prior set anchors it: g, L_a, L_h and the total rotor mass
M_f + M_b are taken from the prior (they are weighed and measured on a rig), and

    J_p = (M_f+M_b) L_h^2,       K_t = thrust_p J_p / L_h,     J_e = K_t L_a / thrust_e,
    M_w L_w = (M_f+M_b) L_a - gravity_e J_e / g,    M_w L_w^2 = J_e - (M_f+M_b) L_a^2,
    M_f - M_b = gravity_p J_p / (g L_h),   b_e = friction_e J_e,  b_p = friction_p J_p,  b_t = friction_t J_e

solve for K_t, M_w, L_w, M_f - M_b and the frictions: the set reproduces the groups exactly.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, Heli3DoFError
from ..model.params import ParameterSet, load_parameter_set
from ..model.variables import parameter_defaults, parameter_names
from ..paths import MODELS as MODELS_DIR
from ..paths import RESULTS
from .fit import (
    ANGLES,
    DEFAULT_FREE,
    GROUPS,
    MODEL_GROUPS,
    MODELS,
    FitOptions,
    FitResult,
    IdentificationError,
    LogData,
    fit,
    groups_of,
)

__all__ = [
    "Identification", "IdentificationError", "LogData", "add_identify_arguments", "identify",
    "identify_main", "make_log", "parameters_from_groups", "plot_fit", "read_log", "report_text",
    "write_parameter_set",
]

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
#: Parameters the mapping solves for: they cannot be fixed.
SOLVED = ("K_t", "M_w", "L_w")
#: Parameters that set one group alone (given the prior's inertias).
PHYSICAL_GROUP = {"b_e": "friction_e", "b_p": "friction_p", "b_t": "friction_t", "tau_m": "tau_m"}
#: Signals a log of ours holds (what make_log writes).
LOG_SIGNALS = ("time", "V_f", "V_b", "elevation_meas", "pitch_meas", "travel_meas", "elevation", "pitch",
               "travel", "w_d", "w_p", "w_t")


class LogError(IdentificationError):
    """A log that cannot be used: the message names the file, the column, the line and the value."""


# --- reading logs ---------------------------------------------------------------------------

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


# --- groups back to parameters --------------------------------------------------------------

def parameters_from_groups(groups: Mapping[str, float], prior: Mapping[str, float],
                           model: str = "nonlinear") -> tuple[dict[str, float], list[str]]:
    """Plant parameters reproducing `groups`, anchored on the prior's g, L_a, L_h, M_f + M_b.

    Returns the values (every FMU parameter) and notes on what was adjusted (a negative friction
    estimate is set to 0). Raises IdentificationError when no physical set fits the groups.
    """
    g, L_a, L_h = float(prior["g"]), float(prior["L_a"]), float(prior["L_h"])
    M = float(prior["M_f"]) + float(prior["M_b"])
    notes: list[str] = []
    J_p = M * L_h ** 2
    if not (groups["thrust_e"] > 0.0 and groups["thrust_p"] > 0.0):
        raise IdentificationError(f"the identified thrust gains thrust_e = {groups['thrust_e']:.4g}, "
                                  f"thrust_p = {groups['thrust_p']:.4g} must be > 0 (a rotor pushes up with "
                                  "positive voltage); check the sign of the logged voltages and angles")
    K_t = groups["thrust_p"] * J_p / L_h
    J_e = K_t * L_a / groups["thrust_e"]
    moment = M * L_a - groups["gravity_e"] * J_e / g if g > 0 else float(prior["M_w"]) * float(prior["L_w"])
    inertia = J_e - M * L_a ** 2
    if not (moment > 0.0 and inertia > 0.0):
        raise IdentificationError(
            f"the identified groups need a counterweight with moment M_w L_w = {moment:.4g} kg.m and inertia "
            f"M_w L_w^2 = {inertia:.4g} kg.m^2; both must be > 0. With the prior's anchors "
            f"(M_f+M_b = {M:g} kg, L_a = {L_a:g} m, L_h = {L_h:g} m) the thrust gains give "
            f"J_e = {J_e:.4g} kg.m^2. Check the prior set (--prior) or fix M_f, M_b, L_a, L_h to the rig's "
            "values (--fix)")
    L_w = inertia / moment
    M_w = moment ** 2 / inertia
    if model == "nonlinear":
        diff = groups["gravity_p"] * J_p / (g * L_h) if g > 0 else 0.0
    else:
        diff = float(prior["M_f"]) - float(prior["M_b"])
    M_f, M_b = 0.5 * (M + diff), 0.5 * (M - diff)
    if not (M_f > 0.0 and M_b > 0.0):
        raise IdentificationError(f"the identified pitch gravity gravity_p = {groups['gravity_p']:.4g} "
                                  f"rad/s^2 needs M_f - M_b = {diff:.4g} kg with M_f + M_b = {M:g} kg: a "
                                  "negative mass. Check the pitch sign convention of the log")
    values = dict(prior)
    values.update({"K_t": K_t, "M_w": M_w, "L_w": L_w, "M_f": M_f, "M_b": M_b,
                   "b_e": groups["friction_e"] * J_e, "b_p": groups["friction_p"] * J_p,
                   "b_t": groups["friction_t"] * J_e, "tau_m": groups["tau_m"],
                   "model": 1 if model == "nonlinear" else 0})
    for name, group in PHYSICAL_GROUP.items():
        if values[name] < 0.0:
            notes.append(f"{group} estimated {groups[group]:.4g} {GROUPS[group].unit} (negative); "
                         f"{name} set to 0")
            values[name] = 0.0
    return values, notes


# --- the identification ---------------------------------------------------------------------

@dataclass
class Identification:
    """An identification: the fit, the set it maps to and how it was made."""

    fit: FitResult
    parameters: ParameterSet
    prior: ParameterSet
    logs: list[LogData]
    log_files: list[str]
    fixed: dict[str, float]                 # groups held fixed, with their values
    overrides: dict[str, float]             # prior values replaced by --fix of physical parameters
    notes: list[str] = field(default_factory=list)
    date: str = ""


def _split_fixes(fix: Mapping[str, float], model: str) -> tuple[dict[str, float], dict[str, float], set[str]]:
    """--fix entries: groups fixed directly, prior overrides, and groups fixed through a parameter."""
    groups: dict[str, float] = {}
    overrides: dict[str, float] = {}
    through: set[str] = set()
    known = set(parameter_names())
    for name, value in fix.items():
        if name in GROUPS:
            if name not in MODEL_GROUPS[model]:
                raise ConfigError(None, "--fix", f"{name}={value}", f"a group of the {model} model: "
                                  + ", ".join(MODEL_GROUPS[model]))
            groups[name] = float(value)
        elif name in SOLVED:
            raise ConfigError(None, "--fix", f"{name}={value}",
                              f"not {name}: K_t, M_w and L_w are solved for from the identified groups; fix "
                              "the group instead (thrust_p sets K_t, thrust_e and gravity_e set M_w and L_w)")
        elif name in known:
            overrides[name] = float(value)
            if name in PHYSICAL_GROUP:
                through.add(PHYSICAL_GROUP[name])
        else:
            raise ConfigError(None, "--fix", f"{name}={value}", "a group (" + ", ".join(MODEL_GROUPS[model])
                              + ") or a plant parameter (" + ", ".join(sorted(known - set(SOLVED))) + ")")
    return groups, overrides, through


def identify(logs: Sequence[LogData | str | Path], prior: str | Path | ParameterSet = "nominal",
             model: str = "nonlinear", fix: Mapping[str, float] | None = None,
             free: Sequence[str] = (), window: float = 1.0, name: str = "identified",
             columns: Sequence[str] | Mapping[str, str] | None = None, check: bool = True) -> Identification:
    """Identify the plant from logs: estimate the free groups, map them to a parameter set.

    `fix`: group names or plant parameters held fixed (see docs/identification.md); `free`:
    groups estimated on top of the default ones (e.g. `tau_m`).
    """
    if model not in MODELS:
        raise ConfigError(None, "--model", model, " or ".join(MODELS))
    if not (math.isfinite(window) and window > 0):
        raise ConfigError(None, "--window", window, "a window length > 0 s")
    base = prior if isinstance(prior, ParameterSet) else load_parameter_set(prior)
    fixed_groups, overrides, through = _split_fixes(fix or {}, model)
    try:
        prior_set = base.with_overrides(overrides) if overrides else base
    except ConfigError as exc:
        raise ConfigError(None, "--fix", f"{exc.key}={exc.value}", exc.allowed) from None
    for g in free:
        if g not in MODEL_GROUPS[model]:
            raise ConfigError(None, "--free", g, "a group of the " + model + " model: "
                              + ", ".join(MODEL_GROUPS[model]))
    prior_groups = groups_of(prior_set.values)
    held = set(fixed_groups) | through
    for g in through:
        fixed_groups.setdefault(g, prior_groups[g])
    free_groups = tuple(g for g in (*DEFAULT_FREE, *free) if g in MODEL_GROUPS[model] and g not in held)
    free_groups = tuple(dict.fromkeys(free_groups))
    data = [lg if isinstance(lg, LogData) else read_log(lg, columns) for lg in logs]
    if not data:
        raise IdentificationError("no log given; allowed: one or more CSV logs")
    files = [str(lg) if not isinstance(lg, LogData) else lg.name for lg in logs]
    options = FitOptions(model=model, free=free_groups, window=window, check=check)
    result = fit(data, prior_set.values, options, fixed=fixed_groups)
    values, notes = parameters_from_groups(result.groups if model == "nonlinear"
                                           else {**result.groups, "gravity_p": 0.0}, prior_set.values, model)
    try:
        params = ParameterSet(name, values, f"identified from {', '.join(files)}", None)
        params = params.with_overrides({})  # the parameter set check
    except ConfigError as exc:
        raise IdentificationError(f"the identified parameters are not a valid set: {exc}") from None
    fixed = {g: result.groups[g] for g in MODEL_GROUPS[model] if g not in result.free}
    return Identification(result, params, prior_set, data, files, fixed, overrides, [*result.notes, *notes],
                          _dt.datetime.now().astimezone().isoformat(timespec="seconds"))


# --- reports, figure, parameter set file ----------------------------------------------------

def _fmt(v: float) -> str:
    return f"{v:.6g}"


def report_text(ident: Identification) -> str:
    """The identification in a few lines: groups with 95 % intervals, residuals, the mapped set."""
    r = ident.fit
    lines = [f"identified '{ident.parameters.name}' ({r.model} model) from {len(ident.logs)} log(s), "
             f"{r.seconds_used:g} s in {r.n_windows} windows of {r.window:g} s; fit {r.wall_time:.2f} s, "
             f"{r.nfev} evaluations",
             f"  prior: {ident.prior.name}" + (f" with {_kv(ident.overrides)}" if ident.overrides else ""),
             "  group          estimate      95 % interval                   prior        unit"]
    for g in MODEL_GROUPS[r.model]:
        v, prior = r.groups[g], r.prior_groups[g]
        if g in r.free:
            lo, hi = r.ci95[g]
            ci = f"[{lo:.6g}, {hi:.6g}]"
            rel = f" (+-{100 * 1.96 * r.std[g] / r.scales[g]:.2g} % of size)"
        else:
            ci, rel = "fixed", ""
        lines.append(f"  {g:<13}  {v:<12.6g}  {ci:<30}  {prior:<11.6g}  {GROUPS[g].unit}{rel}")
    lines.append("  residual RMS (rad, elevation/pitch/travel): "
                 + "; ".join(f"{n}: " + " / ".join(f"{x:.3g}" for x in rms) for n, rms in r.rms.items()))
    lines.append(f"  intervals: Newey-West over {r.bandwidth} lags (variance x{r.variance_factor:.3g} of the "
                 f"white-noise one); condition of the scaled Jacobian {r.condition:.3g}")
    p = ident.parameters
    anchors = ", ".join(f"{k} = {_fmt(p[k])}" for k in ("g", "L_a", "L_h"))
    total = _fmt(p["M_f"] + p["M_b"])
    lines.append(f"  parameters (anchored on the prior's {anchors}, M_f + M_b = {total}):")
    lines.append("    " + ", ".join(f"{k} = {_fmt(p[k])}" for k in
                                    ("K_t", "M_w", "L_w", "M_f", "M_b", "b_e", "b_p", "b_t", "tau_m")))
    lines.append(f"    J_e = {p.J_e:.5g} kg.m^2, J_p = {p.J_p:.5g} kg.m^2, hover u0 = {p.u0:.5g} V")
    lines += [f"  note: {n}" for n in ident.notes]
    return "\n".join(lines)


def _kv(d: Mapping[str, float]) -> str:
    return ", ".join(f"{k} = {_fmt(v)}" for k, v in d.items())


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def parameter_set_text(ident: Identification) -> str:
    """The TOML of the identified set (comment block, name, description, [parameters],
    [identification])."""
    p, r = ident.parameters, ident.fit
    defaults = parameter_defaults()
    always = ("g", "K_t", "M_f", "M_b", "M_w", "L_a", "L_h", "L_w", "b_e", "b_p", "b_t", "tau_m", "model")
    keys = [k for k in parameter_names() if k in always or (k in defaults and p[k] != defaults[k])]
    units = {"g": "m/s^2", "K_t": "N/V", "M_f": "kg", "M_b": "kg", "M_w": "kg", "L_a": "m", "L_h": "m",
             "L_w": "m", "b_e": "N.m.s/rad", "b_p": "N.m.s/rad", "b_t": "N.m.s/rad", "tau_m": "s",
             "V_max": "V"}
    how = {"K_t": "solved: thrust_p J_p / L_h", "M_w": "solved from thrust_e, gravity_e",
           "L_w": "solved from thrust_e, gravity_e", "g": "prior (anchor)", "L_a": "prior (anchor)",
           "L_h": "prior (anchor)", "b_e": "friction_e J_e", "b_p": "friction_p J_p", "b_t": "friction_t J_e",
           "tau_m": "tau_m", "model": f"{r.model} model"}
    if r.model == "nonlinear":
        how["M_f"] = how["M_b"] = "prior M_f + M_b (anchor), M_f - M_b from gravity_p"
    else:
        how["M_f"] = how["M_b"] = "prior (anchor)"
    out = [f'# Parameter set "{p.name}": identified by `heli3dof identify` ({ident.date}).', "#",
           f"# Logs: {', '.join(ident.log_files)}",
           f"# Fit: {r.model} plant equations, simulation error over {r.n_windows} windows of {r.window:g} s "
           f"({r.seconds_used:g} s of log), RK4 at the log's sample time;",
           f"#      {r.nfev} evaluations, {r.wall_time:.2f} s. Residual RMS (rad, elevation/pitch/travel): "
           + "; ".join(" / ".join(f"{x:.3g}" for x in rms) for rms in r.rms.values()) + ".",
           f"# Prior: {ident.prior.name}" + (f" with {_kv(ident.overrides)}" if ident.overrides else "")
           + "; it anchors the scale that motion cannot show:",
           "#        g, L_a, L_h and M_f + M_b are the prior's; K_t, M_w, L_w, M_f - M_b and the frictions",
           "#        are solved from the identified groups (docs/identification.md).",
           "# Identified groups (estimate, 95 % interval):"]
    for g in MODEL_GROUPS[r.model]:
        if g in r.free:
            lo, hi = r.ci95[g]
            ci = f"[{lo:.6g}, {hi:.6g}]"
        else:
            ci = "fixed"
        out.append(f"#   {g:<11} = {r.groups[g]:<12.6g} {ci} {GROUPS[g].unit}   ({GROUPS[g].formula})")
    out += [f"# Note: {n}" for n in ident.notes]
    out += [f"# Derived: J_e = {p.J_e:.5g} kg.m^2, J_p = {p.J_p:.5g} kg.m^2, hover voltage "
            f"u0 = {p.u0:.5g} V.", "",
            f"name = {_toml_str(p.name)}", f"description = {_toml_str(p.description)}", "", "[parameters]"]
    for k in keys:
        v = p[k]
        text = str(int(v)) if k == "model" else repr(float(v))
        notes = [x for x in (units.get(k, ""), how.get(k, "")) if x]
        comment = "  # " + ", ".join(notes) if notes else ""
        out.append(f"{k} = {text}{comment}")
    out += ["", "[identification]", f"date = {_toml_str(ident.date)}", f"model = {_toml_str(r.model)}",
            f"prior = {_toml_str(ident.prior.name)}",
            "logs = [" + ", ".join(_toml_str(f) for f in ident.log_files) + "]",
            f"window = {r.window!r}", f"windows = {r.n_windows}", f"wall_time = {r.wall_time!r}",
            "free = [" + ", ".join(_toml_str(g) for g in r.free) + "]", "", "[identification.groups]"]
    for g in MODEL_GROUPS[r.model]:
        if g in r.free:
            lo, hi = r.ci95[g]
            out.append(f"{g} = {{ value = {r.groups[g]!r}, std = {r.std[g]!r}, ci95 = [{lo!r}, {hi!r}], "
                       f"unit = {_toml_str(GROUPS[g].unit)} }}")
        else:
            out.append(f"{g} = {{ value = {r.groups[g]!r}, fixed = true, "
                       f"unit = {_toml_str(GROUPS[g].unit)} }}")
    return "\n".join(out) + "\n"


def write_parameter_set(path: str | Path, ident: Identification, force: bool = False) -> Path:
    """Write the identified set as a parameter set file (atomically). An existing file that
    `identify` did not write is kept unless `force`."""
    from .._toml import tomllib
    from ..atomic import atomic_file

    path = Path(path)
    if path.exists() and not force:
        try:
            with open(path, "rb") as f:
                ours = "identification" in tomllib.load(f)
        except (OSError, tomllib.TOMLDecodeError):
            ours = False
        if not ours:
            raise ConfigError(None, "--out", str(path), "a new file, or one written by `heli3dof identify` "
                              "(this one was not: use --force to replace it)")
    text = parameter_set_text(ident)
    try:
        with atomic_file(path) as f:
            f.write(text)
    except OSError as exc:
        raise Heli3DoFError(f"cannot write {path}: {exc}") from None
    return path


def plot_fit(ident: Identification, path: str | Path) -> Path:
    """Measured (grey) against fitted (coloured, restarted per window) angles, one column per log,
    and the residuals."""
    import matplotlib as mpl
    from matplotlib.figure import Figure

    from ..output.plots import STYLE, save

    r = ident.fit
    n = len(ident.logs)
    with mpl.rc_context(STYLE):
        fig = Figure(figsize=(5.5 * n + 1.0, 9.0), layout="constrained")
        axes = fig.subplots(4, n, squeeze=False, sharex="col")
        colours = ("#1f77b4", "#d62728", "#2ca02c")
        for j, (lg, (t, fitted)) in enumerate(zip(ident.logs, r.fitted, strict=True)):
            for c, angle in enumerate(ANGLES):
                ax = axes[c, j]
                ax.plot(lg.time, lg.y[:, c], color="0.6", lw=2.2, label="measured")
                ax.plot(t, fitted[:, c], color=colours[c], lw=1.0, label="fitted")
                ax.set_ylabel(f"{angle} (rad)")
                if c == 0:
                    rms = ", ".join(f"{x:.2g}" for x in r.rms[lg.name])
                    ax.set_title(f"{lg.name}\nresidual RMS {rms} rad", fontsize=9)
                    ax.legend(loc="best")
                axes[3, j].plot(t, lg.y[:, c] - fitted[:, c], color=colours[c], lw=0.6, label=angle)
            axes[3, j].set_ylabel("residual (rad)")
            axes[3, j].set_xlabel("time (s)")
            axes[3, j].legend(loc="best", ncols=3)
        est = ", ".join(f"{g} {r.groups[g]:.4g}" for g in r.free[:4])
        fig.suptitle(f"{ident.parameters.name}: measured vs fitted ({r.model}; {est} ...)", fontsize=10)
        return save(fig, Path(path))


# --- logs from any plant FMU ----------------------------------------------------------------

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
    from ..config.scenario import load_scenario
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


# --- the command ----------------------------------------------------------------------------

def _parse_fixes(items: Sequence[str] | None) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items or ():
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not name.strip() or not math.isfinite(value):
            raise ConfigError(None, "--fix", item, "NAME=VALUE with a finite number, e.g. --fix b_t=0 or "
                              "--fix friction_t=0.2")
        out[name.strip()] = value
    return out


def add_identify_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `heli3dof identify`."""
    parser.add_argument("logs", nargs="+", metavar="LOG", help="CSV logs (time, V_f, V_b and the angles)")
    parser.add_argument("--model", choices=MODELS, default="nonlinear",
                        help="plant equations fitted (default: nonlinear); linear writes a model = 0 set")
    parser.add_argument("--prior", default="nominal",
                        help="parameter set for everything not identified (default: nominal)")
    parser.add_argument("--fix", action="append", metavar="NAME=VALUE", default=[],
                        help="hold a group (e.g. friction_t=0) or a plant parameter (b_t=0, L_a=0.66) fixed; "
                             "repeatable")
    parser.add_argument("--free", action="append", metavar="GROUP", default=[],
                        help="also estimate GROUP (tau_m: the motor lag); repeatable")
    parser.add_argument("--column", action="append", metavar="ROLE=NAME", default=[],
                        help="the log's column for a role (time, V_f, V_b, elevation, pitch, travel), "
                             "e.g. --column elevation=eps_meas; repeatable")
    parser.add_argument("--window", type=float, default=1.0, metavar="S",
                        help="length of the fitted windows, s (default: 1)")
    parser.add_argument("--out", default=None, metavar="TOML",
                        help="parameter set file written (default: models/<name>.toml)")
    parser.add_argument("--name", default=None, help="name of the set (default: the --out file's stem, "
                        "else 'identified')")
    parser.add_argument("--figure", default=None, metavar="PATH",
                        help="figure of measured vs fitted angles (default: results/identify/<name>-fit.png)")
    parser.add_argument("--no-figure", action="store_true", help="write no figure")
    parser.add_argument("--force", action="store_true", help="replace an --out file not written by identify")


_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def identify_main(args: argparse.Namespace) -> int:
    """`heli3dof identify`: fit, write the set and the figure, print the report."""
    name = args.name or (Path(args.out).stem if args.out else "identified")
    if not _NAME.match(name):
        raise ConfigError(None, "--name", name,
                          "letters, digits, '.', '_', '-' (it names the set and its file)")
    out = Path(args.out) if args.out else MODELS_DIR / f"{name}.toml"
    if out.suffix != ".toml":
        raise ConfigError(None, "--out", str(out), "a .toml file (a parameter set)")
    ident = identify(args.logs, prior=args.prior, model=args.model, fix=_parse_fixes(args.fix),
                     free=tuple(args.free), window=args.window, name=name, columns=args.column)
    written = [write_parameter_set(out, ident, force=args.force)]
    if not args.no_figure:
        figure = Path(args.figure) if args.figure else RESULTS / "identify" / f"{name}-fit.png"
        written.append(plot_fit(ident, figure))
    print(report_text(ident))
    print("  files: " + ", ".join(str(p) for p in written))
    return 0


def summary(ident: Identification) -> dict[str, Any]:
    """A plain dict of the estimate (for JSON reports and studies)."""
    r = ident.fit
    return {"name": ident.parameters.name, "model": r.model, "groups": r.groups, "free": list(r.free),
            "std": r.std, "ci95": {k: list(v) for k, v in r.ci95.items()}, "rms": r.rms,
            "parameters": dict(ident.parameters.values), "wall_time": r.wall_time, "notes": ident.notes}
