"""Prototype closed loop of the tracking servo (issue 21) on the real plant FMU, and its figures.

Scaffolding until the master runs `controller.type = "tracking"`: a plain Python sampled-data
loop, per sample t_k = k Ts (the master's order)::

    y      = sensor(plant angles)                          # quantised encoders
    xhat   = observer(y - x_ref[:3](t_k), du[k-1])         # deviation observer [dx, w_d]
    cmd    = u0 + u_ff(t_k) + K_g g + K_x xhat[:6] + k_c xhat[6]
    V      = clip(cmd, -V_max, V_max);  du[k] = V - u0 - u_ff(t_k)
    g     += Ts (r(t_k) - y[eps, lam])                     # r = planned eps, lam
    plant.doStep(t_k, Ts, [V, w_d(t_k)])

with the trajectory's time signals sampled chunk by chunk (4096 samples). `--controller paper`
runs the paper's servo instead (absolute observer, references through the integrators), to
check this loop against `heli3dof run scenarios/paper-exact.toml` (dip 0.0365 rad).

    .venv/bin/python -m benchmarks.tracking_prototype                # nominal cases + 100 MC draws
    .venv/bin/python -m benchmarks.tracking_prototype --runs 0       # nominal cases only
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np

from heli3dof.blocks.control import DisturbanceObserver
from heli3dof.blocks.signals import Sensor
from heli3dof.controller.tracking import Command, Trajectory, plan
from heli3dof.controller.tracking_servo import TrackingServoDesign, tracking_servo
from heli3dof.model.linear import linear_model
from heli3dof.model.params import ParameterSet, load_parameter_set
from heli3dof.sim.plant import FMUPlant, resolve_fmu

TS = 1e-3
CHUNK = 4096
WIND = (5.0, 0.647)  # the paper's wind step: time (s), w_d (N m)
MC_SEED = 20240611   # scenarios/studies/mismatch-mc.toml's seed
SPREAD = 0.2         # +-20 %: one common factor on M_f, M_b, M_w; one on K_t (as mismatch-mc)
GRID = (2.0 * math.pi / 4096, 2.0 * math.pi / 8192)  # encoder quanta of elevation and travel, rad


@dataclass(frozen=True)
class Case:
    """One experiment: commands, stop time (s), the wind step or none, and which axis it measures."""

    name: str
    elevation: Command
    travel: Command
    stop_time: float
    axis: int            # 0 elevation, 2 travel: the step measured
    step: tuple[float, float, float] | None  # (time s, from rad, to rad) of the measured step
    wind: tuple[float, float] | None = None


CASES = {
    "elev": Case("elevation 0.2 rad", Command.steps([1.0], [0.2]), Command(), 5.0, 0, (1.0, 0.0, 0.2)),
    "trav": Case("travel 1 rad", Command(), Command.steps([1.0], [1.0]), 10.0, 2, (1.0, 0.0, 1.0)),
    "travpi": Case("travel pi rad", Command(), Command.steps([1.0], [math.pi]), 16.0, 2, (1.0, 0.0, math.pi)),
    "combo": Case("elevation 0.2 then travel 1.5", Command.steps([1.0], [0.2]), Command.steps([3.0], [1.5]),
                  14.0, 2, (3.0, 0.0, 1.5)),
    "wind": Case("wind step 0.647 N.m at 5 s", Command(), Command(), 15.0, 0, None, WIND),
}


def simulate(plant: FMUPlant, design: TrackingServoDesign, traj: Trajectory, stop_time: float,
             wind: tuple[float, float] | None, controller: str = "tracking") -> dict[str, np.ndarray]:
    """One run; every sample recorded: t, x (true state), cmd and V (V), xref, w_hat."""
    n = int(round(stop_time / TS)) + 1
    sensor = Sensor()
    obs = DisturbanceObserver(design.observer)
    K = design.servo.K_d
    Kg, Kx = K[:, :2], K[:, 2:]
    kc, u0, v_max = design.compensation_gain, design.u0, design.v_max
    g = np.zeros(2)
    du = np.zeros(2)
    out = {"t": np.arange(n) * TS, "x": np.zeros((n, 6)), "cmd": np.zeros((n, 2)), "V": np.zeros((n, 2)),
           "xref": np.zeros((n, 6)), "w_hat": np.zeros(n)}
    inputs = np.zeros(5)
    for k0 in range(0, n, CHUNK):
        t = out["t"][k0:k0 + CHUNK]
        sig = traj.sample(t)  # [x_ref (6), u_ff (2)]
        out["xref"][k0:k0 + len(t)] = sig[:, :6]
        xr, uff = sig[:, :6].tolist(), sig[:, 6:].tolist()
        for i, tk in enumerate(t.tolist()):
            k = k0 + i
            x = plant.outputs()
            out["x"][k] = x
            y = sensor.step(x[:3])
            if controller == "tracking":
                ref = xr[i]
                ff = uff[i]
                xhat = obs.step(np.array([y[0] - ref[0], y[1] - ref[1], y[2] - ref[2]]), du)
                r_eps, r_lam = ref[0], ref[2]
            elif controller == "absolute":  # the same servo, its observer on absolute values
                ref, ff = xr[i], uff[i]
                xa = obs.step(y, du + np.asarray(ff))
                xhat = np.concatenate([xa[:6] - np.asarray(ref), xa[6:]])
                r_eps, r_lam = ref[0], ref[2]
            else:  # the paper's servo: absolute estimate, the command through the integrators
                ff = [0.0, 0.0]
                xhat = obs.step(y, du)
                r_eps, r_lam = traj.commands["elevation"].value(tk), traj.commands["travel"].value(tk)
            u = Kg @ g + Kx @ xhat[:6] + kc * xhat[6]
            cmd = u0 + np.asarray(ff) + u
            V = np.clip(cmd, -v_max, v_max)
            du = V - u0 - np.asarray(ff)
            g[0] += TS * (r_eps - y[0])
            g[1] += TS * (r_lam - y[2])
            out["cmd"][k], out["V"][k], out["w_hat"][k] = cmd, V, xhat[6]
            if k == n - 1:
                break
            inputs[0], inputs[1] = V
            inputs[2] = wind[1] if wind is not None and tk >= wind[0] else 0.0
            plant.step(tk, TS, inputs)
    return out


def settling(t: np.ndarray, e: np.ndarray, band: float, start: float) -> float:
    """Time from `start` after which |e| stays within band (s); inf if the run ends outside."""
    outside = np.nonzero(np.abs(e) > band)[0]
    if outside.size == 0:
        return 0.0
    if outside[-1] == len(t) - 1:
        return math.inf
    return max(0.0, float(t[outside[-1] + 1]) - start)


def figures(case: Case, run: dict[str, np.ndarray], p: ParameterSet) -> dict[str, float]:
    """Settling (2 % band of the step, from its start), overshoot (% of the step), peaks."""
    t, x = run["t"], run["x"]
    f: dict[str, float] = {
        "pitch": float(np.abs(x[:, 1]).max()),
        "v_cmd": float(np.abs(run["cmd"]).max()),
        "saturated": float(np.count_nonzero((np.abs(run["cmd"]) > p["V_max"]).any(axis=1))),
        "on_stop": float(np.count_nonzero((x[:, 0] <= p["eps_min"] + 1e-6) | (x[:, 0] >= p["eps_max"] - 1e-6)
                                          | (np.abs(x[:, 1]) >= p["rho_max"] - 1e-6))),
        "eps_dev": float(np.abs(x[:, 0] - run["xref"][:, 0]).max()),
        "v_noise": float(np.std(run["V"][t >= t[-1] - 1.0, 0])),  # quantisation through the gains
    }
    if case.step is not None:
        t0, a, b = case.step
        h = b - a
        after = t >= t0
        e = x[after, case.axis] - b
        f["settling"] = settling(t[after], e, 0.02 * abs(h), t0)
        f["overshoot"] = max(0.0, float(np.max(np.sign(h) * e))) / abs(h) * 100.0
    if case.wind is not None:
        after = t >= case.wind[0]
        f["dip"] = max(0.0, float(np.max(run["xref"][after, 0] - x[after, 0])))
    return f


def mc_plants(p: ParameterSet, runs: int, seed: int) -> list[tuple[float, float, ParameterSet]]:
    """(mass error, thrust error, plant) per draw: uniform +-SPREAD, seeded."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(runs):
        dm, dk = rng.uniform(-SPREAD, SPREAD, 2)
        over = {k: p[k] * (1.0 + dm) for k in ("M_f", "M_b", "M_w")}
        over["K_t"] = p["K_t"] * (1.0 + dk)
        out.append((float(dm), float(dk), p.with_overrides(over, name=f"mc {dm:+.3f} {dk:+.3f}")))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=100, help="Monte Carlo draws (0: none)")
    ap.add_argument("--seed", type=int, default=MC_SEED)
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {list(CASES)}")
    ap.add_argument("--mc-cases", default="elev,trav", help="the cases of the Monte Carlo (no wind)")
    ap.add_argument("--controller", choices=("tracking", "absolute", "paper"), default="tracking",
                    help="absolute: the tracking servo with its observer on absolute values (to compare)")
    ap.add_argument("--no-lead", action="store_true", help="feedforward at t_k, not t_k + Ts/2")
    ap.add_argument("--margin", type=float, default=None, help="voltage margin of the plan, V")
    ap.add_argument("--no-grid", action="store_true", help="targets not rounded to encoder codes")
    args = ap.parse_args(argv)
    p = load_parameter_set("nominal")
    design = tracking_servo(linear_model(p), sample_time=TS, paper=args.controller == "paper")
    fmu = resolve_fmu("builtin")
    kw: dict[str, object] = {"grid": None if args.no_grid else GRID}
    if args.margin is not None:
        kw["voltage_margin"] = args.margin
    plans = {c: plan(p, CASES[c].elevation, CASES[c].travel, CASES[c].stop_time, sample_time=TS, **kw)
             for c in args.cases.split(",")}
    if args.no_lead:
        for tr in plans.values():
            tr.lead = 0.0
    print(f"controller {args.controller}; plans: " + "; ".join(
        f"{c}: " + ", ".join(f"{m.axis} {m.height:+.3g} rad {m.start:.3g}-{m.end:.3g} s" for m in tr.moves)
        for c, tr in plans.items()))
    started = time.perf_counter()
    plant = FMUPlant(fmu, parameters=dict(p.values))
    rows: list[tuple[str, dict[str, float], dict[str, str]]] = []
    for c, tr in plans.items():
        case = CASES[c]
        plant.configure(dict(p.values))
        rows.append((case.name, figures(case, simulate(plant, design, tr, case.stop_time, case.wind,
                                                        args.controller), p), {}))
    print(_table("nominal plant", rows))
    mc_cases = [c for c in args.mc_cases.split(",") if c in plans and CASES[c].wind is None]
    if args.runs and mc_cases:
        worst: dict[str, dict[str, float]] = {c: {} for c in mc_cases}
        where: dict[str, dict[str, str]] = {c: {} for c in mc_cases}
        for dm, dk, pp in mc_plants(p, args.runs, args.seed):
            for c in mc_cases:
                plant.configure(dict(pp.values))
                f = figures(CASES[c], simulate(plant, design, plans[c], CASES[c].stop_time, None,
                                               args.controller), pp)
                for key, v in f.items():
                    if v > worst[c].get(key, -math.inf):
                        worst[c][key], where[c][key] = v, f"{dm:+.2f}/{dk:+.2f}"
        print(_table(f"Monte Carlo: worst of {args.runs} plants (in brackets its mass/K_t error)",
                     [(CASES[c].name, worst[c], where[c]) for c in mc_cases]))
    plant.close()
    print(f"wall time {time.perf_counter() - started:.1f} s")


UNITS = {"settling": "s", "overshoot": "%", "pitch": "rad", "eps_dev": "rad", "v_cmd": "V", "v_noise": "V",
         "saturated": "samples", "on_stop": "samples", "dip": "rad"}


def _table(title: str, rows: list[tuple[str, dict[str, float], dict[str, str]]]) -> str:
    """Markdown table: one row per case, '-' for a figure the case has not."""
    lines = [f"## {title}", "| case | " + " | ".join(f"{k} ({u})" for k, u in UNITS.items()) + " |",
             "|" + " --- |" * (len(UNITS) + 1)]
    for name, f, where in rows:
        cells = [f"{f[k]:.4g}" + (f" ({where[k]})" if k in where and f[k] > 0 else "") if k in f else "-"
                 for k in UNITS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
