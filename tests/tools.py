"""Tools beyond the README's list (Python 3.10+, a C compiler, CMake) that some tests need:
the cross compilers, Wine, qemu-user, valgrind, binutils' readelf, the sanitizer runtimes.

Missing, such a test is skipped with the reason and the command that installs the tool; with
CI set (`CI=true`, as `.ci/run` sets it after installing every tool) it fails instead, so that
CI cannot pass by skipping."""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import NoReturn

import pytest

TRUE = ("true", "1", "yes")


def in_ci() -> bool:
    """CI is set to true (GitHub Actions, GitLab and .ci/run set CI=true)."""
    return os.environ.get("CI", "").strip().lower() in TRUE


def unavailable(reason: str) -> NoReturn:
    """Skip with the reason (which names what to install), or fail in CI, where .ci/run installs
    every tool."""
    if in_ci():
        pytest.fail(f"{reason} (CI=true: .ci/run should have installed it)")
    pytest.skip(reason)


def need_program(name: str, package: str) -> str:
    """The program's path on PATH; else skipped (failed in CI) naming the Debian package."""
    found = shutil.which(name)
    if found is None:
        unavailable(f"{name} not found (apt-get install {package})")
    return found


@functools.cache
def _sanitizer_problem(cc: str) -> str | None:
    """Why `cc -fsanitize=address,undefined` cannot build and run a program here, or None."""
    with tempfile.TemporaryDirectory(prefix="heli3dof-asan-") as tmp:
        source, exe = Path(tmp) / "probe.c", Path(tmp) / "probe"
        source.write_text("int main(void) { return 0; }\n")
        built = subprocess.run([cc, "-fsanitize=address,undefined", str(source), "-o", str(exe)],
                               capture_output=True, text=True)
        if built.returncode != 0:
            return built.stderr.strip().splitlines()[-1] if built.stderr.strip() else "it failed"
        ran = subprocess.run([str(exe)], capture_output=True, text=True)
        return None if ran.returncode == 0 else (ran.stderr.strip() or f"exit status {ran.returncode}")


def need_sanitizers() -> None:
    """The AddressSanitizer and UBSan runtimes work with the C compiler; else skipped (failed in CI)."""
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        unavailable(f"no C compiler ({cc}) on PATH (apt-get install gcc)")
    problem = _sanitizer_problem(cc)
    if problem is not None:
        unavailable(f"{cc} -fsanitize=address,undefined does not link here ({problem}; "
                    "apt-get install libasan8 libubsan1)")
