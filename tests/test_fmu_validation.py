"""The FMU refuses nonsense instead of returning it (issue 10, items 1-4 and 6 here; 5 and 7,
the snapshot payloads and pointers, in test_fmu_fuzz.py): the ranges of the variable table are one
fact in the table, the model descriptions, the generated header and the binary; steps that would
never end, that overflow or that do not move the time are refused without effect; values out of
range and derived quantities that are not finite are refused with a message naming them.

A value outside its range is refused with Discard (FMI 3 names "min/max violation" as its use:
the call did nothing, the simulation may go on), illegal calls and arguments with Error."""

from __future__ import annotations

import ctypes
import dataclasses
import math
import re
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description

from heli3dof.errors import FMUError
from heli3dof.fmu.build import Model, check_ranges, load_model
from heli3dof.model.variables import load_table

from .fmu_harness import DISCARD, ERROR, OK

STATES = ["elevation", "pitch", "travel", "elevation_rate", "pitch_rate", "travel_rate"]
#: the documented substep limit (plant.h PLANT_MAX_SUBSTEPS, README)
MAX_SUBSTEPS = 1_000_000
RANGED = [v for v in load_table() if v.causality in ("input", "parameter")]
LOWER_STOPS, UPPER_STOPS = ("eps_min", "rho_min"), ("eps_max", "rho_max")
#: the stops out of reach (+-1000 rad is "no stop", docs/plant-model.md)
NO_STOPS = {"eps_min": -1000.0, "eps_max": 1000.0, "rho_min": -1000.0, "rho_max": 1000.0}


# ---- one source of truth for the ranges --------------------------------------------------------

def test_every_input_and_parameter_has_a_range_holding_its_start() -> None:
    check_ranges(load_model())
    assert RANGED and all(v.min is not None and v.max is not None and v.min < v.max for v in RANGED)


def test_a_missing_range_or_a_start_outside_it_is_refused_at_build() -> None:
    model = load_model()
    rows = list(model.variables)
    i = next(i for i, v in enumerate(rows) if v.name == "K_t")
    no_range = [*rows[:i], dataclasses.replace(rows[i], max=None), *rows[i + 1:]]
    with pytest.raises(FMUError, match="parameter K_t has no min/max"):
        check_ranges(Model(tuple(no_range), model.token))
    outside = [*rows[:i], dataclasses.replace(rows[i], start=1e3), *rows[i + 1:]]
    with pytest.raises(FMUError, match=r"K_t starts at 1000.0, outside its range \[1e-06, 100.0\]"):
        check_ranges(Model(tuple(outside), model.token))


def test_ranges_agree_in_table_model_descriptions_and_header(fmus: dict[int, str], version: int) -> None:
    md = {v.name: v for v in read_model_description(fmus[version]).modelVariables}
    with zipfile.ZipFile(fmus[version]) as z:
        header = z.read("sources/variables.h").decode()
    in_header = {int(vr): (float(lo), float(hi)) for vr, lo, hi in
                 re.findall(r"case (\d+): \*min = ([^;]+); \*max = ([^;]+); return 1;", header)}
    table = {v.vr: (float(v.min), float(v.max)) for v in load_table() if v.min is not None}
    assert in_header == table
    for v in load_table():
        if v.min is not None:
            assert (float(md[v.name].min), float(md[v.name].max)) == (v.min, v.max), v.name


@pytest.mark.parametrize("row", RANGED, ids=[v.name for v in RANGED])
def test_the_binary_takes_the_bounds_and_refuses_beyond(open_plant, version: int, row) -> None:  # noqa: ANN001
    """Each bound itself is accepted; the next double beyond it is refused with a message naming
    the variable and the range, and the value is not taken."""
    below, above = math.nextafter(row.min, -math.inf), math.nextafter(row.max, math.inf)
    for bound, beyond in [(row.min, below), (row.max, above)]:
        if row.type == "integer":
            beyond = bound + (1 if bound == row.max else -1)
        h = open_plant(version)
        if row.causality == "input":
            h.initialize()
        assert h.status_of(lambda h=h, b=bound: h.set({row.name: b})) == OK, h.messages
        assert h.status_of(lambda h=h, b=beyond: h.set({row.name: b})) == DISCARD
        message = h.errors()[-1]
        assert row.name in message, message
        if row.type == "real" and row.name != "tau_m":
            assert f"[{row.min:g}, {row.max:g}]" in message, message
        if (row.name, bound) in ((n, row.max) for n in LOWER_STOPS) or \
                (row.name, bound) in ((n, row.min) for n in UPPER_STOPS):
            # a lower stop at the top of its range cannot lie below its upper stop: refused at the
            # end of initialisation (the rules between parameters), naming value and partner
            with pytest.raises(Exception):  # noqa: B017 - fmpy raises its FMICallException
                h.initialize()
            rule = "is refused: allowed is a number below"
            value = f"{row.name} = {bound:.17g}"
            words = f"{value} {rule}" if row.name in LOWER_STOPS else f"{rule} {value}"
            assert words in h.errors()[-1], h.errors()[-1]
            continue
        if row.causality == "parameter" and row.type == "real":
            h.initialize(dict(NO_STOPS) if row.name in ("eps0", "rho0") else None)
        if row.type == "real":
            assert h.get([row.name]) == [bound]


@pytest.mark.parametrize(("start", "words"), [
    ({"eps_min": 0.3, "eps_max": 0.2},
     "eps_min = 0.29999999999999999 is refused: allowed is a number below eps_max = 0.20000000000000001"),
    ({"rho_min": 0.5, "rho_max": 0.5}, "rho_min = 0.5 is refused: allowed is a number below rho_max = 0.5"),
    ({"rho0": 0.6}, "rho0 = 0.59999999999999998 is refused: allowed is a number in [rho_min, rho_max]"),
])
def test_the_rules_between_parameters_are_refused_at_initialisation(open_plant, version: int,
                                                                     start: dict[str, float],
                                                                     words: str) -> None:
    """Stops in order and initial angles within them: each value may be set alone (in any order),
    the end of initialisation refuses an inconsistent set naming value and rule, and takes nothing."""
    h = open_plant(version)
    with pytest.raises(Exception):  # noqa: B017 - fmpy raises its FMICallException
        h.initialize(start)
    assert words in h.errors()[-1], h.errors()[-1]


# ---- items 1 and 2: steps that never end or overflow ------------------------------------------

def test_a_step_needing_too_many_substeps_is_discarded_without_effect(open_plant, version: int) -> None:
    h = open_plant(version)
    h.initialize({"V_f": 4.5, "V_b": 4.0})
    h.do_step(0.0, 0.01)
    before = h.get(["time", *STATES])
    for step in (1e10, 1e17, 1e3 * (1 + 1e-6)):  # 1e13, 1e20 and just over 1e6 substeps of 1 ms
        assert h.status_of(lambda s=step: h.do_step(0.01, s)) == DISCARD
        assert h.get(["time", *STATES]) == before
    message = h.errors()[-1]
    assert "step_size = 0.001" in message and f"limit of {MAX_SUBSTEPS}" in message, message
    assert "larger step_size" in message and "at most 1000 s" in message, message
    h.do_step(0.01, 100.0)  # 1e5 substeps: taken
    assert h.get(["time"]) == [100.01]


def test_the_smallest_step_size_with_a_long_step_is_discarded(open_plant, version: int) -> None:
    h = open_plant(version)
    assert h.status_of(lambda: h.set({"step_size": 1e-9})) == DISCARD
    assert "step_size" in h.errors()[-1] and "[1e-06, 1]" in h.errors()[-1]
    h.initialize({"step_size": 1e-6})
    assert h.status_of(lambda: h.do_step(0.0, 0.01)) == OK  # 1e4 substeps
    assert h.status_of(lambda: h.do_step(0.01, 10.0)) == DISCARD  # 1e7
    assert h.get(["time"]) == [0.01]


def test_a_step_whose_end_is_not_a_double_is_refused(open_plant, version: int) -> None:
    h = open_plant(version)
    h.initialize(start_time=1e308)
    before = h.get(["time", *STATES])
    assert h.status_of(lambda: h.do_step(1e308, 1e308)) == ERROR
    assert "not a representable time" in h.errors()[-1], h.messages
    assert h.get(["time", *STATES]) == before


def test_the_linear_model_takes_a_huge_step_exactly(open_plant, version: int) -> None:
    """No substeps there (the matrix exponential): a long step is fine and its result finite."""
    h = open_plant(version)
    h.initialize({"model": 0, "b_e": 0.1, "b_p": 0.1, "b_t": 0.1})
    h.do_step(0.0, 1e6)
    assert h.get(["time"]) == [1e6] and all(map(math.isfinite, h.get(STATES)))


def test_a_linear_step_beyond_the_matrix_exponential_is_discarded(open_plant, version: int) -> None:
    """Found by the fuzzer: doStep(t, DBL_MAX) on the linear model returned OK with the state
    unchanged when every entry of F h stayed finite (the scaled matrix underflowed to zero, so
    Phi = I), and NaN (a divergence error) otherwise."""
    h = open_plant(version)
    h.initialize({"model": 0, "V_f": 4.5})
    h.do_step(0.0, 0.01)
    before = h.get(["time", *STATES])
    assert h.status_of(lambda: h.do_step(0.01, 1.7976931348623157e308)) == DISCARD
    assert "too long for the linear model" in h.errors()[-1]
    assert h.get(["time", *STATES]) == before


# ---- item 3: time that does not move -------------------------------------------------------------

@pytest.mark.parametrize("start,t,step",
                         [(1e20, 1e20, 1000.0), (-5.0, -5.0, 1e-300), (1.0, 1.0 - 5e-10, 1e-10)],
                         ids=["t+h==t", "tiny step", "end before the FMU's time"])
def test_a_step_that_does_not_advance_the_time_is_refused(open_plant, version: int, start: float, t: float,
                                                          step: float) -> None:
    h = open_plant(version)
    h.initialize({"step_size": 1.0}, start_time=start)
    before = h.get(["time", *STATES])
    for _ in range(2):  # and the same time is not accepted again either
        assert h.status_of(lambda: h.do_step(t, step)) == ERROR
        assert "does not advance the time" in h.errors()[-1], h.messages
    assert h.get(["time", *STATES]) == before
    h.do_step(start, 1e5 if start == 1e20 else 0.01)  # a step that moves it is taken (ulp(1e20) = 16384)
    assert h.get(["time"])[0] > start


def test_a_subnormal_step_is_refused(open_plant, version: int) -> None:
    """Found by the fuzzer: doStep(0, 5e-324) moved the time but left the state unchanged with OK
    (RK4's h/6 underflows to 0), even where h times the derivative is far from negligible. (The
    issue's FMI 3 doStep(-5, 5e-324), where t + h == t, is refused by the same rule.)"""
    h = open_plant(version)
    h.initialize({"eps_dot0": 1.0})
    for step in (5e-324, 1e-310, 9e-301):
        assert h.status_of(lambda s=step: h.do_step(0.0, s)) == ERROR
        assert "at least 1e-300 s" in h.errors()[-1], h.messages
    assert h.get(["time", "elevation"]) == [0.0, 0.0]
    h.do_step(0.0, 1e-300)
    assert h.get(["time", "elevation"]) == [1e-300, 1e-300]


# ---- item 4: values out of range and derived quantities ----------------------------------------

@pytest.mark.parametrize("name,value,allowed", [
    ("K_t", 5e-324, "[1e-06, 100]"), ("L_w", 1e300, "[0.0001, 100]"), ("L_a", 1e300, "[0.0001, 100]"),
    ("tau_m", 1e-300, "0 (no motor lag) or a number in [1e-06, 100]"), ("g", -9.81, "[0, 100]"),
    ("model", 2, "0 (linear) or 1 (nonlinear)")])
def test_a_parameter_out_of_range_is_refused_naming_value_and_range(open_plant, version: int, name: str,
                                                                    value: float, allowed: str) -> None:
    h = open_plant(version)
    assert h.status_of(lambda: h.set({name: value})) == DISCARD
    message = h.errors()[-1]
    assert name in message and allowed in message, message
    h.initialize()
    assert all(map(math.isfinite, h.get(["J_e", "J_p", "u0"])))


@pytest.mark.parametrize("name", ["V_f", "w_d", "w_p", "w_t"])
def test_a_huge_input_is_refused_in_step_mode(open_plant, version: int, name: str) -> None:
    h = open_plant(version)
    h.initialize({name: 1.0})
    assert h.status_of(lambda: h.set({name: 1e308})) == DISCARD
    assert f"Input {name} = 1e+308 is refused" in h.errors()[-1] and "[-10000, 10000]" in h.errors()[-1]
    assert h.get([name]) == [1.0]


def test_model_exchange_discards_a_non_finite_derivative(open_plant, version: int) -> None:
    """A huge but finite state (the importer's integrator ran away) gives no infinite derivative
    with OK: Discard, which asks the importer for a smaller step; a sane state works again."""
    h = open_plant(version, "me")
    h.initialize({"b_e": 100.0})  # friction torque b_e * elevation_rate overflows
    h.fmu.enterContinuousTimeMode()
    x = (ctypes.c_double * 8)(0.0, 0.0, 0.0, 1e308, 0.0, 0.0, 0.0, 0.0)
    dx = (ctypes.c_double * 8)()
    h.fmu.setContinuousStates(x, 8)
    get = h.fmu.getDerivatives if version == 2 else h.fmu.getContinuousStateDerivatives
    assert h.status_of(lambda: get(dx, 8)) == DISCARD
    assert "derivative" in h.errors()[-1]
    assert h.status_of(lambda: h.get(["elevation_accel"])) == DISCARD
    h.fmu.setContinuousStates((ctypes.c_double * 8)(), 8)
    get(dx, 8)
    assert np.all(np.isfinite(np.array(dx)))
