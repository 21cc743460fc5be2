"""`heli3dof demo`: the main job of the README, the paper's experiment from the shipped scenarios.

Runs, against the plant FMU (built when missing):
- `paper-off`, `paper-eq14`, `paper-exact`: hover, 0.647 N m wind torque step at 5 s, with no
  compensation, the paper's literal Eq. (14) and the exact conversion (paper Section 4);
- `clay-off`, `clay-eq14`, `clay-exact`: the same with the 100 g clay mass (Section 5);
- `elevation-step`, `travel-step`: the servo alone, observer on, no disturbance.

Each run's files go to `out/<name>/` (as `heli3dof run`); the paper-style comparisons go to
`out/`: estimated disturbance (`fig3-estimate-wind`, `fig5-estimate-clay`), elevation with and
without compensation (`fig4-elevation-wind`, `fig6-elevation-clay`), front motor voltage
(`fig7-front-voltage-clay`), and `summary.json` / `summary.csv`. It prints a table and checks
the project's target: with exact compensation the elevation dip is at most half the dip without.
"""

from __future__ import annotations

import time
from pathlib import Path

from .atomic import atomic_file
from .config.scenario_schema import load_scenario
from .experiment.run import run_scenario
from .output.plots import plot_elevations, plot_estimates, plot_front_voltage, plot_run
from .output.results import write_json, write_scenario_run
from .output.run_folder import make_folder
from .paths import SCENARIOS
from .sim.loop import Result
from .sim.metrics import Metrics

MODES = ("off", "eq14", "exact")
LABELS = {"off": "no compensation", "eq14": "paper Eq. (14)", "exact": "exact compensation"}
PAPER = tuple(f"paper-{m}" for m in MODES)
CLAY = tuple(f"clay-{m}" for m in MODES)
TRACKING = ("elevation-step", "travel-step", "takeoff")
#: The target: dip with exact compensation <= DIP_RATIO x dip without.
DIP_RATIO = 0.5
#: The target: final estimate within 1 % of the applied torque.
ESTIMATE_TOLERANCE = 0.01


def run_one(name: str, out: Path, folder: Path = SCENARIOS) -> tuple[Result, Metrics, float]:
    """Load `folder/<name>.toml`, run it, write its files into `out/<name>/`; (result, metrics, wall s)."""
    scenario = load_scenario(folder / f"{name}.toml")
    start = time.perf_counter()
    result = run_scenario(scenario)
    wall = time.perf_counter() - start
    metrics = result.metrics  # of every sample, computed while the run went
    write_scenario_run(out, scenario, result, metrics, wall)
    return result, metrics, wall


def _cell(v: float | None, fmt: str, width: int) -> str:
    return f"{'-':>{width}}" if v is None else f"{v:>{width}{fmt}}"


def _row(name: str, m: Metrics, wall: float) -> str:
    return (f"{name:<16} {m.status:<8} {_cell(m.elevation_dip, '.4f', 10)} {_cell(m.peak_time, '.3f', 9)} "
            f"{_cell(m.settling_time, '.2f', 9)} {_cell(m.final_w_d_est, '.4f', 10)} "
            f"{_cell(m.final_w_d, '.4f', 10)} {m.peak_voltage:>8.2f} {wall:>7.2f}")


HEADER = (f"{'run':<16} {'status':<8} {'dip [rad]':>10} {'at [s]':>9} {'settle':>9} "
          f"{'w_d est':>10} {'w_d':>10} {'|V| max':>8} {'wall':>7}")
UNITS = (f"{'':<16} {'':<8} {'':>10} {'':>9} {'[s]':>9} {'[N.m]':>10} {'[N.m]':>10} {'[V]':>8} {'[s]':>7}")


TRACKING_HEADER = (f"{'run':<16} {'status':<8} {'step':<16} {'rise':>7} {'settle':>7} {'over':>6} "
                   f"{'ss err':>9} {'|ρ| max':>8} {'|V| max':>8} {'wall':>6}  limits\n"
                   f"{'':<16} {'':<8} {'[rad]':<16} {'[s]':>7} {'[s]':>7} {'[%]':>6} {'[rad]':>9} "
                   f"{'[rad]':>8} {'[V]':>8} {'[s]':>6}")


def _tracking_rows(name: str, m: Metrics, wall: float) -> list[str]:
    """One line per reference change of the run (its tracking figures), the run's limits."""
    return [f"{name:<16} {m.status:<8} {f'{c.axis} {c.initial:g}->{c.final:g}':<16} "
            f"{_cell(c.rise_time, '.2f', 7)} {_cell(c.settling_time, '.2f', 7)} "
            f"{_cell(c.overshoot, '.2f', 6)} "
            f"{_cell(c.steady_state_error, '.2e', 9)} {_cell(m.max_pitch, '.4f', 8)} {m.peak_voltage:>8.2f} "
            f"{wall:>6.2f}  {m.limits() or '-'}" for c in m.tracking]


def run_demo(out: Path, scenarios: Path = SCENARIOS) -> bool:
    """Run every demo scenario (from the folder `scenarios`), write the figures and the summary into
    `out`; True if the checks pass."""
    out = make_folder(Path(out))
    start = time.perf_counter()
    runs: dict[str, tuple[Result, Metrics, float]] = {}
    print("disturbance rejection at hover (dip: largest elevation drop below the reference after the onset)")
    print(HEADER)
    print(UNITS)
    for name in (*PAPER, *CLAY):
        runs[name] = run_one(name, out, scenarios)
        print(_row(name, runs[name][1], runs[name][2]), flush=True)
    print("\nservo tracking (observer on, no disturbance; error = reference - angle)")
    print(TRACKING_HEADER)
    for name in TRACKING:
        runs[name] = run_one(name, out, scenarios)
        _, m, wall = runs[name]
        print("\n".join(_tracking_rows(name, m, wall)), flush=True)

    def series(names: tuple[str, ...]) -> list[tuple[str, Result]]:
        return [(LABELS[n.split("-", 1)[1]], runs[n][0]) for n in names]

    figures = [
        plot_estimates(series(PAPER), out / "fig3-estimate-wind.png",
                       "Simulated: estimated disturbance, 0.647 N·m wind torque step at 5 s (paper Fig. 3)"),
        plot_elevations(series(PAPER), out / "fig4-elevation-wind.png",
                        "Simulated: elevation, 0.647 N·m wind torque step at 5 s (paper Fig. 4)"),
        plot_estimates(series(CLAY), out / "fig5-estimate-clay.png",
                       "Simulated: estimated disturbance, 100 g clay mass at 5 s (paper Fig. 5: measured)"),
        plot_elevations(series(CLAY), out / "fig6-elevation-clay.png",
                        "Simulated: elevation, 100 g clay mass at 5 s (paper Fig. 6: measured)"),
        plot_front_voltage(series(CLAY), out / "fig7-front-voltage-clay.png",
                           "Simulated: front motor voltage, 100 g clay mass at 5 s (paper Fig. 7: measured)"),
        plot_run(runs["takeoff"][0], out / "fig8-takeoff.png",
                 "Simulated: take-off from the lower elevation stop, then a 1 rad travel manoeuvre"),
    ]

    print()
    ok = True
    checks: dict[str, dict[str, float | bool]] = {}
    for case, names in (("wind", PAPER), ("clay", CLAY)):
        dips = {m: _number(runs[n][1].elevation_dip) for m, n in zip(MODES, names, strict=True)}
        ratio = dips["exact"] / dips["off"] if dips["off"] > 0 else float("inf")
        estimates = {m: _number(runs[n][1].final_w_d_est) for m, n in zip(MODES, names, strict=True)}
        applied = _number(runs[names[0]][1].final_w_d)
        worst = max(abs(e - applied) / applied for e in estimates.values())
        passed = ratio <= DIP_RATIO and worst <= ESTIMATE_TOLERANCE
        ok = ok and passed
        checks[case] = {**{f"dip_{m}": d for m, d in dips.items()}, "ratio_exact_off": ratio,
                        **{f"w_d_est_{m}": e for m, e in estimates.items()}, "w_d_applied": applied,
                        "worst_estimate_error": worst, "passed": passed}
        verdict = f"<= {DIP_RATIO}: PASS" if ratio <= DIP_RATIO else f"> {DIP_RATIO}: FAIL"
        print(f"{case}: dip off {dips['off']:.4f} rad, paper-eq14 {dips['eq14']:.4f} rad, "
              f"exact {dips['exact']:.4f} rad; exact/off = {ratio:.3f} ({verdict})")
        print(f"{'':6}final estimates {', '.join(f'{m} {e:.4f}' for m, e in estimates.items())} N.m "
              f"vs {applied:.4f} N.m applied: worst {100 * worst:.2f} % "
              f"({'PASS' if worst <= ESTIMATE_TOLERANCE else 'FAIL'}, target 1 %)")

    _write_summary(out, runs, checks)
    print()
    for path in figures:
        print(f"figure: {path}")
    print(f"runs: {out}/<name>/   summary: {out / 'summary.csv'}, {out / 'summary.json'}")
    print(f"demo {'passed' if ok else 'FAILED'} in {time.perf_counter() - start:.1f} s")
    return ok


def _number(v: float | None) -> float:
    """A disturbance figure of the paper's runs (they all have a disturbance: never None there)."""
    return float("nan") if v is None else v


def _write_summary(out: Path, runs: dict[str, tuple[Result, Metrics, float]],
                   checks: dict[str, dict[str, float | bool]]) -> None:
    """summary.csv: a row per run, a column per figure of any run (`Metrics.flat`), and summary.json."""
    flat = {name: {"status": m.status, "message": m.message, **m.flat(), "limits": m.limits()}
            for name, (_, m, _w) in runs.items()}
    fields = list(dict.fromkeys(k for row in flat.values() for k in row))
    with atomic_file(out / "summary.csv") as f:
        f.write(",".join(["run", *fields, "wall_time"]) + "\n")
        for name, (_, _m, wall) in runs.items():
            values = [("" if v is None else str(v)) for v in (flat[name].get(k) for k in fields)]
            f.write(",".join([name, *(v.replace(",", ";") for v in values), repr(wall)]) + "\n")
    write_json(out / "summary.json", {
        "runs": {name: {**m.to_dict(), "wall_time": wall} for name, (_, m, wall) in runs.items()},
        "checks": checks})
