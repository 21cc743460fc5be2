"""The controller FMU's three binaries (Linux x86-64, Windows x86-64, Linux ARM64), each run where it
runs, as the plant's are (tests/test_fmu_platforms.py): the standards' folders, each binary's
machine, its exports (FMI 2's common and Co-Simulation functions, nothing else) and the libraries
it needs, and a scripted run (tests/c/ctl_trajectory.c: 8 s of samples against the FMU's signal
table, a state serialised and restored, a reset) built with each platform's compiler and run
natively, under Wine and under qemu-user: every printed output must agree with the Linux x86-64
run to 1e-12 (V, rad); the test prints how many are bitwise equal."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description

from heli3dof.config.scenario_schema import load_scenario
from heli3dof.experiment.export import export_controller
from heli3dof.fmu.build import fmi_headers
from heli3dof.fmu.platforms import PLATFORMS, exported_symbols, imported_libraries

from . import platform_tools
from .platform_tools import Wine
from .test_fmu_platforms import (  # noqa: F401 (wine: the session's Wine fixture)
    MACHINES,
    TOLERANCE,
    machine,
    qemu,
    standard_functions,
    toolchain,
    wine,
)

DRIVER = Path(__file__).parent / "c" / "ctl_trajectory.c"
FOLDERS = {"x86_64-linux": "binaries/linux64/Heli3DoFController.so",
           "x86_64-windows": "binaries/win64/Heli3DoFController.dll",
           "aarch64-linux": "binaries/aarch64-linux/Heli3DoFController.so"}
#: FMI 2's Model Exchange functions: a Co-Simulation-only FMU does not export them.
MODEL_EXCHANGE = {"fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode",
                  "fmi2CompletedIntegratorStep", "fmi2SetTime", "fmi2SetContinuousStates",
                  "fmi2GetDerivatives", "fmi2GetEventIndicators", "fmi2GetContinuousStates",
                  "fmi2GetNominalsOfContinuousStates"}


@pytest.fixture(scope="module")
def controller(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """paper-exact's controller with the three binaries, extracted."""
    platforms = [toolchain(name) for name in FOLDERS]
    out = tmp_path_factory.mktemp("ctl-platforms")
    scenario = load_scenario("paper-exact", {"stop_time": 8.0})
    fmu = export_controller(scenario, out / "controller.fmu", platforms)
    return Path(extract(str(fmu), str(out / "extracted")))


#: The FMI 3.0 FMU's binaries: every function of the standard's header (Model Exchange and Scheduled
#: Execution ones refuse), as the plant's.
FOLDERS3 = {"x86_64-linux": "binaries/x86_64-linux/Heli3DoFController.so",
            "x86_64-windows": "binaries/x86_64-windows/Heli3DoFController.dll",
            "aarch64-linux": "binaries/aarch64-linux/Heli3DoFController.so"}


@pytest.fixture(scope="module")
def controller3(tmp_path_factory: pytest.TempPathFactory) -> Path:
    platforms = [toolchain(name) for name in FOLDERS3]
    out = tmp_path_factory.mktemp("ctl3-platforms")
    scenario = load_scenario("paper-exact", {"stop_time": 8.0})
    fmu = export_controller(scenario, out / "controller.fmu", platforms, version=3)
    return Path(extract(str(fmu), str(out / "extracted")))


@pytest.mark.parametrize("platform", list(FOLDERS3))
def test_fmi3_binary_is_for_its_platform_and_exports_the_standard(controller3: Path, platform: str) -> None:
    library = controller3 / FOLDERS3[platform]
    assert machine(library) == MACHINES[platform]
    exported = set(exported_symbols(library, PLATFORMS[platform]))
    assert exported == standard_functions(3), f"stray {exported - standard_functions(3)}"


def cs_functions() -> set[str]:
    text = (fmi_headers() / "fmi2Functions.h").read_text()
    return set(re.findall(r"FMI2_Export\s+\w+TYPE\s+(\w+);", text)) - MODEL_EXCHANGE


@pytest.mark.parametrize("platform", list(FOLDERS))
def test_binary_is_for_its_platform_and_exports_only_fmi(controller: Path, platform: str) -> None:
    library = controller / FOLDERS[platform]
    assert library.is_file()
    assert machine(library) == MACHINES[platform]
    exported = set(exported_symbols(library, PLATFORMS[platform]))
    standard = cs_functions()
    assert exported == standard, f"stray {exported - standard}, missing {standard - exported}"
    needed = {n.lower() for n in imported_libraries(library, PLATFORMS[platform])}
    system = {"kernel32.dll", "msvcrt.dll"} if platform.endswith("windows") else {"libc.so.6", "libm.so.6"}
    assert needed and needed <= system, f"{platform} binary needs {sorted(needed - system)}"


def run_on(platform: str, controller: Path, out: Path, request: pytest.FixtureRequest,
           token: str | None = None) -> tuple[int, str, str]:
    p = toolchain(platform)
    exe = str(platform_tools.build_driver(p, out, controller / "sources", DRIVER))
    library, resources = controller / FOLDERS[platform], controller / "resources"
    env, prefix = None, []
    if p.extension == ".dll":
        w: Wine = request.getfixturevalue("wine")
        env, prefix = w.env, [w.wine]
        arguments = [Wine.path(library), "file:///" + Wine.path(resources).replace("\\", "/")]
    else:
        if not p.native:
            assert p.sysroot is not None
            prefix = [qemu(), "-L", p.sysroot]
        arguments = [str(library), resources.as_uri()]
    guid = token or read_model_description(str(controller)).guid
    return platform_tools.run_to_files([*prefix, exe, arguments[0], guid, arguments[1]], out / platform, env)


def parse(text: str) -> dict[tuple[str, int], np.ndarray]:
    rows = {}
    for line in text.splitlines():
        fields = line.split()
        rows[(fields[0], int(fields[1]))] = np.array([np.frombuffer(bytes.fromhex(h)[::-1], "<f8")[0]
                                                      for h in fields[2:]])
    return rows


@pytest.fixture(scope="module")
def native(controller: Path, tmp_path_factory: pytest.TempPathFactory,
           request: pytest.FixtureRequest) -> dict[tuple[str, int], np.ndarray]:
    code, out, err = run_on("x86_64-linux", controller, tmp_path_factory.mktemp("native"), request)
    assert code == 0, err
    rows = parse(out)
    assert len(rows) == 80 + 20 + 10
    return rows


def test_native_run_exercises_the_controller(native: dict[tuple[str, int], np.ndarray]) -> None:
    """The voltages move with the angles (not the hover voltage throughout), time is the sample's."""
    volts = np.array([v[:2] for v in native.values()])
    assert np.ptp(volts) > 0.1 and native[("A", 8000)][5] == 8.0


@pytest.mark.parametrize("platform, where", [("x86_64-windows", "under Wine"),
                                             ("aarch64-linux", "under qemu-user")])
def test_binary_agrees_with_linux_x86_64(controller: Path, native: dict[tuple[str, int], np.ndarray],
                                         tmp_path: Path, request: pytest.FixtureRequest, platform: str,
                                         where: str) -> None:
    code, out, err = run_on(platform, controller, tmp_path, request)
    assert code == 0, err
    rows = parse(out)
    assert rows.keys() == native.keys()
    a, b = np.array([rows[k] for k in sorted(native)]), np.array([native[k] for k in sorted(native)])
    same = int(np.sum(a.view(np.uint64) == b.view(np.uint64)))
    print(f"\n{platform} {where}: {a.size} values, {same} bitwise equal to Linux x86-64, "
          f"largest |difference| {np.abs(a - b).max():g}")
    assert np.abs(a - b).max() <= TOLERANCE


@pytest.mark.parametrize("platform", list(FOLDERS))
def test_a_wrong_guid_is_refused_where_it_runs(controller: Path, tmp_path: Path,
                                               request: pytest.FixtureRequest, platform: str) -> None:
    code, out, err = run_on(platform, controller, tmp_path, request, token="{x}")
    assert code == 1 and out == "" and "the GUID does not match" in err, err
