"""Speed of the closed-loop co-simulation, side by side with the alternatives, in one run.

    python -m benchmarks.bench_loop [--quick] [--out benchmarks/results.json]

Every entry runs the paper's experiment on the same FMU (our FMI 2 `Heli3DoF.fmu`), with the
same communication step (Ts = 1 ms) and horizon (60 s; `--quick`: 5 s): nominal parameters,
hover start, observer on, exact compensation, a 0.647 N m wind step at 2 s, encoder
quantisation. The entries (see README.md for what each one times):

- `ours`: `heli3dof.sim.master.run_loop` with `FMUPlant`, recording every signal of SIGNALS;
- `plain_fmpy`: the loop a user writes from fmpy's examples (FMU2Slave.setReal/doStep/getReal
  with lists), the controller as one numpy product of the same composed matrix as ours; checked
  to give our trajectory to 1e-12 rad (it gives it bitwise);
- `plain_fmpy_blocks`: the same loop with observer and servo as separate numpy products (the
  blocks' equations): the same mathematics in another order of operations; its rounding
  differences are never corrected through the quantised measurements and grow as t^2
  (2e-15 rad after 5 s, about 3e-11 rad after 60 s), checked to 1e-9 rad;
- `simulate_fmu`: fmpy's own driver, open loop, replaying our inputs from a table;
- `fmu_alone`: one doStep over the whole horizon (all internal RK4 steps in C);
- `c_driver`: a C program compiled on the fly that dlopens the FMU and calls doStep per 1 ms;
- `c_replay`: the same program replaying our inputs (setReal + doStep per step): the FMU's cost
  on the experiment's trajectory (at exact hover libm's sin/cos of 0 are cheap);
- `python_control`: the same sampled-data loop in python-control (`interconnect` and
  `input_output_response`), plant discretised by the FMU's own RK4 step;
- `lockstep_64` (every sample recorded), `lockstep_64_summary`, `lockstep_256_summary`: 64 and
  256 runs in lockstep by `heli3dof.sim.master.run_loops`, per run-step;
- `fresh_memory_64`, `fresh_memory_64_numpy`: no loop, the 64 record arrays of `lockstep_64`
  allocated and written once (as MemoryRecorder allocates them, and with np.empty): what the
  fresh memory alone costs per run-step.

Repetitions are interleaved (repetition 1 of every entry, then repetition 2, ...) so that a
slow phase of a shared machine hits all entries alike; each figure is the median. Speed targets
are ratios (`TARGETS`); a missed target prints MISSED and a failed trajectory check FAILED,
but the exit status stays 0 (the JSON says which): the figures are for the lead to act on.

A new entry is one function decorated with `@entry` that returns a `Bench`.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import control as ct
import fmpy
import numpy as np
import scipy
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.model_description import ModelDescription

from benchmarks.plain_loop import Controller, fast_loop, user_loop
from heli3dof.blocks.control import Compensator, DisturbanceObserver, LQServo, Saturation
from heli3dof.blocks.signals import Constant, Reference, Sensor, step_signal
from heli3dof.controller.design import Design, design
from heli3dof.model.params import load_parameter_set
from heli3dof.sim.compiled import compile_loop
from heli3dof.sim.loop import COLUMN, PLANT_INPUTS, PLANT_OUTPUTS, SIGNALS, Loop, Result
from heli3dof.sim.master import run_loop
from heli3dof.sim.plant import FMUPlant, resolve_fmu

TS = 1e-3                  # s, controller sample time = communication step
FULL_HORIZON = 60.0        # s
QUICK_HORIZON = 5.0        # s
FULL_REPEATS = 5
ONSET = 2.0                # s, wind step time
TORQUE = 0.647             # N m, wind step (the paper's 100 g of clay)
V_MAX = 24.0               # V, amplifier limit
ENCODER_COUNTS = (4096, 4096, 8192)
PLAIN_TOLERANCE = 1e-12    # rad, plain fmpy loop against ours
#: rad, the plain loop in the blocks' order of operations against ours (the composed matrix): the
#: voltages differ by rounding (< 1e-12 V); the controller only sees quantised angles, so nothing
#: corrects that and it grows through the plant's double integrators, about as t^2 (2.5e-11 rad
#: after 60 s, 2e-15 after 5 s)
BLOCKS_TOLERANCE = 1e-9
ANGLES = ("elevation", "pitch", "travel")
HERE = Path(__file__).resolve().parent


# --- the experiment ---------------------------------------------------------------------------

def paper_loop(d: Design, stop_time: float) -> Loop:
    """The paper's experiment as a fresh `Loop` (as `tests/test_master.paper_loop("exact")`)."""
    return Loop(
        sample_time=TS, stop_time=stop_time, u0=d.model.u0, servo=LQServo(d.servo),
        observer=DisturbanceObserver(d.observer), compensator=Compensator(d.model, "exact"),
        saturation=Saturation(V_MAX), sensor=Sensor(ENCODER_COUNTS),
        reference=Reference(Constant(0.0), Constant(0.0)),
        disturbances={"w_d": step_signal(ONSET, TORQUE)})


@dataclass
class Context:
    """What every entry shares: the FMU, the design, the horizon and our reference run."""

    fmu: Path                  # the FMI 2 FMU file
    unzipdir: str              # the FMU extracted once
    md: ModelDescription
    params: dict[str, float]   # nominal parameter set, SI
    design: Design
    horizon: float             # s
    repeats: int
    workdir: Path              # scratch folder (the C driver)
    reference: Result | None = None  # ours, one untimed run (warm-up, input table, checks)

    @property
    def steps(self) -> int:
        """Communication steps (doStep calls) per run."""
        return int(round(self.horizon / TS))

    @property
    def u0(self) -> float:
        """Hover voltage, V."""
        return self.design.model.u0

    @property
    def hover(self) -> list[float]:
        """Plant inputs at hover [V_f, V_b, w_d, w_p, w_t] (V, N m)."""
        return [self.u0, self.u0, 0.0, 0.0, 0.0]

    def vr(self, name: str) -> int:
        """Value reference of an FMU variable."""
        return next(v.valueReference for v in self.md.modelVariables if v.name == name)


def make_context(horizon: float, repeats: int, workdir: Path) -> Context:
    """Build (if needed) and extract the FMU, design the controller, run ours once."""
    fmu = resolve_fmu("builtin")
    unzipdir = extract(str(fmu), str(workdir / "fmu"))
    ctx = Context(fmu=fmu, unzipdir=unzipdir, md=read_model_description(str(fmu)),
                  params=dict(load_parameter_set("nominal").values), design=design("nominal", sample_time=TS),
                  horizon=horizon, repeats=repeats, workdir=workdir)
    ctx.reference = _ours_once(ctx).result
    return ctx


# --- the benchmark machinery ------------------------------------------------------------------

@dataclass
class Sample:
    """One timed repetition."""

    seconds: float                 # s, the timed region (see Bench.timed)
    setup_seconds: float = 0.0     # s, instantiate to initialised, when timed separately
    result: Any = None             # what the run produced (for the checks)


@dataclass
class Bench:
    """One entry: how to run it once, what is timed, how to check what it produced."""

    name: str
    description: str
    timed: str                                  # what the timed region covers
    steps: int                                  # steps per run (the per-step divisor)
    once: Callable[[], Sample] | None = None    # None: skipped or pending
    check: Callable[[Any], dict[str, Any]] | None = None
    max_repeats: int | None = None
    status: str = "ok"                          # ok | skipped | pending | error
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    samples: list[Sample] = field(default_factory=list)


BenchFactory = Callable[[Context], Bench]
ENTRIES: list[BenchFactory] = []


def entry(factory: BenchFactory) -> BenchFactory:
    """Register an entry (they run in the order they are defined)."""
    ENTRIES.append(factory)
    return factory


def compare(reference: Result, data: np.ndarray, columns: Sequence[str], tolerance: float | None,
            what: str) -> dict[str, Any]:
    """Max abs differences (rad) of the angles of `data` (columns named `columns`) from ours."""
    n = min(len(reference.data), len(data))
    diffs = {name: float(np.max(np.abs(reference[name][:n] - data[:n, columns.index(name)])))
             for name in ANGLES}
    worst = max(diffs.values())
    first = min(n, int(round(QUICK_HORIZON / TS)) + 1)
    early = max(float(np.max(np.abs(reference[name][:first] - data[:first, columns.index(name)])))
                for name in ANGLES)
    out: dict[str, Any] = {"what": what, "samples_compared": n, "samples_reference": len(reference.data),
                           "max_abs_diff_angles": worst, "per_angle": diffs,
                           f"max_abs_diff_angles_first_{QUICK_HORIZON:g}_s": early, "tolerance": tolerance}
    out["passed"] = None if tolerance is None else bool(worst <= tolerance and n == len(reference.data))
    return out


# --- entry: ours ------------------------------------------------------------------------------

def _ours_once(ctx: Context, engine: str = "auto") -> Sample:
    loop = paper_loop(ctx.design, ctx.horizon)
    t0 = time.perf_counter()
    plant = FMUPlant(ctx.fmu, ctx.params, initial_inputs=ctx.hover)
    t1 = time.perf_counter()
    result = run_loop(plant, loop, engine=engine)
    t2 = time.perf_counter()
    plant.close()
    if result.status != "ok":
        raise RuntimeError(f"our run ended '{result.status}': {result.message}")
    return Sample(t2 - t1, t1 - t0, result)


@entry
def ours(ctx: Context) -> Bench:
    """run_loop with FMUPlant: the loop of `heli3dof run`, in process (the native kernel)."""
    return Bench("ours", "run_loop, in process: FMUPlant, the native closed-loop kernel, every signal of "
                 "SIGNALS recorded in memory",
                 "run_loop, in process (setup: FMUPlant construction: model description, instantiate, "
                 "initialise)", ctx.steps, once=lambda: _ours_once(ctx))


@entry
def ours_python(ctx: Context) -> Bench:
    """The master's Python path (the kernel's reference, and the fallback)."""
    return Bench("ours_python", "run_loop(engine='python'), in process: the Python path the kernel is "
                 "tested against, every signal recorded", "run_loop, in process (setup as ours)", ctx.steps,
                 once=lambda: _ours_once(ctx, "python"),
                 check=lambda r: compare(ctx.reference, r.data, list(SIGNALS), 0.0, "Python path == ours"))


# --- entry: the plain fmpy loop ---------------------------------------------------------------

@dataclass(frozen=True)
class PlainMatrices:
    """The controller of the plain loop, from the same design (numpy arrays)."""

    W: np.ndarray       # 7x12 observer step on [xhat[k-1], u[k-1], y[k]] (DisturbanceObserver)
    K: np.ndarray       # 2x8 servo gain K_d on [g, xhat[:6]], V
    q: np.ndarray       # rad per encoder count
    gain: float         # V per N m, exact compensation 1 / (2 K_t L_a)
    u0: float           # V


def plain_matrices(d: Design) -> PlainMatrices:
    """W = [(I - M C) Phi, (I - M C) Gamma, M] as documented by DisturbanceObserver."""
    o = d.observer
    IMC = np.eye(7) - o.M @ o.C_d
    W = np.hstack([IMC @ o.Phi_d, IMC @ o.Gamma_d, o.M])
    q = 2.0 * math.pi / np.array(ENCODER_COUNTS, dtype=float)
    return PlainMatrices(W, d.servo.K_d, q, 1.0 / (2.0 * d.model.K_t * d.model.L_a), d.model.u0)


def _plain_instantiate(ctx: Context, name: str, start: dict[str, float] | None = None) -> FMU2Slave:
    """FMU2Slave as in fmpy's examples: instantiate, start values (the nominal set, then
    `start`), hover inputs, initialise."""
    fmu = FMU2Slave(guid=ctx.md.guid, unzipDirectory=ctx.unzipdir,
                    modelIdentifier=ctx.md.coSimulation.modelIdentifier, instanceName=name)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    types = {v.name: v.type for v in ctx.md.modelVariables}
    for pname, value in {**ctx.params, **(start or {})}.items():
        if types[pname] == "Integer":
            fmu.setInteger([ctx.vr(pname)], [int(value)])
        else:
            fmu.setReal([ctx.vr(pname)], [float(value)])
    fmu.setReal([ctx.vr(n) for n in PLANT_INPUTS], ctx.hover)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu


def plain_loop(fmu: FMU2Slave, m: PlainMatrices, n_steps: int, vr_in: list[int],
               vr_out: list[int]) -> np.ndarray:
    """The user's loop: getReal, numpy controller, setReal, doStep; rows in SIGNALS order."""
    xhat, u_applied, g, r = np.zeros(7), np.zeros(2), np.zeros(2), np.zeros(2)
    rows = []
    for k in range(n_steps + 1):
        t = k * TS
        y = fmu.getReal(vr_out)
        y_meas = m.q * np.floor(np.array(y[:3]) / m.q + 0.5)
        xhat = m.W @ np.concatenate([xhat, u_applied, y_meas])
        u = m.K @ np.concatenate([g, xhat[:6]])
        g = g + TS * (r - y_meas[[0, 2]])
        comp = m.gain * xhat[6]
        v_cmd = m.u0 + u + comp
        v = np.clip(v_cmd, -V_MAX, V_MAX)
        u_applied = v - m.u0
        w_d = TORQUE if t >= ONSET else 0.0
        rows.append([t, *y, *y_meas, *r, *xhat, *u, comp, *v_cmd, *v, w_d, 0.0, 0.0, 0.0, 0.0])
        if k < n_steps:
            fmu.setReal(vr_in, [v[0], v[1], w_d, 0.0, 0.0])
            fmu.doStep(t, TS)
    return np.array(rows)


def _plain_once(ctx: Context, name: str, loop: Callable[..., np.ndarray], controller: Any) -> Sample:
    """Time one plain loop, `loop(fmu, controller, steps, vr_in, vr_out)`, after instantiating
    as fmpy's examples do (the controller's matrices are made before, untimed)."""
    vr_in = [ctx.vr(n) for n in PLANT_INPUTS]
    vr_out = [ctx.vr(n) for n in PLANT_OUTPUTS]
    t0 = time.perf_counter()
    fmu = _plain_instantiate(ctx, name)
    t1 = time.perf_counter()
    data = loop(fmu, controller, ctx.steps, vr_in, vr_out)
    t2 = time.perf_counter()
    fmu.terminate()
    fmu.freeInstance()
    return Sample(t2 - t1, t1 - t0, data)


def _check_plain(ctx: Context, data: np.ndarray, tolerance: float, what: str) -> dict[str, Any]:
    assert ctx.reference is not None
    out = compare(ctx.reference, data, list(SIGNALS), tolerance, what)
    n = min(len(data), len(ctx.reference.data))
    out["max_abs_diff_all_signals"] = float(np.max(np.abs(ctx.reference.data[:n] - data[:n])))
    out["w_d_est_final"] = float(data[-1, COLUMN["w_d_est"]])
    return out


@entry
def plain_fmpy_blocks(ctx: Context) -> Bench:
    """The loop a user writes from fmpy's examples, controller written block by block."""
    return Bench("plain_fmpy_blocks", "FMU2Slave.getReal/setReal/doStep with lists, observer and servo as "
                 "separate numpy products (the blocks' equations), each sample a list built by unpacking "
                 "and appended to a list (the previous benchmark's plain loop)",
                 "the loop and the final np.array (setup: FMU2Slave, instantiate, start values, initialise)",
                 ctx.steps, once=lambda: _plain_once(ctx, "plain", plain_loop, plain_matrices(ctx.design)),
                 check=lambda data: _check_plain(ctx, data, BLOCKS_TOLERANCE,
                                                 "plain fmpy loop (blocks' order of operations) ~ ours"))


def plain_controller(ctx: Context) -> Controller:
    """Our composed controller as the plain loops' arrays (made before, untimed)."""
    c = compile_loop(paper_loop(ctx.design, ctx.horizon))
    return Controller(c.F, c.q, c.x0, c.u0, c.v_max, c.compensation_gain, c.layout.nc, ONSET, TORQUE)


def _with_ts(loop: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
    """`loop(fmu, controller, steps, vr_in, vr_out)` at Ts."""
    return lambda fmu, c, n, vr_in, vr_out: loop(fmu, c, n, TS, vr_in, vr_out)


@entry
def plain_fmpy(ctx: Context) -> Bench:
    """The loop an fmpy user writes (benchmarks/plain_loop.user_loop), with our controller."""
    return Bench("plain_fmpy", "the loop as fmpy users write it: FMU2Slave.getReal/setReal/doStep with "
                 "lists, the controller as one numpy product of the composed matrix, each sample a row of a "
                 "preallocated numpy record", "the loop (setup: FMU2Slave, instantiate, start values, "
                 "initialise)", ctx.steps,
                 once=lambda: _plain_once(ctx, "plain-user", _with_ts(user_loop), plain_controller(ctx)),
                 check=lambda data: _check_plain(ctx, data, PLAIN_TOLERANCE, "plain fmpy loop == ours"))


@entry
def plain_fmpy_fast(ctx: Context) -> Bench:
    """The fastest loop we wrote with fmpy's public API (benchmarks/plain_loop.fast_loop)."""
    return Bench("plain_fmpy_fast", "the fastest loop with fmpy's public API: FMU2Slave.fmi2GetReal/"
                 "fmi2SetReal/fmi2DoStep on ctypes arrays made once, numpy in place, preallocated record",
                 "the loop (setup as plain_fmpy)", ctx.steps,
                 once=lambda: _plain_once(ctx, "plain-fast", _with_ts(fast_loop), plain_controller(ctx)),
                 check=lambda data: _check_plain(ctx, data, PLAIN_TOLERANCE, "fastest fmpy loop == ours"))


# --- entry: fmpy's simulate_fmu ---------------------------------------------------------------

def input_table(result: Result) -> np.ndarray:
    """Our plant inputs as fmpy's structured input array: time, V_f, V_b, w_d, w_p, w_t."""
    table = np.zeros(len(result.data), dtype=[("time", float)] + [(n, float) for n in PLANT_INPUTS])
    table["time"] = result["time"]
    for name in PLANT_INPUTS:
        table[name] = result[name]
    return table


def _simulate_once(ctx: Context, table: np.ndarray) -> Sample:
    t0 = time.perf_counter()
    out = simulate_fmu(str(ctx.fmu), start_time=0.0, stop_time=ctx.horizon,
                       output_interval=TS, start_values=ctx.params, input=table, output=list(PLANT_OUTPUTS))
    t1 = time.perf_counter()
    return Sample(t1 - t0, 0.0, out)


def _check_simulate(ctx: Context, out: np.ndarray) -> dict[str, Any]:
    assert ctx.reference is not None
    data = np.column_stack([out[n] for n in ANGLES])
    return compare(ctx.reference, data, list(ANGLES), None, "simulate_fmu replaying our inputs vs ours")


@entry
def simulate(ctx: Context) -> Bench:
    """fmpy's own driver, open loop with an input table."""
    assert ctx.reference is not None
    table = input_table(ctx.reference)
    return Bench("simulate_fmu", f"fmpy.simulate_fmu, open loop, input table of our inputs "
                 f"({len(table)} rows), output_interval = 1 ms, the six plant outputs recorded",
                 "the whole simulate_fmu call on the .fmu file (read the model description, extract, "
                 "instantiate, start values, initialise, loop, result array)", ctx.steps,
                 once=lambda: _simulate_once(ctx, table), check=lambda out: _check_simulate(ctx, out),
                 extra={"input_rows": len(table)})


# --- entry: the FMU alone ---------------------------------------------------------------------

#: rad: the FMU alone starts tilted (as scenarios/identify-release.toml), so that its one doStep
#: integrates a moving trajectory (at exact hover every angle stays 0, where sin and cos are cheap)
TILT = {"eps0": -0.25, "rho0": 0.2, "lambda0": 0.5}


def _alone_once(ctx: Context) -> Sample:
    t0 = time.perf_counter()
    fmu = _plain_instantiate(ctx, "alone", TILT)
    t1 = time.perf_counter()
    fmu.doStep(0.0, ctx.horizon)
    t2 = time.perf_counter()
    y = fmu.getReal([ctx.vr(n) for n in ANGLES])
    fmu.terminate()
    fmu.freeInstance()
    return Sample(t2 - t1, t1 - t0, y)


def _internal_steps(ctx: Context) -> int:
    """RK4 steps the FMU takes for one doStep over the horizon (fewest substeps <= step_size)."""
    ratio = ctx.horizon / ctx.params["step_size"]
    return max(1, math.ceil(ratio - 1e-9 * ratio))


@entry
def fmu_alone(ctx: Context) -> Bench:
    """The limit: one doStep over the whole horizon, constant hover inputs."""
    n = _internal_steps(ctx)
    tilt = ", ".join(f"{k} = {v:g}" for k, v in TILT.items())
    return Bench("fmu_alone", f"the C limit: one doStep(0, {ctx.horizon:g} s) from a tilted start "
                 f"({tilt} rad, hover voltages): {n} internal RK4 steps of a moving trajectory in C, no "
                 "Python between them",
                 "the one doStep call (setup: instantiate, start values, initialise)", n,
                 once=lambda: _alone_once(ctx),
                 check=lambda y: {"what": "final angles from the tilted start (rad)", "angles": list(y),
                                  "passed": None})


# --- entries: C drivers ----------------------------------------------------------------------

C_DRIVER = r"""
/* fmu_steps <library> <guid> <resource-uri> <steps> <h> <vr_in,...> <vr_out,...> <inputs.bin>
 *
 * dlopen the FMI 2 binary, set the initial inputs FMU_STEPS_HOLD (environment, comma-separated,
 * one per <vr_in>) and initialise; then per step k (t = k h): in replay mode set the inputs of
 * row k of <inputs.bin> (raw doubles, <steps> rows), then fmi2DoStep(t, h). With "-" instead of
 * a file the initial inputs are held (no setReal in the loop). Prints
 * {"seconds": ..., "outputs": [...]}: seconds of the stepping loop (CLOCK_MONOTONIC), and the
 * outputs <vr_out> at the end. */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

enum { MAX_VR = 16 };

typedef void *Component;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, int);
    void *componentEnvironment;
} Callbacks;
typedef Component (*InstantiateFn)(const char *, int, const char *, const char *, const Callbacks *,
                                   int, int);
typedef int (*SetupFn)(Component, int, double, double, int, double);
typedef int (*ComponentFn)(Component);
typedef int (*RealFn)(Component, const unsigned int *, size_t, double *);
typedef int (*DoStepFn)(Component, double, double, int);
typedef void (*FreeFn)(Component);

static void logger(void *env, const char *name, int status, const char *category, const char *message, ...) {
    (void)env;
    fprintf(stderr, "[%s %s status %d] %s\n", name ? name : "", category ? category : "", status,
            message ? message : "");
}

static void *sym(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "missing symbol %s\n", name);
        exit(2);
    }
    return f;
}

static void check(int status, const char *what) {
    if (status > 1) {
        fprintf(stderr, "%s returned status %d\n", what, status);
        exit(3);
    }
}

static size_t parse_list(const char *text, unsigned int *vr, double *value) {
    size_t n = 0;
    char *end;
    const char *p = text;
    while (*p && n < MAX_VR) {
        if (vr) vr[n] = (unsigned int)strtoul(p, &end, 10);
        else value[n] = strtod(p, &end);
        if (end == p) break;
        n++;
        p = *end == ',' ? end + 1 : end;
    }
    return n;
}

int main(int argc, char **argv) {
    if (argc != 9) {
        fprintf(stderr, "usage: fmu_steps lib guid uri steps h vr_in vr_out inputs.bin|-\n");
        return 1;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 2;
    }
    InstantiateFn instantiate;
    SetupFn setup;
    ComponentFn enter, exit_init, terminate;
    RealFn set_real, get_real;
    DoStepFn do_step;
    FreeFn free_instance;
    /* POSIX: a data pointer from dlsym converts to a function pointer through this idiom */
    *(void **)&instantiate = sym(lib, "fmi2Instantiate");
    *(void **)&setup = sym(lib, "fmi2SetupExperiment");
    *(void **)&enter = sym(lib, "fmi2EnterInitializationMode");
    *(void **)&exit_init = sym(lib, "fmi2ExitInitializationMode");
    *(void **)&terminate = sym(lib, "fmi2Terminate");
    *(void **)&set_real = sym(lib, "fmi2SetReal");
    *(void **)&get_real = sym(lib, "fmi2GetReal");
    *(void **)&do_step = sym(lib, "fmi2DoStep");
    *(void **)&free_instance = sym(lib, "fmi2FreeInstance");

    const long steps = atol(argv[4]);
    const double h = strtod(argv[5], NULL);
    unsigned int vr_in[MAX_VR], vr_out[MAX_VR];
    const size_t n_in = parse_list(argv[6], vr_in, NULL), n_out = parse_list(argv[7], vr_out, NULL);
    const int replay = strcmp(argv[8], "-") != 0;
    double hold[MAX_VR], out[MAX_VR];
    double *table = NULL;
    if (!getenv("FMU_STEPS_HOLD") || parse_list(getenv("FMU_STEPS_HOLD"), NULL, hold) != n_in) {
        fprintf(stderr, "FMU_STEPS_HOLD must give %zu comma-separated inputs\n", n_in);
        return 1;
    }
    if (replay) {
        FILE *f = fopen(argv[8], "rb");
        table = (double *)malloc(sizeof(double) * (size_t)steps * n_in);
        if (!f || !table || fread(table, sizeof(double) * n_in, (size_t)steps, f) != (size_t)steps) {
            fprintf(stderr, "cannot read %ld rows of %zu inputs from %s\n", steps, n_in, argv[8]);
            return 2;
        }
        fclose(f);
    }
    Callbacks callbacks = {logger, calloc, free, NULL, NULL};
    Component c = instantiate("c-driver", 1, argv[2], argv[3], &callbacks, 0, 0);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate failed\n");
        return 3;
    }
    check(setup(c, 0, 0.0, 0.0, 0, 0.0), "fmi2SetupExperiment");
    check(set_real(c, vr_in, n_in, hold), "fmi2SetReal");
    check(enter(c), "fmi2EnterInitializationMode");
    check(exit_init(c), "fmi2ExitInitializationMode");

    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (long k = 0; k < steps; k++) {
        if (replay && set_real(c, vr_in, n_in, table + (size_t)k * n_in) > 1) {
            fprintf(stderr, "fmi2SetReal failed at step %ld\n", k);
            return 3;
        }
        if (do_step(c, (double)k * h, h, 1) > 1) {
            fprintf(stderr, "fmi2DoStep failed at step %ld\n", k);
            return 3;
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    check(get_real(c, vr_out, n_out, out), "fmi2GetReal");
    printf("{\"seconds\": %.9f, \"outputs\": [",
           (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec));
    for (size_t i = 0; i < n_out; i++) printf("%s%.17g", i ? ", " : "", out[i]);
    printf("]}\n");
    terminate(c);
    free_instance(c);
    if (replay) free(table);
    dlclose(lib);
    return 0;
}
"""


def compile_c_driver(workdir: Path) -> tuple[Path | None, str]:
    """Compile C_DRIVER once with the system C compiler; (executable or None, command or why not)."""
    exe = workdir / "fmu_steps"
    if exe.exists():
        return exe, "compiled"
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None, "no C compiler (cc) on PATH"
    src = workdir / "fmu_steps.c"
    src.write_text(C_DRIVER)
    cmd = [cc, "-std=c99", "-O2", "-o", str(exe), str(src), "-ldl"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return None, f"compiling the C driver failed: {exc}"
    if proc.returncode != 0:
        return None, f"compiling the C driver failed: {proc.stderr.strip()[:500]}"
    return exe, " ".join(cmd[:4])


def _c_once(ctx: Context, exe: Path, inputs: Path | None) -> Sample:
    """One run of the C driver: replaying `inputs` (raw doubles), or holding hover if None."""
    library = Path(ctx.unzipdir) / "binaries" / fmpy.platform / (
        ctx.md.coSimulation.modelIdentifier + fmpy.sharedLibraryExtension)
    vr_in = ",".join(str(ctx.vr(n)) for n in PLANT_INPUTS)
    vr_out = ",".join(str(ctx.vr(n)) for n in ANGLES)
    args = [str(exe), str(library), ctx.md.guid, (Path(ctx.unzipdir) / "resources").as_uri(), str(ctx.steps),
            repr(TS), vr_in, vr_out, str(inputs) if inputs else "-"]
    env = {**os.environ, "FMU_STEPS_HOLD": ",".join(repr(v) for v in ctx.hover)}
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"C driver exit {proc.returncode}: {proc.stderr.strip()[:500]}")
    out = json.loads(proc.stdout)
    return Sample(float(out["seconds"]), 0.0, out["outputs"])


def _c_bench(ctx: Context, name: str, description: str, inputs: Path | None,
             check: Callable[[Any], dict[str, Any]]) -> Bench:
    exe, message = compile_c_driver(ctx.workdir)
    bench = Bench(name, description, "the stepping loop, timed inside C (CLOCK_MONOTONIC)", ctx.steps,
                  extra={"compile": message})
    if exe is None:
        bench.status, bench.message = "skipped", message
    else:
        bench.once, bench.check = (lambda: _c_once(ctx, exe, inputs)), check
    return bench


@entry
def c_driver(ctx: Context) -> Bench:
    """doStep 60,000 times from C (dlopen), 1 ms steps, constant hover inputs."""
    return _c_bench(ctx, "c_driver", f"a C program (dlopen, dlsym) calling fmi2DoStep {ctx.steps} times with "
                    "h = 1 ms, hover inputs held", None,
                    lambda y: {"what": "final angles at hover (rad)", "angles": list(y), "passed": None})


def _check_final(ctx: Context, angles: Sequence[float], what: str) -> dict[str, Any]:
    assert ctx.reference is not None
    data = np.asarray(angles, dtype=float)[None, :]
    last = ctx.reference.data[-1:]
    diff = float(np.max(np.abs(last[0, [COLUMN[n] for n in ANGLES]] - data[0])))
    return {"what": what, "angles": list(angles), "final_abs_diff_angles": diff, "passed": None}


@entry
def c_replay(ctx: Context) -> Bench:
    """Our experiment's inputs replayed from C: setReal + doStep per 1 ms step, no Python."""
    assert ctx.reference is not None
    inputs = ctx.workdir / "inputs.bin"
    np.ascontiguousarray(ctx.reference.data[:ctx.steps, [COLUMN[n] for n in PLANT_INPUTS]]).tofile(inputs)
    return _c_bench(ctx, "c_replay", f"the C program replaying our inputs: fmi2SetReal (5 inputs) + "
                    f"fmi2DoStep, {ctx.steps} times, h = 1 ms: the FMU's cost on the experiment's trajectory",
                    inputs, lambda y: _check_final(ctx, y, "C replay of our inputs: final angles vs ours"))


# --- entry: python-control --------------------------------------------------------------------

@dataclass(frozen=True)
class PlantConstants:
    """The nonlinear plant's constants, combined in the order of fmu_src/model.c (tau_m = 0)."""

    K_t: float       # N/V
    V_max: float     # V
    J_e: float       # kg m^2
    J_p: float       # kg m^2
    L_a: float       # m
    L_h: float       # m
    gA: float        # N m: g ((M_f+M_b) L_a - M_w L_w)
    gML: float       # N m: g (M_f-M_b) L_h
    p6: float        # kg m^2: (M_f-M_b) L_a L_h
    b_e: float       # N m s/rad
    b_p: float
    b_t: float

    @classmethod
    def of(cls, p: dict[str, float]) -> PlantConstants:
        if p["tau_m"] != 0.0 or int(p["model"]) != 1:
            raise ValueError("the python-control plant covers the nonlinear model without motor lag only")
        M, L_a, L_h = p["M_f"] + p["M_b"], p["L_a"], p["L_h"]
        return cls(K_t=p["K_t"], V_max=p["V_max"], J_e=M * L_a * L_a + p["M_w"] * p["L_w"] * p["L_w"],
                   J_p=M * L_h * L_h, L_a=L_a, L_h=L_h, gA=p["g"] * (M * L_a - p["M_w"] * p["L_w"]),
                   gML=p["g"] * (p["M_f"] - p["M_b"]) * L_h, p6=(p["M_f"] - p["M_b"]) * L_a * L_h,
                   b_e=p["b_e"], b_p=p["b_p"], b_t=p["b_t"])


def accelerations(c: PlantConstants, x: Sequence[float], u: Sequence[float]) -> tuple[float, float, float]:
    """[eps'', rho'', lam''] (rad/s^2) of the nonlinear plant, as model.c computes them."""
    T_f = c.K_t * min(max(u[0], -c.V_max), c.V_max)
    T_b = c.K_t * min(max(u[1], -c.V_max), c.V_max)
    cos_rho, cos_eps = math.cos(x[1]), math.cos(x[0])
    dd_eps = (c.L_a * (T_f + T_b) * cos_rho - c.gA * cos_eps - c.b_e * x[3] - u[2]) / c.J_e
    dd_rho = (c.L_h * (T_f - T_b) - c.gML * cos_rho - c.p6 * dd_eps - c.b_p * x[4] + u[3]) / c.J_p
    dd_lam = (-c.L_a * (T_f + T_b) * math.sin(x[1]) * cos_eps - c.b_t * x[5] + u[4]) / c.J_e
    return dd_eps, dd_rho, dd_lam


def rk4_step(c: PlantConstants, x: Sequence[float], u: Sequence[float], h: float) -> np.ndarray:
    """One classic RK4 step of h (s) with inputs held, the FMU's own step (heli_rk4_step)."""
    def f(s: Sequence[float]) -> list[float]:
        return [s[3], s[4], s[5], *accelerations(c, s, u)]
    x6 = [float(v) for v in x[:6]]
    k1 = f(x6)
    k2 = f([x6[i] + 0.5 * h * k1[i] for i in range(6)])
    k3 = f([x6[i] + 0.5 * h * k2[i] for i in range(6)])
    k4 = f([x6[i] + h * k3[i] for i in range(6)])
    new = [x6[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(6)]
    return np.array([*new, x[6], x[7]])


def control_systems(ctx: Context) -> tuple[Any, Any, Any]:
    """(closed loop, discrete RK4 plant, controller) as python-control systems, dt = Ts."""
    c, m = PlantConstants.of(ctx.params), plain_matrices(ctx.design)

    def plant_update(t: float, x: np.ndarray, u: np.ndarray, params: Any) -> np.ndarray:
        return rk4_step(c, x, [u[0], u[1], u[2], 0.0, 0.0], TS)

    def plant_output(t: float, x: np.ndarray, u: np.ndarray, params: Any) -> np.ndarray:
        return x[:6]

    def core(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        y_meas = m.q * np.floor(np.asarray(y, dtype=float) / m.q + 0.5)
        xhat = m.W @ np.concatenate([x[:7], x[7:9], y_meas])
        u = m.K @ np.concatenate([x[9:11], xhat[:6]])
        v = np.clip(m.u0 + u + m.gain * xhat[6], -V_MAX, V_MAX)
        g_next = x[9:11] + TS * (np.zeros(2) - y_meas[[0, 2]])
        return xhat, v, g_next

    def ctrl_update(t: float, x: np.ndarray, y: np.ndarray, params: Any) -> np.ndarray:
        xhat, v, g_next = core(x, y)
        return np.concatenate([xhat, v - m.u0, g_next])

    def ctrl_output(t: float, x: np.ndarray, y: np.ndarray, params: Any) -> np.ndarray:
        xhat, v, _ = core(x, y)
        return np.array([v[0], v[1], xhat[6]])

    plant = ct.nlsys(plant_update, plant_output, inputs=["V_f", "V_b", "w_d"], outputs=list(PLANT_OUTPUTS),
                     states=8, dt=TS, name="plant")
    ctrl = ct.nlsys(ctrl_update, ctrl_output, inputs=list(ANGLES), outputs=["V_f", "V_b", "w_d_est"],
                    states=11, dt=TS, name="controller")
    loop = ct.interconnect([plant, ctrl], inputs=["w_d"], outputs=[*PLANT_OUTPUTS, "V_f", "V_b", "w_d_est"],
                           check_unused=False, name="closed_loop")
    return loop, plant, ctrl


def mixed_timebase_message(ctx: Context, ctrl: Any) -> str:
    """What python-control says to a continuous plant (dt = 0) wired to the 1 ms controller."""
    c = PlantConstants.of(ctx.params)

    def rhs(t: float, x: np.ndarray, u: np.ndarray, params: Any) -> np.ndarray:
        return np.array([x[3], x[4], x[5], *accelerations(c, x, [u[0], u[1], u[2], 0.0, 0.0]), 0.0, 0.0])

    plant_c = ct.nlsys(rhs, lambda t, x, u, params: x[:6], inputs=["V_f", "V_b", "w_d"],
                       outputs=list(PLANT_OUTPUTS), states=8, dt=0, name="plant_continuous")
    try:
        ct.interconnect([plant_c, ctrl], inputs=["w_d"], outputs=list(PLANT_OUTPUTS), check_unused=False)
    except Exception as exc:  # python-control raises ValueError for mixed time bases
        return f"{type(exc).__name__}: {exc}"
    return "accepted (python-control did not refuse the mixed time bases)"


def _control_once(ctx: Context, loop: Any, x0: np.ndarray) -> Sample:
    T = np.arange(ctx.steps + 1) * TS
    w_d = np.where(T >= ONSET, TORQUE, 0.0)
    t0 = time.perf_counter()
    resp = ct.input_output_response(loop, T, w_d, X0=x0)
    t1 = time.perf_counter()
    return Sample(t1 - t0, 0.0, np.asarray(resp.outputs).T)


def _check_control(ctx: Context, outputs: np.ndarray) -> dict[str, Any]:
    assert ctx.reference is not None
    names = [*PLANT_OUTPUTS, "V_f", "V_b", "w_d_est"]
    out = compare(ctx.reference, outputs, names, None, "python-control loop vs ours")
    out["w_d_est_final"] = float(outputs[-1, names.index("w_d_est")])
    return out


@entry
def python_control(ctx: Context) -> Bench:
    """The same sampled-data loop with control.interconnect + input_output_response."""
    t0 = time.perf_counter()
    loop, _plant, ctrl = control_systems(ctx)
    build = time.perf_counter() - t0
    x0 = np.zeros(8 + 11)
    x0[6] = x0[7] = ctx.params["K_t"] * ctx.u0  # thrust states at hover (unused when tau_m = 0)
    return Bench("python_control", "control.interconnect of a discrete plant (one RK4 step of 1 ms per "
                 "sample, model.c's equations in Python) and the discrete controller; "
                 "control.input_output_response", "input_output_response (setup, not timed: nlsys and "
                 "interconnect)", ctx.steps, once=lambda: _control_once(ctx, loop, x0),
                 check=lambda outputs: _check_control(ctx, outputs),
                 extra={"build_seconds": build, "mixed_timebase": mixed_timebase_message(ctx, ctrl)})


# --- entries: runs in lockstep ------------------------------------------------------------------

LOCKSTEP_RUNS = 64


def _lockstep_once(ctx: Context, runs: int, summary: bool) -> Sample:
    from heli3dof.output.recording import SummaryRecorder
    from heli3dof.sim.master import run_loops

    loops = [paper_loop(ctx.design, ctx.horizon) for _ in range(runs)]
    t0 = time.perf_counter()
    plants = [FMUPlant(ctx.fmu, ctx.params, initial_inputs=ctx.hover, instance_name=f"plant{i}")
              for i in range(runs)]
    t1 = time.perf_counter()
    results = run_loops(plants, loops, recorders=[SummaryRecorder() for _ in loops] if summary else None)
    t2 = time.perf_counter()
    for plant in plants:
        plant.close()
    bad = [r for r in results if r.status != "ok"]
    if bad:
        raise RuntimeError(f"{len(bad)} lockstep runs ended '{bad[0].status}': {bad[0].message}")
    return Sample(t2 - t1, t1 - t0, results)


def _check_lockstep(ctx: Context, results: list[Result]) -> dict[str, Any]:
    assert ctx.reference is not None
    if not len(results[0].data):  # summary only: the metrics
        same = all(r.metrics == ctx.reference.metrics for r in results)
        return {"what": "lockstep runs' metrics == ours", "passed": same, "max_abs_diff_angles": None}
    out = compare(ctx.reference, results[0].data, list(SIGNALS), 0.0, "lockstep run 0 == ours")
    out["runs_equal"] = all(np.array_equal(r.data, results[0].data) for r in results)
    out["passed"] = bool(out["passed"] and out["runs_equal"])
    return out


def _lockstep_bench(ctx: Context, runs: int, summary: bool) -> Bench:
    kept = ("summary only (no samples kept, metrics on the fly)" if summary
            else "every signal recorded in memory")
    name = f"lockstep_{runs}" + ("_summary" if summary else "")
    return Bench(name, f"{runs} runs of the experiment in one process, stepped in lockstep by run_loops "
                 f"(native kernel), {kept}; per run-step",
                 f"run_loops (setup: {runs} FMUPlant constructions)",
                 runs * ctx.steps, once=lambda: _lockstep_once(ctx, runs, summary),
                 check=lambda results: _check_lockstep(ctx, results), max_repeats=3)


@entry
def lockstep_64(ctx: Context) -> Bench:
    """64 runs in lockstep, every sample recorded (the figure is per run-step)."""
    return _lockstep_bench(ctx, LOCKSTEP_RUNS, summary=False)


@entry
def lockstep_64_summary(ctx: Context) -> Bench:
    """64 runs in lockstep, summary only."""
    return _lockstep_bench(ctx, LOCKSTEP_RUNS, summary=True)


@entry
def lockstep_256_summary(ctx: Context) -> Bench:
    """256 runs in lockstep, summary only (256 recorded in memory would be 3.8 GB)."""
    return _lockstep_bench(ctx, 4 * LOCKSTEP_RUNS, summary=True)


def _fresh_once(ctx: Context, allocate: Callable[[tuple[int, int]], np.ndarray]) -> Sample:
    n = int(round(ctx.horizon / TS)) + 1
    t0 = time.perf_counter()
    arrays = [allocate((n, len(SIGNALS))) for _ in range(LOCKSTEP_RUNS)]
    for a in arrays:
        a[...] = 0.0
    return Sample(time.perf_counter() - t0)


def _fresh_bench(ctx: Context, name: str, allocate: Callable[[tuple[int, int]], np.ndarray],
                 how: str) -> Bench:
    return Bench(name, f"the memory alone of lockstep_64's records: {LOCKSTEP_RUNS} arrays of every sample "
                 f"x {len(SIGNALS)} signals, {how}, each written once (its first touch); per run-step",
                 "allocation and the one write", LOCKSTEP_RUNS * ctx.steps,
                 once=lambda: _fresh_once(ctx, allocate), max_repeats=3)


@entry
def fresh_memory_64(ctx: Context) -> Bench:
    """What lockstep_64's records cost as fresh memory, as MemoryRecorder allocates them."""
    from heli3dof.sim.recorder import fresh_array

    return _fresh_bench(ctx, "fresh_memory_64", fresh_array,
                        "as MemoryRecorder allocates them (sim.recorder.fresh_array: own memory map)")


@entry
def fresh_memory_64_numpy(ctx: Context) -> Bench:
    """The same with np.empty (numpy advises huge pages for large arrays)."""
    return _fresh_bench(ctx, "fresh_memory_64_numpy", np.empty, "np.empty (numpy's madvise huge pages)")


# --- whole-process figures (benchmarks/bench_process.py) -----------------------------------------

def process_figures(ctx: Context, quick: bool, log: Callable[[str], None]) -> dict[str, Any]:
    """Peak memory of long runs, heli3dof run against a plain fmpy script end to end, and the
    10,000-run summary-only study, each in fresh processes (after the timed entries)."""
    from benchmarks import bench_process as bp

    work = ctx.workdir / "process"
    work.mkdir(exist_ok=True)
    out: dict[str, Any] = {}
    long_runs = ((60.0, "run_60s"), (120.0 if quick else 3600.0, "run_long"),
                 (120.0 if quick else 86400.0, "run_24h"))
    for stop, key in long_runs:
        try:
            out[key] = bp.peak_of_run(work, key.replace("_", "-"), stop)
            log(f"{key}: {stop:g} s, peak RSS {out[key]['peak_rss_mb']:.0f} MB, {out[key]['wall_s']:.1f} s")
        except Exception as exc:
            out[key] = {"error": f"{type(exc).__name__}: {exc}"}
    try:
        out["whole_process"] = bp.whole_process(work, ctx.horizon, ctx.fmu, plain_controller(ctx), ctx.params,
                                                1 if quick else 3)
        log(f"whole process: {out['whole_process']['median_s']}")
    except Exception as exc:
        out["whole_process"] = {"error": f"{type(exc).__name__}: {exc}"}
    try:
        out["batch_10000"] = bp.batch_pss(work, 200 if quick else 10000)
        log(f"batch: {out['batch_10000'].get('sampled_sum_peak_mb')}")
    except Exception as exc:
        out["batch_10000"] = {"error": f"{type(exc).__name__}: {exc}"}
    return out


# --- figures, targets, reports ----------------------------------------------------------------

def summarise(bench: Bench) -> dict[str, Any]:
    """The JSON figure of an entry: medians over its repetitions, per step (us) and per second."""
    fig: dict[str, Any] = {"name": bench.name, "description": bench.description, "timed": bench.timed,
                           "status": bench.status, "message": bench.message, "steps": bench.steps,
                           "repetitions": len(bench.samples), **bench.extra}
    fig["seconds"] = [s.seconds for s in bench.samples]
    fig["setup_seconds"] = [s.setup_seconds for s in bench.samples]
    for key in ("median_s", "median_setup_s", "us_per_step", "us_per_step_with_setup", "steps_per_s"):
        fig[key] = None
    if bench.samples:
        med = statistics.median(fig["seconds"])
        med_total = statistics.median(s.seconds + s.setup_seconds for s in bench.samples)
        fig.update(median_s=med, median_setup_s=statistics.median(fig["setup_seconds"]),
                   us_per_step=1e6 * med / bench.steps, us_per_step_with_setup=1e6 * med_total / bench.steps,
                   steps_per_s=bench.steps / med)
    last = bench.samples[-1].result if bench.samples else None
    fig["check"] = bench.check(last) if bench.check and last is not None else None
    fig["mb_kept_per_run"] = kept_mb(last)
    return fig


def kept_mb(result: Any) -> float | None:
    """MB of samples a run keeps when it ends (its recorded arrays), per run."""
    if isinstance(result, list) and result and isinstance(result[0], Result):
        return sum(r.data.nbytes for r in result) / len(result) / 2**20
    if isinstance(result, Result):
        return result.data.nbytes / 2**20
    if isinstance(result, np.ndarray) and result.size > 100:
        return result.nbytes / 2**20
    return None


@dataclass(frozen=True)
class Target:
    """ratio = figures[num][field] / figures[den][field], compared with `threshold`."""

    key: str
    text: str
    num: str
    den: str
    field: str
    op: str                 # ">=" or "<="
    threshold: float


TARGETS = (
    Target("ours_vs_plain_fmpy", "run_loop in process at least 15x the plain fmpy loop's step rate",
           "plain_fmpy", "ours", "us_per_step", ">=", 15.0),
    Target("ours_vs_fmu_alone", "run_loop in process within 5x of the C limit (one doStep over the horizon "
           "on a moving trajectory; cost per step, ours / limit)",
           "ours", "fmu_alone", "us_per_step", "<=", 5.0),
    Target("lockstep_vs_plain_fmpy", "64 runs in lockstep, every sample recorded, at least 40x the plain "
           "loop's per-run-step rate", "plain_fmpy", "lockstep_64", "us_per_step", ">=", 40.0),
    Target("lockstep_256_vs_64", "256 runs in lockstep no slower per run-step than 64 (both summary only; "
           "256 / 64)", "lockstep_256_summary", "lockstep_64_summary", "us_per_step", "<=", 1.0),
    Target("ours_vs_simulate_fmu", "ours at least 2x the steps/s of fmpy's simulate_fmu (both with setup)",
           "simulate_fmu", "ours", "us_per_step_with_setup", ">=", 2.0),
    Target("run_24h_peak_rss", "24 h simulated at Ts = 1 ms, CSV every 10 ms: peak RSS of the whole "
           "heli3dof run process, MB", "run_24h.peak_rss_mb", "", "", "<=", 250.0),
    Target("long_run_peak_growth", "peak RSS of a 3600 s run minus that of a 60 s run, MB",
           "run_long_minus_60s_mb", "", "", "<=", 20.0),
    Target("whole_process_vs_plain_script", "heli3dof run of the experiment, CSV only, whole process, over a "
           "plain fmpy script doing the same end to end (wall time)",
           "whole_process_ratio", "", "", "<=", 0.5),
    Target("batch_10000_pss", "10,000-run summary-only study, 2 workers: peak PSS of main process + workers, "
           "MB", "batch_10000.pss_mb", "", "", "<=", 300.0),
)

#: Further ratios, reported without a target: (key, numerator, denominator, field).
RATIOS = (
    ("plain_fmpy_over_ours", "plain_fmpy", "ours", "us_per_step"),
    ("plain_fmpy_fast_over_ours", "plain_fmpy_fast", "ours", "us_per_step"),
    ("plain_fmpy_blocks_over_ours", "plain_fmpy_blocks", "ours", "us_per_step"),
    ("plain_fmpy_over_plain_fmpy_fast", "plain_fmpy", "plain_fmpy_fast", "us_per_step"),
    ("ours_python_over_ours", "ours_python", "ours", "us_per_step"),
    ("simulate_fmu_over_ours_loop_only", "simulate_fmu", "ours", "us_per_step"),
    ("ours_over_fmu_alone", "ours", "fmu_alone", "us_per_step"),
    ("ours_over_c_driver", "ours", "c_driver", "us_per_step"),
    ("ours_over_c_replay", "ours", "c_replay", "us_per_step"),
    ("c_replay_over_fmu_alone", "c_replay", "fmu_alone", "us_per_step"),
    ("plain_fmpy_over_lockstep_64", "plain_fmpy", "lockstep_64", "us_per_step"),
    ("plain_fmpy_over_lockstep_64_summary", "plain_fmpy", "lockstep_64_summary", "us_per_step"),
    ("plain_fmpy_over_lockstep_256_summary", "plain_fmpy", "lockstep_256_summary", "us_per_step"),
    ("python_control_over_ours", "python_control", "ours", "us_per_step"),
    ("lockstep_64_over_fresh_memory_64", "lockstep_64", "fresh_memory_64", "us_per_step"),
    ("fresh_memory_64_numpy_over_fresh_memory_64", "fresh_memory_64_numpy", "fresh_memory_64", "us_per_step"),
)


def process_values(process: dict[str, Any]) -> dict[str, float | None]:
    """The whole-process figures the targets read, flat (None when missing)."""
    def get(key: str, field: str) -> float | None:
        value = process.get(key, {}).get(field)
        return None if value is None else float(value)

    long, short = get("run_long", "peak_rss_mb"), get("run_60s", "peak_rss_mb")
    whole = process.get("whole_process", {}).get("median_s", {})
    sampled = process.get("batch_10000", {}).get("sampled_sum_peak_mb") or {}
    return {
        "run_24h.peak_rss_mb": get("run_24h", "peak_rss_mb"),
        "run_long_minus_60s_mb": None if long is None or short is None else long - short,
        "whole_process_ratio": (whole["heli3dof_run"] / whole["plain_fmpy_script"]
                                if {"heli3dof_run", "plain_fmpy_script"} <= set(whole) else None),
        "batch_10000.pss_mb": sampled.get("pss_sum_mb"),
    }


def ratio(figures: dict[str, dict[str, Any]], num: str, den: str, key: str) -> float | None:
    """figures[num][key] / figures[den][key], or None when either is missing."""
    a = figures.get(num, {}).get(key)
    b = figures.get(den, {}).get(key)
    return None if a is None or b is None or b == 0 else a / b


def evaluate(target: Target, figures: dict[str, dict[str, Any]],
             values: dict[str, float | None] | None = None) -> dict[str, Any]:
    """A target's ratio (or value, when it has no denominator) and verdict: met, MISSED or
    pending (a figure is missing)."""
    value = (values or {}).get(target.num) if not target.den else ratio(figures, target.num, target.den,
                                                                         target.field)
    met = None
    if value is not None:
        met = value >= target.threshold if target.op == ">=" else value <= target.threshold
    verdict = "pending" if met is None else "met" if met else "MISSED"
    return {"key": target.key, "text": target.text, "ratio": value,
            "target": f"{target.op} {target.threshold:g}",
            "numerator": f"{target.num}.{target.field}" if target.den else target.num,
            "denominator": f"{target.den}.{target.field}" if target.den else None,
            "met": met, "verdict": verdict}


def machine_info() -> dict[str, Any]:
    """Platform, CPU, versions, date (UTC), load: what the figures were measured on."""
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    info: dict[str, Any] = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "platform": platform.platform(), "machine": platform.machine(), "cpu_model": cpu,
        "cpu_count": os.cpu_count(),
        "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
        "fmpy": fmpy.__version__, "control": ct.__version__,
        "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
    }
    try:
        git = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=HERE, timeout=10)
        info["git_commit"] = git.stdout.strip() or None
    except (OSError, subprocess.TimeoutExpired):
        info["git_commit"] = None
    return info


def checks_summary(figures: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The trajectory checks of all entries, flat (passed: True, False or None = reported only)."""
    out = []
    for name, fig in figures.items():
        check = fig.get("check")
        diff = None if not check else check.get("max_abs_diff_angles", check.get("final_abs_diff_angles"))
        if diff is not None:
            out.append({"entry": name, "what": check.get("what"), "passed": check.get("passed"),
                        "max_abs_diff_angles": diff,
                        "tolerance": check.get("tolerance")})
    return out


def _fmt(value: float | None, spec: str) -> str:
    """`value` formatted by `spec`, or "n/a" padded to the width `spec` asks for."""
    if value is None:
        width = spec.split(".")[0].rstrip(",")
        return format("n/a", f">{width}") if width.isdigit() else "n/a"
    return format(value, spec)


def report_lines(figures: dict[str, dict[str, Any]], targets: list[dict[str, Any]],
                 checks: list[dict[str, Any]]) -> list[str]:
    """Plain-text summary for the terminal."""
    lines = [f"{'entry':<16}{'us/step':>11}{'steps/s':>13}{'with setup':>13}  reps  status"]
    for name, f in figures.items():
        lines.append(f"{name:<16}{_fmt(f['us_per_step'], '11.3f')}{_fmt(f['steps_per_s'], '13,.0f')}"
                     f"{_fmt(f['us_per_step_with_setup'], '13.3f')}  {f['repetitions']:>4}  {f['status']}"
                     + (f" ({f['message']})" if f["message"] else ""))
    lines.append("")
    for t in targets:
        lines.append(f"{t['verdict']:>7}  {t['text']}: ratio {_fmt(t['ratio'], '.2f')} "
                     f"(target {t['target']})")
    lines.append("")
    for c in checks:
        verdict = "reported" if c["passed"] is None else "passed" if c["passed"] else "FAILED"
        lines.append(f"{verdict:>8}  {c['what']}: max |diff| of angles "
                     f"{_fmt(c['max_abs_diff_angles'], '.3g')} rad"
                     + (f" (tolerance {c['tolerance']:g})" if c["tolerance"] is not None else ""))
    return lines


def markdown(results: dict[str, Any]) -> str:
    """benchmarks/results.md: the tables the README quotes."""
    m, figures = results["machine"], results["figures"]
    lines = [
        "# Benchmark results", "",
        f"`python -m benchmarks.bench_loop{' --quick' if results['mode'] == 'quick' else ''}`, {m['date']}: "
        f"{results['horizon_s']:g} s at Ts = {results['sample_time_s'] * 1e3:g} ms "
        f"({results['steps']} steps), median of {results['repetitions']} repetition(s).", "",
        f"Machine: {m['cpu_model']}, {m['cpus_usable']} usable CPUs, {m['platform']}; Python {m['python']}, "
        f"numpy {m['numpy']}, fmpy {m['fmpy']}, python-control {m['control']}; load average at start "
        f"{', '.join(f'{x:.2f}' for x in m['load_average'] or [])}.", "",
        "| entry | µs per step | steps/s | µs per step with setup | MB kept per run | what runs | "
        "what is timed |",
        "| --- | ---: | ---: | ---: | ---: | --- | --- |",
    ]
    for name, f in figures.items():
        timed = f["timed"] if f["status"] == "ok" else f"{f['status']}: {f['message']}"
        lines.append(f"| {name} | {_fmt(f['us_per_step'], '.3f')} | {_fmt(f['steps_per_s'], ',.0f')} | "
                     f"{_fmt(f['us_per_step_with_setup'], '.3f')} | "
                     f"{_fmt(f.get('mb_kept_per_run'), '.1f')} | "
                     f"{f['description']} | {timed} |")
    lines += process_markdown(results.get("process", {}))
    lines += ["", "| target | ratio | wanted | verdict |", "| --- | ---: | ---: | --- |"]
    for t in results["targets"]:
        lines.append(f"| {t['text']} | {_fmt(t['ratio'], '.2f')} | {t['target']} | {t['verdict']} |")
    lines += ["", "Load caveat: the machine is shared; every ratio above is of figures measured side by side "
              "in this run (repetitions interleaved), absolute figures move with the load average."]
    lines += ["", "| trajectory check | max abs difference of the angles (rad) | tolerance | verdict |",
              "| --- | ---: | ---: | --- |"]
    for c in results["checks"]:
        verdict = "reported" if c["passed"] is None else "passed" if c["passed"] else "FAILED"
        tol = "" if c["tolerance"] is None else f"{c['tolerance']:g}"
        lines.append(f"| {c['what']} | {_fmt(c['max_abs_diff_angles'], '.3g')} | {tol} | {verdict} |")
    lines += ["", "Further ratios (no target): " + ", ".join(
        f"{k.replace('_over_', ' / ')} {_fmt(v, '.2f')}" for k, v in results["ratios"].items()) + "."]
    mixed = figures.get("python_control", {}).get("mixed_timebase")
    if mixed:
        lines += ["", f"python-control, continuous plant wired to the 1 ms controller: `{mixed}`"]
    return "\n".join(lines) + "\n"


def process_markdown(p: dict[str, Any]) -> list[str]:
    """The whole-process figures as tables."""
    if not p:
        return []
    lines = ["", "Whole process, each in a fresh Python process (`benchmarks/bench_process.py`):", "",
             "| `heli3dof run`, CSV of 6 signals every 10 ms, streamed | simulated s | steps | peak RSS MB | "
             "wall s | CSV rows | CSV MB |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for key in ("run_60s", "run_long", "run_24h"):
        r = p.get(key, {})
        if "error" in r or not r:
            lines.append(f"| {key} | {r.get('error', 'not run')} | | | | | |")
            continue
        lines.append(f"| {key} | {r['stop_time_s']:g} | {r['steps']:,} | {r['peak_rss_mb']:.1f} | "
                     f"{r['wall_s']:.1f} | {r['csv_rows']:,} | {r['csv_mb']:.1f} |")
    w = p.get("whole_process", {})
    if "median_s" in w:
        med = w["median_s"]
        lines += ["", f"End to end, {w['horizon_s']:g} s experiment, CSV of every sample (median of "
                  f"{w['repeats']}, wall time from process start to exit): `heli3dof run` "
                  f"{med['heli3dof_run']:.2f} s, plain fmpy script {med['plain_fmpy_script']:.2f} s "
                  f"(ratio {med['heli3dof_run'] / med['plain_fmpy_script']:.2f}); max |diff| of the "
                  f"angles in the two CSVs {w['max_abs_diff_angles']:.3g} rad."]
    elif w:
        lines += ["", f"End to end: {w.get('error')}"]
    b = p.get("batch_10000", {})
    if "runs" in b:
        sampled = b.get("sampled_sum_peak_mb") or {}
        lines += ["", f"Summary-only study of {b['runs']:,} runs of {b['stop_time_s']:g} s, {b['workers']} "
                  f"workers: main peak {b['main_peak_mb']:.0f} MB "
                  f"(after imports {b['main_after_imports_mb']:.0f}), "
                  f"worker peaks {', '.join(f'{x:.0f}' for x in b['workers_peak_mb'])} MB; sampled peak sums "
                  f"RSS {sampled.get('rss_sum_mb', float('nan')):.0f} MB, PSS "
                  f"{sampled.get('pss_sum_mb', float('nan')):.0f} MB; {b['runs_per_s']:.0f} runs/s."]
    elif b:
        lines += ["", f"Batch: {b.get('error')}"]
    return lines


def write_atomic(path: Path, text: str) -> None:
    """Write `text` to `path` through a temporary file in the same folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


# --- the run ----------------------------------------------------------------------------------

def run_benchmarks(horizon: float, repeats: int, mode: str = "full",
                   log: Callable[[str], None] = print, process: bool = True) -> dict[str, Any]:
    """Every entry, repetitions interleaved; the results as a JSON-ready dict."""
    machine = machine_info()
    with tempfile.TemporaryDirectory(prefix="heli3dof-bench-") as tmp:
        ctx = make_context(horizon, repeats, Path(tmp))
        benches = [_prepare(factory, ctx) for factory in ENTRIES]
        for rep in range(repeats):
            done = []
            for bench in benches:
                if bench.once is not None and len(bench.samples) < (bench.max_repeats or repeats):
                    _run_once(bench)
                    if bench.samples and bench.status == "ok":
                        done.append(f"{bench.name} {bench.samples[-1].seconds:.3f} s")
            log(f"repetition {rep + 1}/{repeats}: " + ", ".join(done))
        figures = {b.name: summarise(b) for b in benches}
        benches.clear()  # the lockstep results (about 1 GB) before the fresh processes
        proc = process_figures(ctx, mode == "quick", log) if process else {}
    values = process_values(proc)
    targets = [evaluate(t, figures, values) for t in TARGETS]
    return {"schema": 1, "mode": mode,
            "horizon_s": horizon, "sample_time_s": TS, "steps": ctx.steps, "repetitions": repeats,
            "machine": machine, "figures": figures, "process": proc, "process_values": values,
            "targets": targets,
            "ratios": {k: ratio(figures, n, d, f) for k, n, d, f in RATIOS},
            "checks": checks_summary(figures)}


def _prepare(factory: BenchFactory, ctx: Context) -> Bench:
    try:
        return factory(ctx)
    except Exception as exc:  # one broken entry must not stop the others
        name = factory.__name__
        return Bench(name, name, "", ctx.steps, status="error", message=f"{type(exc).__name__}: {exc}")


def _run_once(bench: Bench) -> None:
    """One more sample; only the newest keeps its result (64 lockstep runs are ~1 GB each)."""
    assert bench.once is not None
    for sample in bench.samples:
        sample.result = None
    try:
        bench.samples.append(bench.once())
    except Exception as exc:  # recorded in the figure; the other entries go on
        bench.status, bench.message, bench.once = "error", f"{type(exc).__name__}: {exc}", None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_loop", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true",
                   help=f"1 repetition of a {QUICK_HORIZON:g} s horizon (smoke test), default output "
                        "benchmarks/results-quick.json")
    p.add_argument("--out", type=Path, default=None,
                   help="JSON file (default benchmarks/results.json); the markdown tables go beside it (.md)")
    p.add_argument("--repeats", type=int, default=None, help="repetitions (default 5, --quick 1)")
    p.add_argument("--horizon", type=float, default=None, help="seconds simulated (default 60, --quick 5)")
    p.add_argument("--no-process", action="store_true",
                   help="skip the whole-process figures (long runs' memory, end to end, the batch)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    horizon = args.horizon or (QUICK_HORIZON if args.quick else FULL_HORIZON)
    repeats = args.repeats or (1 if args.quick else FULL_REPEATS)
    out: Path = args.out or HERE / ("results-quick.json" if args.quick else "results.json")
    t0 = time.perf_counter()
    results = run_benchmarks(horizon, repeats, "quick" if args.quick else "full", process=not args.no_process)
    results["wall_seconds"] = time.perf_counter() - t0
    print("\n".join(report_lines(results["figures"], results["targets"], results["checks"])))
    write_atomic(out, json.dumps(results, indent=2) + "\n")
    write_atomic(out.with_suffix(".md"), markdown(results))
    print(f"\nwrote {out} and {out.with_suffix('.md')} ({results['wall_seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
