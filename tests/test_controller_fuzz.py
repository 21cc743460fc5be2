"""Fuzzing the controller FMU's C API (tests/c/ctl_fuzz.c) with the plant FMU's criteria: random call
sequences with values from the whole double range, calls in any mode, steps of any size, corrupted
snapshots and pointers it never handed out; 0 crashes, 0 hangs, 0 deviations (the driver checks
statuses, messages, an unchanged instance after a refusal, finite values with OK, time that moves
to exactly t + h, no frozen state, voltages within V_max). Two exports (the LQ servo with
observer, a user's state space: other sizes of the generated header), FMI 2.0 and 3.0, natively
and against the ASan/UBSan build. A larger run by hand:

    HELI_FUZZ_SEED=4242 HELI_CTL_FUZZ_CASES=100000 .venv/bin/pytest tests/test_controller_fuzz.py -s
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
from pathlib import Path

import pytest
from fmpy import extract, read_model_description

from heli3dof.config.scenario_schema import load_scenario
from heli3dof.experiment.export import controller_image
from heli3dof.fmu.controller import MODEL_IDENTIFIER, build_controller_fmu
from heli3dof.fmu.platforms import host

from .c_drivers import C_DIR, SANITIZER_ENV, compile_driver, report, run
from .tools import need_sanitizers

ROOT = Path(__file__).resolve().parents[1]
SEED = int(os.environ.get("HELI_FUZZ_SEED", "20261215"))
CASES = int(os.environ.get("HELI_CTL_FUZZ_CASES", "10000"))
BATCH = 2500
TIMEOUT = 60.0
SUMMARY = re.compile(r"(\d+) calls, (\d+) OK \((\d+) steps\), (\d+) refused, slowest call ([0-9.]+) s")
SCENARIOS = {"lq-servo": "paper-exact", "state-space": str(ROOT / "scenarios" / "controllers" / "lqg.toml")}


class ControllerTarget:
    """An exported controller FMU, extracted: its version, library, token, resources and sources."""

    def __init__(self, fmu: Path, folder: Path) -> None:
        self.directory = Path(extract(str(fmu), str(folder)))
        md = read_model_description(str(self.directory))
        self.version = int(md.fmiVersion[0])
        self.token = md.guid
        platform = "linux64" if self.version == 2 else "x86_64-linux"
        self.library = self.directory / "binaries" / platform / f"{MODEL_IDENTIFIER}.so"
        self.sources = self.directory / "sources"
        self.resources = (self.directory / "resources").as_uri()

    def command(self, driver: Path, first: int, count: int) -> list[str]:
        return [str(driver), f"fmi{self.version}", str(self.library), self.token, self.resources, "random",
                str(SEED), str(first), str(count)]


def exported(scenario: str, version: int, out: Path, sanitize: bool = False) -> ControllerTarget:
    image = controller_image(load_scenario(scenario, {"stop_time": 8.0}))
    fmu = build_controller_fmu(image, out / "controller.fmu", [host()], sanitize=sanitize, work=out / "build",
                               version=version)
    return ControllerTarget(fmu, out / "extracted")


@pytest.fixture(scope="module", params=[(kind, v) for kind in SCENARIOS for v in (2, 3)],
                ids=[f"{kind}-fmi{v}" for kind in SCENARIOS for v in (2, 3)])
def target(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> ControllerTarget:
    kind, version = request.param
    return exported(SCENARIOS[kind], version, tmp_path_factory.mktemp(f"ctl-{kind}-fmi{version}"))


def batches(driver: Path, target: ControllerTarget, cases: int,
            env: dict[str, str] | None = None) -> tuple[list[str], list[int]]:
    """The cases in batches, each a subprocess: the problems (crash, hang, deviation, each with the
    command that repeats it) and the summed figures [calls, OK, OK steps, refused]."""
    problems: list[str] = []
    totals = [0, 0, 0, 0]
    for first in range(0, cases, BATCH):
        command = target.command(driver, first, min(BATCH, cases - first))
        shown = " ".join(command)
        try:
            result = run(command, env=env, timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            problems.append(f"hang (no end within {TIMEOUT:g} s): {shown}")
            continue
        if result.returncode < 0:
            problems.append(f"crash ({signal.Signals(-result.returncode).name}): {shown}")
        elif result.returncode != 0:
            problems.append(f"deviation: {shown}\n{report(result)}")
        found = SUMMARY.search(result.stdout)
        if found:
            for i in range(4):
                totals[i] += int(found.group(i + 1))
    return problems, totals


def test_random_call_sequences(target: ControllerTarget, tmp_path: Path) -> None:
    """CASES cases per export (10,000 in CI) from a fixed seed: 0 crashes, 0 hangs, 0 deviations."""
    driver = compile_driver(tmp_path, target.sources, sanitize=False, source=C_DIR / "ctl_fuzz.c")
    problems, (calls, ok, steps, refused) = batches(driver, target, CASES)
    assert not problems, "\n".join(problems[:5])
    print(f"\n{target.directory.parent.name}: {CASES} cases (seed {SEED}): {calls} calls, {ok} OK "
          f"({steps} OK steps), {refused} refused")
    assert calls >= 20 * CASES and steps >= CASES, "the cases did not get far: the fuzzer tests little"


@pytest.mark.parametrize("version", [2, 3], ids=["fmi2", "fmi3"])
def test_random_call_sequences_under_address_sanitizer(version: int, tmp_path: Path) -> None:
    """The ASan/UBSan build of the controller FMU under the same driver (fewer cases): no memory
    error, no undefined behaviour, no leak. Needs the sanitizer runtimes (skipped with the
    install command without them; failed under CI)."""
    need_sanitizers()
    target = exported("paper-exact", version, tmp_path, sanitize=True)
    driver = compile_driver(tmp_path, target.sources, sanitize=True, source=C_DIR / "ctl_fuzz.c")
    problems, (calls, _, steps, _) = batches(driver, target, 1000, SANITIZER_ENV)
    assert not problems, "\n".join(problems[:5])
    assert calls >= 20 * 1000 and steps >= 1000
