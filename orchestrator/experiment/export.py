"""A scenario's whole experiment for other FMI tools: its controller side as an FMU
(`heli3dof export-controller`) and the closed loop, plant + controller, as an SSP package
(`heli3dof export-ssp SCENARIO --closed-loop`), for masters that step every component in parallel
and then exchange values (libcosim, fmpy's `simulate_ssp`). The reference they agree with is
`heli3dof run` with `controller.delay_samples = 1` (`docs/other-tools.md`).

The FMU holds the scenario's compiled affine map F (`heli3dof.sim.compiled`), not the design's
matrices: F is what the orchestrator runs, composed once by numpy, so the FMU's arithmetic is the
kernel's, bit for bit, for every linear controller type alike (the LQ servo with observer or
derivative filter, a user's state space).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import zipfile
from collections.abc import Sequence
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ..config.scenario import Scenario
from ..controller.interface import ESTIMATE_INPUTS
from ..errors import ConfigError, FMUError, Heli3DoFError
from ..fmu.controller import MODEL_IDENTIFIER, ControllerImage, build_controller_fmu
from ..fmu.platforms import Platform
from ..model.linear import OBSERVER_STATES
from ..paths import BUILD
from ..sim.compiled import PLAN_COLUMNS, compile_loop
from ..sim.loop import PLANT_OUTPUTS
from ..sim.master import exogenous_samples
from .build import build_loop

#: The exogenous block of the working row (`heli3dof.sim.compiled.Layout`: dist, r, exc), its units,
#: and the columns an input of the controller FMU feeds when its signal table is off.
EXO = ("w_d", "w_p", "w_t", "r_eps", "r_lam", "V_f_exc", "V_b_exc")
EXO_UNITS = ("N.m", "N.m", "N.m", "rad", "rad", "V", "V")
EXO_INPUTS = ("r_eps", "r_lam", "V_f_exc", "V_b_exc")
#: The tracking servo's plan after them (always from the table: it is planned from the references
#: before the run), with its units.
PLAN = tuple(f"plan_{name}" for name in PLAN_COLUMNS)
PLAN_UNITS = ("rad", "rad", "rad", "rad/s", "rad/s", "rad/s", "V", "V", "V", "V")
ANGLES = PLANT_OUTPUTS[:3]
SYSTEM = "Heli3DoFClosedLoop"
#: The namespace of libcosim's annotations (OSP: its fixed-step algorithm and step size).
NS_OSP = "http://opensimulationplatform.com/SSP/OSPAnnotations"


def _where(s: Scenario) -> object:
    return s.file or s.name


def _state_names(kind: str, observer: bool, nc: int, ng: int) -> tuple[str, ...]:
    if observer:
        xc: tuple[str, ...] = ESTIMATE_INPUTS
    elif nc == 6:
        xc = ("v_eps", "v_rho", "v_lam", "y_eps_last", "y_rho_last", "y_lam_last")
    else:
        xc = tuple(f"xc{i}" for i in range(nc))
    g = ("g_eps", "g_lam") if kind in ("lq-servo", "tracking") else tuple(f"z{i}" for i in range(ng))
    return (*xc, *g)


def controller_image(scenario: Scenario) -> ControllerImage:
    """The controller FMU's content for a scenario: its compiled map, gates and signal table.
    ConfigError for what an FMU cannot hold (a Python controller, sensor noise)."""
    c = scenario.controller
    if c.type == "python":
        raise ConfigError(_where(scenario), "controller.type", "python",
                          "'lq-servo' or 'state-space' for an exported controller: a Python controller is "
                          "code that runs in heli3dof's process and cannot go into an FMU (export its "
                          "linearisation as a state space, or write the FMU in your tool)")
    if any(x > 0.0 for x in scenario.sensor.noise_std):
        raise ConfigError(_where(scenario), "sensor.noise_std", list(scenario.sensor.noise_std),
                          "0 for an exported controller: the noise is numpy's random stream, which the FMU "
                          "does not draw (add noise to its inputs in your tool instead)")
    loop = build_loop(scenario)
    compiled = compile_loop(loop)
    L = compiled.layout
    exo, exo_units = (EXO + PLAN, EXO_UNITS + PLAN_UNITS) if L.nplan else (EXO, EXO_UNITS)
    if L.out - L.dist != len(exo):
        raise FMUError(f"{_where(scenario)}: the controller's map has {L.out - L.dist} exogenous columns; "
                       f"the exporter knows {len(exo)} ({', '.join(exo)})")
    states = _state_names(compiled.kind, compiled.observer, L.nc, L.ng)
    rows = (*states, "cmd_f", "cmd_b")
    columns = ("enc_eps", "enc_rho", "enc_lam", *states, "one", "V_f_last", "V_b_last", *exo)
    assert compiled.F.shape == (len(rows), len(columns))
    times, values = _table(loop)
    observer = compiled.observer
    hold = math.isfinite(loop.integrator_hold_below)
    off = math.isfinite(loop.motors_off_at)
    return ControllerImage(
        scenario=scenario.name, description=scenario.description, F=compiled.F, rows=rows, columns=columns,
        nc=L.nc, ng=L.ng, exo=exo, exo_units=exo_units, exo_inputs=EXO_INPUTS,
        estimates=tuple(f"{n}_hat" for n in OBSERVER_STATES) if observer else (),
        estimate_units=("rad", "rad", "rad", "rad/s", "rad/s", "rad/s", "N.m") if observer else (),
        x0=compiled.x0, q=(float(compiled.q[0]), float(compiled.q[1]), float(compiled.q[2])),
        quantised=compiled.quantised, sample_time=loop.sample_time, v_max=compiled.v_max, u0=compiled.u0,
        hold=hold, hold_below=loop.integrator_hold_below if hold else 0.0, motors_off=off,
        motors_off_at=loop.motors_off_at if off else 0.0,
        filter_start=compiled.kind == "lq-servo" and not observer, table_time=times, table=values,
        stop_time=scenario.stop_time)


def _table(loop: object) -> tuple[np.ndarray, np.ndarray]:
    """The signal table: the samples where any signal changes (a zero-order hold of every sample)."""
    times, values, last = [], [], None
    for t, v in exogenous_samples(loop):  # type: ignore[arg-type]
        changed = np.ones(len(v), dtype=bool)
        changed[1:] = np.any(v[1:] != v[:-1], axis=1)
        if last is not None:
            changed[0] = bool(np.any(v[0] != last))
        times.append(t[changed])
        values.append(v[changed])
        last = v[-1]
    return np.concatenate(times), np.concatenate(values)


def export_controller(scenario: Scenario, out: Path, platforms: Sequence[Platform] | None = None,
                      sanitize: bool = False, version: int = 2) -> Path:
    """The scenario's controller FMU (FMI `version`) as `out` (.fmu), binaries for `platforms`
    (default: the host)."""
    image = controller_image(scenario)
    work = BUILD / "controller" / scenario.name
    return build_controller_fmu(image, out, platforms, sanitize=sanitize, work=work, version=version)


# ---- the closed loop as an SSP -------------------------------------------------------------------

def _plant_names(scenario: Scenario) -> dict[str, str]:
    """The plant FMU's variable name of each contract name the loop connects."""
    from ..sim.loop import PLANT_INPUTS

    return {n: scenario.plant.variables.get(n, n) for n in (*PLANT_INPUTS, *ANGLES)}


def closed_loop_ssd(scenario: Scenario, plant_resource: str, controller_resource: str, ssv_resource: str,
                    generated: str) -> str:
    """The SSD: plant and controller, connected element to element, the plant bound to its set."""
    from ..output.ssp import NS_SSC, NS_SSD, UNITS, connector_xml, plant_parameters, units_xml
    from ..sim.loop import PLANT_INPUTS

    names = _plant_names(scenario)
    units = {"V_f": "V", "V_b": "V", "w_d": "N.m", "w_p": "N.m", "w_t": "N.m", "elevation": "rad",
             "pitch": "rad", "travel": "rad"}
    params = plant_parameters()
    i2, i3, i4, i5, i6 = "  ", "    ", "      ", "        ", "          "
    ts = scenario.controller.sample_time
    title = f"heli3dof scenario {scenario.name}, closed loop: plant and controller"
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<ssd:SystemStructureDescription xmlns:ssd="{NS_SSD}" xmlns:ssc="{NS_SSC}" '
             f'xmlns:osp="{NS_OSP}" version="1.0" name="{SYSTEM}" description={quoteattr(title)} '
             f'generationTool="heli3dof" generationDateAndTime={quoteattr(generated)}>',
             f'{i2}<ssd:System name="{SYSTEM}" '
             f'description={quoteattr(scenario.description or scenario.name)}>',
             f"{i3}<ssd:Elements>",
             f'{i4}<ssd:Component name="plant" type="application/x-fmu-sharedlibrary" '
             f'source={quoteattr(plant_resource)} implementation="CoSimulation">', f"{i5}<ssd:Connectors>"]
    lines += [connector_xml(names[n], "input", units[n], indent=i6) for n in PLANT_INPUTS]
    lines += [connector_xml(names[n], "output", units[n], indent=i6) for n in ANGLES]
    lines += [connector_xml(n, "parameter", u, integer=(k == "Integer"), indent=i6) for n, k, u, _ in params]
    lines += [f"{i5}</ssd:Connectors>", f"{i5}<ssd:ParameterBindings>",
              f'{i6}<ssd:ParameterBinding type="application/x-ssp-parameter-set" '
              f"source={quoteattr(ssv_resource)}/>", f"{i5}</ssd:ParameterBindings>", f"{i4}</ssd:Component>",
              f'{i4}<ssd:Component name="controller" type="application/x-fmu-sharedlibrary" '
              f'source={quoteattr(controller_resource)} implementation="CoSimulation">',
              f"{i5}<ssd:Connectors>"]
    lines += [connector_xml(n, "input", units[n], indent=i6) for n in ANGLES]
    lines += [connector_xml(n, "output", units[n], indent=i6) for n in PLANT_INPUTS]
    lines += [f"{i5}</ssd:Connectors>", f"{i4}</ssd:Component>", f"{i3}</ssd:Elements>",
              f"{i3}<ssd:Connections>"]
    lines += [f'{i4}<ssd:Connection startElement="plant" startConnector="{names[n]}" endElement="controller" '
              f'endConnector="{n}"/>' for n in ANGLES]
    lines += [f'{i4}<ssd:Connection startElement="controller" startConnector="{n}" endElement="plant" '
              f'endConnector="{names[n]}"/>' for n in PLANT_INPUTS]
    used = [*units.values(), *(u for _, k, u, _ in params if k == "Real" and u in UNITS)]
    lines += [f"{i3}</ssd:Connections>", f"{i2}</ssd:System>", f"{i2}<ssd:Units>", *units_xml(used, i3),
              f"{i2}</ssd:Units>",
              f'{i2}<ssd:DefaultExperiment startTime="0.0" stopTime="{float(scenario.stop_time)!r}">',
              f"{i3}<ssd:Annotations>", f'{i4}<ssc:Annotation type="com.opensimulationplatform">',
              f'{i5}<osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="{float(ts)!r}"/></osp:Algorithm>',
              f"{i4}</ssc:Annotation>", f"{i3}</ssd:Annotations>", f"{i2}</ssd:DefaultExperiment>",
              "</ssd:SystemStructureDescription>"]
    return "\n".join(lines) + "\n"


def fmpy_parameters_ssv(scenario: Scenario, generated: str) -> str:
    """The plant set with names prefixed by `plant.`: what fmpy's `simulate_ssp(parameter_set=...)`
    needs (it does not read the SSD's bindings)."""
    from ..output.ssp import ssv_text

    text = ssv_text(scenario.plant.parameters, generated)
    return text.replace('<ssv:Parameter name="', '<ssv:Parameter name="plant.')


def export_closed_loop(scenario: Scenario, out: Path, platforms: Sequence[Platform] | None = None) -> Path:
    """The closed-loop SSP of a scenario: the plant FMU (FMI 2.0), the controller FMU, the plant's
    parameter set bound to it (and prefixed for fmpy), sample and stop time."""
    from ..atomic import atomic_file
    from ..output.ssp import check_plant_fmu, ssv_text
    from ..sim.plant import resolve_fmu

    base = scenario.file.parent if scenario.file else None
    plant = resolve_fmu(scenario.plant.fmu, base)
    if check_plant_fmu(plant) != "2.0":
        raise ConfigError(_where(scenario), "plant.fmu", scenario.plant.fmu,
                          "an FMI 2.0 plant FMU for the closed-loop SSP ('builtin'): fmpy's simulate_ssp and "
                          "libcosim step FMI 2.0 components")
    work = BUILD / "controller" / scenario.name
    controller = export_controller(scenario, work / f"{MODEL_IDENTIFIER}.fmu", platforms)
    generated = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
    set_name = "plant"
    plant_resource, controller_resource = f"resources/{plant.name}", f"resources/{MODEL_IDENTIFIER}.fmu"
    out = Path(out)
    try:
        with atomic_file(out, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("SystemStructure.ssd", closed_loop_ssd(scenario, plant_resource, controller_resource,
                                                                f"resources/{set_name}.ssv", generated))
            zf.writestr(f"resources/{set_name}.ssv", ssv_text(scenario.plant.parameters, generated))
            # the set the controller was designed for (its F holds the design; for reference)
            zf.writestr("resources/design.ssv", ssv_text(scenario.controller.design_parameters, generated))
            zf.writestr("resources/fmpy-parameters.ssv", fmpy_parameters_ssv(scenario, generated))
            zf.write(plant, plant_resource)
            zf.write(controller, controller_resource)
    except OSError as exc:
        raise Heli3DoFError(f"cannot write {out}: {exc}") from None
    return out


# ---- the commands ----------------------------------------------------------------------------------

def _platforms(args: argparse.Namespace) -> list[Platform]:
    from ..fmu.platforms import select

    requested = [n for item in (args.platforms or []) for n in item.split(",") if n] or None
    return select(requested)[0]


def _scenario(args: argparse.Namespace) -> Scenario:
    from ..config.overrides import parse_assignments
    from ..config.scenario_schema import load_scenario

    return load_scenario(args.scenario, parse_assignments(getattr(args, "set", None) or []))


def add_export_controller_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `heli3dof export-controller`."""
    from ..config.overrides import add_set_argument

    parser.add_argument("scenario", help="scenario file (.toml) or the name of a shipped scenario")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help=f"folder of the FMUs (default: {BUILD.name}/controller): <scenario "
                             "name>-controller.fmu (FMI 2.0) and <scenario name>-controller-fmi3.fmu "
                             "(FMI 3.0)")
    parser.add_argument("--platforms", nargs="+", metavar="PLATFORM",
                        help="as for build-fmu (default: every platform whose toolchain is present)")
    add_set_argument(parser, "scenario")


def export_controller_main(args: argparse.Namespace) -> int:
    """`heli3dof export-controller`: the FMI 2.0 and the FMI 3.0 FMU."""
    scenario = _scenario(args)
    folder = Path(args.out) if args.out else BUILD / "controller"
    platforms = _platforms(args)
    image = controller_image(scenario)
    work = BUILD / "controller" / scenario.name
    for version, suffix in ((2, ""), (3, "-fmi3")):
        out = folder / f"{scenario.name}-controller{suffix}.fmu"
        print(build_controller_fmu(image, out, platforms, work=work, version=version))
    return 0


def add_export_ssp_arguments(parser: argparse.ArgumentParser) -> None:
    """`heli3dof export-ssp`: the plant's package (output.ssp) or, with --closed-loop, a scenario's."""
    from ..config.overrides import add_set_argument
    from ..output.ssp import add_export_ssp_arguments as plant_arguments

    plant_arguments(parser)
    parser.add_argument("--closed-loop", action="store_true",
                        help="the closed loop of a scenario (the one SET argument is then a scenario file or "
                             "name): plant, controller FMU and the plant's parameter set")
    parser.add_argument("--platforms", nargs="+", metavar="PLATFORM",
                        help="with --closed-loop: the controller FMU's platforms (default: as build-fmu)")
    add_set_argument(parser, "scenario (with --closed-loop)")


def export_ssp_main(args: argparse.Namespace) -> int:
    """`heli3dof export-ssp`."""
    from ..output.ssp import export_ssp_main as plant_main

    if not args.closed_loop:
        if args.set:
            raise ConfigError(None, "--set", args.set, "--set with --closed-loop only (a scenario's changes)")
        return plant_main(args)
    if len(args.sets) != 1:
        raise ConfigError(None, "SCENARIO", args.sets, "exactly one scenario with --closed-loop")
    args.scenario = args.sets[0]
    scenario = _scenario(args)
    out = Path(args.out) if args.out else BUILD / "ssp" / f"{scenario.name}-closed-loop.ssp"
    if out.suffix != ".ssp":
        raise ConfigError(None, "--out", str(out), "a .ssp file")
    export_closed_loop(scenario, out, _platforms(args))
    print(f"{out}: plant and controller of {scenario.name}, connected; sample time "
          f"{scenario.controller.sample_time:g} s, stop time {scenario.stop_time:g} s")
    return 0
