"""Memory safety of the plant FMU: a C driver (tests/c/fmu_stress.c) runs 200 complete life cycles
and every error path through the raw FMI 2 and FMI 3 C API, and the fuzzer (tests/c/fmu_fuzz.c,
see tests/test_fmu_fuzz.py) runs random call sequences, corrupted snapshots and foreign
pointers, under valgrind against the normal build and natively against the AddressSanitizer/UBSan
build.

The driver checks every status itself (Error for each bad call, with a message naming the
variable, OK for the rest) and exits non-zero on any deviation; valgrind and LeakSanitizer add
invalid accesses, use of uninitialised memory, undefined behaviour and leaks. A negative control
(the driver's `leak` mode) shows that both leak checkers really report a lost instance and its FMU state.

Needs a C compiler and cmake; valgrind and the sanitizer runtimes (libasan, libubsan: Debian's
gcc brings them, other systems may not) are optional locally (skipped with the package to install) and
installed in CI, where their absence fails the tests.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from heli3dof.fmu.build import build_fmus

from .c_drivers import FUZZ, SANITIZER_ENV, VALGRIND, Target, compile_driver, report, run
from .tools import need_program, need_sanitizers

CYCLES = 200
#: fuzz cases per FMU under each checker (valgrind is ~50x slower than native)
FUZZ_VALGRIND, FUZZ_ASAN = 300, 5000


# ---- fixtures ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fmu-memory")


@pytest.fixture
def valgrind() -> str:
    """valgrind's path; the test is skipped without it (failed in CI)."""
    return need_program("valgrind", "valgrind")


@pytest.fixture(scope="module")
def normal(fmus: dict[int, str]) -> dict[int, Target]:
    return {v: Target(fmus[v], v) for v in (2, 3)}


@pytest.fixture(scope="module")
def sanitized(workdir: Path) -> dict[int, Target]:
    """The ASan/UBSan build of both FMUs, made from the current sources into a temporary folder."""
    need_sanitizers()
    built = build_fmus(workdir / "asan", sanitize=True)
    return {v: Target(str(p), v) for v, p in built.items()}


@pytest.fixture(scope="module")
def driver(workdir: Path, normal: dict[int, Target]) -> Path:
    return compile_driver(workdir, normal[2].sources, sanitize=False)


@pytest.fixture(scope="module")
def asan_driver(workdir: Path, sanitized: dict[int, Target]) -> Path:
    return compile_driver(workdir, sanitized[2].sources, sanitize=True)


@pytest.fixture(scope="module")
def fuzzer(workdir: Path, normal: dict[int, Target]) -> Path:
    return compile_driver(workdir, normal[2].sources, sanitize=False, source=FUZZ)


@pytest.fixture(scope="module")
def asan_fuzzer(workdir: Path, sanitized: dict[int, Target]) -> Path:
    return compile_driver(workdir, sanitized[2].sources, sanitize=True, source=FUZZ)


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


@pytest.mark.usefixtures("valgrind")
def test_valgrind_clean(driver: Path, normal: dict[int, Target], version: int) -> None:
    """No invalid access, no use of uninitialised memory, no definite or indirect leak."""
    result = run([*VALGRIND, *normal[version].command(driver, str(CYCLES))])
    assert result.returncode == 0, report(result)
    assert f"{CYCLES} cycles OK" in result.stdout
    assert "ERROR SUMMARY: 0 errors" in result.stderr, report(result)
    assert "definitely lost: 0 bytes in 0 blocks" in result.stderr or "no leaks are possible" in result.stderr


@pytest.mark.usefixtures("valgrind")
def test_valgrind_sees_a_leak(driver: Path, normal: dict[int, Target]) -> None:
    """Negative control: an instance with an FMU state, deliberately not freed, is reported lost."""
    result = run([*VALGRIND, *normal[2].command(driver, "1", "leak")])
    assert result.returncode == 99, report(result)
    assert "definitely lost" in result.stderr and "lose_a_state" in result.stderr, report(result)
    assert "indirectly lost" in result.stderr and "plant_snapshot_get" in result.stderr, report(result)


def test_asan_clean(asan_driver: Path, sanitized: dict[int, Target], version: int) -> None:
    """The ASan/UBSan build: no memory error, no undefined behaviour, LeakSanitizer finds nothing."""
    result = run(sanitized[version].command(asan_driver, str(CYCLES)), SANITIZER_ENV)
    assert result.returncode == 0, report(result)
    assert f"{CYCLES} cycles OK" in result.stdout
    assert "runtime error" not in result.stderr, report(result)  # UBSan findings
    assert "Sanitizer" not in result.stderr, report(result)


def test_asan_sees_a_leak(asan_driver: Path, sanitized: dict[int, Target]) -> None:
    """Negative control: LeakSanitizer is active here (it is not under ptrace) and reports the lost
    instance and its state."""
    result = run(sanitized[3].command(asan_driver, "1", "leak"), SANITIZER_ENV)
    assert result.returncode != 0, report(result)
    assert "LeakSanitizer: detected memory leaks" in result.stderr, report(result)
    assert "lose_a_state" in result.stderr and "plant_snapshot_get" in result.stderr, report(result)


# ---- the fuzzer under the checkers ---------------------------------------------------------------

FUZZ_MODES = [("random", "20261215", "0"), ("corrupt",), ("pointers",)]
#: hangs are the native run's business (test_fmu_fuzz.py): under a checker a long step is slow
SLOW = {"FMU_FUZZ_HANG_SECONDS": "600"}


def fuzz_commands(target: Target, fuzzer: Path, cases: int) -> list[list[str]]:
    """The random run (its first `cases` cases, the CI seed) and both regression modes."""
    return [target.command(fuzzer, *mode, *([str(cases)] if mode[0] == "random" else []))
            for mode in FUZZ_MODES]


@pytest.mark.usefixtures("valgrind")
def test_fuzz_valgrind_clean(fuzzer: Path, normal: dict[int, Target], version: int) -> None:
    """Random calls, corrupted snapshots and stranger pointers: no invalid read (a stranger pointer
    is never dereferenced), no uninitialised value, no leak (FreeInstance frees leftover states)."""
    for command in fuzz_commands(normal[version], fuzzer, FUZZ_VALGRIND):
        result = run([*VALGRIND, *command], SLOW, timeout=600)
        assert result.returncode == 0, report(result)
        assert "ERROR SUMMARY: 0 errors" in result.stderr, report(result)


def test_fuzz_asan_clean(asan_fuzzer: Path, sanitized: dict[int, Target], version: int) -> None:
    """The same against the ASan/UBSan build (a freed pointer that were read would be a
    heap-use-after-free report)."""
    for command in fuzz_commands(sanitized[version], asan_fuzzer, FUZZ_ASAN):
        result = run(command, {**SANITIZER_ENV, **SLOW})
        assert result.returncode == 0, report(result)
        assert "runtime error" not in result.stderr, report(result)
        assert "Sanitizer" not in result.stderr, report(result)
