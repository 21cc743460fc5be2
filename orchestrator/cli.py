"""heli3dof: a 3DoF helicopter plant FMU (FMI 2.0/3.0) under an LQ servo with a disturbance observer.

Run scenarios and studies, design controllers, identify parameters from logs, build and inspect
the plant FMU. `heli3dof COMMAND --help` describes each command, its defaults and exit codes.
The same is available in Python: `import heli3dof` (docs/api.md).
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from .errors import ConfigError, Heli3DoFError, Heli3DoFWarning

if TYPE_CHECKING:
    from .sim.metrics import Metrics


def _build_fmu(args: argparse.Namespace) -> None:
    from .fmu.build import build_fmus
    from .fmu.platforms import select

    requested = None
    if args.platforms:
        requested = [name for item in args.platforms for name in item.split(",") if name]
    platforms, skipped = select(requested)
    out = Path(args.out) if args.out else Path("build/fmu").resolve()
    for path in build_fmus(out, platforms=platforms).values():
        print(path)
    # after the build: a failed build's error stays the one line it is (main)
    print(f"binaries for {', '.join(p.name for p in platforms)}", file=sys.stderr)
    for name, reason in skipped.items():
        print(f"skipped {name}: {reason}", file=sys.stderr)


def _info(args: argparse.Namespace) -> None:
    from .fmu.info import info_text
    from .sim.plant import model_description

    model_description(args.fmu)  # a clear message for a missing or broken file
    print(info_text(args.fmu), end="")


def _demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return 0 if run_demo(Path(args.out)) else 1


def _run(args: argparse.Namespace) -> int:
    import time

    from .config.scenario_schema import load_scenario
    from .experiment.build import build_loop
    from .experiment.run import run_scenario
    from .output.results import write_scenario_run
    from .output.run_folder import replace_folder

    scenario = load_scenario(args.scenario, _assignments(args))
    if scenario.controller.type == "python":
        refuse_code(str(scenario.data["controller"]["entry"]), scenario.file, args.allow_code)
    start = time.perf_counter()
    loop = build_loop(scenario)  # a design or a controller that cannot be made: no run folder
    try:  # the signal files stream into a temporary folder that replaces the run's when complete
        with replace_folder(Path(args.out) / scenario.name) as tmp:
            result = run_scenario(scenario, tmp, loop)
            wall = time.perf_counter() - start
            metrics = result.metrics
            folder = write_scenario_run(Path(args.out), scenario, result, metrics, wall, streamed=True,
                                        into=tmp)
    except OSError as exc:
        raise Heli3DoFError(f"cannot write the results into {args.out}: {exc}") from None
    print(summary_text(scenario.name, metrics, wall))
    for note in result.notes:
        print(f"  note: {note}")
    print(f"  files: {folder}{os.sep}")
    return 0 if result.status == "ok" else 1


def refuse_code(entry: str, file: object, allowed: bool) -> None:
    """ConfigError unless the user allowed a scenario or study that names code (`entry`, "" if
    none) to run it."""
    if entry and not allowed:
        raise ConfigError(file, "controller.entry", entry,
                          "a controller class runs only with --allow-code: the file names Python code, "
                          "which heli3dof imports and runs")


def summary_text(name: str, m: Metrics, wall: float) -> str:
    """The lines `heli3dof run` prints about a run: the status (with the stops it lay on and the
    time saturated), the tracking figures of each reference change, the disturbance figures
    (only when a disturbance torque acts) and the whole-run figures (heli3dof.sim.metrics)."""
    def num(v: float | None, unit: str, fmt: str = ".4g") -> str:
        return "n/a" if v is None or not math.isfinite(v) else f"{v:{fmt}} {unit}"

    def secs(v: float | None, missing: str) -> str:
        return missing if v is None else num(v, "s")

    limits = m.limits()
    status = f"{m.status}, {limits};" if limits else f"{m.status},"
    lines = [f"{name}: {status} t_end {m.t_end:g} s ({wall:.2f} s wall)"]
    if m.message:
        lines.append(f"  {m.message}")
    for c in m.tracking:
        lines += [
            f"  {c.axis} step {c.initial:g} -> {c.final:g} rad at {c.start:g} s: rise time "
            f"{secs(c.rise_time, 'not reached')}, settling time {secs(c.settling_time, 'not settled')} "
            f"(band {num(c.settling_band, 'rad', '.3g')}), overshoot {num(c.overshoot, '%', '.3g')}",
            f"    steady-state error {num(c.steady_state_error, 'rad')}, RMS error {num(c.rms_error, 'rad')}",
            f"    peak |pitch| {num(c.peak_pitch, 'rad')}, peak |voltage| {num(c.peak_voltage, 'V')}, "
            f"saturated {c.time_saturated:g} s, on a stop {c.time_on_stop:g} s"]
    if m.onset is not None:
        settle = "not settled" if m.settling_time is None else num(m.settling_time, "s")
        lines += [
            f"  disturbance onset {m.onset:g} s; peak elevation deviation "
            f"{num(m.peak_elevation_deviation, 'rad')} at {num(m.peak_time, 's')} "
            f"(dip {num(m.elevation_dip, 'rad')})",
            f"  settling time {settle} (band {num(m.settling_band, 'rad', '.3g')})",
            f"  final w_d estimate {num(m.final_w_d_est, 'N.m')} (applied {num(m.final_w_d, 'N.m')})"]
    lines += [
        f"  whole run: max |elevation error| {num(m.max_elevation_deviation, 'rad')} at "
        f"{num(m.max_elevation_deviation_time, 's')}, max |travel error| "
        f"{num(m.max_travel_deviation, 'rad')} at {num(m.max_travel_deviation_time, 's')}, "
        f"max |pitch| {num(m.max_pitch, 'rad')}",
        f"  peak |voltage| {num(m.peak_voltage, 'V')}, saturated {m.time_saturated:g} s, "
        f"on a stop {m.time_on_stop:g} s"]
    return "\n".join(lines)


def _assignments(args: argparse.Namespace) -> dict[str, object]:
    from .config.overrides import parse_assignments

    return parse_assignments(getattr(args, "set", None) or [])


def _design(args: argparse.Namespace) -> None:
    from .config.scenario_schema import load_scenario
    from .controller.design import design, report
    from .controller.discrete import DEFAULT_SAMPLE_TIME
    from .experiment.build import scenario_design

    changes = _assignments(args)
    if args.scenario is None:
        if changes:
            raise ConfigError("heli3dof design", "--set", [f"{k}={v}" for k, v in changes.items()],
                              "--set with a SCENARIO (with --params: --method, --sample-time)")
        d = design(args.params or "nominal", method=args.method or "riccati",
                   sample_time=args.sample_time if args.sample_time is not None else DEFAULT_SAMPLE_TIME,
                   allow_negative_hover=args.allow_negative_hover)
    else:
        if args.params is not None:
            raise ConfigError("heli3dof design", "--params", args.params,
                              "either a SCENARIO or --params (the scenario names its sets: "
                              "--set plant.parameters=... or --set design.parameters=...)")
        # the options are scenario keys too; --set wins over them
        given = {"controller.method": args.method, "controller.sample_time": args.sample_time,
                 "design.allow_negative_hover": True if args.allow_negative_hover else None}
        changes = {**{k: v for k, v in given.items() if v is not None}, **changes}
        scenario = load_scenario(args.scenario, changes)
        d = scenario_design(scenario)
        c = scenario.controller
        if c.type != "lq-servo":
            print(report(d, as_json=args.json, controller=(c.describe(), c.linear)), end="")
            return
    print(report(d, as_json=args.json), end="")


EXIT_USAGE = "2: a bad command line, file or value (one line names the file, key, value and what is allowed)"


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (its subcommand parsers are of this class too)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _exits(*codes: str) -> str:
    return "exit status:\n  0: success\n" + "".join(f"  {c}\n" for c in (*codes, EXIT_USAGE))


#: Commands whose arguments live in their (heavy) modules, imported only when that command runs
#: (so that `heli3dof run` does not import identification, SSP and batch code):
#: (command, help, description, exit codes, module, its argument function, its main).
LAZY_COMMANDS = (
    ("identify", "estimate plant parameters from logged runs (docs/identification.md)",
     "Fit the identifiable parameter groups to logged runs (CSV), with confidence intervals, "
     "and write a parameter set (docs/identification.md).",
     ("1: the fit failed or its check did not hold",), ".identification.command", "add_identify_arguments",
     "identify_main"),
    ("export-ssp", "the plant FMU and its parameter sets, or a scenario's closed loop, as an SSP package",
     "Write an SSP package (.ssp) holding the plant FMU and parameter sets as .ssv files, or with "
     "--closed-loop a scenario's whole experiment (plant, controller FMU, the plant's set, sample and "
     "stop time), for other FMI tools (docs/other-tools.md).", (), ".experiment.export",
     "add_export_ssp_arguments", "export_ssp_main"),
    ("export-controller", "a scenario's controller side as an FMU (FMI 2.0 Co-Simulation)",
     "Write the controller side of a scenario as it runs in `heli3dof run` (encoders, observer, "
     "servo, compensation, amplifier limit, with its signals as a table) as an FMU for other FMI "
     "tools (docs/other-tools.md).", (), ".experiment.export", "add_export_controller_arguments",
     "export_controller_main"),
    ("batch", "run a study file: many runs on a process pool or Dask (docs/batch.md)",
     "Run a study (docs/batch.md): sweeps, cases, Monte Carlo, plant swaps, on a process pool "
     "or Dask, resumable (runs already on disk are kept), with a summary (CSV, Parquet) and "
     "figures in OUT/<study name>/. At the end each distinct failure reason is printed with "
     "its count and one run.",
     ("1: some runs failed (error, exception, timeout, crashed, failed; diverged runs are results)",
      "130: interrupted (finished runs are on disk; run the same command again)"),
     ".studies.command", "add_batch_arguments", "batch_main"),
)


def parser(command_name: str | None = None) -> argparse.ArgumentParser:
    """The command-line interface; with `command_name`, only that one of LAZY_COMMANDS is complete."""
    from .config.overrides import add_set_argument
    from .version import __version__

    p = _Parser(prog="heli3dof", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                epilog=_exits("1: the command ran and failed (see the command's help)", "130: interrupted"))
    p.add_argument("--version", action="version", version=f"heli3dof {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help: str, description: str, *exits: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help, description=description, epilog=_exits(*exits),
                              formatter_class=argparse.RawDescriptionHelpFormatter)

    b = command("build-fmu", "build Heli3DoF.fmu (FMI 2.0) and Heli3DoF-fmi3.fmu (FMI 3.0)",
                "Generate and compile the plant FMUs (FMI 2.0 and 3.0, Co-Simulation and Model "
                "Exchange) from fmu_src/ with CMake, and print their paths.")
    b.add_argument("--out", help="output folder (default: build/fmu)")
    b.add_argument("--platforms", nargs="+", metavar="PLATFORM",
                   help="x86_64-linux, x86_64-windows, aarch64-linux (FMI 3 names; linux64 and win64 "
                        "work too; space- or comma-separated) or all (default: every platform whose "
                        "toolchain is present; says which it skipped)")
    b.set_defaults(run=_build_fmu)

    i = command("info", "print an FMU's interface: variables, parameters, FMI types, platforms",
                "Print an FMU's model: FMI version and types (Co-Simulation, Model Exchange), the "
                "platforms its binaries are for, its inputs and outputs, and its parameters with start "
                "value, unit and description. Works on any FMU, not only ours.")
    i.add_argument("fmu", help="the .fmu file")
    i.set_defaults(run=_info)

    d = command("demo", "the main job: build the FMU and run the paper's experiment",
                "Build the FMUs, run the paper's experiment (the shipped paper-* and clay-* scenarios) "
                "and write results, figures and a summary into OUT.",
                "1: a run failed or a check of the demo did not hold")
    d.add_argument("--out", default="results", help="folder for results and figures (default: results)")
    d.set_defaults(run=_demo)

    r = command("run", "run a scenario file; results into OUT/<scenario name>/",
                "Run a scenario file (see docs/scenarios.md; a shipped scenario also by name, e.g. "
                "paper-exact) and write its results (CSV, MAT, JSON metrics, figures, and the effective "
                "scenario as scenario.toml) into OUT/<scenario name>/.",
                "1: the run diverged or the plant failed (the files are written)")
    r.add_argument("scenario", help="scenario file (.toml) or the name of a shipped scenario")
    r.add_argument("--out", default="results", help="results folder (default: results)")
    r.add_argument("--allow-code", action="store_true",
                   help="run the Python code a scenario names (controller.type = \"python\"); without it "
                        "such a scenario is refused")
    add_set_argument(r, "scenario")
    r.set_defaults(run=_run)

    g = command("design", "print the LQ servo and observer design of a scenario or parameter set",
                "Print the design of a scenario (its design set and overrides, Q, R, sample time, "
                "method, observer poles and compensation) or of a parameter set (--params, default "
                "weights): the servo gain K (paper sign: u = +K x_e; python-control's gain is -K), the "
                "observer gain G, u0, the closed-loop poles, and the gain and phase margins at the plant "
                "input (the sampled-data loop cut at one motor, the other closed).")
    g.add_argument("scenario", nargs="?", help="scenario file (.toml) or a shipped scenario's name "
                                               "(default: none; --params nominal)")
    g.add_argument("--params", default=None, help="without a scenario: parameter set name or .toml path "
                                                  "(default: nominal)")
    g.add_argument("--method", default=None, choices=("riccati", "lmi"),
                   help="LQ design method (default: the scenario's, else riccati)")
    g.add_argument("--sample-time", type=float, metavar="TS", default=None,
                   help="controller sample time, s (default: the scenario's, else 0.001)")
    g.add_argument("--json", action="store_true", help="machine-readable JSON instead of the text report")
    g.add_argument("--allow-negative-hover", action="store_true",
                   help="design even when the hover voltage u0 is negative (hover needs downward thrust)")
    add_set_argument(g, "scenario")
    g.set_defaults(run=_design)

    for name, help_text, description, exits, module, add_arguments, command_main in LAZY_COMMANDS:
        c = command(name, help_text, description, *exits)
        if command_name is None or command_name == name:
            m = importlib.import_module(module, __package__)
            getattr(m, add_arguments)(c)
            c.set_defaults(run=getattr(m, command_main))
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: a user error prints one line and exits 2, an interrupt (Ctrl-C) one line and
    130, a closed output pipe (`heli3dof ... | head -1`) nothing and 141 (as a program that
    SIGPIPE ended); never a traceback for any of them.

    A subcommand may return an exit status (e.g. `run`: 1 when the run diverged)."""
    try:
        words = list(sys.argv[1:] if argv is None else argv)
        command = next((w for w in words if not w.startswith("-")), None)
        args = parser(command).parse_args(words)
        with warnings.catch_warnings():
            _show_our_warnings_as_lines()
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


def _show_our_warnings_as_lines() -> None:
    """Inside `warnings.catch_warnings()`: a `Heli3DoFWarning` is printed as one line
    `heli3dof: warning: ...` on stderr (each time); other warnings as Python prints them."""
    show = warnings.showwarning

    def line(message, category, filename, lineno, file=None, text=None):  # noqa: ANN001, ANN202
        if issubclass(category, Heli3DoFWarning):
            print(f"heli3dof: warning: {message}", file=sys.stderr, flush=True)
        else:
            show(message, category, filename, lineno, file, text)

    warnings.simplefilter("always", Heli3DoFWarning)
    warnings.showwarning = line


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
