"""The master's compiled loop equals the blocks run one by one, and lockstep runs equal
separate runs; a failing or diverging run in a lockstep group does not disturb the others."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from heli3dof.blocks.control import Compensator, DisturbanceObserver, LQServo, Saturation
from heli3dof.blocks.signals import Chirp, Constant, Gusts, RateLimited, Reference, Sensor, Sum, step_signal
from heli3dof.config.scenario_schema import scenario_from_dict
from heli3dof.controller.design import design
from heli3dof.experiment.build import build_loop
from heli3dof.model.params import load_parameter_set
from heli3dof.sim.loop import COLUMN, SIGNALS, Loop
from heli3dof.sim.master import run_loop, run_loops
from heli3dof.sim.plant import FMUPlant, resolve_fmu

P = load_parameter_set("nominal")
HOVER = [P.u0, P.u0, 0.0, 0.0, 0.0]


def make_loop(observer: bool = True, noise: bool = False, mode: str = "exact", stop_time: float = 3.0,
              params: str = "nominal", torque: float = 0.647, excitation: bool = False) -> Loop:
    d = design(params, sample_time=1e-3)
    # a chirp on both motors (one block each) and a step on the front one, V
    volts = ({"V_f": Sum([Chirp(0.5, 0.2, 3.0, 2.0, start=0.3), step_signal(1.7, 0.2)]),
              "V_b": Chirp(0.5, 0.2, 3.0, 2.0, start=0.3)} if excitation else {})
    return Loop(
        sample_time=1e-3, stop_time=stop_time, u0=d.model.u0, controller=LQServo(d.servo, 0.02),
        observer=DisturbanceObserver(d.observer) if observer else None,
        compensator=Compensator(d.model, mode), saturation=Saturation(6.0),
        sensor=Sensor((4096, 4096, 8192), noise_std=(2e-3, 2e-3, 1e-3) if noise else None, seed=7),
        reference=Reference(RateLimited(step_signal(0.5, 0.1), 0.2), Constant(0.05)),
        disturbances={"w_d": step_signal(1.0, torque), "w_t": Gusts(0.02, 0.2, 2.0, stop_time, seed=3)},
        excitation=volts)


def block_loop(plant: FMUPlant, loop: Loop, delay: int = 0) -> np.ndarray:
    """The loop of heli3dof.sim.master written out with the blocks' own step methods; with
    `delay` 1 the plant steps with the voltages of the sample before (hover before the first)."""
    n, Ts = loop.n_samples, loop.sample_time
    out = np.zeros((n, len(SIGNALS)))
    u_applied = np.zeros(2)
    held = np.array([loop.u0, loop.u0])
    for k in range(n):
        t = k * Ts
        y = plant.outputs().copy()
        y_meas = loop.sensor.step(y[:3]).copy()
        r = loop.reference.step(t).copy()
        w = np.array([loop.disturbances[k_].step(t) if k_ in loop.disturbances else 0.0
                      for k_ in ("w_d", "w_p", "w_t")])
        exc = np.array([loop.excitation[m].step(t) if m in loop.excitation else 0.0 for m in ("V_f", "V_b")])
        if loop.observer is not None:
            x_hat = loop.observer.step(y_meas, u_applied).copy()
            u = loop.controller.step(r, y_meas, x_hat).copy()
            comp = loop.compensator.step(x_hat[6])
            out[k, COLUMN["elevation_est"]:COLUMN["elevation_est"] + 7] = x_hat
        else:
            u = loop.controller.step(r, y_meas).copy()
            comp = 0.0
        v_cmd = loop.u0 + u + comp + exc
        v = loop.saturation.step(v_cmd).copy()
        u_applied = v - loop.u0
        row = out[k]
        row[COLUMN["time"]] = t
        row[COLUMN["elevation"]:COLUMN["elevation"] + 6] = y
        row[COLUMN["elevation_meas"]:COLUMN["elevation_meas"] + 3] = y_meas
        row[COLUMN["elevation_ref"]:COLUMN["elevation_ref"] + 2] = r
        row[COLUMN["u_f"]:COLUMN["u_f"] + 2] = u
        row[COLUMN["V_comp"]] = comp
        row[COLUMN["V_f_cmd"]:COLUMN["V_f_cmd"] + 2] = v_cmd
        row[COLUMN["V_f"]:COLUMN["V_f"] + 2] = v
        row[COLUMN["w_d"]:COLUMN["w_d"] + 3] = w
        row[COLUMN["V_f_exc"]:COLUMN["V_f_exc"] + 2] = exc
        row[COLUMN["elevation_plan"]], row[COLUMN["travel_plan"]] = r  # the servo tracks r itself
        if k < n - 1:
            plant.step(t, Ts, np.r_[v if delay == 0 else held, w])
        held = v
    return out


def fmu(params: dict[str, float] | None = None, name: str = "plant") -> FMUPlant:
    return FMUPlant(resolve_fmu("builtin"), {**P.values, **(params or {})}, initial_inputs=HOVER,
                    instance_name=name)


@pytest.mark.parametrize("observer,noise,excitation",
                         [(True, False, False), (False, False, False), (True, True, False),
                          (True, False, True), (False, False, True)],
                         ids=["observer", "derivative-filter", "observer-noise", "observer-excitation",
                              "derivative-filter-excitation"])
def test_compiled_loop_equals_the_blocks(observer: bool, noise: bool, excitation: bool) -> None:
    compiled = run_loop(fmu(), make_loop(observer, noise, excitation=excitation)).data
    blocks = block_loop(fmu(), make_loop(observer, noise, excitation=excitation))
    assert compiled.shape == blocks.shape
    assert np.abs(compiled - blocks).max() < 1e-11
    assert np.abs(compiled[:, COLUMN["elevation"]]).max() > 1e-3  # the loop did something
    exc = compiled[:, COLUMN["V_f_exc"]:COLUMN["V_b_exc"] + 1]
    assert (np.abs(exc).max() > 0.4) == excitation


@pytest.mark.parametrize("observer", [True, False], ids=["observer", "derivative-filter"])
def test_a_computation_delay_equals_the_blocks_with_the_voltage_held_one_sample(observer: bool) -> None:
    """Loop.delay_samples = 1: the plant gets the voltage computed one sample before (hover over
    the first sample), the controller runs as without the delay (its observer takes its own last
    output as applied); the blocks written out that way agree, and the delay changes the run."""
    loop = make_loop(observer, excitation=True)
    loop.delay_samples = 1
    delayed = run_loop(fmu(), loop).data
    blocks = block_loop(fmu(), make_loop(observer, excitation=True), delay=1)
    assert np.abs(delayed - blocks).max() < 1e-11
    undelayed = run_loop(fmu(), make_loop(observer, excitation=True)).data
    e = COLUMN["elevation"]
    assert np.abs(delayed[:, e] - undelayed[:, e]).max() > 1e-5


EXCITED = {
    "name": "excited",
    "stop_time": 3.0,
    "controller": {"Q": [200, 20, 200, 1, 20, 0, 0, 2]},
    "excitation": [
        {"type": "chirp", "amplitude": 0.5, "f0": 0.2, "f1": 3.0, "start": 0.2, "duration": 2.0},
        {"input": "V_f", "type": "step", "time": 1.5, "value": 0.3},
        {"input": "V_b", "type": "ramp", "start": 2.0, "stop": 2.5, "slope": -0.2},
    ],
}


def test_scenario_excitation_adds_to_the_command_before_the_limit() -> None:
    """A scenario's excitation: the "both" chirp on each motor, the single-motor entries on theirs;
    V_cmd = u0 + u + compensation + excitation, and V_f_cmd - V_b_cmd holds exactly the
    difference of the single-motor entries beyond the servo's own difference."""
    s = scenario_from_dict(EXCITED)
    assert [e.input for e in s.excitations] == ["both", "V_f", "V_b"]
    loop = build_loop(s)
    assert set(loop.excitation) == {"V_f", "V_b"}
    r = run_loop(fmu(name="excited"), loop)
    assert r.status == "ok"
    t = r["time"]
    chirp = Chirp(0.5, 0.2, 3.0, 2.0, start=0.2).sample(t)
    np.testing.assert_allclose(r["V_f_exc"], chirp + 0.3 * (t >= 1.5), rtol=0, atol=1e-14)
    np.testing.assert_allclose(r["V_b_exc"], chirp - 0.2 * np.clip(t - 2.0, 0.0, 0.5), rtol=0, atol=1e-14)
    for m, u in (("V_f", "u_f"), ("V_b", "u_b")):
        np.testing.assert_allclose(r[f"{m}_cmd"], loop.u0 + r[u] + r["V_comp"] + r[f"{m}_exc"], atol=1e-12)
    free = (r["V_f"] == r["V_f_cmd"]) & (r["V_b"] == r["V_b_cmd"])  # no saturation acts
    assert free.all()
    differential = r["V_f_exc"] - r["V_b_exc"]
    np.testing.assert_allclose((r["V_f_cmd"] - r["V_b_cmd"]) - (r["u_f"] - r["u_b"]), differential,
                               rtol=0, atol=1e-12)
    # causality: the step shows in the command at its own sample, exactly, before the plant answers
    plain = run_loop(fmu(name="plain"), build_loop(scenario_from_dict(
        {**EXCITED, "excitation": EXCITED["excitation"][:1]})))
    k = int(np.argmax(t >= 1.5))
    assert np.array_equal(plain.data[:k], r.data[:k])  # the same run until the step
    step = np.zeros(k + 1)
    step[k] = 0.3
    np.testing.assert_allclose(r["V_f_cmd"][:k + 1], plain["V_f_cmd"][:k + 1] + step, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["V_b_cmd"][:k + 1], plain["V_b_cmd"][:k + 1], rtol=0, atol=1e-12)
    assert np.abs(r["pitch"] - plain["pitch"]).max() > 1e-3  # the differential part moved the pitch


def test_lockstep_equals_separate_runs() -> None:
    """Runs with different plants and designs advanced together equal the runs alone, bitwise:
    a run's numbers do not depend on the group it ran in."""
    variants = [({}, "nominal", "exact"), ({"M_w": 2.0}, "nominal", "off"),
                ({"K_t": 0.13, "tau_m": 0.05}, "nominal", "paper-eq14"), ({"b_e": 0.5}, "nominal", "exact")]
    alone = [run_loop(fmu(p, f"a{i}"), make_loop(mode=m, params=s)).data
             for i, (p, s, m) in enumerate(variants)]
    together = run_loops([fmu(p, f"b{i}") for i, (p, _, _) in enumerate(variants)],
                         [make_loop(mode=m, params=s) for _, s, m in variants])
    for a, b in zip(alone, together, strict=True):
        assert b.status == "ok"
        assert np.array_equal(a, b.data)
    assert np.abs(together[0].data - together[1].data).max() > 1e-3


def test_failing_and_diverging_runs_leave_the_others_alone() -> None:
    good = make_loop(stop_time=4.0)
    unstable = make_loop(stop_time=4.0)
    design = unstable.controller.design
    unstable.controller = LQServo(dataclasses.replace(design, K_d=-design.K_d), 0.02)
    big = make_loop(stop_time=4.0, torque=1e308)  # a torque that overflows the plant's state
    unstable.max_angle = math.pi / 2
    no_stops = {"eps_min": -1000.0, "eps_max": 1000.0, "rho_min": -1000.0, "rho_max": 1000.0}
    results = run_loops([fmu(name="g"), fmu(no_stops, name="u"), fmu(name="b")], [good, unstable, big])
    reference = run_loop(fmu(name="r"), make_loop(stop_time=4.0))
    assert results[0].status == "ok"
    assert np.array_equal(results[0].data, reference.data)
    assert results[1].status == "diverged" and "diverged at t =" in results[1].message
    assert results[2].status == "error" and "t = 1" in results[2].message, results[2].message
    for r in results:
        assert np.isfinite(r.data).all()
    # a diverged run stops at its first sample out of range, as a per-sample check would
    e = results[1]["elevation"]
    p = results[1]["pitch"]
    assert (np.abs(e) <= math.pi / 2).all() and (np.abs(p) <= math.pi / 2).all()


def test_record_every_keeps_every_nth_sample_and_the_last() -> None:
    full = run_loop(fmu(), make_loop(stop_time=1.0)).data
    sparse = run_loops([fmu(name="s")], [make_loop(stop_time=1.0)], record_every=7)[0].data
    kept = sorted(set(range(0, 1001, 7)) | {1000})
    assert np.array_equal(sparse, full[kept])


def test_reused_instance_equals_a_fresh_one() -> None:
    """configure() (new parameters, reset) gives bitwise the run of a fresh instance."""
    plant = fmu({"M_w": 2.1}, "reused")
    run_loop(plant, make_loop(stop_time=1.0))
    plant.configure({**P.values, "K_t": 0.125}, HOVER)
    again = run_loop(plant, make_loop(stop_time=1.0)).data
    fresh = run_loop(fmu({"K_t": 0.125}, "fresh"), make_loop(stop_time=1.0)).data
    assert np.array_equal(again, fresh)
