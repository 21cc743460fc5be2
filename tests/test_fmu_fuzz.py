"""Fuzzing the plant FMU's C API with tests/c/fmu_fuzz.c: random call sequences with values from
the whole double range, corrupted snapshots and pointers the instance never handed out, on both
FMUs (FMI 2 and FMI 3, Co-Simulation and Model Exchange).

The driver checks every call itself (see its header: statuses, messages, an unchanged instance
after a refusal, finite values with OK, time that moves, no frozen state, angles that keep to
the mechanical stops, no call over 10 s).
Here it runs in batches of cases, each batch a subprocess with a timeout, so a crash (a signal)
or a hang (the timeout) fails the test too, with the command that repeats the batch; one case
repeats alone with `<first case> 1`. CI runs a fixed seed; a larger run by hand:

    HELI_FUZZ_SEED=4242 HELI_FUZZ_CASES=100000 .venv/bin/pytest tests/test_fmu_fuzz.py -k random -s

prints the figures of each FMU (cases, calls, OK calls, OK steps, refused calls, slowest call).
The same driver runs under valgrind and against the ASan/UBSan build in tests/test_fmu_memory.py.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from .c_drivers import FUZZ, Target, compile_driver, report, run

SEED = int(os.environ.get("HELI_FUZZ_SEED", "20261215"))
CASES = int(os.environ.get("HELI_FUZZ_CASES", "20000"))
BATCH = 500
#: s per batch of BATCH cases (natively a batch takes about 0.2 s)
TIMEOUT = 60.0
SUMMARY = re.compile(r"(\d+) calls, (\d+) OK \((\d+) steps, (\d+) on a stop, (\d+) early\), (\d+) refused, "
                     r"slowest call ([0-9.]+) s")


@dataclass
class Outcome:
    """What the batches of one FMU found, and the figures of the ones that ran through."""

    problems: list[str] = field(default_factory=list)
    totals: list[int] = field(default_factory=lambda: [0, 0, 0, 0, 0, 0])
    slowest: float = 0.0


def run_batch(command: list[str], timeout: float, outcome: Outcome) -> None:
    """One subprocess: a crash, a hang or a deviation the driver reports becomes a problem."""
    shown = " ".join(command)
    try:
        result = run(command, timeout=timeout)
    except subprocess.TimeoutExpired:
        outcome.problems.append(f"hang (no end within {timeout:g} s): {shown}")
        return
    if result.returncode < 0:
        outcome.problems.append(f"crash ({signal.Signals(-result.returncode).name}): {shown}")
    elif result.returncode != 0:
        outcome.problems.append(f"deviation: {shown}\n{report(result)}")
    found = SUMMARY.search(result.stdout)
    if found:
        for i in range(6):
            outcome.totals[i] += int(found.group(i + 1))
        outcome.slowest = max(outcome.slowest, float(found.group(7)))


@pytest.fixture(scope="module")
def fuzzer(tmp_path_factory: pytest.TempPathFactory, fmus: dict[int, str]) -> Path:
    return compile_driver(tmp_path_factory.mktemp("fmu-fuzz"), Target(fmus[2], 2).sources, sanitize=False,
                          source=FUZZ)


@pytest.fixture(scope="module")
def targets(fmus: dict[int, str]) -> dict[int, Target]:
    return {v: Target(fmus[v], v) for v in (2, 3)}


def test_random_call_sequences(fuzzer: Path, targets: dict[int, Target], version: int) -> None:
    """CASES cases (20,000 in CI) from a fixed seed: 0 crashes, 0 hangs, 0 deviations."""
    outcome = Outcome()
    for first in range(0, CASES, BATCH):
        count = min(BATCH, CASES - first)
        command = targets[version].command(fuzzer, "random", str(SEED), str(first), str(count))
        run_batch(command, TIMEOUT, outcome)
    calls, ok, steps, on_stop, early, refused = outcome.totals
    print(f"\nfmi{version}: {CASES} cases (seed {SEED}): {calls} calls, {ok} OK ({steps} OK steps, {on_stop} "
          f"ending on a stop, {early} early returns), "
          f"{refused} refused, slowest call {outcome.slowest:.3f} s, {len(outcome.problems)} problem(s)")
    assert not outcome.problems, "\n".join(outcome.problems[:5])
    assert calls >= 20 * CASES and steps >= CASES, "the cases did not get far: the fuzzer tests little"
    assert on_stop >= CASES // 100, "the steps hardly reach the stops: the fuzzer tests their events little"
    assert version == 2 or early >= CASES // 1000, "FMI 3 steps hardly return early at a stop event"


def test_corrupted_snapshot_payloads_are_refused(fuzzer: Path, targets: dict[int, Target],
                                                 version: int) -> None:
    """Issue 10 item 5: each corrupted field of a serialised state is refused, by deserialisation and
    by setFMUstate of a patched snapshot, with a message naming it; the instance stays usable."""
    result = run(targets[version].command(fuzzer, "corrupt"))
    assert result.returncode == 0, report(result)
    for interface in ("CS", "ME"):
        for name in ("model = 7", "model = -1", "step_size = 0", "tau_m = -1", "g = -1", "L_a = -1",
                     "V_max = -1", "M_f = 0", "mode = 0", "K_t = 5e-324", "x[0] = nan", "time = inf"):
            assert f"{interface}: refused {name} (deserialize and set)" in result.stdout, result.stdout
    assert "refused mode = Step (of Co-Simulation)" in result.stdout  # an ME instance's whitelist


def test_pointers_not_handed_out_are_refused(fuzzer: Path, targets: dict[int, Target], version: int) -> None:
    """Item 7: freed, foreign and random snapshot pointers are refused by every snapshot function
    (the ASan run in test_fmu_memory.py shows they are not read); item 6: fmi2Instantiate with an
    unknown fmuType gives no instance and a message."""
    result = run(targets[version].command(fuzzer, "pointers"))
    assert result.returncode == 0, report(result)
    for interface in ("CS", "ME"):
        for what in ("a freed pointer", "a pointer of another instance", "a pointer to other memory",
                     "the pointer 0x1", "a random address"):
            assert f"{interface}: refused {what} (set, free, size, serialize, get into, deserialize into)" \
                in result.stdout, result.stdout
    if version == 2:
        assert "refused fmuType = 2: fmi2Instantiate: fmuType = 2 is neither" in result.stdout, result.stdout
        assert "refused fmuType = -1" in result.stdout


def test_a_crash_and_a_hang_fail_the_batch(fuzzer: Path, targets: dict[int, Target]) -> None:
    """The harness is no rubber stamp: a driver that crashes or never ends is reported as such,
    and so is a deviation (here: a token that is not the FMU's)."""
    outcome = Outcome()
    target = targets[2]
    run_batch(target.command(fuzzer, "crash"), TIMEOUT, outcome)
    run_batch(target.command(fuzzer, "hang"), 2.0, outcome)
    run_batch([str(fuzzer), "fmi2", str(target.library), "{0}", "random", "1", "0", "1"], TIMEOUT, outcome)
    assert len(outcome.problems) == 3, outcome.problems
    assert outcome.problems[0].startswith("crash (SIGSEGV)")
    assert outcome.problems[1].startswith("hang (no end within 2 s)")
    assert outcome.problems[2].startswith("deviation") and "token" in outcome.problems[2]
