"""The C test drivers (tests/c/): compiling them against an FMU's own sources and running them
on its binary, for the memory tests (fmu_stress.c) and the fuzz tests (fmu_fuzz.c)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import fmpy
import pytest
from fmpy import read_model_description

from heli3dof.fmu.build import fmi_headers

from .fmu_harness import unzipped

C_DIR = Path(__file__).parent / "c"
STRESS = C_DIR / "fmu_stress.c"
FUZZ = C_DIR / "fmu_fuzz.c"
TIMEOUT = 120
VALGRIND = ["valgrind", "--leak-check=full", "--errors-for-leak-kinds=definite,indirect",
            "--show-leak-kinds=definite,indirect", "--error-exitcode=99"]
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=1:halt_on_error=1:abort_on_error=0",
                 "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}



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


def compile_driver(out: Path, sources: Path, sanitize: bool, source: Path = STRESS) -> Path:
    """A driver, compiled strictly against the FMU's sources/; with the sanitizers when it is to
    load a sanitized FMU (the ASan runtime must be in the executable: a dlopen()ed ASan library
    cannot bring it)."""
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        pytest.fail(f"no C compiler ({cc}) on PATH: install gcc (apt-get install build-essential)")
    exe = out / (source.stem + ("-asan" if sanitize else ""))
    flags = ["-fsanitize=address,undefined", "-fno-omit-frame-pointer"] if sanitize else []
    command = [cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O1", "-g", *flags,
               "-I", str(fmi_headers()), "-I", str(sources), str(source), "-o", str(exe), "-ldl", "-lm"]
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 0, f"compiling the driver failed:\n{' '.join(command)}\n{result.stderr}"
    return exe


def run(command: list[str], env: dict[str, str] | None = None,
        timeout: float = TIMEOUT) -> subprocess.CompletedProcess[str]:
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def report(result: subprocess.CompletedProcess[str]) -> str:
    return (f"exit status {result.returncode}\n--- stdout (end)\n{result.stdout[-4000:]}\n"
            f"--- stderr (end)\n{result.stderr[-6000:]}")
