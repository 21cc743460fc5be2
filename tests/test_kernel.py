"""The native closed-loop kernel against the Python path (the reference): every shipped scenario
and study, FMI 2 and 3, the same numbers bitwise (so the angles within 1e-12 rad); a run's
numbers do not depend on its group or on the chunking; loops the kernel does not know fall
back to the Python path; the metrics computed on the fly equal those of the whole trajectory."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import heli3dof.sim.loop as sim_loop
import heli3dof.sim.master as master
import heli3dof.sim.recorder as recorder
from heli3dof.blocks.control import LQServo
from heli3dof.blocks.signals import Sensor
from heli3dof.config.scenario import Scenario
from heli3dof.config.scenario_schema import load_scenario
from heli3dof.config.study_schema import load_study
from heli3dof.experiment.build import build_loop
from heli3dof.sim.loop import COLUMN, Loop, Result
from heli3dof.sim.master import run_loop, run_loops
from heli3dof.sim.metrics import compute_metrics, metrics_spec
from heli3dof.sim.plant import FMUPlant, resolve_fmu

from .test_compiled import fmu, make_loop
from .test_master import NO_STOPS

ROOT = Path(__file__).resolve().parents[1]
#: every shipped scenario the kernel runs (the Python controller's example runs on the numpy path)
SCENARIOS = sorted([*(ROOT / "scenarios").glob("*.toml"), ROOT / "scenarios" / "controllers" / "lqg.toml"])
STUDIES = sorted((ROOT / "scenarios" / "studies").glob("*.toml"))
CAP = 6.0  # s: the scenarios are cut here (after the disturbance onsets of the shipped ones)
ANGLES = [COLUMN["elevation"], COLUMN["pitch"], COLUMN["travel"]]


def plant_for(scenario: Scenario, fmu_spec: str | None = None, name: str = "plant") -> FMUPlant:
    params = scenario.plant.parameters
    base = scenario.file.parent if scenario.file else None
    return FMUPlant(resolve_fmu(fmu_spec or scenario.plant.fmu, base), params.values,
                    variable_map=scenario.plant.variables, initial_inputs=[params.u0, params.u0, 0, 0, 0],
                    instance_name=name)


def both(scenarios: list[Scenario], fmu_spec: str | None = None) -> dict[str, list[Result]]:
    out = {}
    for engine in ("python", "native"):
        plants = [plant_for(s, fmu_spec, f"p{i}") for i, s in enumerate(scenarios)]
        try:
            out[engine] = run_loops(plants, [build_loop(s) for s in scenarios], engine=engine)
        finally:
            for p in plants:
                p.close()
    return out


def assert_same(a: Result, b: Result) -> None:
    assert (a.status, a.message) == (b.status, b.message)
    assert a.data.shape == b.data.shape
    assert np.abs(a.data[:, ANGLES] - b.data[:, ANGLES]).max(initial=0.0) <= 1e-12
    assert np.array_equal(a.data, b.data)  # in fact bitwise, every signal
    assert a.metrics == b.metrics


def cut(scenario: Scenario) -> Scenario:
    return dataclasses.replace(scenario, stop_time=min(scenario.stop_time, CAP))


@pytest.mark.parametrize("fmu_spec", ["builtin", "builtin-fmi3"], ids=["fmi2", "fmi3"])
@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_kernel_equals_python_on_every_scenario(path: Path, fmu_spec: str) -> None:
    scenario = cut(load_scenario(path))
    runs = both([scenario], fmu_spec)
    python, native = runs["python"][0], runs["native"][0]
    assert_same(python, native)
    assert python.status in ("ok", "diverged")  # identify-release.toml diverges at 3.9 s (pitch at pi/2)
    assert np.abs(python.data[:, ANGLES]).max() > 1e-4  # the loop moved
    # on the fly == from the whole trajectory
    assert native.metrics == compute_metrics(native, metrics_spec(build_loop(scenario)))


@pytest.mark.parametrize("path", STUDIES, ids=[p.stem for p in STUDIES])
def test_kernel_equals_python_on_every_study(path: Path) -> None:
    """Up to six runs of each study, in one lockstep group per structure, both engines; then
    each native run again alone: the group does not change a number."""
    pytest.importorskip("pythonfmu") if path.stem == "plant-swap" else None
    study = load_study(path)
    picks = sorted({0, 1, study.n_runs // 2, study.n_runs - 1, *range(2, min(study.n_runs, 6))})
    scenarios = [cut(study.scenario(study.run(i))) for i in picks]
    groups: dict[object, list[Scenario]] = {}
    for s in scenarios:
        key = (s.plant.fmu, master.compile_loop(build_loop(s)).structure(), s.stop_time)
        groups.setdefault(key, []).append(s)
    for (_, structure, _), members in groups.items():
        if structure[2] == "python":  # a Python controller: the numpy path only
            with pytest.raises(ValueError, match="controller is a PythonController"):
                run_loops([fmu(name="refused")], [build_loop(members[0])], engine="native")
            continue
        runs = both(members)
        for a, b in zip(runs["python"], runs["native"], strict=True):
            assert_same(a, b)
        alone = both(members[-1:])["native"][0]
        assert_same(alone, runs["native"][-1])


def test_failing_and_diverging_runs_match_between_engines() -> None:
    def loops() -> list[Loop]:
        unstable = make_loop(stop_time=4.0)
        design = unstable.controller.design
        unstable.controller = LQServo(dataclasses.replace(design, K_d=-design.K_d), 0.02)
        unstable.max_angle = np.pi / 2  # without stops the angles run away
        return [make_loop(stop_time=4.0), unstable, make_loop(stop_time=4.0, torque=1e308)]

    out = {e: run_loops([fmu(NO_STOPS, name=f"{e}{i}") for i in range(3)], loops(), engine=e)
           for e in ("python", "native")}
    for a, b in zip(out["python"], out["native"], strict=True):
        assert_same(a, b)
    assert [r.status for r in out["native"]] == ["ok", "diverged", "error"]


@pytest.mark.parametrize("noise", [False, True], ids=["quantised", "noisy"])
def test_chunking_does_not_change_a_number(monkeypatch: pytest.MonkeyPatch, noise: bool) -> None:
    """Chunks of 7 samples (across the noise blocks, the rate limiter's recursion, the records)
    give the run of the default chunks, with every 3rd sample recorded."""
    whole = run_loops([fmu(name="w")], [make_loop(noise=noise, stop_time=9.0)], record_every=3)[0]
    # the metrics of the samples kept
    assert whole.metrics == compute_metrics(whole, metrics_spec(make_loop(noise=noise, stop_time=9.0)))
    monkeypatch.setattr(master, "CHUNK_MIN", 7)
    monkeypatch.setattr(master, "CHUNK_MAX", 7)
    for engine in ("native", "python"):
        small = run_loops([fmu(name="s")], [make_loop(noise=noise, stop_time=9.0)], record_every=3,
                          engine=engine)[0]
        assert_same(whole, small)


class AntiWindupServo(LQServo):
    """A servo the kernel does not know (as a block with a new behaviour would be)."""


def test_unknown_blocks_fall_back_to_the_python_path(monkeypatch: pytest.MonkeyPatch) -> None:
    loop = make_loop(stop_time=1.0)
    plain = run_loop(fmu(name="k"), loop, engine="native")
    custom = make_loop(stop_time=1.0)
    custom.controller = AntiWindupServo(custom.controller.design, 0.02)
    with pytest.raises(ValueError, match="controller is a AntiWindupServo"):
        run_loop(fmu(name="n"), custom, engine="native")
    used: list[str] = []
    python_engine = master._python_engine
    monkeypatch.setattr(master, "_python_engine", lambda state: used.append("py") or python_engine(state))
    fallback = run_loop(fmu(name="f"), custom)
    assert used == ["py"]
    assert_same(plain, fallback)  # same equations, so the same numbers


def test_a_compiled_loop_with_a_part_the_kernel_does_not_know_falls_back(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(master, "KERNEL_COMPILED_FIELDS", master.KERNEL_COMPILED_FIELDS - {"x0"})
    assert "compiled loop's x0" in master._kernel_refusal([fmu(name="c")], [make_loop(stop_time=0.1)])
    with pytest.raises(ValueError, match="compiled loop's x0"):
        run_loop(fmu(name="d"), make_loop(stop_time=0.1), engine="native")


def test_a_non_fmu_plant_runs_on_the_python_path() -> None:
    from heli3dof.model.params import load_parameter_set
    from heli3dof.sim.monolithic import ScipyPlant

    P = load_parameter_set("nominal")
    plant = ScipyPlant(P.values, np.array([P.u0, P.u0, 0, 0, 0]))
    assert "not an FMU" in master._kernel_refusal([plant], [make_loop(stop_time=0.1)])
    assert run_loop(plant, make_loop(stop_time=0.1)).status == "ok"


@pytest.mark.parametrize("quantise", [True, False], ids=["quantised", "exact-sensor"])
def test_gates_run_in_the_kernel(quantise: bool) -> None:
    """Conditional integration and the motor cut (Loop.integrator_hold_below, motors_off_at): the
    kernel runs them, bitwise as the Python path, and they act: from 0.5 s both motors get 0 V, the
    arm falls onto its lower stop, and once the measured elevation is below -0.3 rad the held run's
    integrators stop (its servo output parts from the other run's, equal until then)."""
    def loops() -> list[Loop]:
        held, free = make_loop(stop_time=3.0), make_loop(stop_time=3.0)
        for loop in (held, free):
            loop.sensor = Sensor((4096, 4096, 8192) if quantise else None)
            loop.motors_off_at = 0.5
        held.integrator_hold_below = -0.3
        return [held, free]

    out = {e: run_loops([fmu(name=f"{e}{i}") for i in range(2)], loops(), engine=e)
           for e in ("python", "native")}
    for a, b in zip(out["python"], out["native"], strict=True):
        assert_same(a, b)
    held, free = out["native"]
    after = held["time"] >= 0.5 - 1e-12
    for r in (held, free):
        assert (r["V_f"][after] == 0.0).all() and (r["V_b"][after] == 0.0).all()
        assert (r["V_f"][~after] != 0.0).all()
    assert np.array_equal(held["elevation"], free["elevation"])  # the motors are off: same fall
    low = np.nonzero(held["elevation_meas"] <= -0.3)[0]
    assert len(low) > 0 and held["elevation"].min() >= -0.554142 - 1e-12  # on the stop, not past it
    first = int(low[0])
    assert np.array_equal(held["u_f"][:first + 1], free["u_f"][:first + 1])
    assert not np.array_equal(held["u_f"][first + 2:], free["u_f"][first + 2:])


@pytest.mark.parametrize("observer", [True, False], ids=["observer", "derivative-filter"])
def test_a_computation_delay_runs_in_the_kernel(observer: bool) -> None:
    """Loop.delay_samples = 1 (the plant gets the voltages of the sample before): the kernel runs it
    bitwise as the Python path, in a group with runs without the delay, whose numbers stay those
    of their runs alone; the motor cut is delayed by one sample too."""
    def loops() -> list[Loop]:
        out = [make_loop(observer, stop_time=2.0, excitation=True) for _ in range(3)]
        out[0].delay_samples = out[2].delay_samples = 1
        out[2].motors_off_at = 1.5
        return out

    out = {e: run_loops([fmu(name=f"{e}{i}") for i in range(3)], loops(), engine=e)
           for e in ("python", "native")}
    for a, b in zip(out["python"], out["native"], strict=True):
        assert_same(a, b)
    for i, loop in enumerate(loops()):
        assert_same(run_loops([fmu(name=f"alone{i}")], [loop])[0], out["native"][i])
    delayed, plain, cut = out["native"]
    assert not np.array_equal(delayed["elevation"], plain["elevation"])
    off = int(round(1.5 / 1e-3))
    assert (cut["V_f"][off:] == 0.0).all() and cut["V_f"][off - 1] != 0.0
    # the plant gets 0 V one sample after the controller gives it: the rates part from the
    # delayed run's one sample later than the voltages do
    assert np.array_equal(cut["elevation_rate"][:off + 2], delayed["elevation_rate"][:off + 2])
    assert cut["elevation_rate"][off + 2] != delayed["elevation_rate"][off + 2]


def test_runs_with_the_same_time_signals_share_them_and_keep_their_numbers() -> None:
    """The time signals are sampled once per distinct set (the stateful rate limiter and the
    seeded gusts included): two runs alike share one, the others have their own; every run's
    numbers are those of the Python path and of the run alone."""
    def loops() -> list[Loop]:
        return [make_loop(stop_time=2.5), make_loop(stop_time=2.5), make_loop(stop_time=2.5, torque=0.3),
                make_loop(stop_time=2.5, excitation=True)]

    assert master._Exogenous(loops()).index.tolist() == [0, 0, 1, 2]
    out = {e: run_loops([fmu(name=f"{e}{i}") for i in range(4)], loops(), engine=e)
           for e in ("python", "native")}
    for a, b in zip(out["python"], out["native"], strict=True):
        assert_same(a, b)
    assert np.array_equal(out["native"][0].data, out["native"][1].data)
    assert not np.array_equal(out["native"][0]["w_d"], out["native"][2]["w_d"])
    for i, loop in enumerate(loops()):
        assert_same(run_loops([fmu(name=f"alone{i}")], [loop])[0], out["native"][i])


def test_large_records_get_their_own_memory_map(monkeypatch: pytest.MonkeyPatch) -> None:
    """A recorded array from FRESH_MAP_BYTES on lives in an anonymous memory map (plain pages,
    not numpy's huge-page advice): the same numbers, a writable float64 array."""
    small = run_loop(fmu(name="a"), make_loop(stop_time=1.0))
    monkeypatch.setattr(recorder, "FRESH_MAP_BYTES", 1)
    mapped = run_loop(fmu(name="b"), make_loop(stop_time=1.0))
    assert_same(small, mapped)
    import mmap

    base = mapped.data
    while isinstance(base, np.ndarray) and base.base is not None:
        base = base.base
    base = base.obj if isinstance(base, memoryview) else base
    assert isinstance(base, mmap.mmap) and mapped.data.dtype == np.float64 and mapped.data.flags.writeable
    assert recorder.fresh_array((0, 31)).shape == (0, 31)


def test_summary_only_runs_keep_no_samples_and_the_same_metrics() -> None:
    """Without samples to record, the kernel writes none; the metrics it keeps are those of the
    recorded run (and of its whole trajectory)."""
    from heli3dof.output.recording import SummaryRecorder

    recorded = run_loop(fmu(name="r"), make_loop(stop_time=3.0), engine="native")
    summary = run_loop(fmu(name="s"), make_loop(stop_time=3.0), SummaryRecorder(), engine="native")
    assert summary.data.shape == (0, len(sim_loop.SIGNALS))
    spec = metrics_spec(make_loop(stop_time=3.0))
    assert summary.metrics == recorded.metrics == compute_metrics(recorded, spec)


@pytest.mark.parametrize("every", [1, 4])
def test_tracking_and_stop_figures_in_a_lockstep_group(every: int) -> None:
    """Runs with different reference changes (none; two per axis; a rate-limited one) and stops in
    one lockstep group: the kernel's tracking, whole-run and stop figures are the Python path's
    bitwise, and those of the whole trajectory (of the samples kept)."""
    from heli3dof.blocks.signals import Constant, RateLimited, Reference, Steps, step_signal

    def loops() -> list[Loop]:
        calm, busy, limited = (make_loop(stop_time=4.0) for _ in range(3))
        calm.reference = Reference(Constant(0.0), Constant(0.0))
        busy.reference = Reference(Steps([0.5, 2.0], [0.15, -0.05]), Steps([0.3, 2.5], [0.2, -0.1]))
        limited.reference = Reference(Constant(0.02), RateLimited(step_signal(1.0, 0.3), 0.4))
        for loop, low in zip((busy, limited), (-0.001, -0.554142), strict=True):
            loop.stops = (low, 0.554142, -0.558505, 0.558505)  # the busy run "on a stop" below -1 mrad
        return [calm, busy, limited]  # calm: no stops known

    out = {e: run_loops([fmu(name=f"{e}{i}") for i in range(3)], loops(), record_every=every, engine=e)
           for e in ("python", "native")}
    for a, b, loop in zip(out["python"], out["native"], loops(), strict=True):
        assert_same(a, b)
        assert b.metrics == compute_metrics(b, master.metrics_spec(loop))
    calm, busy, limited = out["native"]
    assert [len(r.metrics.tracking) for r in (calm, busy, limited)] == [0, 4, 1]
    assert busy.metrics.time_on_eps_min > 0  # the wind pushes it below -1 mrad
    assert calm.metrics.time_on_stop == 0.0 and calm.metrics.max_elevation_deviation > 0.5
    assert all(s.rms_error is not None for s in busy.metrics.tracking)
