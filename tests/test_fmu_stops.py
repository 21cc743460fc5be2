"""The mechanical stops: the FMU against scipy's event location on the same contract.

The reference (`heli3dof.sim.monolithic.integrate`) is the contract's equations in Python,
integrated by DOP853 at rtol 1e-12 with `solve_ivp` events on the stop indicators; the FMU
locates the same events inside doStep by bisection on its RK4 step. The FMU reports every
event in its log (category logEvents, when debug logging is on).
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from heli3dof.config.scenario_schema import load_scenario
from heli3dof.experiment.build import build_loop
from heli3dof.experiment.run import run_scenario
from heli3dof.model.equations import FREE, initial_state
from heli3dof.model.params import load_parameter_set
from heli3dof.paths import SCENARIOS
from heli3dof.sim.loop import Result
from heli3dof.sim.master import run_loop
from heli3dof.sim.monolithic import ScipyPlant, StopEvent, integrate
from heli3dof.sim.plant import FMUPlant, resolve_fmu

from .fmu_harness import MOTORS_OFF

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
    fmu = run_cs(h, {**MOTORS_OFF, "rho0": 0.0}, step, DROP_TIME)[:: int(round(0.01 / step))]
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
    fmu = run_cs(h, {**MOTORS_OFF, "eps0": P["eps_min"]}, 0.01, 60.0)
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


# The paper's experiment never touches a stop: with the stops out of reach (the "no stop" values,
# |angle limit| >= 1000 rad) it gives the same numbers, bitwise, every signal. (On the branch that
# added the stops, its elevation and pitch also hashed equal to the FMU built before them; the
# master's arithmetic has changed since, so those hashes are no longer the reference.)
NO_STOPS = {"eps_min": -1000.0, "eps_max": 1000.0, "rho_min": -1000.0, "rho_max": 1000.0}


def test_paper_experiment_unchanged_bitwise() -> None:
    scenario = load_scenario(SCENARIOS / "paper-off.toml")
    free = dataclasses.replace(scenario, plant=dataclasses.replace(
        scenario.plant, parameters=scenario.plant.parameters.with_overrides(NO_STOPS)))
    with_stops, without = run_scenario(scenario), run_scenario(free)
    assert with_stops.status == without.status == "ok"
    assert np.array_equal(with_stops.data, without.data)
    assert with_stops["elevation"].min() > scenario.plant.parameters["eps_min"] + 0.4  # far from it


# ---- Model Exchange -----------------------------------------------------------------------------

def test_drop_me_fmpy_cvode_matches_event_location(fmus: dict[int, str], version: int) -> None:
    """fmpy's simulate_fmu (CVode, rtol 1e-10, root finding on the event indicators): the same
    events within the solver's tolerance, never below the stop, resting exactly on it."""
    from fmpy import simulate_fmu

    messages: list[str] = []

    def logger(*args: object) -> None:
        text = args[-1]
        messages.append(text.decode() if isinstance(text, bytes) else str(text))

    res = simulate_fmu(fmus[version], fmi_type="ModelExchange", solver="CVode", relative_tolerance=1e-10,
                       stop_time=DROP_TIME, output_interval=0.01, debug_logging=True, logger=logger,
                       start_values=MOTORS_OFF, output=["elevation", "elevation_rate"])
    _, ref_events = reference(P, initial_state(P, np.zeros(5)), np.zeros(5), np.array([0.0, DROP_TIME]))
    events = [StopEvent(float(m[1]), 0, m[4], float(m[5]), float(m[6]))
              for m in (EVENT.search(text) for text in messages) if m]
    assert [e.kind for e in events] == [e.kind for e in ref_events]
    for a, b in zip(events, ref_events, strict=True):
        assert abs(a.time - b.time) < 1e-6 and abs(a.rate_after - b.rate_after) < 1e-6, (a, b)
    assert res["elevation"].min() >= P["eps_min"] - 1e-12
    rest = res["time"] > ref_events[-1].time + 1e-3
    assert (res["elevation"][rest] == P["eps_min"]).all() and (res["elevation_rate"][rest] == 0.0).all()


class EventLoop:
    """A hand-written Model Exchange importer: RK4 at a fixed step on fmi*GetDerivatives, a sign
    change of any event indicator located by bisection on the step (restarting from the saved
    states), then Event Mode and the event iteration of the standard."""

    def __init__(self, h, nx: int = 8, nz: int = 8) -> None:  # noqa: ANN001
        from ctypes import POINTER, c_double

        self.h, self.fmu, self.v2 = h, h.fmu, h.version == 2
        self.x, self.dx, self.z = np.zeros(nx), np.zeros(nx), np.zeros(nz)
        self._p = {k: a.ctypes.data_as(POINTER(c_double)) for k, a in
                   (("x", self.x), ("dx", self.dx), ("z", self.z))}
        self.nx, self.nz = nx, nz
        self.event_iterations = 0

    def event_update(self) -> None:
        while True:
            self.event_iterations += 1
            again = (self.fmu.newDiscreteStates() if self.v2 else self.fmu.updateDiscreteStates())[0]
            if not again:
                break
        self.fmu.enterContinuousTimeMode()

    def derivative(self, t: float, x: np.ndarray) -> np.ndarray:
        self.fmu.setTime(t)
        self.x[:] = x
        self.fmu.setContinuousStates(self._p["x"], self.nx)
        get = self.fmu.getDerivatives if self.v2 else self.fmu.getContinuousStateDerivatives
        get(self._p["dx"], self.nx)
        return self.dx.copy()

    def rk4(self, t: float, x: np.ndarray, h: float) -> np.ndarray:
        k1 = self.derivative(t, x)
        k2 = self.derivative(t + h / 2, x + h / 2 * k1)
        k3 = self.derivative(t + h / 2, x + h / 2 * k2)
        k4 = self.derivative(t + h, x + h * k3)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def indicators(self, t: float, x: np.ndarray) -> np.ndarray:
        self.derivative(t, x)
        self.fmu.getEventIndicators(self._p["z"], self.nz)
        return self.z.copy()

    def states(self) -> np.ndarray:
        self.fmu.getContinuousStates(self._p["x"], self.nx)
        return self.x.copy()

    def run(self, stop: float, step: float) -> list[np.ndarray]:
        self.event_update()  # the event iteration after initialisation
        t, x, out = 0.0, self.states(), []
        while t < stop - 1e-12:
            z0 = self.indicators(t, x)
            x1 = self.rk4(t, x, step)
            if ((z0 > 0) == (self.indicators(t + step, x1) > 0)).all():
                t, x = t + step, x1
            else:
                lo, hi = 0.0, step
                while hi - lo > 1e-13:
                    mid = (lo + hi) / 2
                    same = (z0 > 0) == (self.indicators(t + mid, self.rk4(t, x, mid)) > 0)
                    lo, hi = (mid, hi) if same.all() else (lo, mid)
                t, x = t + hi, self.rk4(t, x, hi)
                self.derivative(t, x)
                self.fmu.enterEventMode()
                self.event_update()
                x = self.states()
            out.append(np.r_[t, x[:6]])
        return out


def test_drop_me_hand_written_event_loop(open_plant, version: int) -> None:
    """The hand-written importer at 1 ms: the reference's events to 1e-8 s, on the stop exactly."""
    h = open_plant(version, "me")
    h.fmu.setDebugLogging(True, [])
    h.initialize(MOTORS_OFF)
    out = np.array(EventLoop(h).run(DROP_TIME, 1e-3))
    _, ref_events = reference(P, initial_state(P, np.zeros(5)), np.zeros(5), np.array([0.0, DROP_TIME]))
    assert_same_events(fmu_events(h), ref_events)
    assert out[:, 1].min() >= P["eps_min"] - 1e-12
    rest = out[:, 0] > ref_events[-1].time
    assert (out[rest, 1] == P["eps_min"]).all() and (out[rest, 4] == 0.0).all()


def test_me_amplifier_kinks_are_event_indicators(open_plant, version: int) -> None:
    """The four amplifier-limit indicators change sign where a voltage passes +-V_max."""
    h = open_plant(version, "me")
    h.initialize({"V_f": 30.0, "V_b": -30.0})
    loop = EventLoop(h)
    loop.event_update()
    z = loop.indicators(0.0, loop.states())
    v_max = P["V_max"]
    assert z[4:] == pytest.approx([v_max - 30.0, 30.0 + v_max, v_max + 30.0, -30.0 + v_max])


# ---- take-off: the servo lifts the arm off the table ------------------------------------------

def test_takeoff_lifts_off_and_flies_the_travel_manoeuvre() -> None:
    r = run_scenario(load_scenario(SCENARIOS / "takeoff.toml"))
    e, t = r["elevation"], r["time"]
    assert r.status == "ok" and e[0] == P["eps_min"] and e.min() >= P["eps_min"]
    assert t[e > P["eps_min"]][0] < 0.1  # off the stop at once
    assert abs(e[t > 8.0]).max() < 0.02  # hovering (the slow integrator poles settle the rest)
    assert abs(r["travel"][-1] - 1.0) < 0.2


def test_integrators_hold_while_the_arm_rests_on_its_stop() -> None:
    """Motors too weak to lift (V_max = 2 V): with conditional integration the command stays put;
    without it the integrators wind up against the table (the command ramps)."""
    import dataclasses

    scenario = load_scenario(SCENARIOS / "takeoff.toml")
    weak = dataclasses.replace(scenario.plant,
                               parameters=scenario.plant.parameters.with_overrides({"V_max": 2.0}))
    ramp = {}
    for hold in (True, False):
        run = dataclasses.replace(scenario, stop_time=6.0, plant=weak, controller=dataclasses.replace(
            scenario.controller, hold_integrators_on_stop=hold))
        r = run_scenario(run)
        assert (r["elevation"] == P["eps_min"]).all()
        ramp[hold] = r["V_f_cmd"][6000] - r["V_f_cmd"][3000]
    assert abs(ramp[True]) < 1e-6 and ramp[False] > 10.0


# ---- the closed loop against the monolithic reference --------------------------------------------

def closed_loop(name: str, stop_time: float | None = None) -> tuple[Result, list[StopEvent], Result,
                                                                    list[StopEvent]]:
    """A scenario through the master with the FMU and with the monolithic reference (ScipyPlant):
    both results and both event lists."""
    import dataclasses

    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    if stop_time is not None:
        scenario = dataclasses.replace(scenario, stop_time=stop_time)
    params = scenario.plant.parameters
    hover = [params.u0, params.u0, 0.0, 0.0, 0.0]
    with FMUPlant(resolve_fmu("builtin"), params.values, initial_inputs=hover) as plant:
        plant.fmu.setDebugLogging(True, [])
        plant.reset()
        fmu = run_loop(plant, build_loop(scenario))
        events = [StopEvent(float(m[1]), 0 if m[2] == "elevation" else 1, m[4], float(m[5]), float(m[6]))
                  for m in (EVENT.search(text) for text in plant.messages) if m]
    reference_plant = ScipyPlant(params.values, np.array(hover))
    ref = run_loop(reference_plant, build_loop(scenario))
    return fmu, events, ref, reference_plant.events


@pytest.mark.parametrize("name,stop_time", [("drop", None), ("takeoff", 12.0)])
def test_scenario_matches_the_monolithic_reference(name: str, stop_time: float | None) -> None:
    """drop.toml and takeoff.toml: the FMU's events to 1e-8 s and rates to 1e-8 rad/s of the
    reference's event location, the angles to 1e-8 rad at every sample."""
    fmu, events, ref, ref_events = closed_loop(name, stop_time)
    assert fmu.status == ref.status == "ok"
    assert len(ref_events) >= (6 if name == "drop" else 0)  # take-off: off the stop at the first step
    assert_same_events(events, ref_events)
    for signal in ("elevation", "pitch", "travel"):
        assert np.abs(fmu[signal] - ref[signal]).max() < 1e-8, signal
    assert fmu["elevation"].min() >= P["eps_min"] - 1e-12


def test_mismatch_sample_too_weak_to_fly_lies_on_its_stop() -> None:
    """The study's -90 % thrust sample: the arm falls onto the table and lies there (ok, not
    diverged); the -50 % sample still hovers off the stop."""
    from heli3dof.config.study_schema import load_study

    study = load_study(SCENARIOS / "studies" / "mismatch-stops.toml")
    for spec in study.runs():
        k_t = float(spec.inputs["plant.overrides.K_t"])
        r = run_scenario(study.scenario(spec))
        assert r.status == "ok" and np.isfinite(r.data).all()
        if k_t < 0.02:
            assert r["elevation"].min() == P["eps_min"] and r["elevation"][-1] == P["eps_min"]
        else:
            assert r["elevation"].min() > P["eps_min"] + 0.3


def test_fmi3_cs_early_return_at_each_event(fmus: dict[int, str]) -> None:
    """FMI 3 Co-Simulation with earlyReturnAllowed: a 10 ms doStep ends at each stop event, with
    earlyReturn and lastSuccessfulTime = the event's time (the reference's, to 1e-8 s)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave

    directory = extract(fmus[3])
    md = read_model_description(directory)
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=directory, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="early")
    fmu.instantiate(earlyReturnAllowed=True)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu.setFloat64([vr[name] for name in MOTORS_OFF], list(MOTORS_OFF.values()))
    fmu.enterInitializationMode(startTime=0.0)
    fmu.exitInitializationMode()
    t, returns = 0.0, []
    while t < DROP_TIME - 1e-9:
        _, _, early, last = fmu.doStep(t, min(0.01, DROP_TIME - t))
        if early:
            returns.append(last)
        t = last
    angle = fmu.getFloat64([next(v.valueReference for v in md.modelVariables if v.name == "elevation")])[0]
    fmu.terminate()
    fmu.freeInstance()
    _, ref_events = reference(P, initial_state(P, np.zeros(5)), np.zeros(5), np.array([0.0, DROP_TIME]))
    assert len(returns) == len(ref_events)
    assert np.abs(np.array(returns) - [e.time for e in ref_events]).max() < 1e-8
    assert angle == P["eps_min"]


#: Seed 4242 case 3318 of tests/test_fmu_fuzz.py: a stiff elevation (b_e / J_e = 1842 1/s with
#: step_size = 6.4 ms, RK4's stability limit being 2.8 / 1842 = 1.5 ms) and a fast motor lag
#: (1 / tau_m = 77,000 1/s), then a pitch torque at its range's end. Before the substeps were held
#: to RK4's stability limit, the elevation rate turned negative in the first step (-0.43 rad/s
#: against +0.0019) and the second step ended at elevation 1.6e12 rad, pitch -6e10 rad.
STIFF_CASE = {"M_f": 0.18081749611373127, "tau_m": 1.2916562126304038e-05, "b_e": 1469.8625904610615,
              "step_size": 0.0063951401758777495}
STIFF_STEPS = [(0.0051107267773013556, {}),
               (0.047171774497003521, {"w_d": 0.48359145396509351, "w_p": 10000.0})]


def test_stiff_parameters_keep_rk4_stable_and_the_angles_within_the_stops(open_plant, version: int) -> None:
    """The fuzz case above: the first step (no inputs, both axes free) against DOP853 at rtol
    1e-12; after the second the pitch rests on its upper stop (w_p pushes it up) and the
    elevation stays within its stops with its rate near b_e's terminal rate."""
    p = {**P, **STIFF_CASE}
    h = open_plant(version)
    h.initialize({**MOTORS_OFF, **STIFF_CASE})
    names = ["elevation", "pitch", "travel", "elevation_rate", "pitch_rate", "travel_rate"]
    (first, _), (second, inputs) = STIFF_STEPS
    x, contact, _ = integrate(p, initial_state(p, np.zeros(5)), (FREE, FREE), np.zeros(5), 0.0, first)
    h.do_step(0.0, first)
    np.testing.assert_allclose(h.get(names), x[:6], rtol=0.0, atol=2e-5)
    assert contact == (FREE, FREE)
    h.set(inputs)
    h.do_step(first, second)
    eps, rho, _lam, eps_dot, rho_dot, _lam_dot = h.get(names)
    assert rho == P["rho_max"] and rho_dot == 0.0, (rho, rho_dot)
    assert P["eps_min"] <= eps <= P["eps_max"], eps
    # the terminal rate: the net torque of gravity and w_d over the damping b_e (J_e eps'' ~ 0)
    gravity = P["g"] * ((p["M_f"] + p["M_b"]) * p["L_a"] - p["M_w"] * p["L_w"])
    terminal = (-gravity * np.cos(eps) - inputs["w_d"]) / p["b_e"]
    assert eps_dot == pytest.approx(terminal, rel=0.05), (eps_dot, terminal)
