"""The controller FMU: a scenario's controller side (encoders, the compiled affine map of observer,
servo and compensation, conditional integration, amplifier limit, motor cut) and its exogenous
signals as one Co-Simulation FMU (FMI 2.0 or 3.0), built from `fmu_src/controller/` (C99, the same
conventions as the plant: sources inside, the platforms of `build-fmu`).

This module knows FMUs, not scenarios: it takes a `ControllerImage` (every number and name the FMU
holds, made by `heli3dof.experiment.export` from a scenario's compiled loop), generates the C
header `ctl_data.h` (sizes, value references, ranges and start values: the one source of the
variables, like the plant's variable table) and the model description from the same list of
variables, compiles with CMake and zips the FMU with its sources, its signal table
(`resources/signals.csv`) and its documentation.
"""

from __future__ import annotations

import hashlib
import html
import os
import uuid
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FMUError
from ..paths import FMU_SRC
from ..version import __version__
from .build import cmake_build, common_attributes, fmi_headers, log_categories, to_xml
from .platforms import Platform, host

MODEL_IDENTIFIER = "Heli3DoFController"
SOURCE = FMU_SRC / "controller"
SOURCES = ("ctl.h", "ctl.c")
#: SI base-unit exponents of the units the controller FMU uses.
UNITS = {"s": {"s": 1}, "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "N.m": {"kg": 1, "m": 2, "s": -2},
         "rad": {"rad": 1}, "rad/s": {"rad": 1, "s": -1}}
#: The ranges of the values an importer may set.
F_LIMIT, STATE_LIMIT, SIGNAL_LIMIT = 1e12, 1e6, 1e4


@dataclass(frozen=True)
class ControllerImage:
    """Everything the controller FMU of one scenario holds (SI units).

    F's rows are `rows` (the controller state `[xc, g]`, then `cmd_f`, `cmd_b`), its columns
    `columns`: the encoder readings, `[xc, g]`, `one`, the last voltages, then the exogenous block
    `exo` (whose first three are the disturbance torques w_d, w_p, w_t, then the references and
    the excitation). `exo_inputs`: the exogenous columns an input feeds when the signal table is
    off; `estimates`: output names of the first states (the observer's estimates; empty without
    it). `table_time` (rows), `table` (rows x len(exo)): the signal table, held from each row's
    time on."""

    scenario: str
    description: str
    F: np.ndarray
    rows: tuple[str, ...]
    columns: tuple[str, ...]
    nc: int
    ng: int
    exo: tuple[str, ...]
    exo_units: tuple[str, ...]
    exo_inputs: tuple[str, ...]
    estimates: tuple[str, ...]
    estimate_units: tuple[str, ...]
    x0: np.ndarray
    q: tuple[float, float, float]
    quantised: bool
    sample_time: float
    v_max: float
    u0: float
    hold: bool
    hold_below: float
    motors_off: bool
    motors_off_at: float
    filter_start: bool
    table_time: np.ndarray
    table: np.ndarray
    stop_time: float

    @property
    def states(self) -> tuple[str, ...]:
        return self.rows[:self.nc + self.ng]


@dataclass(frozen=True)
class Variable:
    """One variable of the controller FMU, as the header and the model descriptions give it."""

    vr: int
    name: str
    causality: str
    variability: str
    role: str            # the C role (ctl.h CtlRole): CTL_TIME, CTL_INPUT, CTL_OUTPUT, CTL_*_PARAMETER
    index: int
    description: str
    unit: str = ""
    integer: bool = False
    start: float | None = None
    min: float | None = None
    max: float | None = None
    initial: str = ""


def variables(image: ControllerImage) -> list[Variable]:
    """The FMU's variables, in value-reference order (the one list the header and the model
    descriptions are generated from)."""
    out = [Variable(0, "time", "independent", "continuous", "CTL_TIME", 0, "Simulation time", "s")]
    inputs = [("elevation", "rad", "Measured elevation (the plant's output)"),
              ("pitch", "rad", "Measured pitch (the plant's output)"),
              ("travel", "rad", "Measured travel (the plant's output)")]
    inputs += [(name, unit, f"Exogenous signal {name}, used when use_signal_table = 0")
               for name, unit in zip(image.exo, image.exo_units, strict=True) if name in image.exo_inputs]
    for i, (name, unit, text) in enumerate(inputs):
        out.append(Variable(1 + i, name, "input", "continuous", "CTL_INPUT", i, text, unit, start=0.0,
                            min=-SIGNAL_LIMIT, max=SIGNAL_LIMIT))
    outputs = [("V_f", "V", "Front motor voltage, after the amplifier limit (held over the next step)"),
               ("V_b", "V", "Back motor voltage, after the amplifier limit (held over the next step)"),
               ("V_f_cmd", "V", "Front motor command before the amplifier limit"),
               ("V_b_cmd", "V", "Back motor command before the amplifier limit")]
    outputs += [(name, unit, f"Observer estimate {name} at the last sample")
                for name, unit in zip(image.estimates, image.estimate_units, strict=True)]
    outputs += [(name, "N.m", f"Disturbance torque {name} of the signal table at the current time (0 when "
                              "use_signal_table = 0), for the plant") for name in image.exo[:3]]
    for i, (name, unit, text) in enumerate(outputs):
        out.append(Variable(100 + i, name, "output", "discrete", "CTL_OUTPUT", i, text, unit,
                            initial="calculated"))
    flags = [("quantised", image.quantised, "1: the angles pass the encoders: counts = floor((y + q/2) / q)"),
             ("hold_integrators", image.hold, "1: the integrators hold while the measured elevation is at "
                                              "or below hold_below"),
             ("motors_off", image.motors_off, "1: both voltages are 0 from the sample of motors_off_at on"),
             ("filter_start", image.filter_start, "1: the derivative filter's last angles start at the first "
                                                  "measurement (the LQ servo without observer)"),
             ("use_signal_table", True, "1: references, excitation and disturbance torques from "
                                        "resources/signals.csv; 0: from the inputs (torques 0)")]
    for i, (name, value, text) in enumerate(flags):
        out.append(Variable(200 + i, name, "parameter", "fixed", "CTL_INTEGER_PARAMETER", i, text,
                            integer=True, start=float(int(value)), min=0.0, max=1.0, initial="exact"))
    nf = len(image.rows) * len(image.columns)
    nxg = image.nc + image.ng
    p_q = nf + nxg
    scalars: list[tuple[str, float, str, float, float, str]] = [
        ("sample_time", image.sample_time, "s", 1e-6, 1.0, "Controller sample time; a communication step "
                                                            "must be a multiple of it"),
        ("V_max", image.v_max, "V", 1e-6, SIGNAL_LIMIT, "Amplifier limit"),
        ("u0", image.u0, "V", -SIGNAL_LIMIT, SIGNAL_LIMIT, "Voltage of both motors before the first sample "
                                                           "(the design's hover voltage)"),
        ("hold_below", image.hold_below, "rad", -10.0, 10.0, "Measured elevation at or below which the "
                                                              "integrators hold"),
        ("motors_off_at", image.motors_off_at, "s", 0.0, 1e9, "Time of the motor cut")]
    for i, (name, number, unit, lo, hi, text) in enumerate(scalars):
        out.append(Variable(300 + i, name, "parameter", "fixed", "CTL_REAL_PARAMETER", p_q + 3 + i, text,
                            unit, start=float(number), min=lo, max=hi, initial="exact"))
    for i, axis in enumerate(("eps", "rho", "lam")):
        out.append(Variable(310 + i, f"q_{axis}", "parameter", "fixed", "CTL_REAL_PARAMETER", p_q + i,
                            f"Encoder quantum of {axis}, rad per count (1 without quantisation)", "rad",
                            start=float(image.q[i]), min=1e-12, max=10.0, initial="exact"))
    for i, name in enumerate(image.states):
        out.append(Variable(400 + i, f"x0.{name}", "parameter", "fixed", "CTL_REAL_PARAMETER", nf + i,
                            f"Initial controller state {name}", start=float(image.x0[i]), min=-STATE_LIMIT,
                            max=STATE_LIMIT, initial="exact"))
    for m, row in enumerate(image.rows):
        for j, col in enumerate(image.columns):
            k = m * len(image.columns) + j
            out.append(Variable(1000 + k, f"F.{row}.{col}", "parameter", "fixed", "CTL_REAL_PARAMETER", k,
                                f"Affine map: {row} per {col}", start=float(image.F[m, j]), min=-F_LIMIT,
                                max=F_LIMIT, initial="exact"))
    return out


def check_image(image: ControllerImage) -> None:
    """FMUError unless every start value is within its variable's range and the table is usable."""
    for v in variables(image):
        if v.start is not None and v.min is not None and v.max is not None and not v.min <= v.start <= v.max:
            raise FMUError(f"the controller of {image.scenario}: {v.name} = {v.start!r} is outside the range "
                           f"[{v.min:g}, {v.max:g}] the controller FMU allows")
    shape = (len(image.table_time), len(image.exo))
    if not (len(image.table_time) and np.all(np.diff(image.table_time) > 0) and
            np.all(np.isfinite(image.table)) and image.table.shape == shape):
        raise FMUError(f"the controller of {image.scenario}: its signal table is empty, unordered or not "
                       "finite")


# ---- generated files ---------------------------------------------------------------------------

def _c_number(value: float) -> str:
    return repr(float(value))


def render_header(image: ControllerImage, token: str) -> str:
    """`ctl_data.h`: sizes, the variable table and the names of the exogenous columns."""
    vs = variables(image)
    exo_index = [image.exo.index(n) for n in image.exo_inputs]
    lines = ["/* Generated by heli3dof export-controller (orchestrator/fmu/controller.py) for scenario "
             f"{image.scenario}: do not edit. */", "#ifndef HELI_CTL_DATA_H", "#define HELI_CTL_DATA_H", "",
             f'#define CTL_TOKEN "{token}"', f'#define CTL_TOKEN_HASH "{token[1:5]}"',
             f"#define CTL_NC {image.nc}", f"#define CTL_NG {image.ng}", f"#define CTL_NEXO {len(image.exo)}",
             f"#define CTL_NEXO_IN {len(image.exo_inputs)}", f"#define CTL_NEST {len(image.estimates)}",
             f"#define CTL_NVARIABLES {len(vs)}", "",
             "#define CTL_EXO_NAMES {" + ", ".join(f'"{n}"' for n in image.exo) + "}",
             "#define CTL_EXO_OF_INPUT {" + ", ".join(str(i) for i in exo_index) + "}", "",
             "/* vr, name, role, index, min, max, start */", "#define CTL_VARIABLE_TABLE { \\"]
    for v in vs:
        lo = -1e300 if v.min is None else v.min
        hi = 1e300 if v.max is None else v.max
        start = 0.0 if v.start is None else v.start
        lines.append(f'    {{{v.vr}u, "{v.name}", {v.role}, {v.index}, {_c_number(lo)}, {_c_number(hi)}, '
                     f"{_c_number(start)}}}, \\")
    lines += ["}", "", "#endif", ""]
    return "\n".join(lines)


def _units(root: ET.Element, vs: Sequence[Variable]) -> None:
    units = ET.SubElement(root, "UnitDefinitions")
    for name in sorted({v.unit for v in vs if v.unit}):
        unit = ET.SubElement(units, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})


def _typed(v: Variable) -> dict[str, str]:
    attrs: dict[str, str] = {}
    if v.unit:
        attrs["unit"] = v.unit
    for key, value in (("min", v.min), ("max", v.max), ("start", v.start)):
        if value is not None:
            attrs[key] = str(int(value)) if v.integer else repr(float(value))
    return attrs


def render_fmi2(image: ControllerImage, token: str) -> str:
    """The FMI 2.0 modelDescription.xml (Co-Simulation)."""
    vs = variables(image)
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": MODEL_IDENTIFIER, "guid": token,
        "description": f"The controller side of heli3dof scenario {image.scenario}: {image.description}",
        "generationTool": f"heli3dof {__version__}", "version": __version__,
        "variableNamingConvention": "flat", "numberOfEventIndicators": "0"})
    cs = ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": MODEL_IDENTIFIER, "canHandleVariableCommunicationStepSize": "true",
        "canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true",
        "canNotUseMemoryManagementFunctions": "true"})
    files = ET.SubElement(cs, "SourceFiles")
    for name in ("ctl.c", "ctl_fmi2.c"):
        ET.SubElement(files, "File", name=name)
    _units(root, vs)
    log_categories(root)
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0", "stopTime": repr(float(image.stop_time)),
                                              "stepSize": repr(float(image.sample_time))})
    model = ET.SubElement(root, "ModelVariables")
    for v in vs:
        scalar = ET.SubElement(model, "ScalarVariable", common_attributes(v))
        ET.SubElement(scalar, "Integer" if v.integer else "Real", _typed(v))
    structure = ET.SubElement(root, "ModelStructure")
    outputs = ET.SubElement(structure, "Outputs")
    initial = ET.SubElement(structure, "InitialUnknowns")
    for i, v in enumerate(vs):
        if v.causality == "output":  # sampled at the start of a step: no input acts on them at once
            ET.SubElement(outputs, "Unknown", index=str(i + 1), dependencies="")
            ET.SubElement(initial, "Unknown", index=str(i + 1))
    return to_xml(root)


def render_fmi3(image: ControllerImage, token: str) -> str:
    """The FMI 3.0 modelDescription.xml (Co-Simulation)."""
    vs = variables(image)
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "3.0", "modelName": MODEL_IDENTIFIER, "instantiationToken": token,
        "description": f"The controller side of heli3dof scenario {image.scenario}: {image.description}",
        "generationTool": f"heli3dof {__version__}", "version": __version__,
        "variableNamingConvention": "flat"})
    ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": MODEL_IDENTIFIER, "canHandleVariableCommunicationStepSize": "true",
        "canGetAndSetFMUState": "true", "canSerializeFMUState": "true", "hasEventMode": "false",
        "providesIntermediateUpdate": "false", "mightReturnEarlyFromDoStep": "false"})
    _units(root, vs)
    log_categories(root)
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0", "stopTime": repr(float(image.stop_time)),
                                              "stepSize": repr(float(image.sample_time))})
    model = ET.SubElement(root, "ModelVariables")
    for v in vs:
        ET.SubElement(model, "Int32" if v.integer else "Float64", {**common_attributes(v), **_typed(v)})
    structure = ET.SubElement(root, "ModelStructure")
    for v in vs:
        if v.causality == "output":
            ET.SubElement(structure, "Output", valueReference=str(v.vr), dependencies="")
    for v in vs:
        if v.causality == "output":
            ET.SubElement(structure, "InitialUnknown", valueReference=str(v.vr))
    return to_xml(root)


def render_build_description() -> str:
    """`sources/buildDescription.xml` of the FMI 3 FMU."""
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    config = ET.SubElement(root, "BuildConfiguration", modelIdentifier=MODEL_IDENTIFIER)
    files = ET.SubElement(config, "SourceFileSet", language="C99", compilerOptions="-ffp-contract=off")
    for name in ("ctl.c", "ctl_fmi3.c"):
        ET.SubElement(files, "SourceFile", name=name)
    return to_xml(root)


def render_table(image: ControllerImage) -> str:
    """`resources/signals.csv`: `time` and the exogenous columns, shortest round-trip decimals."""
    lines = [",".join(("time", *image.exo))]
    for t, row in zip(image.table_time.tolist(), image.table.tolist(), strict=True):
        lines.append(",".join(repr(float(x)) for x in (t, *row)))
    return "\n".join(lines) + "\n"


def render_documentation(image: ControllerImage, platforms: Sequence[Platform], version: int = 2) -> str:
    """`documentation/index.html`: what the FMU does per sample and its variables."""
    rows = []
    for v in variables(image):
        if v.name.startswith("F."):
            continue
        start = "" if v.start is None else (str(int(v.start)) if v.integer else repr(float(v.start)))
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in
                                     (v.name, v.vr, v.causality, v.unit, start, v.description)) + "</tr>")
    binaries = "".join(f"<li><code>binaries/{p.folder(version)}/{p.library(MODEL_IDENTIFIER)}</code></li>"
                       for p in platforms)
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{MODEL_IDENTIFIER}: {html.escape(image.scenario)}</title></head>
<body>
<h1>The controller of heli3dof scenario {html.escape(image.scenario)}</h1>
<p>Generated by heli3dof {__version__} (<code>heli3dof export-controller</code>). Each communication
step of n sample times (sample_time = {image.sample_time!r} s) runs n samples with the inputs held,
each as the orchestrator runs it:</p>
<pre>
counts = floor((y + q/2) / q)             (y itself when quantised = 0)
s      = [counts, x, 1, V_last, exo]      (exo: the signal table at the sample's time, or the inputs)
[x', cmd] = F s                           (F: the parameters F.&lt;row&gt;.&lt;column&gt;)
integrators of x' held while quantised elevation &lt;= hold_below (hold_integrators = 1)
V = clip(cmd, -V_max, V_max), 0 from the sample of motors_off_at on (motors_off = 1)
</pre>
<p>The outputs after a step are those of its last sample: the voltage computed from the
measurement at t acts on the plant over the next step (one sample of computation delay, as
<code>controller.delay_samples = 1</code> in heli3dof). Before the first step V_f = V_b = u0.
F holds {len(image.rows)} rows ({", ".join(image.rows)}) of {len(image.columns)} columns
({", ".join(image.columns)}).</p>
<h2>Variables (without F)</h2>
<table border="1"><tr><th>name</th><th>vr</th><th>causality</th><th>unit</th><th>start</th>
<th>description</th></tr>
{chr(10).join(rows)}
</table>
<h2>Binaries</h2><ul>{binaries}</ul>
<p>Rebuild from <code>sources/</code> (the FMI {version} headers in $FMI_HEADERS):
<code>cc -std=c99 -O2 -ffp-contract=off -shared -fPIC -fvisibility=hidden -I sources -I "$FMI_HEADERS"
sources/ctl.c sources/ctl_fmi{version}.c -lm -o {MODEL_IDENTIFIER}.so</code></p>
</body></html>
"""


# ---- build and package ---------------------------------------------------------------------------

def token_of(image: ControllerImage) -> str:
    """The instantiation token: a UUID from everything the FMU holds."""
    digest = hashlib.sha256(render_header(image, "{}").encode() + render_table(image).encode()).hexdigest()
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "heli3dof-controller:" + digest)) + "}"


def build_controller_fmu(image: ControllerImage, out: Path, platforms: Sequence[Platform] | None = None,
                         sanitize: bool = False, work: Path | None = None, version: int = 2) -> Path:
    """Generate, compile for `platforms` (default: the host) and package the FMI `version` (2 or
    3) controller FMU as `out` (a .fmu path); `work`: the build folder (default: beside `out`)."""
    check_image(image)
    platforms = list(platforms) if platforms else [host()]
    out = Path(out)
    work = Path(work) if work else out.parent / f".{out.stem}-build"
    token = token_of(image)
    generated = work / "generated"
    generated.mkdir(parents=True, exist_ok=True)
    (generated / "ctl_data.h").write_text(render_header(image, token))
    binaries: dict[Platform, Path] = {}
    for p in platforms:
        folder = work / (("cmake" if p.native else f"cmake-{p.name}") + ("-asan" if sanitize else "")
                         + f"-fmi{version}")
        options = {"FMI_HEADERS": str(fmi_headers()), "CTL_GENERATED": str(generated),
                   "HELI_SANITIZE": "ON" if sanitize else "OFF", "CTL_VERSIONS": str(version), **p.cmake()}
        cmake_build(SOURCE, folder, options)
        binaries[p] = folder / f"fmi{version}" / p.library(MODEL_IDENTIFIER)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", (render_fmi2 if version == 2 else render_fmi3)(image, token))
            for p, binary in binaries.items():
                z.write(binary, f"binaries/{p.folder(version)}/{p.library(MODEL_IDENTIFIER)}")
            for name in (*SOURCES, f"ctl_fmi{version}.c"):
                z.write(SOURCE / name, f"sources/{name}")
            z.write(generated / "ctl_data.h", "sources/ctl_data.h")
            if version == 3:
                z.write(FMU_SRC / "fmi3_unused.h", "sources/fmi3_unused.h")
                z.writestr("sources/buildDescription.xml", render_build_description())
            z.writestr("resources/signals.csv", render_table(image))
            z.writestr("documentation/index.html", render_documentation(image, platforms, version))
        os.replace(tmp, out)
    except OSError as exc:
        raise FMUError(f"cannot write {out}: {exc}") from None
    return out
