"""What the mechanical stops cost the FMU: RK4 steps with the stop checks, and event location.

    python -m benchmarks.bench_stops [--baseline OLD.fmu] [--repeats N] [--out benchmarks/stops_results.json]

Every entry is one `doStep` over a long horizon (all internal RK4 steps in C, no Python between
them) on our FMI 2 FMU, timed (process CPU time) side by side in one process, alternating the
FMUs, best of `--repeats`:

- `hover`: 60 s at hover, the default stops (never touched): the cost of the checks per RK4 step;
- `hover_no_stops`: the same with every stop at +-1000 rad (no stop);
- `hover_baseline` (with `--baseline`): the same on another FMU, e.g. one built from the commit
  before the stops (`git worktree add /tmp/base <commit> && cd /tmp/base && heli3dof build-fmu`);
- `drop`: 60 s from hover with the motors off: five bounces, a rest, then 57 s on the stop (the
  event location by bisection is in it).

Results: `benchmarks/stops_results.json` and `.md` (per RK4 step, and the ratios).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from heli3dof.fmu.build import ensure_fmus
from heli3dof.model.params import load_parameter_set

HORIZON = 60.0  # s
NO_STOPS = {"eps_min": -1000.0, "eps_max": 1000.0, "rho_min": -1000.0, "rho_max": 1000.0}


def one_step(directory: str, start: dict[str, float]) -> float:
    """Seconds for one doStep(0, HORIZON) after initialising with `start` values."""
    md = read_model_description(directory)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=directory, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="bench")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    known = {k: v for k, v in start.items() if k in vr}
    fmu.setReal([vr[k] for k in known], list(known.values()))
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    t0 = time.process_time()  # CPU time: the machine is shared, wall time would count the waits
    fmu.doStep(0.0, HORIZON)
    seconds = time.process_time() - t0
    fmu.terminate()
    fmu.freeInstance()
    return seconds


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, help="another FMI 2 FMU to time at hover beside ours")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/stops_results.json"))
    args = parser.parse_args(argv)

    u0 = load_parameter_set("nominal").u0
    ours = extract(str(ensure_fmus()[2]))
    hover = {"V_f": u0, "V_b": u0}
    entries: dict[str, tuple[str, dict[str, float]]] = {
        "hover": (ours, hover),
        "hover_no_stops": (ours, {**hover, **NO_STOPS}),
        "drop": (ours, {"V_f": 0.0, "V_b": 0.0}),  # the motors off (the FMU starts them at hover)
    }
    if args.baseline:
        entries["hover_baseline"] = (extract(str(args.baseline)), hover)
    best = {name: float("inf") for name in entries}
    for _ in range(args.repeats):
        for name, (directory, start) in entries.items():
            best[name] = min(best[name], one_step(directory, start))
    steps = int(round(HORIZON / 1e-3))
    per_step = {name: 1e9 * s / steps for name, s in best.items()}  # ns per RK4 step
    result: dict[str, Any] = {
        "horizon_s": HORIZON, "rk4_steps": steps, "repeats": args.repeats, "ns_per_rk4_step": per_step,
        "ratio_hover_vs_no_stops": per_step["hover"] / per_step["hover_no_stops"],
        "ratio_drop_vs_hover": per_step["drop"] / per_step["hover"],
        "machine": f"{platform.processor() or platform.machine()}, Python {platform.python_version()}",
    }
    if args.baseline:
        result["baseline"] = str(args.baseline)
        result["ratio_hover_vs_baseline"] = per_step["hover"] / per_step["hover_baseline"]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    lines = ["# The stops' cost: ns per internal RK4 step (one doStep over 60 s, best of "
             f"{args.repeats}, side by side)", "", "| entry | ns per RK4 step |", "| --- | ---: |"]
    lines += [f"| `{name}` | {value:.1f} |" for name, value in per_step.items()]
    lines += ["", *(f"- {k}: {v:.3f}" for k, v in result.items() if k.startswith("ratio"))]
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return result


if __name__ == "__main__":
    main()
