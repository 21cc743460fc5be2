"""The co-simulation master against a monolithic reference of the same sampled-data loop, and
the paper's experiment: estimate, dip with and without compensation, divergence handling."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from heli3dof.blocks.control import Compensator, DisturbanceObserver, LQServo, Saturation
from heli3dof.blocks.signals import CLAY_TORQUE, Constant, Reference, Sensor, step_signal
from heli3dof.controller.design import design
from heli3dof.model.params import load_parameter_set
from heli3dof.sim.loop import Loop, Result
from heli3dof.sim.master import run_loop
from heli3dof.sim.monolithic import ScipyPlant
from heli3dof.sim.plant import FMUPlant, resolve_fmu

P = load_parameter_set("nominal")
ONSET = 2.0  # s: the wind torque step, after the loop has settled at hover


def paper_loop(mode: str, stop_time: float = 8.0, quantise: bool = True, torque: float = 0.647) -> Loop:
    d = design("nominal", sample_time=1e-3)
    return Loop(
        sample_time=1e-3, stop_time=stop_time, u0=d.model.u0, controller=LQServo(d.servo),
        observer=DisturbanceObserver(d.observer), compensator=Compensator(d.model, mode),
        saturation=Saturation(24.0), sensor=Sensor(None if not quantise else (4096, 4096, 8192)),
        reference=Reference(Constant(0.0), Constant(0.0)),
        disturbances={"w_d": step_signal(ONSET, torque)})


NO_STOPS = {"eps_min": -1000.0, "eps_max": 1000.0, "rho_min": -1000.0, "rho_max": 1000.0}


def run_fmu(version: int, loop: Loop, params: dict[str, float] | None = None) -> Result:
    hover = [P.u0, P.u0, 0.0, 0.0, 0.0]
    with FMUPlant(resolve_fmu("builtin" if version == 2 else "builtin-fmi3"), {**P.values, **(params or {})},
                  initial_inputs=hover) as plant:
        return run_loop(plant, loop)


@pytest.fixture(scope="module")
def runs() -> dict[str, Result]:
    out = {mode: run_fmu(2, paper_loop(mode)) for mode in ("off", "paper-eq14", "exact")}
    out["fmi3-exact"] = run_fmu(3, paper_loop("exact"))
    out["monolithic-exact"] = run_loop(ScipyPlant(P.values, np.array([P.u0, P.u0, 0, 0, 0])),
                                       paper_loop("exact"))
    return out


def dip(r: Result) -> float:
    after = r["time"] >= ONSET
    return float(-r["elevation"][after].min())


def test_cosimulation_matches_monolithic_reference(runs: dict[str, Result]) -> None:
    """Same loop, plant by FMU (RK4 1 ms) vs by DOP853 (rtol 1e-12): within 1e-6 rad."""
    a, b = runs["exact"], runs["monolithic-exact"]
    assert a.status == b.status == "ok"
    for name in ("elevation", "pitch", "travel"):
        assert np.abs(a[name] - b[name]).max() < 1e-6, name
    assert dip(a) > 1e-3  # the run did something


def test_fmi3_equals_fmi2(runs: dict[str, Result]) -> None:
    assert np.abs(runs["fmi3-exact"].data - runs["exact"].data).max() <= 1e-12


def test_estimate_converges_to_the_wind_torque(runs: dict[str, Result]) -> None:
    for mode in ("off", "paper-eq14", "exact"):
        r = runs[mode]
        final = r["w_d_est"][r["time"] >= r.t_end - 1.0].mean()
        assert final == pytest.approx(0.647, rel=0.01), mode


def test_exact_compensation_halves_the_dip(runs: dict[str, Result]) -> None:
    off, literal, exact = dip(runs["off"]), dip(runs["paper-eq14"]), dip(runs["exact"])
    assert exact <= 0.5 * off
    assert literal > 0.0  # reported beside them (the literal Eq. 14 is far too weak to matter)


def test_clay_mass_is_the_papers_torque() -> None:
    assert CLAY_TORQUE == pytest.approx(0.647, abs=5e-4)


def test_destabilising_gain_stops_as_diverged() -> None:
    """Without the stops the angles run away: a diverged run, cut at its first sample out of range."""
    loop = paper_loop("off", stop_time=20.0, quantise=False)
    servo = loop.controller
    bad = dataclasses.replace(servo.design, K_d=-servo.design.K_d)
    loop.controller = LQServo(bad)
    loop.max_angle = math.pi / 2
    r = run_fmu(2, loop, NO_STOPS)
    assert r.status == "diverged"
    assert "diverged at t =" in r.message
    assert np.isfinite(r.data).all()
    assert 0.0 < r.t_end < 20.0
    assert np.abs(r["elevation"]).max() <= loop.max_angle


def test_destabilising_gain_with_the_stops_is_not_diverged() -> None:
    """With the stops the same gain drives the arm onto them: finite outputs, so not diverged;
    the angles stay within the stops."""
    loop = paper_loop("off", stop_time=20.0, quantise=False)
    loop.controller = LQServo(dataclasses.replace(loop.controller.design, K_d=-loop.controller.design.K_d))
    r = run_fmu(2, loop)
    assert r.status == "ok" and np.isfinite(r.data).all()
    assert P["eps_min"] <= r["elevation"].min() and r["elevation"].max() <= P["eps_max"]
    assert P["rho_min"] <= r["pitch"].min() and r["pitch"].max() <= P["rho_max"]
    assert min(abs(r["elevation"] - P["eps_min"]).min(), abs(r["elevation"] - P["eps_max"]).min()) == 0.0


def test_reset_loop_repeats_bitwise() -> None:
    loop = paper_loop("exact", stop_time=1.0)
    first = run_fmu(2, loop).data
    loop.reset()
    assert np.array_equal(run_fmu(2, loop).data, first)
