"""Scenario files: the one TOML schema of a closed-loop run, read and validated into a `Scenario`.

`load_scenario(path)` reads and checks a file (every key documented in `docs/scenarios.md`); a
bad file raises `ConfigError` naming the file, the dotted key (e.g. `observer.poles`), the value
and what is allowed. Unknown keys and wrong types are refused.

Design set and plant set are separate inputs: by default the design uses the plant's set with
the plant's overrides (the paper's matched case); naming another set in `[design]` makes a
mismatch study."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .._toml import read_toml
from ..blocks.signals import ENCODER_COUNTS
from ..controller.compensation import COMPENSATION_MODES
from ..controller.discrete import DEFAULT_SAMPLE_TIME
from ..controller.interface import (
    ESTIMATE_INPUTS,
    OUTPUTS,
    ControllerSpecError,
    LinearController,
    linear_controller,
    load_controller_file,
)
from ..controller.observer import DEFAULT_OBSERVER_POLES, OBSERVER_METHODS
from ..controller.servo import DEFAULT_Q, DEFAULT_R, SERVO_METHODS
from ..controller.tracking import DEFAULT_PITCH_LIMIT, DEFAULT_STOP_MARGIN, DEFAULT_VOLTAGE_MARGIN
from ..controller.tracking_servo import TRACKING_OBSERVER_POLES, TRACKING_Q, TRACKING_R
from ..errors import ConfigError
from ..model.params import ParameterSet, available_sets, load_parameter_set
from ..model.variables import parameter_names
from ..sim.loop import PLAN_SIGNALS, PLANT_INPUTS, PLANT_OUTPUTS, SIGNALS
from .keys import BUILTIN_FMUS
from .scenario import (
    CONTROLLER_TYPES,
    DEFAULT_FORMATS,
    DELAY_SAMPLES,
    DISTURBANCE_INPUTS,
    DISTURBANCE_TYPES,
    EXCITATION_INPUTS,
    EXCITATION_TYPES,
    INLINE_STATE_SPACE,
    MAX_SAMPLE_TIME,
    MAX_SAMPLES,
    MAX_TRAVEL_REFERENCE,
    NAME_PATTERN,
    OUTPUT_FORMATS,
    REFERENCE_TYPES,
    TRACKING_KEYS,
    ControllerSpec,
    DisturbanceSpec,
    ExcitationSpec,
    ObserverSpec,
    OutputSpec,
    PlantSpec,
    Scenario,
    SensorSpec,
    SignalSpec,
)
from .table import MISSING, Table, is_number

# --- the sections ---------------------------------------------------------------------------

def find_scenario(spec: str | Path, kind: str = "scenario") -> Path:
    """A scenario (`kind` "scenario") or study ("study") file, the same lookup for both: the path
    as given if it exists, else the name of a shipped one (`paper-exact`, `mismatch-mc`) or a path
    relative to the shipped folders (`scenarios/paper-exact.toml`, so the README's examples work
    from any folder and from a regular install). ConfigError naming the shipped ones when none is
    found."""
    from ..paths import ROOT, SCENARIOS

    path = Path(spec)
    if path.exists() or path.is_absolute():
        return path
    shipped = SCENARIOS / "studies" if kind == "study" else SCENARIOS
    for candidate in (shipped / f"{spec}.toml", ROOT / path):
        if candidate.is_file():
            return candidate
    names = ", ".join(sorted(p.stem for p in shipped.glob("*.toml")))
    raise ConfigError(path, "file", str(path), f"an existing {kind} file (.toml) or a shipped {kind}'s name",
                      message=f"{path}: no such file, nor a shipped {kind} of that name; allowed: an "
                              f"existing {kind} file (.toml) or the name of a shipped {kind} ({names})")


def load_scenario(path: str | Path, changes: Mapping[str, Any] | None = None) -> Scenario:
    """Read and validate a scenario file (see docs/scenarios.md; a shipped scenario also by name),
    with `changes` (dotted key -> value, `heli3dof.config.overrides`) applied first and validated
    as part of the file."""
    file = find_scenario(path)
    data = read_toml(file, "scenario file (.toml)")
    return scenario_from_dict(data, file, changes)


def scenario_from_dict(data: Mapping[str, Any], file: Path | None = None,
                       changes: Mapping[str, Any] | None = None) -> Scenario:
    """Validate the content of a scenario file (a dict as `tomllib` reads it) into a `Scenario`.

    `file` names the source in error messages and is the base of relative paths (without it:
    the current folder, and `name` has no default). Used by `load_scenario` and by batch
    studies, which build each run's scenario as a dict (see docs/batch.md). `changes` (dotted
    key -> value) are applied first; a message about one of them says it came from `--set`."""
    if changes:
        from .overrides import apply, covers, describe, from_working_folder, normalise_key, tied_to

        changes = from_working_folder(changes)
        data = apply(data, changes, where=f"{file or '(scenario)'} --set")
        try:
            return replace(scenario_from_dict(data, file), changes=dict(changes))
        except ConfigError as exc:
            if any(covers(normalise_key(k), exc.key) for k in changes):
                raise ConfigError(f"{file or '(scenario)'} --set", exc.key, exc.value, exc.allowed) from None
            tied = tied_to(exc.allowed, changes)
            if tied:  # a key of the file, refused because of the one the user changed
                raise ConfigError(exc.file, exc.key, exc.value,
                                  f"{exc.allowed}; the rule ties it to --set {describe(tied)}") from None
            raise
    data = dict(data)
    where: Any = file if file is not None else "(scenario)"
    base = file.parent if file is not None else Path.cwd()
    top = Table(where, "", data)
    default_name = file.stem if file is not None else MISSING
    name = top.string("name", default_name, allowed="a name of letters, digits, '.', '_', '-'")
    if not NAME_PATTERN.match(name):
        hint = "" if top.has("name") else "; the default, the file name, is not one: give a name"
        raise top.fail("name", name, f"a name of letters, digits, '.', '_', '-' (it names the output "
                                     f"folder){hint}")
    description = top.string("description", "")
    stop_time = top.number("stop_time", gt=0.0, unit="s")
    plant_table = top.table("plant")
    plant = _plant(plant_table, base)
    controller = _controller(top.table("design"), top.table("controller"), plant, plant_table, base,
                             stop_time)
    observer = _observer(top.table("observer"), controller.type)
    _check_estimates(controller, observer, top, where)
    compensation = _compensation(top.table("compensation"), observer)
    sim = top.table("simulation")
    max_angle = sim.number("max_angle", math.inf, gt=0.0, unit="rad")
    max_rate = sim.number("max_rate", 50.0, gt=0.0, unit="rad/s")
    sim.done()
    ref = top.table("reference")
    elevation = _reference(ref, "elevation", stop_time, min(max_angle, math.pi / 2),
                           "the arm's reach, vertical either way" + (
                               "" if math.isinf(max_angle) else
                               ", and simulation.max_angle: a run beyond it is stopped as diverged"))
    travel = _reference(ref, "travel", stop_time, MAX_TRAVEL_REFERENCE,
                        "half a turn either way from the start: every heading is within it")
    _within_stops(ref, elevation, stop_time, plant, ref.boolean("beyond_stops", False))
    ref.done()
    disturbances = _disturbances(top, controller.sample_time)
    excitations = _excitations(top, controller.sample_time)
    sensor = _sensor(top.table("sensor"))
    output = _output(top.table("output"), controller.sample_time, stop_time, controller.type == "tracking")
    top.done()
    return Scenario(name, description, stop_time, plant, controller, observer, compensation, elevation,
                    travel, disturbances, sensor, max_angle, max_rate, output, excitations, file, data)


def _parameter_set(t: Table, name: str, base: Path, default: Any) -> tuple[ParameterSet, str]:
    allowed = f"a parameter set of models/ ({', '.join(available_sets())}) or the path of a .toml file " \
              "(relative to the scenario file; given with --set, to the working folder)"
    spec = t.string(name, default, allowed=allowed)
    if spec in available_sets():
        return load_parameter_set(spec), spec
    path = Path(spec) if Path(spec).is_absolute() else base / spec
    if not path.is_file():
        raise t.fail(name, spec, allowed)
    return load_parameter_set(path), spec


def _overrides(t: Table, name: str) -> dict[str, float]:
    table = t.table(name)
    known = parameter_names()
    out: dict[str, float] = {}
    for key, value in table.data.items():
        if key not in known:
            raise table.fail(key, value, f"a plant parameter, one of {', '.join(known)}")
        out[key] = table.number(key)
    return out


def _with_overrides(t: Table, name: str, base: ParameterSet, overrides: Mapping[str, float]) -> ParameterSet:
    try:
        return base.with_overrides(overrides)
    except ConfigError as exc:  # the set's own check, reported against the scenario's key
        raise t.fail(f"{name}.{exc.key}", exc.value, exc.allowed) from None


def _plant(t: Table, base: Path) -> PlantSpec:
    fmu = t.string("fmu", "builtin", allowed="'builtin', 'builtin-fmi3' or the path of an .fmu file")
    if fmu not in BUILTIN_FMUS:
        path = Path(fmu) if Path(fmu).is_absolute() else base / fmu
        if not path.is_file():
            raise t.fail("fmu", fmu, f"'builtin', 'builtin-fmi3' or the path of an existing .fmu file, "
                                     f"relative to the scenario file (given with --set, to the working "
                                     f"folder; no file {path})")
        fmu = str(path.resolve())
    params, _ = _parameter_set(t, "parameters", base, "nominal")
    overrides = _overrides(t, "overrides")
    params = _with_overrides(t, "overrides", params, overrides)
    variables = t.table("variables")
    contract = (*PLANT_INPUTS, *PLANT_OUTPUTS, *parameter_names())
    mapping: dict[str, str] = {}
    for key, value in variables.data.items():
        if key not in contract:
            raise variables.fail(key, value, f"a name of the plant interface, one of {', '.join(contract)}")
        mapping[key] = variables.string(key, allowed="the FMU's variable name (a string)")
    t.done()
    return PlantSpec(fmu, params, overrides, mapping)


Matrix = tuple[tuple[float, ...], ...]


def _weights(t: Table, name: str, n: int, default: np.ndarray, definite: bool) -> Matrix:
    kind = "positive definite" if definite else "positive semi-definite"
    allowed = f"{n} diagonal entries {'> 0' if definite else '>= 0'}, or a {n}x{n} symmetric {kind} matrix"
    v = t.raw(name, None, allowed)
    if v is None:
        return tuple(tuple(float(x) for x in row) for row in default)
    if isinstance(v, list) and len(v) == n and all(is_number(x) for x in v):
        m = np.diag(np.array(v, dtype=float))
    elif (isinstance(v, list) and len(v) == n
          and all(isinstance(r, list) and len(r) == n and all(is_number(x) for x in r) for r in v)):
        m = np.array(v, dtype=float)
    else:
        raise t.fail(name, v, allowed)
    scale = max(1.0, float(np.abs(m).max()))
    if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * scale):
        raise t.fail(name, v, allowed)
    smallest = float(np.linalg.eigvalsh(m).min())
    if (definite and not smallest > 0.0) or (not definite and smallest < -1e-12 * scale):
        raise t.fail(name, v, allowed)
    return tuple(tuple(float(x) for x in row) for row in m)


def _controller(d: Table, c: Table, plant: PlantSpec, plant_table: Table, here: Path,
                stop_time: float) -> ControllerSpec:
    if d.has("parameters"):
        base, _ = _parameter_set(d, "parameters", here, MISSING)
    else:
        d.read.append("parameters")
        base = plant.parameters
    design_set = _with_overrides(d, "overrides", base, _overrides(d, "overrides"))
    allow_negative = d.boolean("allow_negative_hover", False)
    if not design_set.u0 > 0.0 and not allow_negative:
        key = "parameters" if d.has("parameters") else "overrides" if d.data.get("overrides") else None
        table, name = (d, key) if key else (plant_table, "parameters")
        raise table.fail(name, table.data.get(name, "nominal"),
                         f"a design set whose hover voltage (paper Eq. 2) is > 0 V; this one gives "
                         f"u0 = {design_set.u0:.4g} V (counterweight heavier than the body). Use another "
                         "set, or set design.allow_negative_hover = true to design for it anyway")
    d.done()
    ts = c.number("sample_time", DEFAULT_SAMPLE_TIME, gt=0.0, unit="s")
    if ts > MAX_SAMPLE_TIME or ts > stop_time:
        raise c.fail("sample_time", ts,
                     f"a sample time > 0 s, <= {MAX_SAMPLE_TIME:g} s and <= stop_time ({stop_time:g} s): "
                     "sampled slower than 50 Hz the loop no longer follows its design (the fastest "
                     "default observer pole, 14 1/s, gets fewer than 3.5 samples per time constant; "
                     "docs/scenarios.md)")
    steps = round(stop_time / ts)
    if steps > MAX_SAMPLES:
        raise ConfigError(c.file, "stop_time", stop_time,
                          f"at most {MAX_SAMPLES:.0e} samples of controller.sample_time ({ts:g} s), i.e. "
                          f"stop_time <= {MAX_SAMPLES * ts:g} s (at about 1 µs a sample, a quarter of an "
                          "hour of computing)")
    if abs(steps * ts - stop_time) > 1e-9 * stop_time:
        below, above = math.floor(stop_time / ts) * ts, math.ceil(stop_time / ts) * ts
        raise ConfigError(c.file, "stop_time", stop_time,
                          f"a multiple of controller.sample_time ({ts:g} s), as the run records the samples "
                          f"0, Ts, ..., stop_time: e.g. {below:.12g} or {above:.12g}")
    kind = c.string("type", "lq-servo", choices=CONTROLLER_TYPES)
    # the LQ servo's keys are checked with every type (a study may switch the type of a scenario
    # that sets them); another controller ignores them, and its run says so (ignored_keys)
    method = c.string("method", "riccati", choices=SERVO_METHODS)
    tracking = kind == "tracking"
    Q = _weights(c, "Q", 8, TRACKING_Q if tracking else DEFAULT_Q, definite=False)
    R = _weights(c, "R", 2, TRACKING_R if tracking else DEFAULT_R, definite=True)
    tau = c.number("derivative_time_constant", 0.01, gt=0.0, unit="s")
    hold = c.boolean("hold_integrators_on_stop", False)
    off = c.number("motors_off_at", math.inf, ge=0.0, unit="s")
    delay = c.integer("delay_samples", 0, ge=0)
    if delay not in DELAY_SAMPLES:
        raise c.fail("delay_samples", delay, "0 (the voltage computed at t_k acts over [t_k, t_k+1]) or 1 "
                                             "(over [t_k+1, t_k+2]: one sample of computation delay, as "
                                             "parallel co-simulation masters and many real-time "
                                             "controllers run it)")
    linear, entry, args = None, "", dict[str, Any]()
    if kind == "state-space":
        linear = _state_space(c, here, ts)
    elif kind == "python":
        entry, args = _python_entry(c, here)
    # the plan's keys: checked with every type that sets them (another type ignores them: ignored_keys)
    limits = _plan_limits(c, design_set) if tracking or any(c.has(k) for k in TRACKING_KEYS) else {}
    c.done()
    return ControllerSpec(design_set, allow_negative, ts, method, Q, R, tau, hold, off, delay, kind, linear,
                          entry, args, **limits)


def _plan_limits(c: Table, design_set: ParameterSet) -> dict[str, float]:
    """[controller] type = "tracking": the plan's limits (the planner checks what they leave)."""
    stop = min(abs(float(design_set["rho_min"])), abs(float(design_set["rho_max"])))
    pitch = c.number("pitch_limit", DEFAULT_PITCH_LIMIT, gt=0.0, unit="rad")
    if not pitch < stop:
        raise c.fail("pitch_limit", pitch, f"a pitch limit > 0 and below the design set's pitch stops "
                                           f"(+-{stop:.4g} rad)")
    v_max = float(design_set["V_max"])
    margin = c.number("voltage_margin", DEFAULT_VOLTAGE_MARGIN, ge=0.0, unit="V")
    if not margin < v_max - design_set.u0:
        raise c.fail("voltage_margin", margin, f"a margin >= 0 V that leaves the plan more than the hover "
                                               f"voltage: < V_max - u0 = {v_max - design_set.u0:.4g} V")
    stop_margin = c.number("stop_margin", DEFAULT_STOP_MARGIN, ge=0.0, unit="rad")
    return {"pitch_limit": pitch, "voltage_margin": margin, "stop_margin": stop_margin}


def _state_space(c: Table, here: Path, ts: float) -> LinearController:
    """[controller] type = "state-space": `file` (.npz/.mat, relative to the scenario) or the
    matrices inline, and `x0`."""
    x0 = c.raw("x0", None, "a list of initial controller states")
    if c.has("file"):
        inline = [k for k in INLINE_STATE_SPACE if c.has(k)]
        if inline:
            raise c.fail(inline[0], c.data[inline[0]],
                         "either controller.file or the matrices inline, not both")
        spec = c.string("file", allowed="the path of a .npz or .mat file with arrays A, B, C, D, inputs, "
                                        "outputs (relative to the scenario file)")
        path = Path(spec) if Path(spec).is_absolute() else here / spec
        if not path.is_file():
            raise c.fail("file", spec, f"an existing .npz or .mat file (no file {path})")
        try:
            linear = load_controller_file(path, ts)
            if x0 is not None:
                linear = linear_controller(linear.A, linear.B, linear.C, linear.D, linear.inputs,
                                           x0=x0, source=linear.source)
        except ControllerSpecError as exc:
            if exc.field in ("x0", "file"):
                raise c.fail(exc.field, exc.value if exc.field == "x0" else spec, exc.allowed) from None
            raise c.fail("file", spec, f"array {exc.field} of {path.name} is {exc.value}; allowed: "
                                       f"{exc.allowed}") from None
        return linear
    missing = [k for k in ("A", "B", "C", "D", "inputs") if not c.has(k)]
    if missing:
        raise c.fail(missing[0], None, "controller.file (a .npz or .mat file), or the matrices A, B, C, D "
                                       "and inputs inline, for type = 'state-space'")
    values = {k: c.raw(k, list(OUTPUTS) if k == "outputs" else None, "") for k in INLINE_STATE_SPACE}
    try:
        return linear_controller(**values, x0=x0, source="inline")
    except ControllerSpecError as exc:
        raise c.fail(exc.field, exc.value, exc.allowed) from None


def _python_entry(c: Table, here: Path) -> tuple[str, dict[str, Any]]:
    """[controller] type = "python": `entry` ("file.py:Class", the file relative to the scenario,
    or "module:Class") and `args` (keyword arguments of its constructor). Nothing is imported
    here: a scenario that names code runs it only when allowed (`--allow-code`)."""
    allowed = ("'file.py:Class' (a file relative to the scenario file) or 'module:Class', the class of "
               "an object with inputs and step(t, x) -> (u_f, u_b)")
    spec = c.string("entry", allowed=allowed)
    module, sep, name = spec.rpartition(":")
    if not sep or not module or not name.isidentifier():
        raise c.fail("entry", spec, allowed)
    if module.endswith(".py"):
        path = Path(module) if Path(module).is_absolute() else here / module
        if not path.is_file():
            raise c.fail("entry", spec, f"{allowed}; no file {path}")
        entry = f"{path.resolve()}:{name}"
    elif all(part.isidentifier() for part in module.split(".")):
        entry = spec
    else:
        raise c.fail("entry", spec, allowed)
    args = c.raw("args", {}, "a table of the constructor's keyword arguments")
    if not isinstance(args, dict):
        raise c.fail("args", args, "a table of the constructor's keyword arguments (args = { kp = 1.0 })")
    return entry, dict(args)


def _check_estimates(c: ControllerSpec, o: ObserverSpec, top: Table, where: Any) -> None:
    """A controller that reads the observer's estimates needs the observer on."""
    used = c.linear.inputs if c.linear is not None else ()
    wanted = [n for n in used if n in ESTIMATE_INPUTS]
    if wanted and not o.enabled:
        key = "controller.file" if "file" in top.data.get("controller", {}) else "controller.inputs"
        raise ConfigError(where, key, wanted[0], "inputs without the observer's estimates when "
                                                 "observer.enabled = false (the estimates come from it)")


def _poles(t: Table, default: tuple[float, ...] = DEFAULT_OBSERVER_POLES) -> tuple[complex, ...]:
    allowed = ("7 poles (1/s) with negative real parts: numbers, or [re, im] pairs for complex ones "
               "(each with its conjugate)")
    v = t.raw("poles", list(default), allowed)
    if not isinstance(v, list) or len(v) != 7:
        raise t.fail("poles", v, allowed)
    poles: list[complex] = []
    for p in v:
        if is_number(p):
            poles.append(complex(p, 0.0))
        elif isinstance(p, list) and len(p) == 2 and all(is_number(x) for x in p):
            poles.append(complex(p[0], p[1]))
        else:
            raise t.fail("poles", v, allowed)
    arr = np.array(poles)
    if np.any(arr.real >= 0.0) or not np.allclose(np.sort_complex(arr), np.sort_complex(arr.conj())):
        raise t.fail("poles", v, allowed)
    return tuple(poles)


def _observer(t: Table, controller: str = "lq-servo") -> ObserverSpec:
    enabled = t.boolean("enabled", True)
    if controller == "tracking" and not enabled:
        raise t.fail("enabled", enabled, "true with controller.type = 'tracking' (its feedback acts on the "
                                         "observer's estimate of the deviation from the plan)")
    method = t.string("method", "place", choices=OBSERVER_METHODS)
    default_poles = TRACKING_OBSERVER_POLES if controller == "tracking" else DEFAULT_OBSERVER_POLES
    poles: tuple[complex, ...] = tuple(complex(p) for p in default_poles)
    process = measurement = None
    for key in ("poles", "process_noise", "measurement_noise"):
        applies = "place" if key == "poles" else "kalman"
        if t.has(key) and method != applies:
            other = ("the Kalman gain follows from process_noise and measurement_noise" if applies == "place"
                     else "the placed poles are given by poles")
            raise t.fail(key, t.data[key], f"no '{key}' with observer.method = '{method}': it applies to "
                                          f"method = '{applies}' only ({other})")
    if method == "place":
        poles = _poles(t, default_poles)
    else:
        if t.has("process_noise"):
            process = t.numbers("process_noise", length=4, ge=0.0)
        else:
            t.read.append("process_noise")
        if t.has("measurement_noise"):
            measurement = t.numbers("measurement_noise", length=3, gt=0.0, unit="rad^2")
        else:
            t.read.append("measurement_noise")
    start = t.boolean("start_at_plant_state", False)
    t.done()
    return ObserverSpec(enabled, method, poles, process, measurement, start)


def _compensation(t: Table, observer: ObserverSpec) -> str:
    mode = t.string("mode", "exact" if observer.enabled else "off", choices=COMPENSATION_MODES)
    if mode != "off" and not observer.enabled:
        raise t.fail("mode", mode, "'off' when observer.enabled = false (compensation needs the estimate)")
    t.done()
    return mode


def _times(t: Table, name: str) -> tuple[float, ...]:
    times = t.numbers(name, ge=0.0, unit="s")
    if not times or any(b <= a for a, b in zip(times, times[1:], strict=False)):
        raise t.fail(name, list(times), "a non-empty, strictly increasing list of times >= 0 s")
    return times


def _ramp(t: Table) -> SignalSpec:
    start = t.number("start", 0.0, ge=0.0, unit="s")
    stop = t.number("stop", gt=start, unit="s") if t.has("stop") else math.inf
    t.read.append("stop")
    return SignalSpec("ramp", start=start, stop=stop, slope=t.number("slope", unit="per s"),
                      initial=t.number("initial", 0.0))


def _reference(parent: Table, name: str, stop_time: float, limit: float, why: str) -> SignalSpec:
    """A reference signal whose values over the run stay within ±`limit` rad (`why` says why)."""
    if is_number(parent.data.get(name)):
        return _in_range(parent, name, SignalSpec("constant", value=parent.number(name)), stop_time, limit,
                         why, "")
    if name not in parent.data:
        parent.read.append(name)
        return SignalSpec("constant")
    if not isinstance(parent.data[name], dict):
        parent.read.append(name)
        raise parent.fail(name, parent.data[name], "a constant (rad) or a table with type = "
                          + " | ".join(f"'{k}'" for k in REFERENCE_TYPES))
    t = parent.table(name)
    kind = t.string("type", choices=REFERENCE_TYPES)
    if kind == "constant":
        spec = SignalSpec("constant", value=t.number("value", 0.0, unit="rad"))
    elif kind == "steps":
        times = _times(t, "times")
        values = t.numbers("values", length=len(times), unit="rad (one per time)")
        spec = SignalSpec("steps", times=times, values=values, initial=t.number("initial", 0.0, unit="rad"))
    else:
        spec = _ramp(t)
    rate_limit = t.number("rate_limit", None, gt=0.0, unit="rad/s") if t.has("rate_limit") else None
    t.read.append("rate_limit")
    t.done()
    return _in_range(parent, name, replace(spec, rate_limit=rate_limit), stop_time, limit, why, ".")


def _values(spec: SignalSpec, stop_time: float, sub: str) -> list[tuple[str, float, object, str]]:
    """(key, value, the key's value as written, how the value comes about) of every value a
    reference takes at its extremes over [0, stop_time]."""
    if spec.type == "constant":
        return [("value" if sub else "", spec.value, spec.value, "")]
    if spec.type == "steps":
        return [("initial", spec.initial, spec.initial, ""), *(("values", v, list(spec.values), "")
                                                                for v in spec.values)]
    # ramp: linear between start and stop, so its extremes are its two ends within the run
    end = min(spec.stop, stop_time)
    reached = spec.initial + spec.slope * max(0.0, end - spec.start)
    return [("initial", spec.initial, spec.initial, ""),
            ("slope", reached, spec.slope, f" (the ramp reaches {reached:.4g} rad at t = {end:g} s)")]


def _in_range(parent: Table, name: str, spec: SignalSpec, stop_time: float, limit: float, why: str,
              sub: str) -> SignalSpec:
    """`spec` if every value it takes over [0, stop_time] is within ±limit rad, else ConfigError
    naming the key that takes it out (`sub` is "." for a signal table, "" for a bare number)."""
    for key, value, shown, reach in _values(spec, stop_time, sub):
        if abs(value) > limit:
            raise parent.fail(f"{name}{sub}{key}", shown,
                              f"{name} reference values within ±{limit:.4g} rad ({why}){reach}; angles are "
                              f"in radians, not degrees")
    return spec


def _within_stops(ref: Table, spec: SignalSpec, stop_time: float, plant: PlantSpec, beyond: bool) -> None:
    """Refuse an elevation reference beyond the plant's elevation stops (`eps_min`, `eps_max`):
    the arm would rest on the stop and the run end "ok" (`reference.beyond_stops = true`
    runs it all the same)."""
    if beyond:
        return
    low, high = float(plant.parameters["eps_min"]), float(plant.parameters["eps_max"])
    sub = "" if is_number(ref.data.get("elevation")) else "."
    for key, value, shown, reach in _values(spec, stop_time, sub):
        stop = "eps_max" if value > high else "eps_min" if value < low else None
        if stop is not None:
            raise ref.fail(f"elevation{sub}{key}", shown,
                           f"elevation reference values between the plant's elevation stops eps_min = "
                           f"{low:.4g} rad and eps_max = {high:.4g} rad{reach}: beyond {stop} the arm rests "
                           f"on the stop (reference.beyond_stops = true runs it all the same); angles are "
                           f"in radians, not degrees")


def _disturbances(top: Table, ts: float) -> tuple[DisturbanceSpec, ...]:
    out = []
    for t in top.tables("disturbance"):
        kind = t.string("type", choices=DISTURBANCE_TYPES)
        channel = t.string("input", "w_d", choices=DISTURBANCE_INPUTS)
        if kind == "step":
            spec = SignalSpec("step", time=t.number("time", ge=0.0, unit="s"),
                              value=t.number("value", unit="N.m"))
        elif kind == "ramp":
            spec = _ramp(t)
        elif kind == "gust":
            rate = t.number("rate", gt=0.0, unit="gusts/s")
            if rate > 1.0 / ts:
                raise t.fail("rate", rate, f"a rate > 0 and <= 1 / controller.sample_time ({1.0 / ts:g} "
                                           "gusts/s): at most one gust starting per sample on average")
            spec = SignalSpec("gust", amplitude=t.number("amplitude", ge=0.0, unit="N.m"),
                              duration=t.number("duration", gt=0.0, unit="s"), rate=rate,
                              seed=t.integer("seed", 0, ge=0), mean=t.number("mean", 0.0, unit="N.m"))
        else:
            if channel != "w_d":
                raise t.fail("input", channel, "'w_d' for a clay mass (it loads the elevation axis)")
            spec = SignalSpec("clay", time=t.number("time", ge=0.0, unit="s"),
                              mass=t.number("mass", 0.1, gt=0.0, unit="kg"))
        t.done()
        out.append(DisturbanceSpec(channel, spec))
    return tuple(out)


def _excitations(top: Table, ts: float) -> tuple[ExcitationSpec, ...]:
    nyquist = 0.5 / ts
    out = []
    for t in top.tables("excitation"):
        kind = t.string("type", choices=EXCITATION_TYPES)
        channel = t.string("input", "both", choices=EXCITATION_INPUTS)
        if kind == "step":
            spec = SignalSpec("step", time=t.number("time", ge=0.0, unit="s"),
                              value=t.number("value", unit="V"))
        elif kind == "steps":
            times = _times(t, "times")
            values = t.numbers("values", length=len(times), unit="V (one per time)")
            spec = SignalSpec("steps", times=times, values=values, initial=t.number("initial", 0.0, unit="V"))
        elif kind == "ramp":
            spec = _ramp(t)
        elif kind == "chirp":
            f0, f1 = t.number("f0", ge=0.0, unit="Hz"), t.number("f1", gt=0.0, unit="Hz")
            for key, f in (("f0", f0), ("f1", f1)):
                if f > nyquist:
                    raise t.fail(key, f, f"a frequency <= {nyquist:g} Hz, the Nyquist frequency 1 / (2 "
                                         "controller.sample_time): a faster chirp aliases")
            spec = SignalSpec("chirp", amplitude=t.number("amplitude", ge=0.0, unit="V"), f0=f0, f1=f1,
                              start=t.number("start", 0.0, ge=0.0, unit="s"),
                              duration=t.number("duration", gt=0.0, unit="s"))
        else:
            bit_time = t.number("bit_time", gt=0.0, unit="s")
            if bit_time < ts * (1.0 - 1e-9):
                raise t.fail("bit_time", bit_time, f"a bit time >= controller.sample_time ({ts:g} s): "
                                                   "the voltage is held over each sample, a shorter bit is "
                                                   "not seen")
            spec = SignalSpec("prbs", amplitude=t.number("amplitude", ge=0.0, unit="V"), bit_time=bit_time,
                              start=t.number("start", 0.0, ge=0.0, unit="s"),
                              duration=t.number("duration", gt=0.0, unit="s"),
                              seed=t.integer("seed", 0, ge=0))
        t.done()
        out.append(ExcitationSpec(channel, spec))
    return tuple(out)


def _sensor(t: Table) -> SensorSpec:
    quantise = t.boolean("quantise", True)
    allowed = "3 positive integers (counts per revolution: elevation, pitch, travel)"
    counts = t.raw("counts", list(ENCODER_COUNTS), allowed)
    if (not isinstance(counts, list) or len(counts) != 3
            or not all(isinstance(c, int) and not isinstance(c, bool) and c > 0 for c in counts)):
        raise t.fail("counts", counts, allowed)
    if is_number(t.data.get("noise_std")):
        std = t.number("noise_std", ge=0.0, unit="rad")
        noise = (std, std, std)
    else:
        a, b, c = t.numbers("noise_std", [0.0, 0.0, 0.0], length=3, ge=0.0, unit="rad")
        noise = (a, b, c)
    seed = t.integer("seed", 0, ge=0)
    t.done()
    return SensorSpec(quantise, (counts[0], counts[1], counts[2]), noise, seed)


def _output(t: Table, sample_time: float, stop_time: float, plan: bool = False) -> OutputSpec:
    """[output]; `plan`: "all" signals include the plan's (PLAN_SIGNALS: the tracking servo)."""
    allowed = "a list of formats from " + ", ".join(f"'{f}'" for f in OUTPUT_FORMATS)
    formats = t.raw("formats", list(DEFAULT_FORMATS), allowed)
    if not isinstance(formats, list) or not all(isinstance(f, str) and f in OUTPUT_FORMATS for f in formats):
        raise t.fail("formats", formats, allowed)
    allowed = "'all' or a list of signal names from " + ", ".join(SIGNALS)
    signals = t.raw("signals", "all", allowed)
    if signals == "all":
        names = tuple(n for n in SIGNALS if plan or n not in PLAN_SIGNALS)
    elif isinstance(signals, list) and all(isinstance(s, str) and s in SIGNALS for s in signals):
        names = ("time", *(s for s in dict.fromkeys(signals) if s != "time"))
    else:
        raise t.fail("signals", signals, allowed)
    every = 1
    if t.has("interval"):
        interval = t.number("interval", gt=0.0, unit="s")
        every = round(interval / sample_time)
        if every < 1 or abs(every * sample_time - interval) > 1e-9 * interval or interval > stop_time:
            raise t.fail("interval", interval, f"a multiple of controller.sample_time ({sample_time:g} s), "
                                               f"<= stop_time ({stop_time:g} s)")
    t.read.append("interval")
    t.done()
    return OutputSpec(tuple(dict.fromkeys(formats)), names, every)
