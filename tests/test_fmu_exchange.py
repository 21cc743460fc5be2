"""The plant FMU in other tools: libcosim (an independent importer, via libcosimpy), fmpy's rebuild
from `sources/`, fmpy's FMI 3 slave, and fmpy's `simulate_fmu` in Co-Simulation and Model Exchange.

Every comparison drives the FMUs with the same inputs on the same time grid, so the results are
expected to be bitwise equal where the same binary computes them (libcosim, FMI 2 vs FMI 3) and
equal to 1e-12 where a different build does (the rebuild from sources).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, platform, platform_tuple, read_model_description, simulate_fmu
from fmpy.build import build_platform_binary
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from .tools import need_program

NAMES = ["elevation", "pitch", "travel", "elevation_rate", "pitch_rate", "travel_rate"]
NOMINAL_U0 = 4.2038567  # paper Eq. (2) with the nominal set: (1.44*0.66 - 1.92*0.46)*9.81 / (2*0.1188*0.66)
ASYMMETRY = 0.05        # V: front up, back down, so that pitch and then travel move
NS = 1_000_000          # libcosim's step, 1 ms in nanoseconds

#: libcosim's one complaint about the model description. FMI Library (FMIL) wrongly demands a
#: start value for `time` (causality="independent"), which FMI 2.0 section 2.2.7 forbids:
#: fmi-library issue #21, fixed in fmi-library PR #129 (2024); the libcosim in libcosimpy 0.0.6
#: predates the fix. The FMU is right; the message is tolerated, any other error is not.
FMIL_FALSE_POSITIVE = "Start attribute is required for this causality, variability and initial combination"

Inputs = Callable[[int], dict[str, float]]


# ---- an open-loop run through fmpy's slave classes -----------------------------------------------

def libcosim_time(k: int) -> float:
    """libcosim's k-th communication point: integer nanoseconds converted to double seconds
    (cosim::to_double_time_point); its step sizes are differences of these."""
    return k * NS / 1e9


def run_slave(directory: str | Path, version: int, inputs: Inputs, n: int,
              time: Callable[[int], float] = libcosim_time, every: int = 1) -> np.ndarray:
    """n steps of an FMU2Slave/FMU3Slave on the grid time(k), inputs(k) set before step k (when
    they change); rows [t, outputs...] after every `every` steps."""
    directory = str(directory)
    md = read_model_description(directory)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave_class = FMU2Slave if version == 2 else FMU3Slave
    fmu = slave_class(guid=md.guid, unzipDirectory=directory,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="fmpy")
    set_real = fmu.setReal if version == 2 else fmu.setFloat64
    get_real = fmu.getReal if version == 2 else fmu.getFloat64
    outputs = [vr[name] for name in NAMES]
    fmu.instantiate()
    try:
        if version == 2:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
        else:
            fmu.enterInitializationMode(startTime=0.0)
        applied: dict[str, float] = {}

        def apply(k: int) -> None:
            changed = {name: value for name, value in inputs(k).items() if applied.get(name) != value}
            if changed:
                set_real([vr[name] for name in changed], list(changed.values()))
                applied.update(changed)

        apply(0)
        fmu.exitInitializationMode()
        rows = []
        for k in range(n):
            apply(k)
            t = time(k)
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=time(k + 1) - t)
            if (k + 1) % every == 0:
                rows.append([time(k + 1), *get_real(outputs)])
        fmu.terminate()
    finally:
        fmu.freeInstance()
    return np.array(rows)


def first_difference(a: np.ndarray, b: np.ndarray) -> str:
    """Where two result arrays first differ, for assertion messages."""
    if a.shape != b.shape:
        return f"shapes differ: {a.shape} vs {b.shape}"
    bad = np.argwhere(a != b)
    if not len(bad):
        return "equal"
    i, j = bad[0]
    name = (["time", *NAMES])[j]
    return (f"{len(bad)} values differ, first at row {i} ({name}): {a[i, j]!r} vs {b[i, j]!r}; "
            f"max |difference| {np.max(np.abs(a - b)):.3g}")


@pytest.fixture(scope="module")
def u0(fmus: dict[int, str]) -> float:
    """The hover voltage, read from the FMU's calculatedParameter `u0` with fmpy."""
    md = read_model_description(fmus[2])
    vr = {v.name: v.valueReference for v in md.modelVariables}
    directory = extract(fmus[2])
    try:
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=directory,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="u0")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        value = fmu.getReal([vr["u0"]])[0]
        fmu.exitInitializationMode()
        fmu.terminate()
        fmu.freeInstance()
    finally:
        shutil.rmtree(directory, ignore_errors=True)
    assert value == pytest.approx(NOMINAL_U0, rel=1e-7)
    return float(value)


@pytest.fixture(scope="module")
def extracted(fmus: dict[int, str], tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """Each FMU extracted once for this module."""
    out = tmp_path_factory.mktemp("fmus")
    return {v: Path(extract(fmus[v], str(out / f"fmi{v}"))) for v in (2, 3)}


def step_inputs(u0: float, n: int) -> Inputs:
    """Asymmetric voltages, and at half time a wind torque and a pitch disturbance."""
    def inputs(k: int) -> dict[str, float]:
        late = k >= n // 2
        return {"V_f": u0 + ASYMMETRY, "V_b": u0 - ASYMMETRY,
                "w_d": 0.3 if late else 0.0, "w_p": -0.01 if late else 0.0}
    return inputs


# ---- libcosim ------------------------------------------------------------------------------------

def test_libcosim_matches_fmpy_bitwise(fmus: dict[int, str], u0: float, extracted: dict[int, Path],
                                       capfd: pytest.CaptureFixture[str]) -> None:
    """libcosim loads the FMI 2 FMU and steps it 2 s at 1 ms, with the inputs set as initial
    values and changed at 1 s by its override manipulator; every 0.1 s its last-value observer's
    outputs equal fmpy's FMU2Slave on the same time grid, bitwise."""
    from libcosimpy._internal import get_last_error_message
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    n, every = 2000, 100
    inputs = step_inputs(u0, n)
    md = read_model_description(fmus[2])
    vr = {v.name: v.valueReference for v in md.modelVariables}

    log_output_level(CosimLogLevel.WARNING)
    execution = CosimExecution.from_step_size(step_size=NS)
    slave = CosimLocalSlave(fmu_path=str(fmus[2]), instance_name="plant")
    index = execution.add_local_slave(local_slave=slave)
    assert index >= 0, f"libcosim refused the FMU: {get_last_error_message()}"
    observer = CosimObserver.create_last_value()
    manipulator = CosimManipulator.create_override()
    assert execution.add_observer(observer=observer)
    assert execution.add_manipulator(manipulator=manipulator)
    for name, value in inputs(0).items():
        assert execution.real_initial_value(index, vr[name], value), get_last_error_message()

    rows = []
    for block in range(n // every):
        if block * every == n // 2:
            late = inputs(n // 2)
            assert manipulator.slave_real_values(index, [vr[k] for k in late], list(late.values()))
        assert execution.step(every), f"libcosim failed at block {block}: {get_last_error_message()}"
        rows.append(observer.last_real_values(index, [vr["time"], *(vr[name] for name in NAMES)]))
    status = execution.status()
    del execution, slave
    cosim = np.array(rows)

    reference = run_slave(extracted[2], 2, inputs, n, every=every)
    assert status.current_time == n * NS
    assert np.array_equal(cosim, reference), first_difference(cosim, reference)
    # something moved: pitch from the asymmetry (then back, from w_p), travel from the pitch,
    # elevation down from the wind torque
    assert cosim[9, 2] > 0.02 and cosim[-1, 3] < -0.01 and cosim[-1, 1] < -0.1

    # libcosim's log: nothing wrong but FMIL's known false positive (see FMIL_FALSE_POSITIVE)
    log = capfd.readouterr()
    complaints = [line for line in (log.out + log.err).splitlines()
                  if re.search(r"\[(error|fatal)\]", line) and FMIL_FALSE_POSITIVE not in line]
    assert not complaints, "libcosim logged errors:\n" + "\n".join(complaints)


# ---- rebuild from sources/ -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def rebuilt(fmus: dict[int, str], tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """Each FMU extracted without its binaries/ and rebuilt by fmpy from sources/ (all warnings on)."""
    out = tmp_path_factory.mktemp("rebuilt")
    folders = {}
    for version in (2, 3):
        folder = out / f"fmi{version}"
        extract(fmus[version], str(folder))
        shutil.rmtree(folder / "binaries")
        build = out / f"build{version}"
        build.mkdir()
        build_platform_binary(folder.resolve(), build_dir=build.resolve(), all_warnings=True)
        assert list((folder / "binaries").rglob("*.so")), f"no binary after rebuilding FMI {version}"
        folders[version] = folder
    return folders


def test_rebuilt_from_sources_matches_original(rebuilt: dict[int, Path], extracted: dict[int, Path],
                                               u0: float, version: int) -> None:
    """The binary fmpy builds from sources/ gives the original's results (1 s at 1 ms, with input
    changes) to 1e-12 rad; with the same compiler and -O3 they are in fact bitwise equal."""
    n = 1000
    inputs = step_inputs(u0, n)
    original = run_slave(extracted[version], version, inputs, n)
    again = run_slave(rebuilt[version], version, inputs, n)
    assert np.max(np.abs(again - original)) <= 1e-12, first_difference(again, original)


def needed_libraries(folder: Path) -> list[str]:
    """The DT_NEEDED entries of the FMU binary in an extracted folder (readelf, from binutils)."""
    readelf = need_program("readelf", "binutils")
    # the host's binary (the FMU also carries other platforms')
    (library,) = [p for p in (folder / "binaries").rglob("*.so")
                  if p.parent.name in (platform, platform_tuple)]
    result = subprocess.run([readelf, "-d", str(library)], capture_output=True, text=True, check=True)
    return re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", result.stdout)


def test_original_binary_links_libm(extracted: dict[int, Path], version: int) -> None:
    """Our build links the maths library, so any C importer can dlopen() the binary."""
    assert any(name.startswith("libm.so") for name in needed_libraries(extracted[version]))


@pytest.mark.xfail(strict=True, reason=(
    "fmpy 0.3.32's c-code/CMakeLists.txt does not link libm: the rebuilt binary has undefined cos/sincos "
    "and no DT_NEEDED libm.so.6. It works in Python (the interpreter has libm loaded), but a C importer "
    "without libm gets 'undefined symbol: sincos' from dlopen(). Workaround: build_platform_binary(..., "
    "cmake_options={'CMAKE_C_STANDARD_LIBRARIES:STRING': '-lm'}) (test below)."))
def test_rebuilt_binary_links_libm(rebuilt: dict[int, Path], version: int) -> None:
    assert any(name.startswith("libm.so") for name in needed_libraries(rebuilt[version]))


def test_rebuild_with_libm_is_self_contained(fmus: dict[int, str], extracted: dict[int, Path], u0: float,
                                             tmp_path: Path) -> None:
    """With the libm workaround the rebuilt FMI 2 binary names libm and still gives the original's
    results."""
    folder = tmp_path / "fmu"
    extract(fmus[2], str(folder))
    shutil.rmtree(folder / "binaries")
    (tmp_path / "build").mkdir()
    build_platform_binary(folder.resolve(), build_dir=(tmp_path / "build").resolve(),
                          cmake_options={"CMAKE_C_STANDARD_LIBRARIES:STRING": "-lm"})
    assert any(name.startswith("libm.so") for name in needed_libraries(folder))
    inputs = step_inputs(u0, 200)
    again, original = run_slave(folder, 2, inputs, 200), run_slave(extracted[2], 2, inputs, 200)
    assert np.max(np.abs(again - original)) <= 1e-12, first_difference(again, original)


# ---- FMI 3 through fmpy's FMU3Slave --------------------------------------------------------------

def test_fmi3_equals_fmi2_bitwise(extracted: dict[int, Path], u0: float) -> None:
    """FMU3Slave (instantiate, enter/exit initialisation, doStep, getFloat64, terminate, free) and
    FMU2Slave on the same inputs and grid: the same numbers, bit for bit, over 2 s."""
    n = 2000
    inputs = step_inputs(u0, n)
    fmi2 = run_slave(extracted[2], 2, inputs, n)
    fmi3 = run_slave(extracted[3], 3, inputs, n)
    assert np.array_equal(fmi3, fmi2), first_difference(fmi3, fmi2)
    assert np.all(np.isfinite(fmi3))


def test_variable_step_sizes_agree(extracted: dict[int, Path], u0: float) -> None:
    """A varying communication step (1, 2.5, 4 and 0.7 ms) gives the same bits in both versions,
    and stays within 1e-12 of the uniform 1 ms run (its RK4 substeps differ, so not bitwise)."""
    steps = [1e-3, 2.5e-3, 4e-3, 7e-4]
    grid = np.concatenate([[0.0], np.cumsum([steps[k % 4] for k in range(400)])])

    def inputs(k: int) -> dict[str, float]:
        return {"V_f": u0 + ASYMMETRY, "V_b": u0 - ASYMMETRY}

    fmi2 = run_slave(extracted[2], 2, inputs, 400, time=lambda k: float(grid[k]))
    fmi3 = run_slave(extracted[3], 3, inputs, 400, time=lambda k: float(grid[k]))
    assert np.array_equal(fmi3, fmi2), first_difference(fmi3, fmi2)
    uniform = run_slave(extracted[2], 2, inputs, round(grid[-1] / 1e-3), time=lambda k: k * 1e-3)
    assert fmi2[-1, 0] == pytest.approx(uniform[-1, 0], abs=1e-12)
    assert np.max(np.abs(fmi2[-1, 1:] - uniform[-1, 1:])) < 1e-12


# ---- fmpy.simulate_fmu ---------------------------------------------------------------------------

def input_table(voltages: dict[str, float], stop: float) -> np.ndarray:
    """A constant input table for simulate_fmu: the given voltages, zero disturbance torques."""
    values = {**voltages, "w_d": 0.0, "w_p": 0.0, "w_t": 0.0}
    rows = [(0.0, *values.values()), (stop, *values.values())]
    return np.array(rows, dtype=[("time", np.float64)] + [(name, np.float64) for name in values])


@pytest.mark.parametrize("fmi_type", ["CoSimulation", "ModelExchange"])
def test_simulate_fmu_hover_and_lift(fmus: dict[int, str], u0: float, version: int, fmi_type: str) -> None:
    """fmpy's own simulation loop, with an input table: at V_f = V_b = u0 the helicopter hovers
    (all angles stay ~0 for 2 s); 0.5 V more per motor lifts it as the equations say,
    eps(t) ~ (2 K_t L_a dV / J_e) t^2 / 2 for small angles, in CS (RK4) and ME (CVode) alike."""
    stop = 2.0
    options = {"fmi_type": fmi_type, "stop_time": stop, "output_interval": 0.01,
               "output": NAMES + ["V_f_applied"]}
    if fmi_type == "ModelExchange":
        options["relative_tolerance"] = 1e-10
    hover = simulate_fmu(fmus[version], input=input_table({"V_f": u0, "V_b": u0}, stop), **options)
    assert hover["time"][-1] == pytest.approx(stop)
    for name in NAMES:
        assert np.all(np.isfinite(hover[name])), name
        assert np.max(np.abs(hover[name])) < 1e-9, f"{name} drifts at hover: {np.max(np.abs(hover[name]))}"
    assert np.all(hover["V_f_applied"] == u0)

    dV, t_check = 0.5, 1.0
    lift = simulate_fmu(fmus[version], input=input_table({"V_f": u0 + dV, "V_b": u0 + dV}, stop), **options)
    k = int(np.argmin(np.abs(lift["time"] - t_check)))
    J_e = 1.44 * 0.66**2 + 1.92 * 0.46**2
    expected = 2 * 0.1188 * 0.66 * dV / J_e * lift["time"][k] ** 2 / 2
    assert lift["elevation"][k] == pytest.approx(expected, rel=0.01)  # cos(eps) ~ 1 at 0.04 rad
    assert np.all(np.diff(lift["elevation"]) > 0)
    assert np.max(np.abs(lift["pitch"])) < 1e-9 and np.max(np.abs(lift["travel"])) < 1e-9


def test_simulate_fmu_cs_and_me_agree(fmus: dict[int, str], u0: float, version: int) -> None:
    """The same asymmetric run in CS (the FMU's RK4 at 1 ms) and in ME (fmpy's CVode at rtol 1e-10):
    the two integrations of the same equations agree to 1e-8 rad over 2 s."""
    stop = 2.0
    table = input_table({"V_f": u0 + ASYMMETRY, "V_b": u0 - ASYMMETRY}, stop)
    cs = simulate_fmu(fmus[version], fmi_type="CoSimulation", input=table, stop_time=stop,
                      output_interval=0.01, output=NAMES)
    me = simulate_fmu(fmus[version], fmi_type="ModelExchange", input=table, stop_time=stop,
                      output_interval=0.01, output=NAMES, relative_tolerance=1e-10)
    assert np.allclose(cs["time"], me["time"], rtol=0, atol=1e-12)
    for name in ["elevation", "pitch", "travel"]:
        assert np.max(np.abs(cs[name] - me[name])) < 1e-8, name
    assert abs(cs["pitch"][-1]) > 0.05
