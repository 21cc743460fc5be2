"""The whole experiment for other tools (issue 22): a scenario's controller side as an FMU, and the
closed loop as an SSP package that libcosim and fmpy's `simulate_ssp` run.

The reference is `heli3dof run` with `controller.delay_samples = 1`: masters that step every
component in parallel and then exchange values give the plant over [t_k+1, t_k+2] the voltage the
controller computed from the measurement at t_k. Measured here:

- the plant and controller FMUs in a plain parallel loop of fmpy's FMU2Slave: bitwise the run
  (angles and voltages), for the LQ servo with observer and with its derivative filter, a user's
  state space, a mismatched plant, the integrator hold, the motor cut and a voltage excitation;
- libcosim (`CosimExecution.from_ssp_file`, 1 ms): within 1e-9 rad, measured 3e-15 rad or less
  (its communication points are integer nanoseconds, so its steps differ from 1 ms in the last bits);
- fmpy's `simulate_ssp`: bitwise the parallel loop in which the plant gets 0 V over the first step
  (its master starts every connector at 0), and within one encoder count of the run (see
  `test_fmpy_simulate_ssp`).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

import heli3dof
from heli3dof.config.scenario_schema import load_scenario
from heli3dof.experiment.build import build_loop
from heli3dof.experiment.export import export_closed_loop, export_controller
from heli3dof.fmu.platforms import host
from heli3dof.model.params import load_parameter_set
from heli3dof.sim.compiled import compile_loop
from heli3dof.sim.plant import resolve_fmu

from .test_fmu_exchange import FMIL_FALSE_POSITIVE

ROOT = Path(__file__).resolve().parents[1]
PLANT_INPUTS = ["V_f", "V_b", "w_d", "w_p", "w_t"]
ANGLES = ["elevation", "pitch", "travel"]
DELAYED = {"controller.delay_samples": 1}
#: rad per count of the elevation and pitch encoders (4096 counts per turn)
COUNT = 2 * np.pi / 4096
MISMATCH = {"design.parameters": "nominal", "plant.overrides.K_t": 0.1, "plant.overrides.M_w": 1.9}
#: (scenario, changes) of the exported loops: every controller type and gate the FMU has
CASES = {
    "paper-exact": ("paper-exact", {"stop_time": 8.0}),
    "derivative-filter": ("paper-exact", {"stop_time": 8.0, "observer.enabled": False,
                                          "compensation.mode": "off"}),
    "state-space": (str(ROOT / "scenarios" / "controllers" / "lqg.toml"), {"stop_time": 8.0}),
    "mismatch": ("paper-exact", {"stop_time": 8.0, **MISMATCH}),
    "takeoff-hold": ("takeoff", {"stop_time": 6.0}),
    "motor-cut": ("drop", {}),
    "excitation": ("identify-chirp", {"stop_time": 6.0}),
    "exact-sensors": ("paper-exact", {"stop_time": 8.0, "sensor.quantise": False}),
    "tracking": ("manoeuvre-tracking", {"stop_time": 8.0}),
    "tracking-mismatch": ("manoeuvre-tracking", {"stop_time": 8.0, **MISMATCH}),
}


class Slave:
    """An FMU as fmpy's FMU2Slave or FMU3Slave, with its value references by name."""

    def __init__(self, path: Path | str, name: str, folder: Path) -> None:
        md = read_model_description(str(path))
        self.folder = extract(str(path), str(folder / name))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.version = int(md.fmiVersion[0])
        kind = FMU2Slave if self.version == 2 else FMU3Slave
        self.fmu = kind(guid=md.guid, unzipDirectory=self.folder,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)

    def get(self, names: list[str]) -> list[float]:
        vrs = [self.vr[n] for n in names]
        return list(self.fmu.getReal(vrs) if self.version == 2 else self.fmu.getFloat64(vrs))

    def set(self, values: dict[str, float]) -> None:
        vrs, numbers = [self.vr[n] for n in values], [float(v) for v in values.values()]
        if self.version == 2:
            self.fmu.setReal(vrs, numbers)
        else:
            self.fmu.setFloat64(vrs, numbers)

    def start(self) -> None:
        """Instantiated, in initialisation mode from t = 0."""
        self.fmu.instantiate()
        if self.version == 2:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)

    def set_integer(self, name: str, value: int) -> None:
        (self.fmu.setInteger if self.version == 2 else self.fmu.setInt32)([self.vr[name]], [value])


def parallel_loop(scenario: Any, controller: Path, folder: Path,
                  first_volts: float | None = None) -> np.ndarray:
    """Plant and controller FMUs in a plain parallel loop (both step from t_k, then the outputs are
    exchanged); the plant starts with the scenario's set and the controller's first outputs, or
    with `first_volts` on every input (fmpy's master: 0). Rows [angles..., V_f, V_b] at t_0 ... t_N."""
    ctl = Slave(controller, "controller", folder)
    plant = Slave(resolve_fmu("builtin" if ctl.version == 2 else "builtin-fmi3"), "plant", folder)
    n, Ts = round(scenario.stop_time / scenario.controller.sample_time), scenario.controller.sample_time
    for s in (plant, ctl):
        s.start()
    values = scenario.plant.parameters.values
    plant.set({k: v for k, v in values.items() if k != "model"})
    plant.set_integer("model", int(values["model"]))
    start = ctl.get(PLANT_INPUTS) if first_volts is None else [first_volts] * 5
    plant.set(dict(zip(PLANT_INPUTS, start, strict=True)))
    ctl.set(dict(zip(ANGLES, plant.get(ANGLES), strict=True)))
    for s in (plant, ctl):
        s.fmu.exitInitializationMode()
    rows = [plant.get(ANGLES) + ctl.get(["V_f", "V_b"])]
    for k in range(n):
        u = ctl.get(PLANT_INPUTS) if k or first_volts is None else start
        y = plant.get(ANGLES)
        plant.set(dict(zip(PLANT_INPUTS, u, strict=True)))
        ctl.set(dict(zip(ANGLES, y, strict=True)))
        plant.fmu.doStep(k * Ts, Ts)
        ctl.fmu.doStep(k * Ts, Ts)
        rows.append(plant.get(ANGLES) + ctl.get(["V_f", "V_b"]))
    for s in (plant, ctl):
        s.fmu.terminate()
        s.fmu.freeInstance()
    return np.array(rows)


def reference(spec: str, changes: dict[str, Any]) -> np.ndarray:
    r = heli3dof.run(spec, set={**changes, **DELAYED})
    assert r.status == "ok", r.message
    return np.column_stack([r[n] for n in (*ANGLES, "V_f", "V_b")])


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Each case's controller FMU (the host's binary)."""
    out = tmp_path_factory.mktemp("controllers")
    return {case: export_controller(load_scenario(spec, changes), out / f"{case}.fmu", [host()])
            for case, (spec, changes) in CASES.items()}


@pytest.mark.parametrize("case", list(CASES))
def test_the_exported_controller_is_the_run_with_one_sample_of_delay(case: str, exported: dict[str, Path],
                                                                    tmp_path: Path) -> None:
    """Plant and controller FMU in a parallel loop: every angle and voltage of every sample is the
    run's with delay_samples = 1, bitwise; and the delay matters (without it the run differs)."""
    spec, changes = CASES[case]
    loop = parallel_loop(load_scenario(spec, changes), exported[case], tmp_path)
    ref = reference(spec, changes)
    assert loop.shape == ref.shape
    assert np.array_equal(loop[:, :3], ref[:, :3]), f"max |difference| {np.abs(loop - ref)[:, :3].max():.3g}"
    # the controller's output after its step from t_k is the run's V_f, V_b of sample k
    assert np.array_equal(loop[1:, 3:], ref[:-1, 3:])
    assert (loop[0, 3:] == load_scenario(spec, changes).controller.design_parameters.u0).all()
    undelayed = heli3dof.run(spec, set=changes)
    assert np.abs(undelayed["elevation"] - ref[:, 0]).max() > 1e-5


@pytest.mark.parametrize("case", ["paper-exact", "state-space"])
def test_the_fmi3_controller_is_the_run_with_one_sample_of_delay(case: str, tmp_path: Path) -> None:
    """The FMI 3.0 FMU of the same export with the FMI 3.0 plant: bitwise the run (FMI 3 plant)."""
    from fmpy.validation import validate_fmu

    spec, changes = CASES[case]
    scenario = load_scenario(spec, changes)
    fmu = export_controller(scenario, tmp_path / "fmi3.fmu", [host()], version=3)
    assert validate_fmu(str(fmu)) == []
    loop = parallel_loop(scenario, fmu, tmp_path)
    ref = reference(spec, {**changes, "plant.fmu": "builtin-fmi3"})
    assert np.array_equal(loop[:, :3], ref[:, :3]) and np.array_equal(loop[1:, 3:], ref[:-1, 3:])


def test_the_fmus_parameters_are_the_compiled_map(exported: dict[str, Path]) -> None:
    """F's start values are the orchestrator's compiled map bit for bit (the FMU holds the map,
    not a recomposition of the design's matrices); the default experiment is the scenario's."""
    spec, changes = CASES["paper-exact"]
    compiled = compile_loop(build_loop(load_scenario(spec, changes)))
    md = read_model_description(str(exported["paper-exact"]))
    start = {v.name: v.start for v in md.modelVariables}
    F = [[float(start[name]) for name in sorted((n for n in start if n.startswith(f"F.{row}.")),
                                               key=lambda n: next(v.valueReference for v in md.modelVariables
                                                                  if v.name == n))]
         for row in ("eps_hat", "rho_hat", "lam_hat", "eps_dot_hat", "rho_dot_hat", "lam_dot_hat", "w_d_hat",
                     "g_eps", "g_lam", "cmd_f", "cmd_b")]
    assert np.array_equal(np.array(F), compiled.F)
    assert (md.defaultExperiment.stopTime, md.defaultExperiment.stepSize) == ("8.0", "0.001")
    assert float(start["u0"]) == compiled.u0 and float(start["V_max"]) == compiled.v_max
    with zipfile.ZipFile(exported["paper-exact"]) as z:
        table = z.read("resources/signals.csv").decode().splitlines()
    assert table == ["time,w_d,w_p,w_t,r_eps,r_lam,V_f_exc,V_b_exc", "0.0,0.0,0.0,0.0,0.0,0.0,0.0,0.0",
                     "5.0,0.647,0.0,0.0,0.0,0.0,0.0,0.0"]


def test_fmpy_validates_the_controller_fmu(exported: dict[str, Path]) -> None:
    from fmpy.validation import validate_fmu

    for case in ("paper-exact", "derivative-filter", "state-space"):
        assert validate_fmu(str(exported[case])) == [], case


# ---- the closed-loop SSP -----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ssps(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("ssp")
    cases = ("paper-exact", "mismatch", "state-space", "exact-sensors", "tracking", "tracking-mismatch")
    return {case: export_closed_loop(load_scenario(CASES[case][0], CASES[case][1]), out / f"{case}.ssp",
                                     [host()]) for case in cases}


def test_every_connection_joins_two_elements(ssps: dict[str, Path]) -> None:
    """libcosim's parser needs startElement and endElement on every connection; the default
    experiment carries the stop time and, for libcosim, the sample time; fmpy's reader validates it."""
    from fmpy.ssp.ssd import read_ssd

    with zipfile.ZipFile(ssps["paper-exact"]) as z:
        ssd = z.read("SystemStructure.ssd").decode()
        names = set(z.namelist())
    connections = re.findall(r"<ssd:Connection [^>]*/>", ssd)
    assert len(connections) == 8
    assert all("startElement=" in c and "endElement=" in c for c in connections)
    assert 'stopTime="8.0"' in ssd and 'baseStepSize="0.001"' in ssd
    assert {"resources/Heli3DoF.fmu", "resources/Heli3DoFController.fmu", "resources/plant.ssv",
            "resources/fmpy-parameters.ssv", "resources/design.ssv"} <= names
    system = read_ssd(str(ssps["paper-exact"])).system
    assert sorted(e.name for e in system.elements) == ["controller", "plant"]


def libcosim_run(ssp: Path, n: int) -> np.ndarray:
    from libcosimpy._internal import get_last_error_message
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.WARNING)
    execution = CosimExecution.from_ssp_file(ssp_path=str(ssp))
    observer = CosimObserver.create_last_value()
    assert execution.add_observer(observer=observer)
    index = {i.name.decode(): i.index for i in execution.slave_infos()}
    vr = {v.name.decode(): v.reference for v in execution.slave_variables(index["plant"])}
    refs = [vr[n] for n in ANGLES]
    rows = [observer.last_real_values(index["plant"], refs)]
    for _ in range(n):
        assert execution.step(1), get_last_error_message()
        rows.append(observer.last_real_values(index["plant"], refs))
    assert execution.status().current_time == n * 1_000_000
    return np.array(rows)


@pytest.mark.parametrize("case", ["paper-exact", "mismatch", "state-space", "tracking", "tracking-mismatch"])
def test_libcosim_runs_the_ssp_as_it_is(case: str, ssps: dict[str, Path],
                                        capfd: pytest.CaptureFixture[str]) -> None:
    """CosimExecution.from_ssp_file with the package's own step (1 ms) and parameter binding:
    elevation, pitch and travel within 1e-9 rad of the run with delay_samples = 1 over the whole
    run (measured: 3e-15 rad or less); the mismatch case shows that the plant's set was applied."""
    spec, changes = CASES[case]
    ref = reference(spec, changes)[:, :3]
    cosim = libcosim_run(ssps[case], len(ref) - 1)
    difference = np.abs(cosim - ref).max()
    with capfd.disabled():
        print(f"\n{case}: libcosim vs heli3dof run (delay 1): max |difference| {difference:.3g} rad")
    assert difference <= 1e-9
    if case == "mismatch":
        from heli3dof.output.ssp import read_ssv

        matched = reference("paper-exact", {"stop_time": 8.0})[:, :3]
        assert np.abs(cosim - matched).max() > 1e-3
        plant, design = (read_ssv(ssps[case], f"resources/{n}.ssv") for n in ("plant", "design"))
        assert (plant["K_t"], plant["M_w"], design["K_t"]) == (0.1, 1.9, load_parameter_set("nominal")["K_t"])
    log = capfd.readouterr()
    complaints = [line for line in (log.out + log.err).splitlines()
                  if re.search(r"\[(error|fatal)\]", line) and FMIL_FALSE_POSITIVE not in line]
    assert not complaints, "libcosim logged errors:\n" + "\n".join(complaints)


@pytest.mark.parametrize("case", ["paper-exact", "mismatch", "exact-sensors", "tracking"])
def test_fmpy_simulate_ssp(case: str, ssps: dict[str, Path], exported: dict[str, Path],
                           tmp_path: Path) -> None:
    """fmpy's simulate_ssp (with the package's prefixed parameter file: it does not read the SSD's
    bindings) is the parallel loop whose plant gets 0 V over the first step, bitwise: its master
    starts every connector at 0. That one step of 0 V instead of the hover voltage is an impulse
    of -4.2 V ms per motor: 3.2e-7 rad after one sample, about 1e-4 rad at 0.25 s with exact
    sensors (below 1e-6 rad after 5 s), decaying with the loop; the quantised loop does not see it
    until it passes half an encoder count, so it stays up to 8.1e-4 rad (paper-exact) and does not
    decay in the encoders' dead band. The bound held: within one encoder count (1.53e-3 rad) over
    the whole run; with the tracking servo, whose gains are many times the paper servo's, the
    count the impulse flips is answered during the manoeuvre and carried along it: within three
    counts (measured 3.4e-3 rad in the 8 s of manoeuvre-tracking, 1.2e-3 rad at its end)."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssv

    spec, changes = CASES[case]
    scenario = load_scenario(spec, changes)
    ssp = ssps[case]
    result = simulate_ssp(str(ssp), stop_time=scenario.stop_time, step_size=scenario.controller.sample_time,
                          parameter_set=read_ssv(str(ssp), resource="resources/fmpy-parameters.ssv"))
    angles = np.column_stack([result[f"plant.{n}"] for n in ANGLES])  # row k: after the step from t_k
    zero_first = parallel_loop(scenario, exported[case], tmp_path, first_volts=0.0)[1:, :3]
    assert np.array_equal(angles, zero_first)
    ref = reference(spec, changes)[1:, :3]
    difference = np.abs(angles - ref).max(axis=1)
    print(f"\n{case}: fmpy simulate_ssp vs heli3dof run (delay 1): max |difference| "
          f"{difference.max():.3g} rad, after 5 s {difference[5000:].max():.3g} rad")
    assert 1e-7 < difference.max() < (3 if case == "tracking" else 1) * COUNT
    if case == "exact-sensors":  # the first step's impulse, answered by the loop and decaying
        assert difference.max() < 2e-4 and difference[5000:].max() < 1e-6


# ---- what the FMU refuses -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def paper_fmus(exported: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """paper-exact's controller, FMI 2.0 and FMI 3.0."""
    spec, changes = CASES["paper-exact"]
    out = tmp_path_factory.mktemp("fmi3") / "c.fmu"
    fmi3 = export_controller(load_scenario(spec, changes), out, [host()], version=3)
    return {2: exported["paper-exact"], 3: fmi3}


def status_of(call: Any) -> int:
    from fmpy.fmi1 import FMICallException

    try:
        call()
    except FMICallException as exc:
        return int(exc.status)
    return 0


def state_bytes(s: Slave) -> bytes:
    f: Any = s.fmu
    if s.version == 2:
        state = f.getFMUstate()
        data, _ = f.serializeFMUstate(state), f.freeFMUstate(state)
    else:
        state = f.getFMUState()
        data, _ = f.serializeFMUState(state), f.freeFMUState(state)
    return bytes(data)


def opened(fmu: Path, tmp_path: Path, initialise: bool = True) -> Slave:
    s = Slave(fmu, "ctl", tmp_path)
    s.start()
    if initialise:
        s.fmu.exitInitializationMode()
    return s


def close(s: Slave) -> None:
    s.fmu.terminate()
    s.fmu.freeInstance()
    shutil.rmtree(s.folder, ignore_errors=True)


@pytest.mark.parametrize("fmi", [2, 3])
def test_a_step_that_is_not_a_multiple_of_the_sample_time_is_refused(paper_fmus: dict[int, Path], fmi: int,
                                                                     tmp_path: Path) -> None:
    ctl = opened(paper_fmus[fmi], tmp_path)
    ctl.set({"elevation": -0.01})
    before = state_bytes(ctl)
    for h in (0.0015, 0.0005, 1e-3 * (1 + 1e-6)):
        assert status_of(lambda h=h: ctl.fmu.doStep(0.0, h)) == 2  # Discard
        assert state_bytes(ctl) == before
    ctl.fmu.doStep(0.0, 0.003)  # three samples
    assert ctl.get(["time"]) == [0.003]
    close(ctl)


@pytest.mark.parametrize("fmi", [2, 3])
def test_set_values_are_checked_and_a_refused_call_takes_none(paper_fmus: dict[int, Path], fmi: int,
                                                              tmp_path: Path) -> None:
    s = opened(paper_fmus[fmi], tmp_path, initialise=False)
    before = state_bytes(s)
    for name, value in (("F.cmd_f.enc_eps", float("nan")), ("V_max", -1.0), ("sample_time", 0.0),
                        ("q_eps", float("inf")), ("x0.g_eps", 1e300), ("elevation", 1e5)):
        assert status_of(lambda n=name, v=value: s.set({"u0": 1.0, n: v})) == 2, name
        assert state_bytes(s) == before, name
    assert status_of(lambda: s.set_integer("quantised", 2)) == 2
    assert status_of(lambda: s.set({"V_f": 1.0})) == 3  # an output
    s.fmu.exitInitializationMode()
    assert status_of(lambda: s.set({"V_max": 10.0})) == 3  # fixed after initialisation
    close(s)


@pytest.mark.parametrize("fmi", [2, 3])
def test_state_save_restore_and_reset_repeat_bitwise(paper_fmus: dict[int, Path], fmi: int,
                                                     tmp_path: Path) -> None:
    """Get, serialise and restore the FMU state mid-run: the rerun is bitwise the same; after
    reset the run is bitwise a fresh one."""
    s = opened(paper_fmus[fmi], tmp_path)
    f: Any = s.fmu
    get, put, free = ((f.getFMUstate, f.setFMUstate, f.freeFMUstate) if fmi == 2 else
                      (f.getFMUState, f.setFMUState, f.freeFMUState))
    serialize, deserialize = ((f.serializeFMUstate, f.deSerializeFMUstate) if fmi == 2 else
                              (f.serializeFMUState, f.deserializeFMUState))

    def run(k0: int, n: int) -> list[list[float]]:
        out = []
        for k in range(k0, k0 + n):
            s.set({"elevation": -1e-3 * np.sin(k / 50), "pitch": 2e-3 * np.cos(k / 30), "travel": 1e-4 * k})
            f.doStep(k * 1e-3, 1e-3)
            out.append(s.get(["V_f", "V_b", "w_d_hat", "w_d"]))
        return out

    first = run(0, 300)
    state = get()
    data = serialize(state)
    after = run(300, 200)
    put(state)
    assert run(300, 200) == after
    restored = deserialize(data)
    put(restored)
    assert run(300, 200) == after
    free(state)
    free(restored)
    f.reset()
    if fmi == 2:
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
    else:
        f.enterInitializationMode(startTime=0.0)
    f.exitInitializationMode()
    assert run(0, 300) == first
    close(s)


def heli3dof_command(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "heli3dof", *args], capture_output=True, text=True, cwd=cwd)


@pytest.mark.parametrize(("args", "words"), [
    ([str(ROOT / "scenarios" / "controllers" / "pid.toml")], "'controller.type' has value 'python'"),
    (["paper-exact", "--set", "sensor.noise_std=1e-4"], "sensor.noise_std"),
])
def test_what_an_fmu_cannot_hold_is_refused_with_one_line(args: list[str], words: str,
                                                          tmp_path: Path) -> None:
    r = heli3dof_command("export-controller", *args, "--out", str(tmp_path), cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    line = r.stderr.strip()
    assert line.startswith("heli3dof: error:") and "\n" not in line and words in line, line
    assert not list(tmp_path.glob("*.fmu"))


def test_export_ssp_closed_loop_refusals(tmp_path: Path) -> None:
    fmi3 = heli3dof_command("export-ssp", "paper-exact", "--closed-loop", "--set", "plant.fmu=builtin-fmi3",
                            "--out", str(tmp_path / "x.ssp"), cwd=tmp_path)
    assert fmi3.returncode == 2 and "an FMI 2.0 plant FMU" in fmi3.stderr, fmi3.stderr
    plain = heli3dof_command("export-ssp", "nominal", "--set", "stop_time=2", "--out",
                             str(tmp_path / "y.ssp"), cwd=tmp_path)
    assert plain.returncode == 2 and "--set with --closed-loop only" in plain.stderr, plain.stderr
    assert not list(tmp_path.glob("*.ssp"))
