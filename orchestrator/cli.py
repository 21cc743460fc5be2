"""The `heli3dof` command."""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import Heli3DoFError

if TYPE_CHECKING:
    from .metrics import Metrics


def _build_fmu(args: argparse.Namespace) -> None:
    from .fmu_build import build_fmus
    from .platforms import select

    requested = None
    if args.platforms:
        requested = [name for item in args.platforms for name in item.split(",") if name]
    platforms, skipped = select(requested)
    for name, reason in skipped.items():
        print(f"skipped {name}: {reason}", file=sys.stderr)
    out = Path(args.out) if args.out else Path("build/fmu").resolve()
    for path in build_fmus(out, platforms=platforms).values():
        print(path)
    print(f"binaries for {', '.join(p.name for p in platforms)}", file=sys.stderr)


def _info(args: argparse.Namespace) -> None:
    from fmpy import dump

    dump(args.fmu)


def _demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return 0 if run_demo(Path(args.out)) else 1


def _run(args: argparse.Namespace) -> int:
    import time

    from .results_io import write_scenario_run
    from .scenario import load_scenario, run_scenario

    scenario = load_scenario(args.scenario)
    start = time.perf_counter()
    try:  # the signal files are streamed into the run's folder while it runs
        result = run_scenario(scenario, Path(args.out) / scenario.name)
    except OSError as exc:
        raise Heli3DoFError(f"cannot write the results into {args.out}: {exc}") from None
    wall = time.perf_counter() - start
    metrics = result.metrics
    try:
        folder = write_scenario_run(Path(args.out), scenario, result, metrics, wall, streamed=True)
    except OSError as exc:
        raise Heli3DoFError(f"cannot write the results into {args.out}: {exc}") from None
    print(summary_text(scenario.name, metrics, wall))
    for note in result.notes:
        print(f"  note: {note}")
    print(f"  files: {folder}{os.sep}")
    return 0 if result.status == "ok" else 1


def summary_text(name: str, m: Metrics, wall: float) -> str:
    """The few lines `heli3dof run` prints about a run."""
    def num(v: float | None, unit: str, fmt: str = ".4g") -> str:
        return "n/a" if v is None or not math.isfinite(v) else f"{v:{fmt}} {unit}"

    lines = [f"{name}: {m.status}, t_end {m.t_end:g} s ({wall:.2f} s wall)"]
    if m.message:
        lines.append(f"  {m.message}")
    settle = "not settled" if m.settling_time is None else num(m.settling_time, "s")
    lines += [
        f"  disturbance onset {m.onset:g} s; peak elevation deviation "
        f"{num(m.peak_elevation_deviation, 'rad')} at {num(m.peak_time, 's')} "
        f"(dip {num(m.elevation_dip, 'rad')})",
        f"  settling time {settle} (band {num(m.settling_band, 'rad', '.3g')})",
        f"  final w_d estimate {num(m.final_w_d_est, 'N.m')} (applied {num(m.final_w_d, 'N.m')})",
        f"  peak |voltage| {num(m.peak_voltage, 'V')}, saturated {m.time_saturated:g} s",
    ]
    return "\n".join(lines)


def _design(args: argparse.Namespace) -> None:
    from .design import design_report

    print(design_report(args.params, method=args.method, sample_time=args.sample_time, as_json=args.json,
                        allow_negative_hover=args.allow_negative_hover),
          end="" if not args.json else "\n")


#: (command, help, module, its argument function, its main): imported only when that command runs.
LAZY_COMMANDS = (
    ("identify", "estimate plant parameters from logged runs (docs/identification.md)", ".identify",
     "add_identify_arguments", "identify_main"),
    ("export-ssp", "the plant FMU and its parameter sets as an SSP package", ".ssp",
     "add_export_ssp_arguments", "export_ssp_main"),
    ("batch", "run a study file: many runs on a process pool or Dask (docs/batch.md)", ".batch",
     "add_batch_arguments", "batch_main"),
)


def parser(command: str | None = None) -> argparse.ArgumentParser:
    """The command-line interface; with `command`, only that one of LAZY_COMMANDS is complete
    (so that `heli3dof run` does not import identification, SSP and batch code)."""
    p = argparse.ArgumentParser(prog="heli3dof", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    b = sub.add_parser("build-fmu", help="build Heli3DoF.fmu (FMI 2.0) and Heli3DoF-fmi3.fmu (FMI 3.0)")
    b.add_argument("--out", help="output folder (default: build/fmu)")
    b.add_argument("--platforms", nargs="+", metavar="PLATFORM",
                   help="x86_64-linux, x86_64-windows, aarch64-linux (FMI 3 names; linux64 and win64 "
                        "work too; space- or comma-separated) or all (default: every platform whose "
                        "toolchain is present; says which it skipped)")
    b.set_defaults(run=_build_fmu)

    i = sub.add_parser("info", help="print an FMU's interface")
    i.add_argument("fmu")
    i.set_defaults(run=_info)

    d = sub.add_parser("demo", help="the main job: build the FMU and run the paper's experiment")
    d.add_argument("--out", default="results", help="folder for results and figures")
    d.set_defaults(run=_demo)

    r = sub.add_parser("run", help="run a scenario file; results into OUT/<scenario name>/",
                       description="Run a scenario file (see docs/scenarios.md) and write its results "
                                   "(CSV, MAT, JSON metrics, figures) into OUT/<scenario name>/. "
                                   "Exit status 1 when the run diverged or the plant failed.")
    r.add_argument("scenario", help="scenario file (.toml)")
    r.add_argument("--out", default="results", help="results folder (default: results)")
    r.set_defaults(run=_run)

    g = sub.add_parser("design", help="print the LQ servo and observer design of a parameter set")
    g.add_argument("--params", default="nominal", help="parameter set name or .toml path (default: nominal)")
    g.add_argument("--method", default="riccati", choices=("riccati", "lmi"), help="LQ design method")
    g.add_argument("--sample-time", type=float, metavar="TS", default=1e-3,
                   help="controller sample time, s (default: 0.001)")
    g.add_argument("--json", action="store_true", help="machine-readable JSON instead of the text report")
    g.add_argument("--allow-negative-hover", action="store_true",
                   help="design even when the hover voltage u0 is negative (hover needs downward thrust)")
    g.set_defaults(run=_design)

    # commands whose arguments live in their (heavy) modules: imported only for that command
    for name, help_text, module, add_arguments, command_main in LAZY_COMMANDS:
        c = sub.add_parser(name, help=help_text)
        if command is None or command == name:
            m = importlib.import_module(module, __package__)
            getattr(m, add_arguments)(c)
            c.set_defaults(run=getattr(m, command_main))
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: user errors print one clear message and exit 2, without a traceback.

    A subcommand may return an exit status (e.g. `run`: 1 when the run diverged)."""
    words = list(sys.argv[1:] if argv is None else argv)
    command = next((w for w in words if not w.startswith("-")), None)
    args = parser(command).parse_args(words)
    try:
        code = args.run(args)
    except Heli3DoFError as exc:
        print(f"heli3dof: error: {exc}", file=sys.stderr)
        return 2
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
