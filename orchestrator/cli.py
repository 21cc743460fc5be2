"""The `heli3dof` command."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from .errors import Heli3DoFError

if TYPE_CHECKING:
    from .metrics import Metrics


def _build_fmu(args: argparse.Namespace) -> None:
    from .fmu_build import build_fmus

    for path in build_fmus(Path(args.out) if args.out else Path("build/fmu").resolve()).values():
        print(path)


def _info(args: argparse.Namespace) -> None:
    from fmpy import dump

    from .plant import model_description

    model_description(args.fmu)  # a clear message for a missing or broken file
    dump(args.fmu)


def _demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return 0 if run_demo(Path(args.out)) else 1


def _run(args: argparse.Namespace) -> int:
    import time

    from .metrics import compute_metrics
    from .results_io import write_scenario_run
    from .scenario import load_scenario, run_scenario

    scenario = load_scenario(args.scenario)
    start = time.perf_counter()
    result = run_scenario(scenario)
    wall = time.perf_counter() - start
    metrics = compute_metrics(result)
    try:
        folder = write_scenario_run(Path(args.out), scenario, result, metrics, wall)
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


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (its subcommand parsers are of this class too)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = _Parser(prog="heli3dof", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    b = sub.add_parser("build-fmu", help="build Heli3DoF.fmu (FMI 2.0) and Heli3DoF-fmi3.fmu (FMI 3.0)")
    b.add_argument("--out", help="output folder (default: build/fmu)")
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

    from .identify import add_identify_arguments, identify_main
    from .ssp import add_export_ssp_arguments, export_ssp_main

    n = sub.add_parser("identify", help="estimate plant parameters from logged runs (docs/identification.md)")
    add_identify_arguments(n)
    n.set_defaults(run=identify_main)
    e = sub.add_parser("export-ssp", help="the plant FMU and its parameter sets as an SSP package")
    add_export_ssp_arguments(e)
    e.set_defaults(run=export_ssp_main)

    from .batch import add_batch_arguments, batch_main

    s = sub.add_parser("batch", help="run a study file: many runs on a process pool or Dask (docs/batch.md)")
    add_batch_arguments(s)
    s.set_defaults(run=batch_main)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: a user error prints one line and exits 2, an interrupt (Ctrl-C) one line and
    130, a closed output pipe (`heli3dof ... | head -1`) nothing and 141 (as a program that
    SIGPIPE ended); never a traceback for any of them.

    A subcommand may return an exit status (e.g. `run`: 1 when the run diverged)."""
    try:
        args = parser().parse_args(argv)
        code = int(args.run(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's last flush
        return code
    except Heli3DoFError as exc:
        return _fail(f"heli3dof: error: {exc}", 2)
    except KeyboardInterrupt:
        return _fail("heli3dof: interrupted", 130)
    except BrokenPipeError:
        _silence_stdout()
        return 141
    except OSError as exc:  # a file the user named or asked for that cannot be read or written
        where = f" {exc.filename}" if exc.filename else ""
        return _fail(f"heli3dof: error:{where}: {exc.strerror or exc}", 2)
    except MemoryError as exc:  # e.g. the recording of a very long run
        return _fail(f"heli3dof: error: not enough memory ({exc or 'MemoryError'}); a shorter stop_time, "
                     "fewer runs or a larger output.interval need less", 2)


def _fail(message: str, code: int) -> int:
    """Print `message` as one line to stderr (the lines of a list joined by "; "; skipped when
    stderr is closed too); return `code`."""
    first, *rest = [line.strip() for line in message.splitlines() if line.strip()] or [""]
    line = " ".join([first, "; ".join(item.removeprefix("- ") for item in rest)]).strip()
    try:
        print(line, file=sys.stderr, flush=True)
    except OSError:
        pass
    return code


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's last flush finds no closed pipe."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
