"""Build the plant FMUs from `fmu_src/`: generate, compile (CMake), package.

From the variable table (`fmu_src/variables.toml`) and the nominal parameter set this module
generates the C header `variables.h`, both model descriptions, the FMI 3 build description and
the FMU's documentation; CMake compiles the binaries with strict warnings, for the host and for
every other platform of `platforms.PLATFORMS` whose cross toolchain is present; the FMUs are
zipped with their `sources/` so that any importer can rebuild them (`fmpy.build.build_platform_binary`,
or the one-line compiler commands of the documentation).
"""

from __future__ import annotations

import hashlib
import html
import os
import shutil
import subprocess
import uuid
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import fmpy

from ..errors import FMUError
from ..model.params import load_parameter_set
from ..model.variables import TABLE, Variable, load_table
from ..paths import FMU_BUILD, FMU_SHIPPED, FMU_SRC
from ..version import __version__
from .platforms import LINUX_AARCH64, LINUX_X86_64, WINDOWS_X86_64, Platform, fmu_platforms, host, select

MODEL_IDENTIFIER = "Heli3DoF"
FMI2_NAME = "Heli3DoF.fmu"
FMI3_NAME = "Heli3DoF-fmi3.fmu"
SOURCES = ("model.h", "model.c", "plant.h", "plant.c")
#: The FMI layer of each version (fmi3_unused.h: the FMI 3 functions of what the FMUs do not have,
#: shared with the controller FMU's layer).
LAYER_SOURCES = {2: ("fmi2.c",), 3: ("fmi3.c", "fmi3_unused.h")}
DESCRIPTION = ("3DoF tandem-rotor helicopter (elevation, pitch, travel) driven by two motor voltages, "
               "with wind and disturbance torque inputs; nonlinear or linear (paper Eq. 4) model")
DEFAULT_EXPERIMENT = {"startTime": "0", "stopTime": "10", "stepSize": "0.001"}

#: SI base-unit exponents of the units the table uses.
UNITS: dict[str, dict[str, int]] = {
    "s": {"s": 1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N/s": {"kg": 1, "m": 1, "s": -3},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N/V": {"m": -1, "s": 1, "A": 1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "kg": {"kg": 1},
    "m": {"m": 1},
    "m/s2": {"m": 1, "s": -2},
    "kg.m2": {"kg": 1, "m": 2},
}


@dataclass(frozen=True)
class Model:
    """The variable table with every start value filled in, and the token that identifies it."""

    variables: tuple[Variable, ...]
    token: str

    def by_name(self, name: str) -> Variable:
        return next(v for v in self.variables if v.name == name)

    @property
    def states(self) -> list[Variable]:
        return [v for v in self.variables if v.state]

    def derivative_of(self, state: Variable) -> Variable:
        return next(v for v in self.variables if v.derivative == state.name)

    @property
    def event_indicators(self) -> list[Variable]:
        return [v for v in self.variables if v.event_indicator]


def c_name(name: str) -> str:
    """A variable name as a C identifier: der(x) -> der_x."""
    return name.replace("(", "_").replace(")", "")


#: the inputs that start at the nominal set's hover voltage (the table gives them no start)
HOVER_INPUTS = ("V_f", "V_b")


def load_model(table: Path = TABLE) -> Model:
    """The table, with physical start values from `models/nominal.toml`: its parameters, and its
    hover voltage (paper Eq. 2) for the motor voltages."""
    nominal = load_parameter_set("nominal")
    rows = []
    for v in load_table(table):
        if v.causality == "parameter" and v.start is None:
            v = Variable(**{**v.__dict__, "start": float(nominal[v.name])})
        elif v.name in HOVER_INPUTS and v.start is None:
            v = Variable(**{**v.__dict__, "start": float(nominal.u0)})
        rows.append(v)
    digest = hashlib.sha256(repr(rows).encode()).hexdigest()
    token = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "heli3dof:" + digest)) + "}"
    return Model(tuple(rows), token)


# ---- dependencies of the derivatives and outputs (ModelStructure) ------------------------------

#: Which knowns (states and inputs) each state derivative depends on, for any parameter values.
DERIVATIVE_DEPENDENCIES = {
    "elevation_rate": ["elevation_rate"],
    "pitch_rate": ["pitch_rate"],
    "travel_rate": ["travel_rate"],
    "elevation_accel": ["elevation", "pitch", "elevation_rate", "thrust_f", "thrust_b", "V_f", "V_b", "w_d"],
    "pitch_accel": ["elevation", "pitch", "elevation_rate", "pitch_rate", "thrust_f", "thrust_b",
                    "V_f", "V_b", "w_d", "w_p"],
    "travel_accel": ["elevation", "pitch", "travel_rate", "thrust_f", "thrust_b", "V_f", "V_b", "w_t"],
    "der(thrust_f)": ["thrust_f", "V_f"],
    "der(thrust_b)": ["thrust_b", "V_b"],
}
OUTPUT_DEPENDENCIES = {"V_f_applied": ["V_f"], "V_b_applied": ["V_b"]}


def output_dependencies(v: Variable) -> list[str]:
    """An output that is a state depends on that state; the applied voltages on their inputs."""
    return OUTPUT_DEPENDENCIES.get(v.name, [v.name])


# ---- C header ----------------------------------------------------------------------------------

def render_header(model: Model) -> str:
    """`variables.h`: value references, start values and names, for plant.c."""
    lines = [
        "/* Generated from fmu_src/variables.toml by orchestrator/fmu/build.py: do not edit. */",
        "#ifndef HELI_VARIABLES_H",
        "#define HELI_VARIABLES_H",
        "",
        f'#define HELI_INSTANTIATION_TOKEN "{model.token}"',
        f'#define HELI_TOKEN_HASH "{model.token[1:5]}"',
        f"#define HELI_N_STATES {len(model.states)}",
        f"#define HELI_N_EVENT_INDICATORS {len(model.event_indicators)}",
        "",
        "typedef enum {",
    ]
    lines += [f"    vr_{c_name(v.name)} = {v.vr}," for v in model.variables]
    lines += ["} HeliValueReference;", ""]
    for v in model.variables:
        if v.start is not None:
            value = repr(float(v.start)) if v.type == "real" else str(int(v.start))
            lines.append(f"#define HELI_START_{c_name(v.name)} {value}")
    lines += _render_ranges(model)
    lines += ["", "/* The variable's name, or NULL for an unknown value reference. */",
              "static inline const char *heli_variable_name(unsigned vr) {", "    switch (vr) {"]
    lines += [f'        case {v.vr}: return "{v.name}";' for v in model.variables]
    lines += ["        default: return (const char *)0;", "    }", "}", "", "#endif", ""]
    return "\n".join(lines)


def _render_ranges(model: Model) -> list[str]:
    """`heli_variable_range`: the table's min/max of every variable that has them."""
    lines = ["", f"#define HELI_MAX_VR {max(v.vr for v in model.variables)}", "",
             "/* The allowed range [*min, *max] (inclusive) of a variable: 1, or 0 when it has none. */",
             "static inline int heli_variable_range(unsigned vr, double *min, double *max) {",
             "    switch (vr) {"]
    for v in model.variables:
        if v.min is not None and v.max is not None:
            lines.append(f"        case {v.vr}: *min = {float(v.min)!r}; *max = {float(v.max)!r}; return 1;")
    lines += ["        default: return 0;", "    }", "}"]
    return lines


def check_ranges(model: Model) -> None:
    """FMUError unless every input and parameter has min <= start <= max."""
    for v in model.variables:
        if v.causality not in ("input", "parameter"):
            continue
        if v.min is None or v.max is None:
            raise FMUError(f"{TABLE}: {v.causality} {v.name} has no min/max: every input and parameter "
                           "needs its physical range")
        start = v.start if v.start is not None else 0.0
        if not v.min <= start <= v.max:
            raise FMUError(f"{TABLE}: {v.name} starts at {start!r}, outside its range "
                           f"[{v.min!r}, {v.max!r}]")


# ---- model descriptions ------------------------------------------------------------------------

def _number(value: float | int) -> str:
    return repr(float(value)) if isinstance(value, float) else str(value)


def _unit_definitions(root: ET.Element, model: Model) -> None:
    used = sorted({v.unit for v in model.variables if v.unit})
    units = ET.SubElement(root, "UnitDefinitions")
    for name in used:
        unit = ET.SubElement(units, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})


def log_categories(root: ET.Element) -> None:
    categories = ET.SubElement(root, "LogCategories")
    for name, text in [("logEvents", "Debug messages (when logging is on)"),
                       ("logStatusWarning", "Warnings"),
                       ("logStatusError", "Errors: bad input, bad call sequence, divergence")]:
        ET.SubElement(categories, "Category", name=name, description=text)


class Declared(Protocol):
    """What a model description says of any variable (the plant's and the controller's)."""

    @property
    def name(self) -> str: ...
    @property
    def vr(self) -> int: ...
    @property
    def description(self) -> str: ...
    @property
    def causality(self) -> str: ...
    @property
    def variability(self) -> str: ...
    @property
    def initial(self) -> str | None: ...


def common_attributes(v: Declared) -> dict[str, str]:
    """A variable's attributes common to FMI 2.0 and 3.0: name, value reference, description,
    causality, variability and initial (when given)."""
    attrs = {"name": v.name, "valueReference": str(v.vr), "description": v.description,
             "causality": v.causality, "variability": v.variability}
    if v.initial:
        attrs["initial"] = v.initial
    return attrs


def _type_attributes(v: Variable, model: Model, fmi3: bool) -> dict[str, str]:
    attrs: dict[str, str] = {}
    if v.unit:
        attrs["unit"] = v.unit
    if v.min is not None:
        attrs["min"] = _number(v.min)
    if v.max is not None:
        attrs["max"] = _number(v.max)
    if v.start is not None:
        attrs["start"] = _number(float(v.start) if v.type == "real" else int(v.start))
    if v.derivative:
        state = model.by_name(v.derivative)
        attrs["derivative"] = str(state.vr if fmi3 else model.variables.index(state) + 1)
    return attrs


def render_fmi2(model: Model) -> str:
    """The FMI 2.0 modelDescription.xml (Co-Simulation and Model Exchange)."""
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": MODEL_IDENTIFIER, "guid": model.token,
        "description": DESCRIPTION, "generationTool": f"heli3dof {__version__}",
        "version": __version__, "variableNamingConvention": "flat",
        "numberOfEventIndicators": str(len(model.event_indicators))})
    capabilities = {"canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true",
                    "canNotUseMemoryManagementFunctions": "true"}
    me = ET.SubElement(root, "ModelExchange", {"modelIdentifier": MODEL_IDENTIFIER,
                                                "completedIntegratorStepNotNeeded": "true", **capabilities})
    cs = ET.SubElement(root, "CoSimulation", {"modelIdentifier": MODEL_IDENTIFIER,
                                               "canHandleVariableCommunicationStepSize": "true",
                                               **capabilities})
    for element in (me, cs):
        files = ET.SubElement(element, "SourceFiles")
        for name in [s for s in SOURCES if s.endswith(".c")] + ["fmi2.c"]:
            ET.SubElement(files, "File", name=name)
    _unit_definitions(root, model)
    log_categories(root)
    ET.SubElement(root, "DefaultExperiment", DEFAULT_EXPERIMENT)
    variables = ET.SubElement(root, "ModelVariables")
    for v in model.variables:
        scalar = ET.SubElement(variables, "ScalarVariable", common_attributes(v))
        ET.SubElement(scalar, "Real" if v.type == "real" else "Integer", _type_attributes(v, model, False))
    index = {v.name: i + 1 for i, v in enumerate(model.variables)}

    def deps(names: list[str]) -> str:
        return " ".join(str(i) for i in sorted(index[n] for n in names))

    structure = ET.SubElement(root, "ModelStructure")
    outputs = ET.SubElement(structure, "Outputs")
    for v in model.variables:
        if v.causality == "output":
            ET.SubElement(outputs, "Unknown", index=str(index[v.name]),
                          dependencies=deps(output_dependencies(v)))
    derivatives = ET.SubElement(structure, "Derivatives")
    for state in model.states:
        d = model.derivative_of(state)
        ET.SubElement(derivatives, "Unknown", index=str(index[d.name]),
                      dependencies=deps(DERIVATIVE_DEPENDENCIES[d.name]))
    initial = ET.SubElement(structure, "InitialUnknowns")
    for v in _initial_unknowns(model):
        ET.SubElement(initial, "Unknown", index=str(index[v.name]))
    return to_xml(root)


def _initial_unknowns(model: Model) -> list[Variable]:
    """Outputs, states and derivatives computed at initialisation, and calculated parameters."""
    chosen = set()
    for state in model.states:
        chosen.update({state.name, model.derivative_of(state).name})
    for v in model.variables:
        if v.causality in ("output", "calculatedParameter"):
            chosen.add(v.name)
    return [v for v in model.variables if v.name in chosen and v.initial in ("calculated", "approx")]


def render_fmi3(model: Model) -> str:
    """The FMI 3.0 modelDescription.xml (Co-Simulation and Model Exchange)."""
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "3.0", "modelName": MODEL_IDENTIFIER, "instantiationToken": model.token,
        "description": DESCRIPTION, "generationTool": f"heli3dof {__version__}",
        "version": __version__, "variableNamingConvention": "flat"})
    capabilities = {"canGetAndSetFMUState": "true", "canSerializeFMUState": "true"}
    ET.SubElement(root, "ModelExchange", {"modelIdentifier": MODEL_IDENTIFIER,
                                          "completedIntegratorStepNotNeeded": "true", **capabilities})
    ET.SubElement(root, "CoSimulation", {"modelIdentifier": MODEL_IDENTIFIER,
                                         "canHandleVariableCommunicationStepSize": "true",
                                         "hasEventMode": "false", "providesIntermediateUpdate": "false",
                                         "mightReturnEarlyFromDoStep": "true",
                                         **capabilities})
    _unit_definitions(root, model)
    log_categories(root)
    ET.SubElement(root, "DefaultExperiment", DEFAULT_EXPERIMENT)
    variables = ET.SubElement(root, "ModelVariables")
    for v in model.variables:
        ET.SubElement(variables, "Float64" if v.type == "real" else "Int32",
                      {**common_attributes(v), **_type_attributes(v, model, True)})
    vrs = {v.name: v.vr for v in model.variables}

    def deps(names: list[str]) -> str:
        return " ".join(str(vrs[n]) for n in sorted(names, key=vrs.__getitem__))

    structure = ET.SubElement(root, "ModelStructure")
    for v in model.variables:
        if v.causality == "output":
            ET.SubElement(structure, "Output", valueReference=str(v.vr),
                          dependencies=deps(output_dependencies(v)))
    for state in model.states:
        d = model.derivative_of(state)
        ET.SubElement(structure, "ContinuousStateDerivative", valueReference=str(d.vr),
                      dependencies=deps(DERIVATIVE_DEPENDENCIES[d.name]))
    for v in _initial_unknowns(model):
        ET.SubElement(structure, "InitialUnknown", valueReference=str(v.vr))
    for v in model.event_indicators:
        ET.SubElement(structure, "EventIndicator", valueReference=str(v.vr))
    return to_xml(root)


def render_build_description() -> str:
    """`sources/buildDescription.xml` of the FMI 3 FMU."""
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    config = ET.SubElement(root, "BuildConfiguration", modelIdentifier=MODEL_IDENTIFIER)
    files = ET.SubElement(config, "SourceFileSet", language="C99")
    for name in [s for s in SOURCES if s.endswith(".c")] + ["fmi3.c"]:
        ET.SubElement(files, "SourceFile", name=name)
    return to_xml(root)


def to_xml(root: ET.Element) -> str:
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def rebuild_commands(version: int) -> list[tuple[str, str]]:
    """(toolchain, one shell line) that rebuilds the FMI `version` binary from `sources/`, run in
    the unpacked FMU with FMI_HEADERS naming a folder with the standard's headers."""
    c_files = [s for s in SOURCES if s.endswith(".c")] + [f"fmi{version}.c"]
    posix = " ".join(f"sources/{name}" for name in c_files)
    windows = " ".join(f"sources\\{name}" for name in c_files)

    def gcc(compiler: str, folder: str, extension: str, flags: str, libraries: str = "") -> str:
        target = f"binaries/{folder}/{MODEL_IDENTIFIER}{extension}"
        return (f'mkdir -p binaries/{folder} && {compiler} -std=c99 -O2 -I sources -I "$FMI_HEADERS" {flags} '
                f"{posix} {libraries}".rstrip() + f" -o {target}")

    lin, win, arm = (p.folder(version) for p in (LINUX_X86_64, WINDOWS_X86_64, LINUX_AARCH64))
    elf = "-shared -fPIC -fvisibility=hidden"
    mac, intel = ("darwin64", "darwin64") if version == 2 else ("aarch64-darwin", "x86_64-darwin")
    return [
        ("Linux x86-64, gcc or clang", gcc("cc", lin, ".so", elf, "-lm")),
        ("Linux ARM64, gcc cross compiler (gcc-aarch64-linux-gnu; natively: cc)",
         gcc("aarch64-linux-gnu-gcc", arm, ".so", elf, "-lm")),
        ("Windows x86-64, mingw-w64 (Debian gcc-mingw-w64-x86-64, or MSYS2)",
         gcc("x86_64-w64-mingw32-gcc", win, ".dll", "-D__USE_MINGW_ANSI_STDIO=1 -shared -static")),
        ("Windows x86-64, Visual Studio (cmd.exe; not tested here)",
         f'mkdir binaries\\{win} & cl /O2 /LD /MT /I sources /I "%FMI_HEADERS%" {windows} '
         f"/Fe:binaries\\{win}\\{MODEL_IDENTIFIER}.dll"),
        (f"macOS, clang (Apple silicon; on Intel use {intel}; not tested here)",
         gcc("clang", mac, ".dylib", "-dynamiclib -fvisibility=hidden")),
        ("any platform with CMake, through fmpy",
         "python -c \"from fmpy.build import build_platform_binary as b; "
         "b('.', cmake_options={'CMAKE_C_STANDARD_LIBRARIES:STRING': '-lm'})\""),
    ]


def render_documentation(model: Model, version: int = 2, platforms: Sequence[Platform] = ()) -> str:
    """`documentation/index.html`: the equations (from the template), the variable table, the
    binaries the FMU carries and how to rebuild one from `sources/`."""
    rows = []
    for v in model.variables:
        start = "" if v.start is None else _number(v.start)
        allowed = "" if v.min is None or v.max is None else f"[{v.min:g}, {v.max:g}]"
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in
                                     (v.name, v.vr, v.causality, v.variability, v.unit or "", start,
                                      allowed, v.description)) + "</tr>")
    carried = "\n".join(f"<li><code>binaries/{p.folder(version)}/{p.library(MODEL_IDENTIFIER)}</code></li>"
                         for p in platforms)
    rebuild = "\n".join(f"<dt>{html.escape(label)}</dt>\n<dd><pre>{html.escape(line)}</pre></dd>"
                         for label, line in rebuild_commands(version))
    template = (FMU_SRC / "documentation.html").read_text()
    return (template.replace("{{version}}", __version__).replace("{{variables}}", "\n".join(rows))
            .replace("{{platforms}}", carried).replace("{{rebuild}}", rebuild))


# ---- compile and package -----------------------------------------------------------------------

def fmi_headers() -> Path:
    """The FMI 2 and FMI 3 headers shipped with fmpy."""
    return Path(fmpy.__file__).parent / "c-code"


def generate(out: Path, model: Model) -> None:
    """Write variables.h into `out`."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "variables.h").write_text(render_header(model))


def _forget_other_source(source: Path, build_dir: Path) -> None:
    """A build folder configured for another source folder (the sources moved, or the checkout
    did) is removed: CMake refuses to reuse it ("does not match the source ... used to generate
    cache")."""
    cache = build_dir / "CMakeCache.txt"
    if not cache.is_file():
        return
    for line in cache.read_text(errors="replace").splitlines():
        if line.startswith("CMAKE_HOME_DIRECTORY:"):
            configured = Path(line.partition("=")[2].strip())
            if configured.resolve() != Path(source).resolve():
                shutil.rmtree(build_dir)
            return


def cmake_build(source: Path, build_dir: Path, options: dict[str, str] | None = None) -> None:
    """Configure and build a CMake project; FMUError with the compiler's output on failure."""
    cmake = shutil.which("cmake")
    if cmake is None:
        raise FMUError("cmake was not found on PATH: it is needed to build the plant FMU")
    _forget_other_source(source, build_dir)
    build_dir.mkdir(parents=True, exist_ok=True)
    configure = [cmake, "-S", str(source), "-B", str(build_dir)]
    configure += [f"-D{k}={v}" for k, v in (options or {}).items()]
    for command in (configure, [cmake, "--build", str(build_dir), "--parallel", "2"]):
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode != 0:
            raise FMUError(f"building {source.name} failed: {' '.join(command)}\n"
                           f"{result.stdout}{result.stderr}")


def compile_binaries(build_dir: Path, generated: Path, sanitize: bool = False,
                     platform: Platform | None = None) -> dict[int, Path]:
    """Configure and build with CMake for `platform` (default: the host); the shared libraries
    for FMI 2 and FMI 3."""
    platform = platform or host()
    options = {"FMI_HEADERS": str(fmi_headers()), "HELI_GENERATED": str(generated),
               "HELI_SANITIZE": "ON" if sanitize else "OFF", **platform.cmake()}
    cmake_build(FMU_SRC, build_dir, options)
    return {v: build_dir / f"fmi{v}" / platform.library(MODEL_IDENTIFIER) for v in (2, 3)}


def package(fmu: Path, version: int, binaries: dict[Platform, Path], model: Model, generated: Path) -> None:
    """Zip one FMU: model description, a binary per platform, sources, documentation."""
    description = render_fmi2(model) if version == 2 else render_fmi3(model)
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", description)
        for platform, binary in binaries.items():
            z.write(binary, f"binaries/{platform.folder(version)}/{platform.library(MODEL_IDENTIFIER)}")
        for name in SOURCES + LAYER_SOURCES[version]:
            z.write(FMU_SRC / name, f"sources/{name}")
        z.write(generated / "variables.h", "sources/variables.h")
        if version == 3:
            z.writestr("sources/buildDescription.xml", render_build_description())
        z.writestr("documentation/index.html", render_documentation(model, version, list(binaries)))
    os.replace(tmp, fmu)


def build_fmus(out: Path = FMU_BUILD, sanitize: bool = False,
               platforms: Sequence[Platform] | None = None) -> dict[int, Path]:
    """Build both FMUs into `out` with binaries for `platforms` (default: every platform whose
    toolchain is present; the sanitizer build: the host only); returns {2: path, 3: path}."""
    out = Path(out)
    if platforms is None:
        platforms = [host()] if sanitize else select(None)[0]
    model = load_model()
    check_ranges(model)
    generated = out / "generated"
    generate(generated, model)
    built: dict[int, dict[Platform, Path]] = {2: {}, 3: {}}
    for platform in platforms:
        folder = "cmake" if platform.native else f"cmake-{platform.name}"
        folder += "-asan" if sanitize else ""
        binaries = compile_binaries(out / folder, generated, sanitize, platform)
        for version, binary in binaries.items():
            built[version][platform] = binary
    suffix = "-asan" if sanitize else ""
    fmus = {2: out / FMI2_NAME.replace(".fmu", f"{suffix}.fmu"),
            3: out / FMI3_NAME.replace(".fmu", f"{suffix}.fmu")}
    for version, path in fmus.items():
        package(path, version, built[version], model, generated)
    return fmus


def _inputs_newer_than(target: Path) -> bool:
    sources = [*FMU_SRC.iterdir(), *(p for p in (FMU_SRC.parent / "models").glob("nominal.toml"))]
    mtime = target.stat().st_mtime
    return any(p.is_file() and p.stat().st_mtime > mtime for p in sources)


def lacks_platforms(fmu: Path) -> bool:
    """The FMU misses a platform whose toolchain is present (installed after the last build)."""
    try:
        carried = set(fmu_platforms(fmu))
    except (OSError, zipfile.BadZipFile):
        return True
    return any(p.name not in carried for p in select(None)[0])


def ensure_fmus(out: Path | None = None) -> dict[int, Path]:
    """The built FMUs: a wheel's as they are; else those in `out` (default build/fmu), (re)built
    first when missing, older than their sources or without a platform that can be built here."""
    if out is None:
        shipped = {2: FMU_SHIPPED / FMI2_NAME, 3: FMU_SHIPPED / FMI3_NAME}
        if all(p.is_file() for p in shipped.values()):
            return shipped
        out = FMU_BUILD
    fmus = {2: Path(out) / FMI2_NAME, 3: Path(out) / FMI3_NAME}
    if not all(p.exists() for p in fmus.values()) or any(_inputs_newer_than(p) or lacks_platforms(p)
                                                          for p in fmus.values()):
        return build_fmus(out)
    return fmus
