"""SSP exchange (System Structure and Parameterization 1.0): parameter sets as .ssv files and the
plant FMU with its parameter sets as one .ssp package, for users of other FMI tools.

- `write_ssv(pset, path)` / `read_ssv(path)`: a parameter set as an SSP parameter file, every
  plant parameter with its unit (units defined in the file, as SSV requires); values written
  as the shortest round-trip decimal, so a set read back is bitwise the same.
- `export_ssp(out, sets, fmu)`: a zip holding `SystemStructure.ssd` (a system `Heli3DoF` with one
  component `plant`, the FMU in `resources/`, its inputs, outputs and parameters as connectors,
  wired to the system's own connectors, and a parameter binding to the first set), every set as
  `resources/<name>.ssv`, and one more SSD per other set (`<name>.ssd`, the same system bound to
  that set): the SSP way to ship variants. fmpy's reader (`fmpy.ssp.ssd.read_ssd`, `read_ssv`)
  validates and reads it.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import re
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

from fmpy import read_model_description

from ..errors import ConfigError, FMUError, Heli3DoFError
from ..model.params import ParameterSet, available_sets, load_parameter_set
from ..model.variables import INPUT_UNITS, OUTPUT_UNITS, load_table, parameter_defaults
from ..paths import BUILD
from ..sim.loop import PLANT_INPUTS, PLANT_OUTPUTS

NS_SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
NS_SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
NS_SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SYSTEM = "Heli3DoF"
COMPONENT = "plant"
ANNOTATION = "org.heli3dof.parameter-set"

#: SI base-unit exponents (kg, m, s, A, rad) of the units the plant uses.
UNITS: dict[str, dict[str, int]] = {
    "kg": {"kg": 1}, "m": {"m": 1}, "s": {"s": 1}, "rad": {"rad": 1},
    "m/s2": {"m": 1, "s": -2}, "N": {"kg": 1, "m": 1, "s": -2}, "N/s": {"kg": 1, "m": 1, "s": -3},
    "N.m": {"kg": 1, "m": 2, "s": -2}, "N/V": {"m": -1, "s": 1, "A": 1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "kg.m2": {"kg": 1, "m": 2}, "rad/s": {"rad": 1, "s": -1}, "rad/s2": {"rad": 1, "s": -2},
}


def plant_parameters() -> list[tuple[str, str, str | None, str]]:
    """(name, 'Real' | 'Integer', unit, description) of the plant's parameters, table order."""
    return [(v.name, "Integer" if v.type == "integer" else "Real", v.unit, v.description)
            for v in load_table() if v.causality == "parameter"]


def units_xml(units: Sequence[str], indent: str) -> list[str]:
    lines = [f"{indent}<ssc:Unit name={quoteattr(u)}><ssc:BaseUnit "
             + " ".join(f'{k}="{e}"' for k, e in UNITS[u].items()) + "/></ssc:Unit>"
             for u in sorted(set(units)) if u in UNITS]
    return lines


def _number(value: float) -> str:
    return repr(float(value))


def ssv_text(pset: ParameterSet, generated: str | None = None) -> str:
    """The .ssv XML of a parameter set (every plant parameter)."""
    generated = generated or _dt.datetime.now().astimezone().isoformat(timespec="seconds")
    params = plant_parameters()
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<ssv:ParameterSet xmlns:ssv="{NS_SSV}" xmlns:ssc="{NS_SSC}" version="1.0" '
             f'name={quoteattr(pset.name)} description={quoteattr(pset.description)} '
             f'generationTool="heli3dof" generationDateAndTime={quoteattr(generated)}>',
             "  <ssv:Parameters>"]
    for name, kind, unit, _ in params:
        value = pset[name]
        if kind == "Integer":
            typed = f'<ssv:Integer value="{int(value)}"/>'
        else:
            u = f" unit={quoteattr(unit)}" if unit in UNITS else ""
            typed = f'<ssv:Real value="{_number(value)}"{u}/>'
        lines.append(f'    <ssv:Parameter name="{name}">{typed}</ssv:Parameter>')
    lines.append("  </ssv:Parameters>")
    units = [u for _, kind, u, _ in params if kind == "Real" and u in UNITS]
    lines += ["  <ssv:Units>", *units_xml([u for u in units if u], "    "), "  </ssv:Units>"]
    source = str(pset.source) if pset.source is not None else ""
    lines += ["  <ssv:Annotations>", f"    <ssc:Annotation type={quoteattr(ANNOTATION)}>",
              f"      <source>{escape(source)}</source>", "    </ssc:Annotation>", "  </ssv:Annotations>",
              "</ssv:ParameterSet>"]
    return "\n".join(lines) + "\n"


def write_ssv(pset: ParameterSet, path: str | Path) -> Path:
    """Write a parameter set as an SSP parameter file (atomically)."""
    from ..atomic import atomic_file

    path = Path(path)
    try:
        with atomic_file(path) as f:
            f.write(ssv_text(pset))
    except OSError as exc:
        raise Heli3DoFError(f"cannot write {path}: {exc}") from None
    return path


def read_ssv(path: str | Path, resource: str | None = None) -> ParameterSet:
    """Read an .ssv file (or the .ssv `resource` inside an .ssp) as a parameter set.

    Validated against the SSP 1.0 schema by fmpy's reader. Parameters the file does not give
    take the FMU defaults; a physical parameter missing, an unknown name or a bad value is a
    ConfigError naming the file and the parameter.
    """
    from fmpy.ssp.ssd import read_ssv as fmpy_read_ssv

    path = Path(path)
    where: object = f"{path}:{resource}" if resource else path
    if not path.is_file():
        raise ConfigError(path, "file", str(path), "an existing SSP parameter file (.ssv)" if resource is None
                          else "an existing .ssp file")
    try:
        ps = fmpy_read_ssv(str(path), resource=resource, validate=True)
    except KeyError:
        raise ConfigError(path, "resource", resource, "a file inside the .ssp archive") from None
    except Exception as exc:  # lxml / schema errors: fmpy raises plain exceptions
        first = str(exc).strip().splitlines()
        raise ConfigError(where, "file", "(invalid)", "an SSP 1.0 parameter file (.ssv) valid against the "
                          f"schema ({first[-1] if first else exc})") from None
    kinds = {name: kind for name, kind, _, _ in plant_parameters()}
    values: dict[str, float] = dict(parameter_defaults())
    for p in ps.parameters:
        if p.name not in kinds:
            raise ConfigError(where, f"Parameter '{p.name}'", p.value,
                              f"a plant parameter, one of {', '.join(kinds)}")
        try:
            values[p.name] = int(p.value) if kinds[p.name] == "Integer" else float(p.value)
        except (TypeError, ValueError):
            raise ConfigError(where, f"Parameter '{p.name}'", p.value,
                              f"an {'integer' if kinds[p.name] == 'Integer' else 'number'} "
                              f"({p.type or 'no value'} given)") from None
    return ParameterSet(str(ps.name), {}, _description(path, resource), path).with_overrides(values)


def _description(path: Path, resource: str | None) -> str:
    from lxml import etree

    if resource is None:
        root = etree.parse(str(path)).getroot()
    else:
        with zipfile.ZipFile(path) as zf, zf.open(resource) as f:
            root = etree.parse(f).getroot()
    return str(root.get("description") or "")


# --- the .ssp package -----------------------------------------------------------------------

def connector_xml(name: str, kind: str, unit: str | None, integer: bool = False, indent: str = "") -> str:
    if integer:
        typ = "<ssc:Integer/>"
    else:
        typ = f"<ssc:Real unit={quoteattr(unit)}/>" if unit in UNITS else "<ssc:Real/>"
    return f'{indent}<ssd:Connector name="{name}" kind="{kind}">{typ}</ssd:Connector>'


def ssd_text(fmu_resource: str, ssv_resource: str, set_name: str, generated: str,
             description: str = "") -> str:
    """The SSD of the system: the plant component bound to one parameter file."""
    params = plant_parameters()
    units = [*INPUT_UNITS.values(), *OUTPUT_UNITS.values(),
             *(u for _, k, u, _ in params if k == "Real" and u)]
    i2, i3, i4, i5 = "  ", "    ", "      ", "        "
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<ssd:SystemStructureDescription xmlns:ssd="{NS_SSD}" xmlns:ssc="{NS_SSC}" version="1.0" '
             f'name="{SYSTEM}" description={quoteattr(description)} generationTool="heli3dof" '
             f'generationDateAndTime={quoteattr(generated)}>',
             f'{i2}<ssd:System name="{SYSTEM}" '
             f'description={quoteattr("3DoF helicopter plant, parameter set " + set_name)}>',
             f"{i3}<ssd:Connectors>"]
    lines += [connector_xml(n, "input", INPUT_UNITS[n], indent=i4) for n in PLANT_INPUTS]
    lines += [connector_xml(n, "output", OUTPUT_UNITS[n], indent=i4) for n in PLANT_OUTPUTS]
    lines += [f"{i3}</ssd:Connectors>", f"{i3}<ssd:Elements>",
              f'{i4}<ssd:Component name="{COMPONENT}" type="application/x-fmu-sharedlibrary" '
              f'source={quoteattr(fmu_resource)} implementation="CoSimulation">',
              f"{i5}<ssd:Connectors>"]
    lines += [connector_xml(n, "input", INPUT_UNITS[n], indent=i5 + i2) for n in PLANT_INPUTS]
    lines += [connector_xml(n, "output", OUTPUT_UNITS[n], indent=i5 + i2) for n in PLANT_OUTPUTS]
    lines += [connector_xml(n, "parameter", u, integer=(k == "Integer"), indent=i5 + i2)
              for n, k, u, _ in params]
    lines += [f"{i5}</ssd:Connectors>", f"{i5}<ssd:ParameterBindings>",
              f"{i5}{i2}<ssd:ParameterBinding type=\"application/x-ssp-parameter-set\" "
              f"source={quoteattr(ssv_resource)}/>",
              f"{i5}</ssd:ParameterBindings>", f"{i4}</ssd:Component>", f"{i3}</ssd:Elements>",
              f"{i3}<ssd:Connections>"]
    lines += [f'{i4}<ssd:Connection startConnector="{n}" endElement="{COMPONENT}" endConnector="{n}"/>'
              for n in PLANT_INPUTS]
    lines += [f'{i4}<ssd:Connection startElement="{COMPONENT}" startConnector="{n}" endConnector="{n}"/>'
              for n in PLANT_OUTPUTS]
    lines += [f"{i3}</ssd:Connections>", f"{i2}</ssd:System>", f"{i2}<ssd:Units>",
              *units_xml(units, i3), f"{i2}</ssd:Units>",
              f'{i2}<ssd:DefaultExperiment startTime="0.0" stopTime="10.0"/>',
              "</ssd:SystemStructureDescription>"]
    return "\n".join(lines) + "\n"


def check_plant_fmu(fmu: Path) -> str:
    try:
        md = read_model_description(str(fmu))
    except Exception as exc:  # fmpy raises plain exceptions for unreadable files
        raise FMUError(f"{fmu} is not a readable FMU: {exc}") from None
    variables = {v.name: v for v in md.modelVariables}
    missing = [n for n in (*PLANT_INPUTS, *PLANT_OUTPUTS) if n not in variables]
    missing += [n for n, _, _, _ in plant_parameters()
                if n not in variables or variables[n].causality != "parameter"]
    if missing:
        raise FMUError(f"{fmu}: the FMU lacks plant variables the parameter sets and connectors name: "
                       f"{', '.join(missing)} (export-ssp needs a plant FMU with the contract's names)")
    if md.coSimulation is None:
        raise FMUError(f"{fmu}: no Co-Simulation interface")
    return md.fmiVersion


_SAFE = re.compile(r"[^A-Za-z0-9._-]")


def export_ssp(out: str | Path, sets: Sequence[ParameterSet], fmu: str | Path) -> Path:
    """Write the .ssp package: the FMU, every set as .ssv, SystemStructure.ssd bound to the first
    set and `<name>.ssd` for each other one. Returns the path."""
    from ..atomic import atomic_file

    if not sets:
        raise ConfigError(None, "sets", [], "at least one parameter set")
    fmu = Path(fmu)
    check_plant_fmu(fmu)
    names = [_SAFE.sub("_", s.name) for s in sets]
    if len(set(names)) != len(names):
        raise ConfigError(None, "sets", [s.name for s in sets], "parameter sets with distinct names")
    generated = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
    fmu_resource = f"resources/{fmu.name}"
    out = Path(out)
    try:
        with atomic_file(out, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as zf:
            for i, (s, n) in enumerate(zip(sets, names, strict=True)):
                ssv = f"resources/{n}.ssv"
                zf.writestr(ssv, ssv_text(s, generated))
                ssd = ssd_text(fmu_resource, ssv, s.name, generated,
                               f"Heli3DoF plant FMU with parameter set '{s.name}': {s.description}")
                zf.writestr("SystemStructure.ssd" if i == 0 else f"{n}.ssd", ssd)
            zf.write(fmu, fmu_resource)
    except OSError as exc:
        raise Heli3DoFError(f"cannot write {out}: {exc}") from None
    return out


# --- the command ----------------------------------------------------------------------------

def add_export_ssp_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `heli3dof export-ssp`."""
    parser.add_argument("sets", nargs="*", metavar="SET",
                        help="parameter sets (names of models/ or .toml/.ssv paths; default: every set of "
                             "models/, nominal first); the first is the package's default binding")
    parser.add_argument("--fmu", default="builtin",
                        help="plant FMU: 'builtin' (FMI 2.0, default), 'builtin-fmi3' or a path")
    parser.add_argument("--out", default=None, metavar="SSP",
                        help=f"package written (default: {BUILD.name}/ssp/Heli3DoF.ssp)")
    parser.add_argument("--ssv-dir", default=None, metavar="DIR",
                        help="also write each set as DIR/<name>.ssv (e.g. models)")


def _load(spec: str) -> ParameterSet:
    if spec.endswith(".ssv"):
        return read_ssv(spec)
    return load_parameter_set(spec)


def export_ssp_main(args: argparse.Namespace) -> int:
    """`heli3dof export-ssp`: the package (and optionally the .ssv files)."""
    from ..sim.plant import resolve_fmu

    specs = list(args.sets) or sorted(available_sets(), key=lambda n: (n != "nominal", n))
    sets = [_load(s) for s in specs]
    fmu = resolve_fmu(args.fmu)
    out = Path(args.out) if args.out else BUILD / "ssp" / "Heli3DoF.ssp"
    if out.suffix != ".ssp":
        raise ConfigError(None, "--out", str(out), "a .ssp file")
    written = [export_ssp(out, sets, fmu)]
    if args.ssv_dir:
        folder = Path(args.ssv_dir)
        written += [write_ssv(s, folder / f"{_SAFE.sub('_', s.name)}.ssv") for s in sets]
    print(f"{out}: {fmu.name} with parameter sets {', '.join(s.name for s in sets)} "
          f"(default binding: {sets[0].name})")
    for p in written[1:]:
        print(f"  {p}")
    return 0


def bindings(ssp: str | Path) -> Mapping[str, object]:
    """What fmpy's SSP reader sees in a package: system, component source, bound parameter values."""
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(ssp))
    component = ssd.system.elements[0]
    binding = component.parameterBindings[0]
    values = {p.name: p.value for p in binding.parameterValues[0].parameters}
    return {"system": ssd.system.name, "component": component.name, "source": component.source,
            "binding": binding.source, "set": binding.parameterValues[0].name, "parameters": values}
