"""The FMUs' three binaries (Linux x86-64, Windows x86-64, Linux ARM64), each run where it runs.

A C driver of our own (tests/c/fmu_trajectory.c) is built for each platform with that platform's
compiler and loads the binary from the unpacked FMU through that platform's loader: natively
(dlopen) for Linux x86-64, under Wine (LoadLibrary/GetProcAddress) for Windows, under qemu-user
(dlopen) for ARM64. It runs the same scripted trajectory on FMI 2 and FMI 3, Co-Simulation and
Model Exchange (parameters, initialisation, 10 s of 1 ms steps with varying inputs, a state
save/serialise/restore, reset, free) and prints every output's IEEE bits; the foreign runs must
agree with the Linux x86-64 run to 1e-12 (rad, rad/s, V). They are in fact bitwise equal with
Debian 12's gcc 12, mingw-w64 12, glibc 2.36 and Wine 8 (the test prints the count).

Also: the exact folder names, the exported symbols of every binary (the standard's functions,
nothing else), the libraries each needs, the documented one-line rebuilds (run verbatim; their
binaries run the same trajectory where they run), the choice of platforms, and that the SSP
export carries the same FMU.

The cross toolchains, Wine and qemu-user are installed by .ci/run. Missing locally, the tests that
need them are skipped with the package to install; with CI=true they fail instead.
"""

from __future__ import annotations

import html
import os
import re
import shutil
import struct
import subprocess
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from heli3dof.cli import main
from heli3dof.fmu.build import fmi_headers, lacks_platforms
from heli3dof.fmu.platforms import (
    PLATFORMS,
    Platform,
    exported_symbols,
    fmu_platforms,
    imported_libraries,
    select,
)
from heli3dof.model.params import load_parameter_set
from heli3dof.output.ssp import export_ssp
from heli3dof.paths import BUILD

from . import platform_tools
from .fmu_harness import unzipped
from .platform_tools import TIMEOUT, Wine, qemu_aarch64
from .tools import unavailable

TOLERANCE = 1e-12  # rad, rad/s and V

#: The folders of the standards, written out here (not taken from heli3dof.fmu.platforms).
FOLDERS = {2: {"x86_64-linux": "binaries/linux64/Heli3DoF.so",
               "x86_64-windows": "binaries/win64/Heli3DoF.dll",
               "aarch64-linux": "binaries/aarch64-linux/Heli3DoF.so"},
           3: {"x86_64-linux": "binaries/x86_64-linux/Heli3DoF.so",
               "x86_64-windows": "binaries/x86_64-windows/Heli3DoF.dll",
               "aarch64-linux": "binaries/aarch64-linux/Heli3DoF.so"}}
#: ELF e_machine / PE Machine of each platform's binaries.
MACHINES = {"x86_64-linux": ("ELF", 0x3E), "aarch64-linux": ("ELF", 0xB7), "x86_64-windows": ("PE", 0x8664)}

Run = dict[tuple[str, str, int], np.ndarray]


def toolchain(name: str) -> Platform:
    platform = PLATFORMS[name]
    reason = platform.missing()
    if reason:
        unavailable(f"{name}: {reason}")
    return platform


def standard_functions(version: int) -> set[str]:
    """Every function the standard's header declares (fmpy ships the headers of the standard)."""
    text = (fmi_headers() / f"fmi{version}Functions.h").read_text()
    return set(re.findall(rf"FMI{version}_Export\s+\w+TYPE\s+(\w+);", text))


def machine(library: Path) -> tuple[str, int]:
    """("ELF", e_machine) or ("PE", Machine) from the file's header."""
    data = library.read_bytes()
    if data[:4] == b"\x7fELF":
        return "ELF", struct.unpack_from("<H", data, 18)[0]
    assert data[:2] == b"MZ", f"{library} is neither ELF nor PE"
    offset = struct.unpack_from("<I", data, 0x3C)[0]
    assert data[offset:offset + 4] == b"PE\0\0"
    return "PE", struct.unpack_from("<H", data, offset + 4)[0]


def parse(stdout: str) -> Run:
    """The driver's lines: (case, phase, step) -> [t, 8 outputs] from their IEEE bits."""
    rows: Run = {}
    for line in stdout.splitlines():
        fields = line.split()
        if not fields:
            continue
        values = [struct.unpack(">d", bytes.fromhex(h))[0] for h in fields[3:]]
        rows[(fields[0], fields[1], int(fields[2]))] = np.array(values)
    return rows


def compare(run: Run, reference: Run) -> tuple[float, int, int]:
    """(largest |difference|, bitwise-equal values, all values); the keys must be the same."""
    assert run.keys() == reference.keys(), "the runs printed different steps"
    a = np.array([run[k] for k in sorted(reference)])
    b = np.array([reference[k] for k in sorted(reference)])
    same = int(np.sum(a.view(np.uint64) == b.view(np.uint64)))
    return float(np.max(np.abs(a - b))), same, a.size


# ---- fixtures ------------------------------------------------------------------------------------

class Extracted:
    """Both FMUs unpacked, with their tokens."""

    def __init__(self, fmus: dict[int, str]) -> None:
        self.directory = {v: Path(unzipped(fmus[v])) for v in (2, 3)}
        self.token = {v: read_model_description(str(self.directory[v])).guid for v in (2, 3)}

    def library(self, version: int, platform: str) -> Path:
        return self.directory[version] / FOLDERS[version][platform]

    def libraries(self, platform: str) -> dict[int, Path]:
        return {v: self.library(v, platform) for v in (2, 3)}


@pytest.fixture(scope="module")
def extracted(fmus: dict[int, str]) -> Extracted:
    return Extracted(fmus)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fmu-platforms")


def build_driver(platform: Platform, out: Path, sources: Path) -> Path:
    try:
        return platform_tools.build_driver(platform, out, sources)
    except RuntimeError as exc:
        pytest.fail(str(exc))


def run_driver(command: list[str], out: Path, env: dict[str, str] | None = None) -> Run:
    code, text, errors = platform_tools.run_to_files(command, out, env)
    assert code == 0, f"{' '.join(command)}\nexit status {code}\n--- stderr\n{errors[-4000:]}"
    rows = parse(text)
    assert len(rows) == 4 * (100 + 20 + 10), f"unexpected output:\n{text[:2000]}"
    return rows


def driver_command(platform: Platform, libraries: dict[int, Path], tokens: dict[int, str],
                   extracted: Extracted, workdir: Path,
                   request: pytest.FixtureRequest) -> tuple[list[str], dict[str, str] | None]:
    """(command, environment) that runs the driver built for `platform` where that platform's
    binaries run (natively, under Wine, under qemu-user) on the FMI 2 and FMI 3 `libraries`."""
    exe = str(build_driver(platform, workdir, extracted.directory[2] / "sources"))
    env, convert, prefix = None, str, []
    if platform.extension == ".dll":
        wine: Wine = request.getfixturevalue("wine")
        env, convert, prefix = wine.env, Wine.path, [wine.wine]
    elif not platform.native:
        assert platform.sysroot is not None
        prefix = [qemu(), "-L", platform.sysroot]
    arguments = [a for v in (2, 3) for a in (convert(libraries[v]), tokens[v])]
    return [*prefix, exe, *arguments], env


def run_on(platform: Platform, libraries: dict[int, Path], extracted: Extracted, workdir: Path,
           request: pytest.FixtureRequest, name: str) -> Run:
    """The driver's run on `libraries` where they run; its output in workdir/name.*."""
    command, env = driver_command(platform, libraries, extracted.token, extracted, workdir, request)
    return run_driver(command, workdir / name, env)


@pytest.fixture(scope="module")
def native(extracted: Extracted, workdir: Path, request: pytest.FixtureRequest) -> Run:
    """The reference: the driver built with the host's cc, on the Linux x86-64 binaries."""
    platform = toolchain("x86_64-linux")
    return run_on(platform, extracted.libraries("x86_64-linux"), extracted, workdir, request, "native")


@pytest.fixture(scope="session")
def wine() -> Iterator[Wine]:
    """Wine started once per test run, in a prefix under build/ (booted when new)."""
    try:
        w = Wine(BUILD / "wine")
    except LookupError as exc:
        unavailable(str(exc))
    try:
        w.start()
        yield w
    finally:
        w.stop()


# ---- the FMUs carry the three platforms, in the standards' folders -------------------------------

@pytest.mark.parametrize("platform", list(FOLDERS[2]))
def test_fmus_carry_the_platform(fmus: dict[int, str], version: int, platform: str) -> None:
    toolchain(platform)
    with zipfile.ZipFile(fmus[version]) as z:
        names = set(z.namelist())
    assert FOLDERS[version][platform] in names
    assert platform in fmu_platforms(fmus[version])


def test_multi_platform_fmus_validate_and_run_in_fmpy(fmus: dict[int, str], version: int) -> None:
    """The three-platform FMUs (every toolchain present) pass fmpy's validation, and fmpy loads
    and steps them here (it picks the host's binary among the three)."""
    for platform in FOLDERS[version]:
        toolchain(platform)
    assert fmu_platforms(fmus[version]) == list(FOLDERS[version])
    assert validate_fmu(fmus[version]) == []
    result = simulate_fmu(fmus[version], stop_time=0.5, output=["elevation", "V_f_applied"])
    assert result["time"][-1] == pytest.approx(0.5) and np.all(np.isfinite(result["elevation"]))


def test_fmu_platforms_lists_every_binary_folder(tmp_path: Path) -> None:
    fmu = tmp_path / "x.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        for name in ("binaries/win64/X.dll", "binaries/aarch64-linux/X.so", "binaries/riscv64-linux/X.so",
                     "binaries/x86_64-linux/", "sources/x.c"):
            z.writestr(name, "")
    assert fmu_platforms(fmu) == ["x86_64-windows", "aarch64-linux", "riscv64-linux"]


@pytest.mark.parametrize("platform", list(FOLDERS[2]))
def test_binary_is_for_its_platform_and_exports_only_fmi(extracted: Extracted, version: int,
                                                        platform: str) -> None:
    toolchain(platform)
    library = extracted.library(version, platform)
    assert machine(library) == MACHINES[platform]
    exported = exported_symbols(library, PLATFORMS[platform])
    assert sorted(exported) == sorted(standard_functions(version)), \
        f"{library.name} for {platform}: stray {set(exported) - standard_functions(version)}, " \
        f"missing {standard_functions(version) - set(exported)}"


@pytest.mark.parametrize("platform", list(FOLDERS[2]))
def test_binary_needs_only_system_libraries(extracted: Extracted, version: int, platform: str) -> None:
    toolchain(platform)
    library = extracted.library(version, platform)
    needed = {n.lower() for n in imported_libraries(library, PLATFORMS[platform])}
    system = {"kernel32.dll", "msvcrt.dll"} if platform.endswith("windows") else {"libc.so.6", "libm.so.6"}
    assert needed and needed <= system, f"{platform} binary needs {sorted(needed - system)}"


# ---- the binaries run where they run and agree with Linux x86-64 ---------------------------------

def check_agrees(name: str, run: Run, reference: Run) -> None:
    largest, same, total = compare(run, reference)
    print(f"\n{name}: {total} values, {same} bitwise equal to Linux x86-64, largest |difference| {largest:g}")
    assert largest <= TOLERANCE, f"{name} differs from Linux x86-64 by {largest:g}"


def test_native_trajectory_exercises_the_model(native: Run) -> None:
    """The script is not trivial: the plant moves on every axis, the amplifier limit is hit, the
    four cases (FMI 2/3 x CS/ME) ran and ME (our RK4) is close to CS (the FMU's)."""
    final = {case: native[(case, "A", 10000)] for case in ("fmi2-cs", "fmi2-me", "fmi3-cs", "fmi3-me")}
    for values in final.values():
        assert values[0] == 10.0 and np.all(np.abs(values[1:4]) > 1e-3)
    for case in final:  # 12.5 V on V_f in the 50 steps before 3000: clamped to V_max = 10 V
        assert native[(case, "A", 3000)][7] == 10.0 and native[(case, "A", 3100)][7] < 10.0
    assert np.max(np.abs(final["fmi2-cs"][1:] - final["fmi2-me"][1:])) < 1e-6
    np.testing.assert_array_equal(final["fmi2-cs"], final["fmi3-cs"])


def test_compare_sees_a_difference(native: Run) -> None:
    """Negative control: one output 1e-11 off is more than the tolerance."""
    changed = dict(native)
    key = ("fmi3-me", "A", 7000)
    changed[key] = native[key].copy()
    changed[key][2] += 1e-11
    largest, same, total = compare(changed, native)
    assert largest > TOLERANCE and same == total - 1


def qemu() -> str:
    try:
        return qemu_aarch64()
    except LookupError as exc:
        unavailable(str(exc))


@pytest.mark.parametrize("platform, where", [("x86_64-windows", "under Wine"),
                                             ("aarch64-linux", "under qemu-user")])
def test_shipped_binary_agrees_with_linux_x86_64(extracted: Extracted, workdir: Path, native: Run,
                                                 request: pytest.FixtureRequest, platform: str,
                                                 where: str) -> None:
    run = run_on(toolchain(platform), extracted.libraries(platform), extracted, workdir, request,
                 f"shipped-{platform}")
    check_agrees(f"{platform} {where}", run, native)


@pytest.mark.parametrize("platform", list(FOLDERS[2]))
def test_driver_fails_on_a_wrong_token_where_it_runs(extracted: Extracted, workdir: Path,
                                                     request: pytest.FixtureRequest, platform: str) -> None:
    """Negative control: a wrong GUID / instantiation token is refused by the binary, the driver
    says so and exits 1, and that exit status comes back through Wine and qemu-user."""
    command, env = driver_command(toolchain(platform), extracted.libraries(platform), {2: "{x}", 3: "{x}"},
                                  extracted, workdir, request)
    code, out, err = platform_tools.run_to_files(command, workdir / f"wrong-{platform}", env)
    assert code == 1 and out == ""
    for case in ("fmi2-cs", "fmi2-me", "fmi3-cs", "fmi3-me"):
        assert f"fmu_trajectory: {case}: instantiate failed" in err
    assert "the GUID does not match" in err and "the instantiationToken does not match" in err


# ---- the documented rebuilds ---------------------------------------------------------------------

def documented_rebuilds(directory: Path) -> dict[str, str]:
    """toolchain -> command line, as documentation/index.html shows them."""
    text = (directory / "documentation" / "index.html").read_text()
    pairs = re.findall(r"<dt>(.*?)</dt>\s*<dd><pre>(.*?)</pre></dd>", text, re.S)
    return {html.unescape(label): html.unescape(line) for label, line in pairs}


#: The documented rebuilds the tests run: platform, start of the documentation's label.
REBUILDS = [("x86_64-linux", "Linux x86-64"), ("aarch64-linux", "Linux ARM64"),
            ("x86_64-windows", "Windows x86-64, mingw-w64")]


def rebuild(extracted: Extracted, version: int, label: str, folder: Path) -> Path:
    """The documentation's line for `label`, run verbatim by bash in `folder` holding only a copy
    of the FMU's sources/; returns `folder`."""
    lines = [line for name, line in documented_rebuilds(extracted.directory[version]).items()
             if name.startswith(label)]
    assert len(lines) == 1, f"no single documented rebuild for {label}"
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(extracted.directory[version] / "sources", folder / "sources")
    result = subprocess.run(["bash", "-c", lines[0]], cwd=folder, capture_output=True, text=True,
                            timeout=TIMEOUT, env={**os.environ, "FMI_HEADERS": str(fmi_headers())})
    assert result.returncode == 0, f"{lines[0]}\n{result.stderr}"
    return folder


@pytest.mark.parametrize("platform, label", REBUILDS)
def test_documented_rebuild_gives_a_clean_binary(extracted: Extracted, workdir: Path, version: int,
                                                 platform: str, label: str) -> None:
    """A binary for the platform in the standard's folder that exports exactly the standard's
    functions."""
    toolchain(platform)
    folder = rebuild(extracted, version, label, workdir / f"rebuild-{platform}-fmi{version}")
    library = folder / FOLDERS[version][platform]
    assert machine(library) == MACHINES[platform]
    assert set(exported_symbols(library, PLATFORMS[platform])) == standard_functions(version)


@pytest.mark.parametrize("platform, label", REBUILDS)
def test_documented_rebuild_agrees_with_the_shipped_binary(extracted: Extracted, workdir: Path, native: Run,
                                                           request: pytest.FixtureRequest, platform: str,
                                                           label: str) -> None:
    """The binaries rebuilt by the documented line drive the same trajectory, where they run."""
    toolchain(platform)
    folders = {v: rebuild(extracted, v, label, workdir / f"rebuild-{platform}-fmi{v}") for v in (2, 3)}
    libraries = {v: folders[v] / FOLDERS[v][platform] for v in (2, 3)}
    run = run_on(toolchain(platform), libraries, extracted, workdir, request, f"rebuilt-{platform}")
    check_agrees(f"documented rebuild for {platform}", run, native)


# ---- exchange ------------------------------------------------------------------------------------

def test_ssp_carries_the_same_multi_platform_fmu(fmus: dict[int, str], tmp_path: Path) -> None:
    ssp = export_ssp(tmp_path / "plant.ssp", [load_parameter_set("nominal")], fmus[2])
    with zipfile.ZipFile(ssp) as z:
        inside = z.read(f"resources/{Path(fmus[2]).name}")
    assert inside == Path(fmus[2]).read_bytes()
    (tmp_path / "inside.fmu").write_bytes(inside)
    assert fmu_platforms(tmp_path / "inside.fmu") == fmu_platforms(fmus[2])


# ---- choosing the platforms ----------------------------------------------------------------------

def without(monkeypatch: pytest.MonkeyPatch, *programs: str) -> None:
    """Pretend that `programs` are not installed."""
    real = shutil.which

    def which(name: str, *args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        return None if name in programs else real(name, *args, **kwargs)

    monkeypatch.setattr("heli3dof.fmu.platforms.shutil.which", which)


def test_an_fmu_without_an_available_platform_is_rebuilt(tmp_path: Path) -> None:
    """ensure_fmus rebuilds an FMU that lacks a platform whose toolchain has appeared since."""
    available = select(None)[0]
    for carried, stale in ((available, False), (available[:1], len(available) > 1)):
        fmu = tmp_path / f"{len(carried)}.fmu"
        with zipfile.ZipFile(fmu, "w") as z:
            for p in carried:
                z.writestr(f"binaries/{p.folder(2)}/{p.library('Heli3DoF')}", "")
        assert lacks_platforms(fmu) == stale


def test_default_skips_a_missing_toolchain_and_says_why(monkeypatch: pytest.MonkeyPatch) -> None:
    without(monkeypatch, "x86_64-w64-mingw32-gcc")
    chosen, skipped = select(None)
    assert "x86_64-windows" not in [p.name for p in chosen] and chosen[0].name == "x86_64-linux"
    assert skipped["x86_64-windows"] == ("x86_64-w64-mingw32-gcc not found "
                                         "(apt-get install gcc-mingw-w64-x86-64)")


def test_fmi2_folder_names_select_the_same_platforms() -> None:
    toolchain("aarch64-linux")
    chosen, skipped = select(["linux64", "x86_64-linux", "aarch64-linux"])
    assert [p.name for p in chosen] == ["x86_64-linux", "aarch64-linux"] and skipped == {}


def test_cli_reports_skipped_platforms(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    without(monkeypatch, "x86_64-w64-mingw32-gcc", "aarch64-linux-gnu-gcc")
    assert main(["build-fmu", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "skipped x86_64-windows: x86_64-w64-mingw32-gcc not found" in err
    assert "skipped aarch64-linux: aarch64-linux-gnu-gcc not found" in err
    assert fmu_platforms(tmp_path / "Heli3DoF.fmu") == ["x86_64-linux"]
    assert fmu_platforms(tmp_path / "Heli3DoF-fmi3.fmu") == ["x86_64-linux"]


@pytest.mark.parametrize("argument, message", [
    ("x86_64-linux,mips-linux", "--platforms: unknown platform mips-linux (allowed: x86_64-linux, "
                                "x86_64-windows, aarch64-linux or all)"),
    ("x86_64-windows", "--platforms: cannot build x86_64-windows: x86_64-w64-mingw32-gcc not found "
                       "(apt-get install gcc-mingw-w64-x86-64)"),
])
def test_cli_refuses_what_it_cannot_build(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str], argument: str,
                                          message: str) -> None:
    without(monkeypatch, "x86_64-w64-mingw32-gcc")
    assert main(["build-fmu", "--out", str(tmp_path), "--platforms", argument]) == 2
    assert capsys.readouterr().err.strip() == f"heli3dof: error: {message}"
    assert not list(tmp_path.iterdir())
