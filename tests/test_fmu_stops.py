"""The mechanical stops: the FMU against scipy's event location on the same contract.

The reference (`orchestrator.monolithic.integrate`) is the contract's equations in Python,
integrated by DOP853 at rtol 1e-12 with `solve_ivp` events on the stop indicators; the FMU
locates the same events inside doStep by bisection on its RK4 step. The FMU reports every
event in its log (category logEvents, when debug logging is on).
"""

from __future__ import annotations

import hashlib
import re

import numpy as np
import pytest

from orchestrator.monolithic import StopEvent, integrate
from orchestrator.params import load_parameter_set
from orchestrator.paths import SCENARIOS
from orchestrator.plant_equations import FREE, initial_state
from orchestrator.scenario import load_scenario, run_scenario

EVENT = re.compile(r"stop event at t = (\S+) s: (elevation|pitch) (lower|upper) stop, (\S+), "
                   r"rate (\S+) -> (\S+) rad/s")
P = load_parameter_set("nominal").values
DROP_TIME = 4.0  # s: motors cut in hover; the arm falls, bounces five times, rests by 2.6 s


def fmu_events(h) -> list[StopEvent]:  # noqa: ANN001
    """The stop events the FMU logged."""
    out = []
    for _status, _category, message in h.messages:
        m = EVENT.search(message)
        if m:
            out.append(StopEvent(float(m[1]), 0 if m[2] == "elevation" else 1, m[4], float(m[5]),
                                 float(m[6])))
    return out


def reference(p, x0, u, times: np.ndarray) -> tuple[np.ndarray, list[StopEvent]]:  # noqa: ANN001
    """States at `times` and every event, inputs held."""
    x, contact, events = x0, (FREE, FREE), []
    out = [x[:6]]
    for t0, t1 in zip(times[:-1], times[1:], strict=True):
        x, contact, happened = integrate(p, x, contact, u, float(t0), float(t1))
        events += happened
        out.append(x[:6])
    return np.array(out), events


def run_cs(h, start: dict[str, float], step: float, stop: float) -> np.ndarray:  # noqa: ANN001
    h.fmu.setDebugLogging(True, [])
    h.initialize(start)
    n = int(round(stop / step))
    out = [h.get(["elevation", "pitch", "travel", "elevation_rate", "pitch_rate", "travel_rate"])]
    for k in range(n):
        h.do_step(k * step, step)
        out.append(h.get(["elevation", "pitch", "travel", "elevation_rate", "pitch_rate", "travel_rate"]))
    return np.array(out)


def assert_same_events(fmu: list[StopEvent], ref: list[StopEvent]) -> None:
    assert [(e.axis, e.kind) for e in fmu] == [(e.axis, e.kind) for e in ref]
    for a, b in zip(fmu, ref, strict=True):
        assert abs(a.time - b.time) < 1e-8, (a, b)
        assert abs(a.rate_after - b.rate_after) < 1e-8, (a, b)


@pytest.mark.parametrize("step", [1e-3, 1e-2])
def test_drop_cs_matches_event_location(open_plant, version: int, step: float) -> None:
    """Motors cut in hover: every impact time and post-impact rate to 1e-8 s and 1e-8 rad/s,
    the angles to 1e-8 rad, never below the stop by more than 1e-12 rad, then at rest exactly."""
    times = np.round(np.arange(0, int(round(DROP_TIME / 0.01)) + 1) * 0.01, 12)
    ref, ref_events = reference(P, initial_state(P, np.zeros(5)), np.zeros(5), times)
    h = open_plant(version)
    fmu = run_cs(h, {"rho0": 0.0}, step, DROP_TIME)[:: int(round(0.01 / step))]
    events = fmu_events(h)
    kinds = [e.kind for e in ref_events]
    assert kinds.count("bounce") >= 3 and kinds[-1] == "rest", "the arm must bounce and settle"
    assert_same_events(events, ref_events)
    assert np.abs(fmu[:, :3] - ref[:, :3]).max() < 1e-8
    assert fmu[:, 0].min() >= P["eps_min"] - 1e-12
    rest = times > ref_events[-1].time
    assert (fmu[rest, 0] == P["eps_min"]).all() and (fmu[rest, 3] == 0.0).all()


def test_rest_on_stop_60_s(open_plant, version: int) -> None:
    """On the lower stop with the motors off for 60 s: the angle stays on it exactly, no event."""
    h = open_plant(version)
    fmu = run_cs(h, {"eps0": P["eps_min"]}, 0.01, 60.0)
    assert (fmu[:, 0] == P["eps_min"]).all() and (fmu[:, 3] == 0.0).all()
    assert [e.kind for e in fmu_events(h)] == ["rest"]  # the initial contact, at t = 0


def test_lift_off_when_the_torque_turns(open_plant, version: int) -> None:
    """Resting on the stop, the motors ramp up in 1 ms steps: the arm lifts off at the sample
    where the thrust first outweighs gravity, exactly at that step's start (held inputs)."""
    h = open_plant(version)
    h.fmu.setDebugLogging(True, [])
    h.initialize({"eps0": P["eps_min"]})
    gravity = P["g"] * ((P["M_f"] + P["M_b"]) * P["L_a"] - P["M_w"] * P["L_w"]) * np.cos(P["eps_min"])
    v_lift = gravity / (2 * P["K_t"] * P["L_a"])
    lifted = None
    for k in range(3000):
        v = 0.002 * k
        h.set({"V_f": v, "V_b": v})
        h.do_step(k * 1e-3, 1e-3)
        if lifted is None and h.get(["elevation"])[0] > P["eps_min"]:
            lifted = k
    assert lifted is not None and 0.002 * (lifted - 1) <= v_lift < 0.002 * lifted
    assert [e.kind for e in fmu_events(h)] == ["rest", "lift-off"]


def test_pitch_on_its_stop_with_the_elevation_free(open_plant, version: int) -> None:
    """A pitch torque drives the pitch onto its upper stop while the elevation flies: both axes
    against the reference (the coupling terms while one axis rests), impacts to 1e-8 s."""
    u = np.array([4.3, 4.1, 0.0, 0.05, 0.0])
    p = load_parameter_set("nominal", {"M_f": 0.73, "M_b": 0.71}).values  # p6 != 0: coupled
    times = np.round(np.arange(0, 301) * 0.01, 12)
    ref, ref_events = reference(p, initial_state(p, u), u, times)
    h = open_plant(version)
    h.fmu.setDebugLogging(True, [])
    h.initialize({"M_f": 0.73, "M_b": 0.71, **dict(zip(["V_f", "V_b", "w_d", "w_p", "w_t"], u, strict=True))})
    out = [h.get(["elevation", "pitch"])]
    for k in range(300):
        h.do_step(k * 0.01, 0.01)
        out.append(h.get(["elevation", "pitch"]))
    assert any(e.axis == 1 for e in ref_events)
    assert_same_events(fmu_events(h), ref_events)
    assert np.abs(np.array(out) - ref[:, :2]).max() < 1e-8


def test_initial_angle_past_a_stop_is_refused(open_plant, version: int) -> None:
    h = open_plant(version)
    with pytest.raises(Exception):  # noqa: B017 - fmpy raises its FMICallException
        h.initialize({"eps0": P["eps_min"] - 0.01})
    assert any("eps0" in m and "eps_min" in m for m in h.errors())


# The paper's experiment never touches a stop: its numbers are those of the FMU before the stops
# existed (built from commit 5fac2bd, the parent of this change), bitwise.
BEFORE_STOPS = {
    "paper-off": ("3e6a8f9ed56bdbae56116b54b3840567b0352b045586b9e1a487179b4d07ad5f",
                  "97605326cb27b3bfa732a65c884c513bf70acbf4dfe9731e6b24da5435867d5f"),
}


def test_paper_experiment_unchanged_bitwise() -> None:
    result = run_scenario(load_scenario(SCENARIOS / "paper-off.toml"))
    digests = tuple(hashlib.sha256(result[name].tobytes()).hexdigest() for name in ("elevation", "pitch"))
    assert digests == BEFORE_STOPS["paper-off"]
