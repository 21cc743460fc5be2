"""The master's compiled loop equals the blocks run one by one, and lockstep runs equal
separate runs; a failing or diverging run in a lockstep group does not disturb the others."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from orchestrator.blocks import (
    Compensator,
    Constant,
    DisturbanceObserver,
    Gusts,
    LQServo,
    RateLimited,
    Reference,
    Saturation,
    Sensor,
    step_signal,
)
from orchestrator.design import design
from orchestrator.master import COLUMN, SIGNALS, Loop, run_loop, run_loops
from orchestrator.params import load_parameter_set
from orchestrator.plant import FMUPlant, resolve_fmu

P = load_parameter_set("nominal")
HOVER = [P.u0, P.u0, 0.0, 0.0, 0.0]


def make_loop(observer: bool = True, noise: bool = False, mode: str = "exact", stop_time: float = 3.0,
              params: str = "nominal", torque: float = 0.647) -> Loop:
    d = design(params, sample_time=1e-3)
    return Loop(
        sample_time=1e-3, stop_time=stop_time, u0=d.model.u0, servo=LQServo(d.servo, 0.02),
        observer=DisturbanceObserver(d.observer) if observer else None,
        compensator=Compensator(d.model, mode), saturation=Saturation(6.0),
        sensor=Sensor((4096, 4096, 8192), noise_std=(2e-3, 2e-3, 1e-3) if noise else None, seed=7),
        reference=Reference(RateLimited(step_signal(0.5, 0.1), 0.2), Constant(0.05)),
        disturbances={"w_d": step_signal(1.0, torque), "w_t": Gusts(0.02, 0.2, 2.0, stop_time, seed=3)})


def block_loop(plant: FMUPlant, loop: Loop) -> np.ndarray:
    """The loop of orchestrator.master written out with the blocks' own step methods."""
    n, Ts = loop.n_samples, loop.sample_time
    out = np.zeros((n, len(SIGNALS)))
    u_applied = np.zeros(2)
    for k in range(n):
        t = k * Ts
        y = plant.outputs().copy()
        y_meas = loop.sensor.step(y[:3]).copy()
        r = loop.reference.step(t).copy()
        w = np.array([loop.disturbances[k_].step(t) if k_ in loop.disturbances else 0.0
                      for k_ in ("w_d", "w_p", "w_t")])
        if loop.observer is not None:
            x_hat = loop.observer.step(y_meas, u_applied).copy()
            u = loop.servo.step(r, y_meas, x_hat).copy()
            comp = loop.compensator.step(x_hat[6])
            out[k, COLUMN["elevation_est"]:COLUMN["elevation_est"] + 7] = x_hat
        else:
            u = loop.servo.step(r, y_meas).copy()
            comp = 0.0
        v_cmd = loop.u0 + u + comp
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
        if k < n - 1:
            plant.step(t, Ts, np.r_[v, w])
    return out


def fmu(params: dict[str, float] | None = None, name: str = "plant") -> FMUPlant:
    return FMUPlant(resolve_fmu("builtin"), {**P.values, **(params or {})}, initial_inputs=HOVER,
                    instance_name=name)


@pytest.mark.parametrize("observer,noise", [(True, False), (False, False), (True, True)],
                         ids=["observer", "derivative-filter", "observer-noise"])
def test_compiled_loop_equals_the_blocks(observer: bool, noise: bool) -> None:
    compiled = run_loop(fmu(), make_loop(observer, noise)).data
    blocks = block_loop(fmu(), make_loop(observer, noise))
    assert compiled.shape == blocks.shape
    assert np.abs(compiled - blocks).max() < 1e-11
    assert np.abs(compiled[:, COLUMN["elevation"]]).max() > 1e-3  # the loop did something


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
    unstable.servo = LQServo(dataclasses.replace(unstable.servo.design, K_d=-unstable.servo.design.K_d), 0.02)
    big = make_loop(stop_time=4.0, torque=1e308)  # a torque that overflows the plant's state
    results = run_loops([fmu(name="g"), fmu(name="u"), fmu(name="b")], [good, unstable, big])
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
