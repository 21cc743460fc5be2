"""Building the trajectory driver (tests/c/fmu_trajectory.c) for a platform and running it there:
natively, under Wine or under qemu-user. Used by tests/test_fmu_platforms.py and
benchmarks/bench_platforms.py."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from heli3dof.fmu.build import fmi_headers
from heli3dof.fmu.platforms import Platform

DRIVER = Path(__file__).parent / "c" / "fmu_trajectory.c"
TIMEOUT = 180
CFLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror", "-Wpedantic"]


def find_tool(*candidates: str, package: str) -> str:
    """The first of the programs (names on PATH or absolute paths) that exists; LookupError
    naming the package otherwise."""
    for candidate in candidates:
        if shutil.which(candidate):
            return str(shutil.which(candidate))
        if os.path.isabs(candidate) and os.access(candidate, os.X_OK):
            return candidate
    raise LookupError(f"{candidates[0]} not found (apt-get install {package})")


def build_driver(platform: Platform, out: Path, sources: Path, driver: Path = DRIVER) -> Path:
    """A driver (default: the plant's trajectory) compiled with the platform's compiler (value
    references from `sources`)."""
    exe = out / f"{driver.stem}-{platform.name}{'.exe' if platform.extension == '.dll' else ''}"
    link = ["-static"] if platform.extension == ".dll" else ["-ldl"]
    command = [platform.compiler, *CFLAGS, "-I", str(fmi_headers()), "-I", str(sources), str(driver),
               "-o", str(exe), *link]
    result = subprocess.run(command, capture_output=True, text=True, timeout=TIMEOUT)
    if result.returncode != 0:
        raise RuntimeError(f"compiling the driver failed:\n{' '.join(command)}\n{result.stderr}")
    return exe


def run_to_files(command: list[str], out: Path, env: dict[str, str] | None = None) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of a program whose output goes to files, not pipes: Wine's
    helper processes inherit the standard handles and would keep a pipe open after it ends."""
    with open(out.with_suffix(".out"), "w+") as stdout, open(out.with_suffix(".err"), "w+") as stderr:
        code = subprocess.run(command, stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL,
                              timeout=TIMEOUT, env={**os.environ, **(env or {})}).returncode
        stdout.seek(0)
        stderr.seek(0)
        return code, stdout.read(), stderr.read()


def qemu_aarch64() -> str:
    return find_tool("qemu-aarch64", "qemu-aarch64-static", package="qemu-user")


class Wine:
    """One Wine prefix and one persistent wineserver (so each program starts in a fraction of a
    second); `start` boots a new prefix once."""

    def __init__(self, prefix: Path) -> None:
        self.wine = find_tool("wine64", "wine", "/usr/lib/wine/wine64", package="wine64")
        self.server = find_tool("wineserver", "/usr/lib/wine/wineserver64", "/usr/lib/wine/wineserver",
                                package="wine64")
        self.prefix = prefix
        self.env = {"WINEPREFIX": str(prefix), "WINEARCH": "win64", "WINEDEBUG": "-all",
                    "WINEDLLOVERRIDES": "mscoree,mshtml=", "DISPLAY": ""}

    def _call(self, *command: str) -> int:
        # no pipes: the services wineboot starts inherit them and outlive the call
        quiet = subprocess.DEVNULL
        return subprocess.run(command, env={**os.environ, **self.env}, stdin=quiet, stdout=quiet,
                              stderr=quiet, timeout=TIMEOUT).returncode

    def start(self) -> None:
        self.prefix.mkdir(parents=True, exist_ok=True)
        if self._call(self.server, "-p") != 0:
            self._call(self.server, "-k")  # a server left by an earlier, killed run on this prefix
            if self._call(self.server, "-p") != 0:
                raise RuntimeError(f"{self.server} -p failed (WINEPREFIX={self.prefix})")
        if not (self.prefix / "system.reg").is_file() and self._call(self.wine, "wineboot", "-i") != 0:
            raise RuntimeError(f"wineboot failed (WINEPREFIX={self.prefix})")

    def stop(self) -> None:
        self._call(self.server, "-k")

    @staticmethod
    def path(path: Path) -> str:
        """A host path as Wine sees it (drive Z: is the host's root)."""
        return "Z:" + str(path.resolve()).replace("/", "\\")
