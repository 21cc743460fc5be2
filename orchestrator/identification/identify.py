"""From logged runs to an identified parameter set (see docs/identification.md).

- `identify(logs, prior, ...)`: the fit of `heli3dof.identification.fit` and the identified set;
- `parameters_from_groups(groups, prior)`: the groups mapped back to plant parameters.

The logs are read by `identification.logs` (`read_log`, `make_log`); the report, the parameter
set file and the figure are `identification.report`; the command is `identification.command`.

Mapping back: motion shows only ratios of torques to inertias, so a common factor on every mass
and on K_t is invisible. The prior set anchors it: g, L_a, L_h and the total rotor mass
M_f + M_b are taken from the prior (they are weighed and measured on a rig), and

    J_p = (M_f+M_b) L_h^2,       K_t = thrust_p J_p / L_h,     J_e = K_t L_a / thrust_e,
    M_w L_w = (M_f+M_b) L_a - gravity_e J_e / g,    M_w L_w^2 = J_e - (M_f+M_b) L_a^2,
    M_f - M_b = gravity_p J_p / (g L_h),   b_e = friction_e J_e,  b_p = friction_p J_p,  b_t = friction_t J_e

solve for K_t, M_w, L_w, M_f - M_b and the frictions: the set reproduces the groups exactly.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ConfigError
from ..model.params import ParameterSet, load_parameter_set
from ..model.variables import parameter_names
from .fit import FitOptions, FitResult, fit
from .groups import DEFAULT_FREE, GROUPS, MODEL_GROUPS, MODELS, IdentificationError, LogData, groups_of
from .logs import read_log

#: Parameters the mapping solves for: they cannot be fixed.
SOLVED = ("K_t", "M_w", "L_w")
#: Parameters that set one group alone (given the prior's inertias).
PHYSICAL_GROUP = {"b_e": "friction_e", "b_p": "friction_p", "b_t": "friction_t", "tau_m": "tau_m"}


# --- reading logs ---------------------------------------------------------------------------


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


# --- logs from any plant FMU ----------------------------------------------------------------


# --- the command ----------------------------------------------------------------------------


