"""The baselines of `benchmarks.bench_loop` that run in Python: the plain fmpy loop as its users
write it (and the fastest with fmpy's public API, and with the blocks' order of operations),
fmpy's `simulate_fmu` replaying our inputs, the FMU alone (one doStep over the horizon), and the
same sampled-data loop in python-control."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import control as ct
import numpy as np
from fmpy import simulate_fmu
from fmpy.fmi2 import FMU2Slave

from benchmarks.plain_loop import Controller, fast_loop, user_loop
from heli3dof.controller.design import Design
from heli3dof.sim.compiled import compile_loop
from heli3dof.sim.loop import COLUMN, PLANT_INPUTS, PLANT_OUTPUTS, SIGNALS, Result

from .loop_harness import (
    ANGLES,
    BLOCKS_TOLERANCE,
    ENCODER_COUNTS,
    ONSET,
    PLAIN_TOLERANCE,
    TORQUE,
    TS,
    V_MAX,
    Bench,
    Context,
    Sample,
    compare,
    paper_loop,
)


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
    n, m = min(len(data), len(ctx.reference.data)), data.shape[1]  # the plain loops record the first 31
    out["max_abs_diff_all_signals"] = float(np.max(np.abs(ctx.reference.data[:n, :m] - data[:n])))
    out["w_d_est_final"] = float(data[-1, COLUMN["w_d_est"]])
    return out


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
    nc = c.layout.nc  # x0 holds [xc, g]; the plain loops start g at 0 themselves
    return Controller(c.F, c.q, c.x0[:nc], c.u0, c.v_max, c.compensation_gain, nc, ONSET, TORQUE)


def _with_ts(loop: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
    """`loop(fmu, controller, steps, vr_in, vr_out)` at Ts."""
    return lambda fmu, c, n, vr_in, vr_out: loop(fmu, c, n, TS, vr_in, vr_out)


def plain_fmpy(ctx: Context) -> Bench:
    """The loop an fmpy user writes (benchmarks/plain_loop.user_loop), with our controller."""
    return Bench("plain_fmpy", "the loop as fmpy users write it: FMU2Slave.getReal/setReal/doStep with "
                 "lists, the controller as one numpy product of the composed matrix, each sample a row of a "
                 "preallocated numpy record", "the loop (setup: FMU2Slave, instantiate, start values, "
                 "initialise)", ctx.steps,
                 once=lambda: _plain_once(ctx, "plain-user", _with_ts(user_loop), plain_controller(ctx)),
                 check=lambda data: _check_plain(ctx, data, PLAIN_TOLERANCE, "plain fmpy loop == ours"))


def plain_fmpy_fast(ctx: Context) -> Bench:
    """The fastest loop we wrote with fmpy's public API (benchmarks/plain_loop.fast_loop)."""
    return Bench("plain_fmpy_fast", "the fastest loop with fmpy's public API: FMU2Slave.fmi2GetReal/"
                 "fmi2SetReal/fmi2DoStep on ctypes arrays made once, numpy in place, preallocated record",
                 "the loop (setup as plain_fmpy)", ctx.steps,
                 once=lambda: _plain_once(ctx, "plain-fast", _with_ts(fast_loop), plain_controller(ctx)),
                 check=lambda data: _check_plain(ctx, data, PLAIN_TOLERANCE, "fastest fmpy loop == ours"))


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


def accelerations(c: PlantConstants, x: Sequence[float] | np.ndarray,
                  u: Sequence[float]) -> tuple[float, float, float]:
    """[eps'', rho'', lam''] (rad/s^2) of the nonlinear plant, as model.c computes them."""
    T_f = c.K_t * min(max(u[0], -c.V_max), c.V_max)
    T_b = c.K_t * min(max(u[1], -c.V_max), c.V_max)
    cos_rho, cos_eps = math.cos(x[1]), math.cos(x[0])
    dd_eps = (c.L_a * (T_f + T_b) * cos_rho - c.gA * cos_eps - c.b_e * x[3] - u[2]) / c.J_e
    dd_rho = (c.L_h * (T_f - T_b) - c.gML * cos_rho - c.p6 * dd_eps - c.b_p * x[4] + u[3]) / c.J_p
    dd_lam = (-c.L_a * (T_f + T_b) * math.sin(x[1]) * cos_eps - c.b_t * x[5] + u[4]) / c.J_e
    return dd_eps, dd_rho, dd_lam


def rk4_step(c: PlantConstants, x: Sequence[float] | np.ndarray, u: Sequence[float], h: float) -> np.ndarray:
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
