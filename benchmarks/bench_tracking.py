"""The tracking servo's control figures against its targets (docs/scenarios.md, the tracking
servo), through `heli3dof` itself, in one command:

    python -m benchmarks.bench_tracking [--runs 100] [--workers 2] [--out docs/tracking-results.md]

- the shipped `-tracking` scenarios (nominal plant, Ts = 1 ms, quantised encoders, observer on)
  and their paper-servo counterparts: settling (the last exit from a 2 % band of the step,
  counted from its start), overshoot, peak |pitch|, the elevation's largest deviation from its
  reference, time saturated and time on a stop (`heli3dof.sim.metrics`, from every sample);
- the paper's wind step (`paper-exact`: 0.647 N m at 5 s, exact compensation) under both servos;
- the study `scenarios/studies/tracking-mismatch.toml` (both servos, masses and K_t +-20 %,
  design nominal): the worst of each figure per servo, and whether any run failed, saturated or
  lay on a stop.

Writes the Markdown table (`--out`, default docs/tracking-results.md) and the same figures as
JSON beside it (`.json`). Speed (the tracking servo's cost per step in the native kernel) is
`python -m benchmarks.bench_loop`'s (`tracking_vs_ours`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import heli3dof
from heli3dof.studies.report import read_summary

from .loop_report import write_atomic
from .machine import machine_info

ROOT = Path(__file__).resolve().parents[1]
#: (scenario, its paper-servo counterpart, the axis measured, the targets of docs/scenarios.md)
CASES: tuple[tuple[str, str, str, dict[str, float]], ...] = (
    ("elevation-step-tracking", "elevation-step", "elevation", {"settling_time": 1.5, "overshoot": 2.0}),
    ("travel-step-tracking", "travel-step", "travel",
     {"settling_time": 6.0, "overshoot": 2.0, "max_pitch": 0.52, "max_elevation_deviation": 0.02}),
    ("travel-180-tracking", "travel-180", "travel", {"settling_time": 12.0}),
    ("manoeuvre-tracking", "manoeuvre", "travel", {}),
)
#: Monte Carlo targets of the tracking servo (worst of the study's tracking runs)
MC_TARGETS = {"elevation_settling_time": 3.0, "travel_settling_time": 10.0, "elevation_overshoot": 10.0,
              "travel_overshoot": 10.0}
PAPER_DIP = 0.0365  # rad, the paper servo's dip with exact compensation (README)


def _figures(r: heli3dof.api.Result, axis: str) -> dict[str, Any]:
    f = r.metrics.flat()
    return {"status": r.status, "settling_time": f.get(f"{axis}_settling_time"),
            "overshoot": f.get(f"{axis}_overshoot"), "max_pitch": f["max_pitch"],
            "max_elevation_deviation": f["max_elevation_deviation"], "peak_voltage": f["peak_voltage"],
            "time_saturated": f["time_saturated"], "time_on_stop": f["time_on_stop"]}


def nominal() -> dict[str, Any]:
    """The shipped scenarios under both servos, and the wind step."""
    out: dict[str, Any] = {}
    for name, paper, axis, _ in CASES:
        out[name] = _figures(heli3dof.run(name), axis)
        out[paper] = _figures(heli3dof.run(paper), axis)
    for servo in ("lq-servo", "tracking"):
        m = heli3dof.run("paper-exact", set={"controller.type": servo}).metrics
        out[f"wind-{servo}"] = {"status": m.status, "dip": m.elevation_dip,
                                "time_saturated": m.time_saturated, "time_on_stop": m.time_on_stop}
    return out


def monte_carlo(runs: int, workers: int, folder: Path) -> dict[str, Any]:
    """The worst figures of the tracking-mismatch study, per servo (its cases)."""
    o = heli3dof.batch("tracking-mismatch", workers=workers, out=folder, set={"monte_carlo.runs": runs},
                       figures=False)
    s = read_summary(o.folder / "summary.csv")
    out: dict[str, Any] = {"runs": o.runs, "statuses": o.statuses}
    for case in dict.fromkeys(s["case"]):
        rows = [i for i, c in enumerate(s["case"]) if c == case]

        def worst(column: str, rows: list[int] = rows) -> float:
            # an empty cell: the figure was never reached (not settled)
            return max(float(s[column][i]) if s[column][i] else math.inf for i in rows)

        out[case] = {"runs": len(rows), "not_ok": sum(s["status"][i] != "ok" for i in rows),
                     "at_a_limit": sum(bool(s["limits"][i]) for i in rows),
                     **{m: worst(m) for m in (*MC_TARGETS, "max_pitch", "time_saturated", "time_on_stop")}}
    return out


def _cell(v: Any, unit: str = "") -> str:
    if v is None or (isinstance(v, float) and math.isinf(v)):
        return "not settled"
    return f"{v:.4g}{unit}" if isinstance(v, float) else str(v)


UNITS = {"settling_time": " s", "overshoot": " %", "max_pitch": " rad", "max_elevation_deviation": " rad"}


def _nominal_row(scenario: str, servo: str, f: dict[str, Any], targets: dict[str, float]) -> str:
    cells = [scenario, servo, _cell(f["settling_time"], " s"), _cell(f["overshoot"], " %"),
             _cell(f["max_pitch"], " rad"), _cell(f["max_elevation_deviation"], " rad"),
             _cell(f["peak_voltage"], " V"), _cell(f["time_saturated"], " s"), _cell(f["time_on_stop"], " s")]
    if servo == "tracking":
        met = (f["status"] == "ok" and f["time_saturated"] == 0.0 and f["time_on_stop"] == 0.0
               and all(f[k] is not None and f[k] <= v for k, v in targets.items()))
        wanted = [f"{k.replace('_', ' ')} <= {v:g}{UNITS[k]}" for k, v in targets.items()]
        cells += [", ".join([*wanted, "never saturated, off the stops"]), "met" if met else "MISSED"]
    else:
        cells += ["", ""]
    return "| " + " | ".join(cells) + " |"


def _mc_row(case: str, f: dict[str, Any]) -> str:
    met = f["not_ok"] == 0 and f["at_a_limit"] == 0 and all(f[k] <= v for k, v in MC_TARGETS.items())
    cells = [case, str(f["runs"]), str(f["not_ok"]), str(f["at_a_limit"]),
             _cell(f["elevation_settling_time"], " s"), _cell(f["travel_settling_time"], " s"),
             _cell(f["elevation_overshoot"], " %"), _cell(f["travel_overshoot"], " %"),
             _cell(f["max_pitch"], " rad"), ("met" if met else "MISSED") if case == "tracking" else ""]
    return "| " + " | ".join(cells) + " |"


def markdown(nom: dict[str, Any], mc: dict[str, Any], meta: dict[str, Any]) -> str:
    """The tables of docs/tracking-results.md."""
    lines = ["# The tracking servo's figures", "",
             f"Made by `{meta['command']}` ({meta['date']}, {meta['seconds']:.0f} s, heli3dof "
             f"{heli3dof.__version__}); every figure from the recorded samples of `heli3dof` runs "
             "(`heli3dof.sim.metrics`). Nominal plant, Ts = 1 ms, quantised encoders, observer on.", "",
             "## Nominal plant", "",
             "| scenario | servo | settling | overshoot | max \\|pitch\\| | "
             "max elevation error (whole run) | peak \\|V\\| | saturated | on a stop | targets | verdict |",
             "|" + " --- |" * 11]
    for name, paper, _, targets in CASES:
        lines.append(_nominal_row(name, "tracking", nom[name], targets))
        lines.append(_nominal_row(paper, "paper", nom[paper], targets))
    wind_p, wind_t = nom["wind-lq-servo"], nom["wind-tracking"]
    ok = wind_t["dip"] <= wind_p["dip"] and wind_t["time_saturated"] == 0.0
    lines += ["", "## The paper's wind step (0.647 N·m at 5 s, exact compensation)", "",
              "| servo | elevation dip | target | verdict |", "| --- | --- | --- | --- |",
              f"| paper | {wind_p['dip']:.4g} rad | | |",
              f"| tracking | {wind_t['dip']:.4g} rad | <= the paper servo's ({PAPER_DIP} rad) | "
              f"{'met' if ok else 'MISSED'} |", "",
              f"## ±20 % mass and K_t Monte Carlo, design nominal ({mc['runs']} runs: "
              "`scenarios/studies/tracking-mismatch.toml`)", "",
              "| servo | runs | not ok | at a limit | worst elevation settling | worst travel settling | "
              "worst elevation overshoot | worst travel overshoot | worst \\|pitch\\| | verdict |",
              "|" + " --- |" * 10]
    lines += [_mc_row(case, mc[case]) for case in ("paper-servo", "tracking")]
    lines += ["", "Targets of the Monte Carlo (tracking servo): every run ok, none on a stop or saturated, "
              "worst settling <= 3 s (elevation 0.2 rad) and <= 10 s (travel 1 rad), worst overshoot "
              "<= 10 %. "
              "`not settled`: the run ended outside the band (the paper's servo needs about a minute for "
              "1 rad of travel; the study runs 30 s).", ""]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=100, help="Monte Carlo samples per servo (default 100)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "tracking-results.md")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    nom = nominal()
    with tempfile.TemporaryDirectory(prefix="heli3dof-tracking-") as tmp:
        mc = monte_carlo(args.runs, args.workers, Path(tmp))
    command = "python -m benchmarks.bench_tracking" + (f" --runs {args.runs}" if args.runs != 100 else "")
    meta = {"command": command, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "seconds": time.perf_counter() - start, "machine": machine_info()}
    text = markdown(nom, mc, meta)
    write_atomic(args.out, text)
    write_atomic(args.out.with_suffix(".json"), json.dumps({"meta": meta, "nominal": nom, "monte_carlo": mc},
                                                           indent=2, default=str) + "\n")
    print(text)
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
