"""The benchmark's experiment and machinery (`benchmarks.bench_loop`): the paper's loop at Ts = 1 ms,
the context every entry gets (design, FMU, parameters, horizon), one timed repetition (`Sample`),
an entry (`Bench`) and the trajectory check against ours."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from fmpy import extract, read_model_description
from fmpy.model_description import ModelDescription

from heli3dof.blocks.control import Compensator, DisturbanceObserver, LQServo, Saturation
from heli3dof.blocks.signals import Constant, Reference, Sensor, step_signal
from heli3dof.controller.design import Design, design
from heli3dof.model.params import load_parameter_set
from heli3dof.sim.loop import Loop, Result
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


def paper_loop(d: Design, stop_time: float) -> Loop:
    """The paper's experiment as a fresh `Loop` (as `tests/test_master.paper_loop("exact")`)."""
    return Loop(
        sample_time=TS, stop_time=stop_time, u0=d.model.u0, controller=LQServo(d.servo),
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


def ours_once(ctx: Context, engine: str = "auto", controller: Callable[[], Any] | None = None) -> Sample:
    """One run of ours (`run_loop` with `FMUPlant`): the reference every entry is checked against;
    `controller()` makes the loop's controller in place of the paper's servo."""
    loop = paper_loop(ctx.design, ctx.horizon)
    if controller is not None:
        loop.controller = controller()
    return loop_once(ctx, loop, engine)


def loop_once(ctx: Context, loop: Loop, engine: str) -> Sample:
    """`run_loop` of `loop` on a new FMUPlant of the context: the run timed, the plant's setup apart."""
    t0 = time.perf_counter()
    plant = FMUPlant(ctx.fmu, ctx.params, initial_inputs=ctx.hover)
    t1 = time.perf_counter()
    result = run_loop(plant, loop, engine=engine)
    t2 = time.perf_counter()
    plant.close()
    if result.status != "ok":
        raise RuntimeError(f"our run ended '{result.status}': {result.message}")
    return Sample(t2 - t1, t1 - t0, result)


def scenario_once(ctx: Context, changes: dict[str, Any], engine: str = "native") -> Sample:
    """One run of the paper's experiment as the shipped scenario gives it (paper-exact.toml, the
    wind step moved to ONSET, the horizon), with `changes` (e.g. another controller type)."""
    from heli3dof.config.scenario_schema import load_scenario
    from heli3dof.experiment.build import build_loop

    scenario = load_scenario("paper-exact", {"stop_time": ctx.horizon, "disturbance.0.time": ONSET,
                                             **changes})
    return loop_once(ctx, build_loop(scenario), engine)


def make_context(horizon: float, repeats: int, workdir: Path) -> Context:
    """Build (if needed) and extract the FMU, design the controller, run ours once."""
    fmu = resolve_fmu("builtin")
    unzipdir = extract(str(fmu), str(workdir / "fmu"))
    ctx = Context(fmu=fmu, unzipdir=unzipdir, md=read_model_description(str(fmu)),
                  params=dict(load_parameter_set("nominal").values), design=design("nominal", sample_time=TS),
                  horizon=horizon, repeats=repeats, workdir=workdir)
    ctx.reference = ours_once(ctx).result
    return ctx


@dataclass
class Sample:
    """One timed repetition."""

    seconds: float                 # s, the timed region (see Bench.timed)
    setup_seconds: float = 0.0     # s, instantiate to initialised, when timed separately
    result: Any = None             # what the run produced (for the checks)
    cpu_seconds: float | None = None  # s, CPU time of this process in the timed region, when taken


@dataclass
class Bench:
    """One entry: how to run it once, what is timed, how to check what it produced."""

    name: str
    description: str
    timed: str                                  # what the timed region covers
    steps: int                                  # steps per run (the per-step divisor)
    once: Callable[[], Sample] | None = None    # None: skipped or pending
    check: Callable[[Any], dict[str, Any]] | None = None
    max_repeats: int | None = None              # at most this many repetitions (memory)
    min_repeats: int = 0                        # at least this many (a ratio close to its target)

    def repetitions(self, repeats: int) -> int:
        """How many repetitions this entry gets when the run asks for `repeats`."""
        return self.max_repeats if self.max_repeats is not None else max(repeats, self.min_repeats)
    status: str = "ok"                          # ok | skipped | pending | error
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    samples: list[Sample] = field(default_factory=list)


BenchFactory = Callable[[Context], Bench]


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
