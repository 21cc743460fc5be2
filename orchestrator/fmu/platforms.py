"""The platforms the plant FMU carries binaries for, their folder names and their toolchains.

Folder names (`binaries/<folder>/`):

| platform | FMI 2.0 | FMI 3.0 | built with |
| --- | --- | --- | --- |
| Linux x86-64 | `linux64` | `x86_64-linux` | the host's C compiler (`cc`) |
| Windows x86-64 | `win64` | `x86_64-windows` | mingw-w64 (`x86_64-w64-mingw32-gcc`), static runtime |
| Linux ARM64 | `aarch64-linux` | `aarch64-linux` | `aarch64-linux-gnu-gcc` |

FMI 2.0 standardises only win32/win64, linux32/linux64 and darwin32/darwin64, where "64" means
64-bit x86; since FMI 2.0.5 the standard says that any other platform uses the FMI 3.0 platform
tuple (FMI 3.0 section 2.5.1.4.1), hence `aarch64-linux` in both FMUs (fmi-standard issue #1764
proposed the same names). fmpy 0.3.32 on an ARM64 Linux host looks for FMI 2 binaries in
`linux64` (its `fmpy.platform` is "linux64" there; FMPy pull request #884 teaches it the tuple
folders), which would pick our x86-64 binary: on ARM64 use the FMI 3 FMU with fmpy, or pass
`libraryPath` to fmpy's FMU2 classes.
"""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from dataclasses import dataclass
from pathlib import Path

import fmpy

from ..errors import FMUError


@dataclass(frozen=True)
class Platform:
    """One binary platform: its FMI 3 tuple (our name for it), folders, compiler and tools."""

    name: str                          #: the FMI 3 platform tuple, our name for it
    fmi2_folder: str
    extension: str
    cross_compiler: str                #: the C compiler that targets it from another platform
    package: str                       #: the Debian package that brings the cross compiler
    cmake_options: tuple[tuple[str, str], ...] = ()
    sysroot: str | None = None         #: where the target's libc lives (cross builds)
    objdump: str | None = None         #: the objdump that reads a DLL's export table (ELF: readelf)
    title: str = ""                    #: for people: "Windows x86-64"

    def folder(self, version: int) -> str:
        """`binaries/<folder>` of this platform in an FMI `version` FMU."""
        return self.fmi2_folder if version == 2 else self.name

    def library(self, identifier: str) -> str:
        return identifier + self.extension

    @property
    def native(self) -> bool:
        return self.name == fmpy.platform_tuple

    @property
    def compiler(self) -> str:
        """The host's `cc` for the host platform, the cross compiler for the others."""
        return "cc" if self.native else self.cross_compiler

    def missing(self) -> str | None:
        """Why this platform cannot be built here, or None when its toolchain is present."""
        if shutil.which(self.compiler) is None:
            return f"{self.compiler} not found (apt-get install {'gcc' if self.native else self.package})"
        if self.sysroot and not self.native and not (Path(self.sysroot) / "lib" / "crt1.o").is_file():
            return f"no C library for the target in {self.sysroot} (apt-get install libc6-dev-arm64-cross)"
        return None

    def cmake(self) -> dict[str, str]:
        """The CMake cache entries that select this toolchain (none for the host)."""
        if self.native:
            return {}
        return {"CMAKE_C_COMPILER": shutil.which(self.compiler) or self.compiler, **dict(self.cmake_options)}


LINUX_X86_64 = Platform("x86_64-linux", "linux64", ".so", "x86_64-linux-gnu-gcc", "gcc-x86-64-linux-gnu",
                        (("CMAKE_SYSTEM_NAME", "Linux"), ("CMAKE_SYSTEM_PROCESSOR", "x86_64")),
                        title="Linux x86-64")
WINDOWS_X86_64 = Platform("x86_64-windows", "win64", ".dll", "x86_64-w64-mingw32-gcc", "gcc-mingw-w64-x86-64",
                          (("CMAKE_SYSTEM_NAME", "Windows"), ("CMAKE_SYSTEM_PROCESSOR", "AMD64")),
                          objdump="x86_64-w64-mingw32-objdump", title="Windows x86-64")
LINUX_AARCH64 = Platform("aarch64-linux", "aarch64-linux", ".so", "aarch64-linux-gnu-gcc",
                         "gcc-aarch64-linux-gnu",
                         (("CMAKE_SYSTEM_NAME", "Linux"), ("CMAKE_SYSTEM_PROCESSOR", "aarch64")),
                         sysroot="/usr/aarch64-linux-gnu", title="Linux ARM64")

#: Every platform we build, by FMI 3 tuple; the host's first.
PLATFORMS: dict[str, Platform] = {p.name: p for p in sorted(
    (LINUX_X86_64, WINDOWS_X86_64, LINUX_AARCH64), key=lambda p: not p.native)}


def host() -> Platform:
    """The platform this Python runs on (it must be one we build: fmpy loads the FMU here)."""
    if fmpy.platform_tuple not in PLATFORMS:
        raise FMUError(f"this machine is {fmpy.platform_tuple}; the FMU is built on "
                       f"{', '.join(PLATFORMS)} only (rebuild it from its sources/ elsewhere)")
    return PLATFORMS[fmpy.platform_tuple]


def select(requested: list[str] | None) -> tuple[list[Platform], dict[str, str]]:
    """The platforms to build and the ones skipped with the reason.

    `requested` None or ["all"]: every platform whose toolchain is present (the host's always:
    without it the FMU would not run here). Named platforms (FMI 3 tuples, or FMI 2 folder
    names) must all be buildable."""
    if requested is None or requested == ["all"]:
        chosen, skipped = [host()], {}
        for p in PLATFORMS.values():
            if p.native:
                continue
            reason = p.missing()
            if reason is None:
                chosen.append(p)
            else:
                skipped[p.name] = reason
        return chosen, skipped
    by_folder = {p.fmi2_folder: p for p in PLATFORMS.values()}  # FMI 2 names work too: win64, linux64
    unknown = [name for name in requested if name not in PLATFORMS and name not in by_folder]
    if unknown:
        raise FMUError(f"--platforms: unknown platform {', '.join(unknown)} "
                       f"(allowed: {', '.join(PLATFORMS)} or all)")
    chosen = list(dict.fromkeys(PLATFORMS.get(name) or by_folder[name] for name in requested))
    missing = {p.name: p.missing() for p in chosen}
    bad = [f"{name}: {reason}" for name, reason in missing.items() if reason]
    if bad:
        raise FMUError("--platforms: cannot build " + "; ".join(bad))
    return chosen, {}


def fmu_platforms(fmu: str | Path) -> list[str]:
    """The platforms (FMI 3 tuples) an FMU carries a binary for, in our table's order, then any
    other `binaries/<folder>` it has (by folder name)."""
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
    folders = {n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") == 2
               and not n.endswith("/")}
    found = [p.name for p in PLATFORMS.values()
             if p.fmi2_folder in folders or p.name in folders]
    known = {f for p in PLATFORMS.values() for f in (p.fmi2_folder, p.name)}
    return found + sorted(folders - known)


def exported_symbols(library: Path, platform: Platform) -> list[str]:
    """The names a shared library exports: the dynamic symbol table of an ELF file (defined,
    global or weak), the export table of a Windows DLL. Needs binutils (readelf / objdump)."""
    if platform.extension == ".dll":
        tool = shutil.which(platform.objdump or "") or shutil.which("objdump")
        if tool is None:
            raise FMUError(f"objdump not found: needed to read {library.name}'s export table "
                           f"(apt-get install binutils-mingw-w64-x86-64)")
        text = subprocess.run([tool, "-p", str(library)], capture_output=True, text=True, check=True).stdout
        table = text.split("[Ordinal/Name Pointer] Table", 1)
        if len(table) < 2:
            return []
        names = []
        for line in table[1].splitlines()[1:]:
            line = line.strip()
            if not line.startswith("["):
                break
            names.append(line.split("]", 1)[1].strip())
        return names
    readelf = shutil.which("readelf")
    if readelf is None:
        raise FMUError(f"readelf not found: needed to read {library.name}'s symbols "
                       "(apt-get install binutils)")
    text = subprocess.run([readelf, "--dyn-syms", "-W", str(library)], capture_output=True, text=True,
                          check=True).stdout
    names = []
    for line in text.splitlines():
        fields = line.split()
        if len(fields) >= 8 and fields[0].endswith(":") and fields[4] in ("GLOBAL", "WEAK") \
                and fields[6] != "UND":
            names.append(fields[7].split("@")[0])
    return names


def imported_libraries(library: Path, platform: Platform) -> list[str]:
    """The shared libraries a binary needs: DT_NEEDED of an ELF file, the import table of a DLL."""
    if platform.extension == ".dll":
        tool = shutil.which(platform.objdump or "") or shutil.which("objdump")
        if tool is None:
            raise FMUError("objdump not found (apt-get install binutils-mingw-w64-x86-64)")
        text = subprocess.run([tool, "-p", str(library)], capture_output=True, text=True, check=True).stdout
        return [line.split("DLL Name:", 1)[1].strip() for line in text.splitlines() if "DLL Name:" in line]
    readelf = shutil.which("readelf")
    if readelf is None:
        raise FMUError("readelf not found (apt-get install binutils)")
    text = subprocess.run([readelf, "-d", str(library)], capture_output=True, text=True, check=True).stdout
    return [line.split("[", 1)[1].rstrip("]") for line in text.splitlines() if "(NEEDED)" in line]
