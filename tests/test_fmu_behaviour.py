"""The FMU as a careful FMI user expects it: bad input and bad call sequences give an error
status and a message naming the culprit; instances are independent; reset and FMU state
restore runs bitwise."""

from __future__ import annotations

import ctypes
import math
import struct

import numpy as np
import pytest

from .fmu_harness import DISCARD, ERROR, MOTORS_OFF, OK

STATES = ["elevation", "pitch", "travel", "elevation_rate", "pitch_rate", "travel_rate"]
HOVER = {"V_f": 4.5, "V_b": 4.1, "w_d": 0.1}
NO_STOPS = {"eps_min": -1000.0, "eps_max": 1000.0, "rho_min": -1000.0, "rho_max": 1000.0}


def trajectory(h, steps: int = 300, t0: float = 0.0, dt: float = 0.01) -> np.ndarray:  # noqa: ANN001
    out = []
    for k in range(steps):
        h.set({"V_f": 4.5 + 0.3 * math.sin(0.01 * k), "V_b": 4.1})
        h.do_step(t0 + k * dt, dt)
        out.append(h.get(STATES))
    return np.array(out)


@pytest.mark.parametrize("name,value", [("V_f", math.nan), ("V_b", math.inf), ("w_d", -math.inf),
                                        ("w_p", math.nan), ("w_t", math.nan)])
def test_non_finite_input_is_refused_naming_it(open_plant, version: int, name: str, value: float) -> None:
    h = open_plant(version)
    h.initialize({name: 1.5})
    assert h.status_of(lambda: h.set({name: value})) == DISCARD
    assert any(name in m for m in h.errors()), h.messages
    assert h.get([name])[0] == 1.5  # the bad value was not taken


@pytest.mark.parametrize("name,value", [("M_f", 0.0), ("M_b", -1.0), ("M_w", -0.1), ("L_a", 0.0),
                                        ("L_h", -0.2), ("L_w", 0.0), ("K_t", 0.0), ("V_max", 0.0),
                                        ("V_max", -24.0), ("tau_m", -0.01), ("b_e", -1.0),
                                        ("step_size", 0.0), ("g", math.nan), ("eps0", math.inf)])
def test_invalid_parameter_is_refused_naming_it(open_plant, version: int, name: str, value: float) -> None:
    h = open_plant(version)
    assert h.status_of(lambda: h.set({name: value})) == DISCARD
    assert any(name in m for m in h.errors()), h.messages


@pytest.mark.parametrize("model", [2, -1, 7])
def test_unknown_model_is_refused(open_plant, version: int, model: int) -> None:
    h = open_plant(version)
    assert h.status_of(lambda: h.set({"model": model})) == DISCARD
    assert any("model" in m for m in h.errors())


def test_do_step_before_initialisation_is_an_error(open_plant, version: int) -> None:
    h = open_plant(version)
    assert h.status_of(lambda: h.do_step(0.0, 0.01)) == ERROR
    assert any("DoStep" in m and "Instantiated" in m for m in h.errors()), h.messages


def test_fixed_parameter_after_initialisation_is_an_error(open_plant, version: int) -> None:
    h = open_plant(version)
    h.initialize({"M_f": 0.7})
    assert h.status_of(lambda: h.set({"M_f": 0.8})) == ERROR
    assert any("M_f" in m and "fixed" in m for m in h.errors())
    assert h.get(["M_f"]) == [0.7]
    h.do_step(0.0, 0.01)  # the instance is still usable


def test_outputs_cannot_be_set(open_plant, version: int) -> None:
    h = open_plant(version)
    h.initialize()
    assert h.status_of(lambda: h.set({"elevation": 0.3})) == ERROR
    assert any("elevation" in m for m in h.errors())


def test_unknown_value_reference_is_an_error(open_plant, version: int) -> None:
    h = open_plant(version)
    h.initialize()
    get = h.fmu.getReal if version == 2 else h.fmu.getFloat64
    assert h.status_of(lambda: get([9999])) == ERROR
    assert any("9999" in m for m in h.errors())


def test_wrong_step_and_time_are_errors(open_plant, version: int) -> None:
    h = open_plant(version)
    h.initialize()
    for t, dt in [(0.0, 0.0), (0.0, -0.01), (0.5, 0.01), (0.0, math.nan)]:
        assert h.status_of(lambda t=t, dt=dt: h.do_step(t, dt)) == ERROR
    assert h.get(["time"]) == [0.0]
    h.do_step(0.0, 0.01)
    assert h.get(["time"]) == [0.01]


def test_model_exchange_instance_refuses_do_step(open_plant) -> None:
    h = open_plant(2, "me")
    h.initialize()
    do_step = h.fmu.dll.fmi2DoStep  # fmpy's Model class does not offer doStep: call the binary
    do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
    assert do_step(h.fmu.component, 0.0, 0.01, 1) == ERROR
    assert any("fmi2DoStep" in m for m in h.errors())


def test_divergence_is_an_error_with_the_time(open_plant, version: int) -> None:
    h = open_plant(version)
    # Parameters in range no longer diverge (stiff ones shorten the substeps to RK4's stability
    # limit, test_fmu_stops.py), so a restored state does: a travel rate of 1e308 rad/s, finite,
    # whose RK4 sum overflows. It goes in as serialised bytes, patched where x[5] (before x0[5],
    # plant.h) holds the distinctive lambda_dot0.
    h.initialize({"lambda_dot0": 987.654321})
    get_state = h.fmu.getFMUstate if version == 2 else h.fmu.getFMUState
    set_state = h.fmu.setFMUstate if version == 2 else h.fmu.setFMUState
    serialize = h.fmu.serializeFMUstate if version == 2 else h.fmu.serializeFMUState
    deserialize = h.fmu.deSerializeFMUstate if version == 2 else h.fmu.deserializeFMUState
    blob = bytes(serialize(get_state()))
    rate = struct.pack("<d", 987.654321)
    assert blob.count(rate) == 2, "x[5] and x0[5] hold lambda_dot0"
    set_state(deserialize(blob.replace(rate, struct.pack("<d", 1e308), 1)))
    assert h.get(["travel_rate"])[0] == 1e308
    status = OK
    t = 0.0
    while status == OK and t < 10:
        before = h.get(STATES)
        status = h.status_of(lambda t=t: h.do_step(t, 0.1))
        t += 0.1
    assert status == ERROR
    assert any("diverged" in m for m in h.errors()), h.messages
    # the FMU keeps the last finite state and its time
    assert h.get(STATES) == before and all(map(math.isfinite, before))
    assert h.get(["time"])[0] == pytest.approx(t - 0.1)
    assert h.status_of(lambda: h.do_step(h.get(["time"])[0], 0.1)) == ERROR  # stays in error


def test_the_fastest_motor_lag_follows_the_voltage(open_plant, version: int) -> None:
    """tau_m = 1e-6 s (its range's end) with step_size 1 ms: 1/tau_m times the substep is 1000,
    where RK4 diverged in one step; the substeps at RK4's stability limit follow the exact lag
    K_t V (1 - exp(-t / tau_m)) instead. A step that would need more than 1e6 of them is refused
    with Discard, naming the rate and the longest step that is taken."""
    h = open_plant(version)
    h.initialize({**MOTORS_OFF, "tau_m": 1e-6})
    h.set({"V_f": 5.0})
    k_t = h.get(["K_t"])[0]
    t = 0.0
    for step in (1e-6, 2e-6, 1e-3):
        h.do_step(t, step)
        t += step
        exact = k_t * 5.0 * -math.expm1(-t / 1e-6)
        assert h.get(["thrust_f"])[0] == pytest.approx(exact, rel=0.02, abs=1e-12), t
    assert h.status_of(lambda: h.do_step(t, 3.0)) == DISCARD
    assert any("fastest rate 1e+06 1/s" in m and "at most 1 s" in m for m in h.errors()), h.errors()
    assert h.get(["time"])[0] == t


def test_instances_are_independent(open_plant, version: int) -> None:
    """Two instances interleaved give bitwise the results of one instance alone."""
    alone = open_plant(version, name="alone")
    alone.initialize(HOVER)
    expected = trajectory(alone)
    a, b = open_plant(version, name="a"), open_plant(version, name="b")
    a.initialize(HOVER)
    b.initialize({**HOVER, "M_w": 2.5})
    got = []
    for k in range(300):
        for h in (a, b):
            h.set({"V_f": 4.5 + 0.3 * math.sin(0.01 * k), "V_b": 4.1})
            h.do_step(k * 0.01, 0.01)
        got.append(a.get(STATES))
    assert np.array_equal(np.array(got), expected)
    assert not np.array_equal(b.get(STATES), a.get(STATES))


def test_reset_then_run_equals_fresh_run(open_plant, version: int) -> None:
    h = open_plant(version)
    h.initialize(HOVER)
    first = trajectory(h)
    h.fmu.reset()
    h.initialize(HOVER)
    assert np.array_equal(trajectory(h), first)


def test_fmu_state_round_trip_is_bitwise(open_plant, version: int) -> None:
    h = open_plant(version)
    h.initialize(HOVER)
    trajectory(h, 100)
    get_state = h.fmu.getFMUstate if version == 2 else h.fmu.getFMUState
    set_state = h.fmu.setFMUstate if version == 2 else h.fmu.setFMUState
    serialize = h.fmu.serializeFMUstate if version == 2 else h.fmu.serializeFMUState
    deserialize = h.fmu.deSerializeFMUstate if version == 2 else h.fmu.deserializeFMUState
    state = get_state()
    blob = serialize(state)
    after = trajectory(h, 100, t0=1.0)
    set_state(state)
    assert np.array_equal(trajectory(h, 100, t0=1.0), after)
    restored = deserialize(blob)
    set_state(restored)
    assert np.array_equal(trajectory(h, 100, t0=1.0), after)
    # a state serialised by another instance restores there too
    other = open_plant(version, name="other")
    other.initialize()
    set_other = other.fmu.setFMUstate if version == 2 else other.fmu.setFMUState
    deser_other = other.fmu.deSerializeFMUstate if version == 2 else other.fmu.deserializeFMUState
    set_other(deser_other(blob))
    assert np.array_equal(trajectory(other, 100, t0=1.0), after)


def test_garbage_state_bytes_are_refused(open_plant, version: int) -> None:
    h = open_plant(version)
    h.initialize()
    deserialize = h.fmu.deSerializeFMUstate if version == 2 else h.fmu.deserializeFMUState
    assert h.status_of(lambda: deserialize(b"not a state" * 10)) == ERROR
    assert any("not a state of this FMU" in m for m in h.errors())


def test_calculated_parameters(open_plant, version: int) -> None:
    h = open_plant(version)
    h.initialize()
    J_e, J_p, u0 = h.get(["J_e", "J_p", "u0"])
    assert J_e == pytest.approx(1.033536, rel=1e-12)
    assert J_p == pytest.approx(0.0441, rel=1e-12)
    assert u0 == pytest.approx(4.203856749311, rel=1e-10)


def test_saturation_and_applied_voltages(open_plant, version: int) -> None:
    h = open_plant(version)
    h.initialize({"V_max": 5.0, "V_f": 7.0, "V_b": -9.0})
    assert h.get(["V_f_applied", "V_b_applied"]) == [5.0, -5.0]
