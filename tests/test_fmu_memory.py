"""Memory safety of the plant FMU: a C driver (tests/c/fmu_stress.c) runs 200 complete life cycles
and every error path through the raw FMI 2 and FMI 3 C API, under valgrind against the normal
build and natively against the AddressSanitizer/UBSan build.

The driver checks every status itself (Error for each bad call, with a message naming the
variable, OK for the rest) and exits non-zero on any deviation; valgrind and LeakSanitizer add
invalid accesses, use of uninitialised memory, undefined behaviour and leaks. A negative control
(the driver's `leak` mode) shows that both leak checkers really report a lost FMU state.

Needs a C compiler with the sanitizer runtimes (gcc brings libasan/libubsan) and cmake; valgrind
is optional locally (skipped with a reason) and installed in CI.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import fmpy
import pytest
from fmpy import read_model_description

from heli3dof.fmu_build import build_fmus, fmi_headers

from .fmu_harness import unzipped

DRIVER = Path(__file__).parent / "c" / "fmu_stress.c"
CYCLES = 200
VALGRIND = ["valgrind", "--leak-check=full", "--errors-for-leak-kinds=definite,indirect",
            "--show-leak-kinds=definite,indirect", "--error-exitcode=99"]
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=1:halt_on_error=1:abort_on_error=0",
                 "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}
TIMEOUT = 120

needs_valgrind = pytest.mark.skipif(shutil.which("valgrind") is None,
                                    reason="valgrind is not installed (apt-get install valgrind)")


class Target:
    """One extracted FMU: its shared library, its token and the folder with its sources."""

    def __init__(self, fmu: str, version: int) -> None:
        self.version = version
        self.directory = Path(unzipped(fmu))
        md = read_model_description(str(self.directory))
        platform = fmpy.platform if version == 2 else fmpy.platform_tuple
        identifier = md.coSimulation.modelIdentifier
        assert md.modelExchange is not None and md.modelExchange.modelIdentifier == identifier
        self.library = self.directory / "binaries" / platform / f"{identifier}{fmpy.sharedLibraryExtension}"
        self.token = md.guid
        self.sources = self.directory / "sources"
        assert self.library.is_file(), f"no binary for {platform} in {fmu}"

    def command(self, driver: Path, *extra: str) -> list[str]:
        return [str(driver), f"fmi{self.version}", str(self.library), self.token, *extra]


def compile_driver(out: Path, sources: Path, sanitize: bool) -> Path:
    """The driver, compiled strictly; with the sanitizers when it is to load a sanitized FMU
    (the ASan runtime must be in the executable: a dlopen()ed ASan library cannot bring it)."""
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        pytest.fail(f"no C compiler ({cc}) on PATH: install gcc (apt-get install build-essential)")
    exe = out / ("fmu_stress-asan" if sanitize else "fmu_stress")
    flags = ["-fsanitize=address,undefined", "-fno-omit-frame-pointer"] if sanitize else []
    command = [cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O1", "-g", *flags,
               "-I", str(fmi_headers()), "-I", str(sources), str(DRIVER), "-o", str(exe), "-ldl", "-lm"]
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 0, f"compiling the driver failed:\n{' '.join(command)}\n{result.stderr}"
    return exe


def run(command: list[str], env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(command, capture_output=True, text=True, timeout=TIMEOUT,
                          env={**os.environ, **(env or {})})


def report(result: subprocess.CompletedProcess[str]) -> str:
    return (f"exit status {result.returncode}\n--- stdout\n{result.stdout}\n"
            f"--- stderr (end)\n{result.stderr[-6000:]}")


# ---- fixtures ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fmu-memory")


@pytest.fixture(scope="module")
def normal(fmus: dict[int, str]) -> dict[int, Target]:
    return {v: Target(fmus[v], v) for v in (2, 3)}


@pytest.fixture(scope="module")
def sanitized(workdir: Path) -> dict[int, Target]:
    """The ASan/UBSan build of both FMUs, made from the current sources into a temporary folder."""
    built = build_fmus(workdir / "asan", sanitize=True)
    return {v: Target(str(p), v) for v, p in built.items()}


@pytest.fixture(scope="module")
def driver(workdir: Path, normal: dict[int, Target]) -> Path:
    return compile_driver(workdir, normal[2].sources, sanitize=False)


@pytest.fixture(scope="module")
def asan_driver(workdir: Path, sanitized: dict[int, Target]) -> Path:
    return compile_driver(workdir, sanitized[2].sources, sanitize=True)


# ---- tests ---------------------------------------------------------------------------------------

def test_driver_runs_natively(driver: Path, normal: dict[int, Target], version: int) -> None:
    """Without any checker: the statuses and messages alone (fast, and a baseline for the others)."""
    result = run(normal[version].command(driver, str(CYCLES)))
    assert result.returncode == 0, report(result)
    assert f"{CYCLES} cycles OK" in result.stdout


def test_driver_detects_a_wrong_token(driver: Path, normal: dict[int, Target]) -> None:
    """The driver is not a rubber stamp: a token that is not the FMU's makes it fail."""
    target = normal[2]
    result = run([str(driver), "fmi2", str(target.library), "{00000000-0000-0000-0000-000000000000}", "1"])
    assert result.returncode == 1, report(result)
    assert "instantiation of stress-0 failed" in result.stderr


@needs_valgrind
def test_valgrind_clean(driver: Path, normal: dict[int, Target], version: int) -> None:
    """No invalid access, no use of uninitialised memory, no definite or indirect leak."""
    result = run([*VALGRIND, *normal[version].command(driver, str(CYCLES))])
    assert result.returncode == 0, report(result)
    assert f"{CYCLES} cycles OK" in result.stdout
    assert "ERROR SUMMARY: 0 errors" in result.stderr, report(result)
    assert "definitely lost: 0 bytes in 0 blocks" in result.stderr or "no leaks are possible" in result.stderr


@needs_valgrind
def test_valgrind_sees_a_leak(driver: Path, normal: dict[int, Target]) -> None:
    """Negative control: one FMU state deliberately not freed is reported as definitely lost."""
    result = run([*VALGRIND, *normal[2].command(driver, "1", "leak")])
    assert result.returncode == 99, report(result)
    assert "definitely lost" in result.stderr and "fmi2GetFMUstate" in result.stderr, report(result)


def test_asan_clean(asan_driver: Path, sanitized: dict[int, Target], version: int) -> None:
    """The ASan/UBSan build: no memory error, no undefined behaviour, LeakSanitizer finds nothing."""
    result = run(sanitized[version].command(asan_driver, str(CYCLES)), SANITIZER_ENV)
    assert result.returncode == 0, report(result)
    assert f"{CYCLES} cycles OK" in result.stdout
    assert "runtime error" not in result.stderr, report(result)  # UBSan findings
    assert "Sanitizer" not in result.stderr, report(result)


def test_asan_sees_a_leak(asan_driver: Path, sanitized: dict[int, Target]) -> None:
    """Negative control: LeakSanitizer is active here (it is not under ptrace) and reports the lost state."""
    result = run(sanitized[3].command(asan_driver, "1", "leak"), SANITIZER_ENV)
    assert result.returncode != 0, report(result)
    assert "LeakSanitizer: detected memory leaks" in result.stderr, report(result)
    assert "fmi3GetFMUState" in result.stderr, report(result)
