"""The tracking servo in the master (`[controller] type = "tracking"`): the same loop as the
block-by-block prototype of benchmarks/tracking_prototype.py, and the control targets of
docs/scenarios.md on the nominal plant, from the recorded samples."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import heli3dof
from benchmarks.tracking_prototype import GRID, simulate
from heli3dof.controller.tracking import Command, plan
from heli3dof.controller.tracking_servo import tracking_servo
from heli3dof.model.linear import linear_model
from heli3dof.model.params import load_parameter_set
from heli3dof.paths import SCENARIOS
from heli3dof.sim.plant import FMUPlant, resolve_fmu

TS = 1e-3


def scenario(elevation: Any = 0.0, travel: Any = 0.0, stop_time: float = 8.0, **more: Any) -> dict[str, Any]:
    return {"name": "t", "stop_time": stop_time, "plant": {"parameters": "nominal", **more.pop("plant", {})},
            "controller": {"type": "tracking"}, "reference": {"elevation": elevation, "travel": travel},
            "output": {"formats": ["json"]}, **more}


def steps(t: float, v: float) -> dict[str, Any]:
    return {"type": "steps", "times": [t], "values": [v]}


@pytest.mark.parametrize("fmu", ["builtin", "builtin-fmi3"], ids=["fmi2", "fmi3"])
def test_the_master_runs_the_block_by_block_loop(fmu: str) -> None:
    """The composed map in the master against the prototype's blocks (observer step, gains,
    clip, integrators per sample in numpy): the angles within 1e-9 rad."""
    p = load_parameter_set("nominal")
    design = tracking_servo(linear_model(p), sample_time=TS)
    elevation, travel = Command.steps([0.5], [0.15]), Command.steps([1.0], [0.8])
    trajectory = plan(p, elevation, travel, 7.0, sample_time=TS, grid=GRID)
    with FMUPlant(resolve_fmu(fmu), dict(p.values), initial_inputs=[p.u0, p.u0, 0, 0, 0]) as plant:
        reference = simulate(plant, design, trajectory, 7.0, None)
    run = heli3dof.run(scenario(steps(0.5, 0.15), steps(1.0, 0.8), 7.0, plant={"fmu": fmu}))
    assert run.status == "ok" and run.scenario.controller.type == "tracking"
    got = np.column_stack([run["elevation"], run["pitch"], run["travel"]])
    np.testing.assert_allclose(got, reference["x"][:, :3], rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(run["w_d_est"], reference["w_hat"], rtol=0.0, atol=1e-7)
    np.testing.assert_allclose(run["V_f_cmd"], reference["cmd"][:, 0], rtol=0.0, atol=1e-6)
    # the plan is recorded: the trajectory's own samples, and the estimates are absolute
    plan_angles = trajectory.state(run.time)
    np.testing.assert_array_equal(run["elevation_plan"], plan_angles[:, 0])
    np.testing.assert_array_equal(run["pitch_plan"], plan_angles[:, 1])
    np.testing.assert_array_equal(run["u_ff_f"], trajectory.feedforward(run.time)[:, 0])
    assert np.abs(run["travel_est"] - run["travel"]).max() < 2e-3
    assert np.ptp(run["pitch"]) > 0.3 and np.ptp(run["elevation"]) > 0.1  # a real manoeuvre


def _step_figures(r: Any, axis: str, t0: float, target: float) -> tuple[float, float]:
    """Settling (last exit from 2 % of the step, from its start, s) and overshoot (% of the step)
    of a step from 0 to `target` at t0, straight from the samples."""
    t, y = r.time, r[axis]
    after = t >= t0
    e = y[after] - target
    outside = np.nonzero(np.abs(e) > 0.02 * abs(target))[0]
    assert outside[-1] < len(e) - 1, f"{axis} not settled"
    overshoot = max(0.0, float(np.max(np.sign(target) * e))) / abs(target) * 100
    return float(t[after][outside[-1] + 1] - t0), overshoot


def _limits_held(r: Any) -> None:
    p = load_parameter_set("nominal")
    assert r.status == "ok"
    assert np.array_equal(r["V_f_cmd"], r["V_f"]) and np.array_equal(r["V_b_cmd"], r["V_b"])  # not clamped
    assert r["elevation"].min() > p["eps_min"] + 1e-3 and r["elevation"].max() < p["eps_max"] - 1e-3
    assert np.abs(r["pitch"]).max() < p["rho_max"] - 1e-3  # no stop contact


def test_the_shipped_tracking_scenarios_meet_their_targets() -> None:
    """docs/scenarios.md: elevation 0.2 rad <= 1.5 s and <= 2 %; travel 1 rad <= 6 s, <= 2 %, |pitch|
    <= 0.52 rad, elevation within 0.02 rad; travel pi rad <= 12 s; never saturated, off the stops."""
    r = heli3dof.run(SCENARIOS / "elevation-step-tracking.toml")
    settle, over = _step_figures(r, "elevation", 1.0, 0.2)
    assert settle <= 1.5 and over <= 2.0, (settle, over)
    _limits_held(r)
    r = heli3dof.run(SCENARIOS / "travel-step-tracking.toml")
    settle, over = _step_figures(r, "travel", 1.0, 1.0)
    assert settle <= 6.0 and over <= 2.0, (settle, over)
    assert np.abs(r["pitch"]).max() <= 0.52 and np.abs(r["elevation"] - r["elevation_ref"]).max() <= 0.02
    _limits_held(r)
    r = heli3dof.run(SCENARIOS / "travel-180-tracking.toml")
    settle, _ = _step_figures(r, "travel", 1.0, math.pi)
    assert settle <= 12.0, settle
    _limits_held(r)
    r = heli3dof.run(SCENARIOS / "manoeuvre-tracking.toml")
    _limits_held(r)
    assert np.abs(r["travel"][-1]) < 0.02 and np.abs(r["elevation"][-1]) < 0.004


def test_the_wind_step_dips_no_more_than_under_the_paper_servo() -> None:
    paper = heli3dof.run("paper-exact")
    tracking = heli3dof.run("paper-exact", set={"controller.type": "tracking"})
    assert tracking.metrics.elevation_dip <= paper.metrics.elevation_dip == pytest.approx(0.0365, abs=5e-5)
    assert tracking.metrics.final_w_d_est == pytest.approx(0.647, rel=0.01)


def test_a_plan_the_plant_cannot_fly_is_refused() -> None:
    with pytest.raises(heli3dof.ConfigError, match="pitch_limit"):
        heli3dof.load_scenario(scenario(controller={"type": "tracking", "pitch_limit": 0.6}))
    with pytest.raises(heli3dof.ConfigError, match="voltage_margin"):
        heli3dof.load_scenario(scenario(controller={"type": "tracking", "voltage_margin": 20.0}))
    with pytest.raises(heli3dof.ConfigError, match="observer's estimate of the deviation"):
        heli3dof.load_scenario(scenario(observer={"enabled": False}))


def test_the_study_draws_both_servos_responses_side_by_side(tmp_path: Any) -> None:
    o = heli3dof.batch("tracking-mismatch", workers=2, out=tmp_path,
                       set={"monte_carlo.runs": 3, "stop_time": 12.0})
    assert o.statuses == {"ok": 6}
    from heli3dof.studies.report import read_summary

    s = read_summary(o.folder / "summary.csv")
    assert s["controller"] == ["lq-servo"] * 3 + ["tracking"] * 3 and s["limits"] == [""] * 6
    tracking = [float(v) for v, c in zip(s["elevation_settling_time"], s["case"], strict=True)
                if c == "tracking"]
    assert max(tracking) < 3.0
    assert (o.folder / "responses.png").stat().st_size > 20_000
    assert len(list((o.folder / "traces").glob("*.csv"))) == 6


def test_the_figures_command_writes_its_tables(tmp_path: Any) -> None:
    import subprocess
    import sys

    out = tmp_path / "results.md"
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_tracking", "--runs", "2", "--out",
                           str(out)], cwd=SCENARIOS.parent, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    text = out.read_text()
    # four scenarios, the wind step and the Monte Carlo
    assert text.count("| met |") == 6 and "MISSED" not in text
    assert out.with_suffix(".json").is_file()


def test_another_controller_in_a_tracking_scenario_ignores_the_plan_s_keys() -> None:
    """A study may switch a tracking scenario to another controller, and heli3dof.run may give it
    one: the plan's keys are then ignored, with a note (as the LQ servo's keys are)."""
    switched = heli3dof.run("manoeuvre-tracking", set={"stop_time": 2.0, "controller.type": "lq-servo"})
    assert switched.status == "ok" and switched.scenario.controller.type == "lq-servo"
    assert switched.notes == ["controller.pitch_limit belong to another controller type; the lq-servo "
                              "controller ignores them"]
    servo = heli3dof.design("paper-exact").to_ss(discrete=True).controller
    given = heli3dof.run("manoeuvre-tracking", controller=servo, set={"stop_time": 2.0})
    assert given.scenario.controller.type == "state-space" and given.notes == []
    with pytest.raises(heli3dof.ConfigError, match="pitch_limit"):  # still checked where it is set
        heli3dof.load_scenario("elevation-step", set={"controller.pitch_limit": 0.6})
