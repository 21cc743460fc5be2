"""The FMU's interface: valid model descriptions that agree with the variable table, the
binary and the contract; a ModelStructure whose dependencies are true."""

from __future__ import annotations

import ctypes
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from heli3dof.model.params import load_parameter_set
from heli3dof.model.variables import INPUT_UNITS, OUTPUT_UNITS, load_table

from .fmu_harness import Harness


def test_fmpy_validate_finds_no_problem(fmus: dict[int, str], version: int) -> None:
    assert validate_fmu(fmus[version]) == []


def test_model_description_is_the_variable_table(fmus: dict[int, str], version: int) -> None:
    md = read_model_description(fmus[version])
    nominal = load_parameter_set("nominal")
    table = load_table()
    got = {v.name: v for v in md.modelVariables}
    assert list(got) == [v.name for v in table]
    for row in table:
        v = got[row.name]
        assert (v.valueReference, v.causality, v.variability) == (row.vr, row.causality, row.variability)
        assert v.unit == row.unit
        assert v.description == row.description
        if row.name in ("V_f", "V_b") and row.start is None:  # the nominal set's hover voltage
            assert float(v.start) == pytest.approx(hover(nominal.values), rel=1e-14)
            continue
        expected = row.start if row.start is not None else (
            nominal[row.name] if row.causality == "parameter" else None)
        assert (None if v.start is None else float(v.start)) == expected


def hover(p: dict[str, float]) -> float:
    """Paper Eq. (2): the voltage per motor whose thrust holds the arm level, V."""
    torque = (p["M_f"] + p["M_b"]) * p["g"] * p["L_a"] - p["M_w"] * p["g"] * p["L_w"]
    return torque / (2.0 * p["K_t"] * p["L_a"])


def test_untouched_inputs_hold_the_arm_level(fmus: dict[int, str], version: int) -> None:
    """An importer that sets no input (fmpy's simulate_fmu, a colleague's first try) sees the arm
    hover at its start for the default 10 s, not fall onto its stop."""
    from fmpy import simulate_fmu

    result = simulate_fmu(fmus[version], output=["elevation", "pitch", "V_f_applied", "V_b_applied"])
    assert result["time"][-1] == pytest.approx(10.0)
    assert np.max(np.abs(result["elevation"])) < 1e-9 and np.max(np.abs(result["pitch"])) < 1e-9
    assert result["V_f_applied"][0] == result["V_b_applied"][0] > 0.0


def test_contract_signals_and_units(fmus: dict[int, str], version: int) -> None:
    md = read_model_description(fmus[version])
    got = {v.name: v for v in md.modelVariables}
    for name, unit in {**INPUT_UNITS, **OUTPUT_UNITS}.items():
        assert got[name].unit == unit
    assert {n for n, v in got.items() if v.causality == "input"} == set(INPUT_UNITS)
    assert set(OUTPUT_UNITS) <= {n for n, v in got.items() if v.causality == "output"}
    for name in ["g", "K_t", "M_f", "M_b", "M_w", "L_a", "L_h", "L_w", "V_max", "tau_m", "b_e", "b_p",
                 "b_t", "model", "eps0", "rho0", "lambda0"]:
        assert got[name].causality == "parameter"


def test_binary_defaults_equal_model_description(open_plant, fmus: dict[int, str], version: int) -> None:
    """Every variable can be read from the binary; parameters and inputs hold the start values
    of the model description (the generated header and the XML agree)."""
    h = open_plant(version)
    h.initialize()
    md = read_model_description(fmus[version])
    for v in md.modelVariables:
        if v.type in ("Integer", "Int32"):
            value = (h.fmu.getInteger if version == 2 else h.fmu.getInt32)([v.valueReference])[0]
        else:
            value = h.get([v.name])[0]
        assert np.isfinite(value), v.name
        if v.start is not None:
            assert value == float(v.start), v.name


def test_fmu_carries_sources_docs_and_experiment(fmus: dict[int, str], version: int) -> None:
    with zipfile.ZipFile(fmus[version]) as z:
        names = set(z.namelist())
        html = z.read("documentation/index.html").decode()
    for f in ["model.c", "model.h", "plant.c", "plant.h", "variables.h", f"fmi{version}.c"]:
        assert f"sources/{f}" in names
    assert ("sources/buildDescription.xml" in names) == (version == 3)
    assert "J_e" in html and "elevation_rate" in html and "{{" not in html
    md = read_model_description(fmus[version])
    assert md.defaultExperiment.stopTime == "10" and md.defaultExperiment.stepSize == "0.001"
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert md.modelExchange is not None


def _derivatives(h: Harness, x: np.ndarray, u: dict[str, float]) -> np.ndarray:
    ptr = ctypes.POINTER(ctypes.c_double)
    h.set(u)
    xs = np.ascontiguousarray(x, dtype=float)
    dx = np.zeros(8)
    if h.version == 2:
        h.fmu.setContinuousStates(xs.ctypes.data_as(ptr), 8)
        h.fmu.getDerivatives(dx.ctypes.data_as(ptr), 8)
    else:
        h.fmu.setContinuousStates(xs.ctypes.data_as(ptr), 8)
        h.fmu.getContinuousStateDerivatives(dx.ctypes.data_as(ptr), 8)
    return dx


@pytest.mark.parametrize("start", [{"tau_m": 0.0}, {"tau_m": 0.05, "M_f": 0.8, "b_e": 0.2},
                                   {"model": 0, "tau_m": 0.05, "b_t": 0.1}])
def test_declared_dependencies_are_true(open_plant, fmus: dict[int, str], version: int, start) -> None:  # noqa: ANN001
    """Perturbing a state or input changes only derivatives that declare it as a dependency,
    and the continuous states are ordered as the ModelStructure says."""
    md = read_model_description(fmus[version])
    h = open_plant(version, "me")
    init = {"eps0": 0.1, "rho0": -0.2, "lambda0": 0.3, "eps_dot0": 0.4, "rho_dot0": 0.5, "lambda_dot0": 0.6}
    h.initialize({**start, **init, "V_f": 4.0, "V_b": 4.4, "w_d": 0.1})
    x = np.zeros(8)
    ptr = ctypes.POINTER(ctypes.c_double)
    h.fmu.getContinuousStates(x.ctypes.data_as(ptr), 8)
    states = [d.variable.derivative for d in md.derivatives]
    assert [s.name for s in states[:6]] == ["elevation", "pitch", "travel", "elevation_rate", "pitch_rate",
                                             "travel_rate"]
    assert list(x[:6]) == list(init.values())
    h.fmu.enterContinuousTimeMode()
    u = {"V_f": 4.0, "V_b": 4.4, "w_d": 0.1, "w_p": 0.01, "w_t": 0.02}
    x = x + np.array([0.1, 0.2, 0.1, 0.1, 0.1, 0.1, 0.5, 0.4])
    base = _derivatives(h, x, u)
    knowns = [(s.name, i, None) for i, s in enumerate(states)] + [(n, None, n) for n in u]
    for name, index, input_name in knowns:
        x2, u2 = x.copy(), dict(u)
        if index is not None:
            x2[index] += 1e-3
        else:
            u2[input_name] += 1e-3
        changed = np.nonzero(_derivatives(h, x2, u2) != base)[0]
        for j in changed:
            declared = {v.name for v in md.derivatives[j].dependencies}
            assert name in declared, f"d{states[j].name}/dt depends on {name} but does not declare it"
