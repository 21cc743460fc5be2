"""A user's controller in place of the paper's servo (docs/api.md, docs/scenarios.md [controller]):
a discrete state space (python-control, .npz, .mat, inline) compiled into the affine map, and a
Python object called per sample; checked against a plain fmpy loop of the same controller, the
LQ servo's own path, the closed loop built by hand, and the numpy path."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import control as ct
import numpy as np
import pytest
import scipy.io

import heli3dof
from heli3dof.config.scenario_schema import load_scenario
from heli3dof.errors import ConfigError
from heli3dof.experiment.build import build_loop
from heli3dof.model.params import load_parameter_set
from heli3dof.paths import SCENARIOS
from heli3dof.sim import master
from heli3dof.sim.compiled import compile_loop
from heli3dof.sim.master import run_loops
from heli3dof.sim.plant import FMUPlant, resolve_fmu

from .fmu_harness import Harness

TS = 1e-3
#: A short closed-loop experiment without the observer (what the plain loop below rebuilds):
#: an elevation step, a travel step and a wind torque, quantised encoders.
EXPERIMENT = {
    "name": "user-controller", "stop_time": 6.0,
    "plant": {"fmu": "builtin", "parameters": "nominal"},
    "observer": {"enabled": False},
    "reference": {"elevation": {"type": "steps", "times": [0.5], "values": [0.1]},
                  "travel": {"type": "steps", "times": [1.0], "values": [0.3]}},
    "disturbance": [{"type": "step", "time": 3.0, "value": 0.3}],
    "output": {"formats": ["json"]},
}


def lqg(ts: float = TS) -> ct.StateSpace:
    """An LQG as a user writes it outside the project: python-control's dlqr with integral
    action and dlqe (predictor form) on the public linear model; u = -K [x_e, g]."""
    plant = heli3dof.design(params="nominal", sample_time=ts).to_ss(discrete=True).plant
    Phi, Gamma, C = plant.A, plant.B[:, :2], plant.C
    S = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])             # eps and lam of the three angles
    Phi_e = np.block([[Phi, np.zeros((6, 2))], [-ts * S @ C, np.eye(2)]])
    K, _, _ = ct.dlqr(Phi_e, np.vstack([Gamma, np.zeros((2, 2))]),
                      np.diag([300.0, 10.0, 100.0, 5.0, 1.0, 20.0, 20.0, 1.0]), 0.05 * np.eye(2))
    L, _, _ = ct.dlqe(Phi, np.vstack([np.zeros((3, 3)), np.eye(3)]), C, 1e-6 * np.eye(3), 1e-7 * np.eye(3))
    # z = [x_e, g]: x_e' = Phi x_e + Gamma u + L (y - C x_e), g' = g + ts (r - S y), u = -K z
    A = Phi_e - np.vstack([Gamma, np.zeros((2, 2))]) @ K
    A[:6, :6] -= L @ C
    B = np.block([[np.zeros((6, 2)), L], [ts * np.eye(2), -ts * S]])
    return ct.ss(A, B, -K, np.zeros((2, 5)), ts, inputs=["r_eps", "r_lam", "eps", "rho", "lam"],
                 outputs=["u_f", "u_b"], name="lqg")


def plain_fmpy_loop(path: str, version: int, sys_: ct.StateSpace, data: dict[str, Any]) -> np.ndarray:
    """The same experiment as a plain fmpy loop: encoder counts, the controller's equations,
    hover voltage, the amplifier limit, setReal, doStep. Returns [elevation, pitch, travel] per sample."""
    params = load_parameter_set("nominal")
    h = Harness(path, version, name="plain")
    try:
        h.initialize({k: v for k, v in params.values.items() if k in h.vr})
        q = np.array([2.0 * math.pi / n for n in (4096, 4096, 8192)])
        n = round(data["stop_time"] / TS) + 1
        A, B, Cc, D = (np.asarray(m) for m in (sys_.A, sys_.B, sys_.C, sys_.D))
        z = np.zeros(A.shape[0])
        u0, v_max = params.u0, params["V_max"]
        out = np.empty((n, 3))
        for k in range(n):
            t = k * TS
            y = np.array(h.get(["elevation", "pitch", "travel"]))
            out[k] = y
            measured = np.floor((y + q / 2.0) / q) * q
            r = [0.1 if t >= 0.5 else 0.0, 0.3 if t >= 1.0 else 0.0]
            v = np.concatenate([r, measured])
            u = Cc @ z + D @ v
            z = A @ z + B @ v
            V = np.clip(u0 + u, -v_max, v_max)
            h.set({"V_f": V[0], "V_b": V[1], "w_d": 0.3 if t >= 3.0 else 0.0})
            if k < n - 1:
                h.do_step(t, TS)
        return out
    finally:
        h.free()


def save_npz(path: Path, sys_: ct.StateSpace) -> Path:
    np.savez(path, A=sys_.A, B=sys_.B, C=sys_.C, D=sys_.D, inputs=np.array(sys_.input_labels),
             outputs=np.array(sys_.output_labels), dt=np.array(sys_.dt))
    return path


def angles(r: Any) -> np.ndarray:
    return np.column_stack([r["elevation"], r["pitch"], r["travel"]])


@pytest.mark.parametrize("fmu", ["builtin", "builtin-fmi3"], ids=["fmi2", "fmi3"])
def test_a_state_space_controller_gives_the_angles_of_a_plain_fmpy_loop(
        tmp_path: Path, fmus: dict[int, str], fmu: str) -> None:
    sys_ = lqg()
    data = {**EXPERIMENT, "plant": {**EXPERIMENT["plant"], "fmu": fmu}}
    reference = plain_fmpy_loop(fmus[2 if fmu == "builtin" else 3], 2 if fmu == "builtin" else 3, sys_, data)
    through_api = heli3dof.run(data, controller=sys_)
    assert through_api.status == "ok" and through_api.scenario.controller.type == "state-space"
    np.testing.assert_allclose(angles(through_api), reference, rtol=0.0, atol=1e-9)
    assert np.ptp(reference[:, 2]) > 0.05 and np.ptp(reference[:, 0]) > 0.03  # both moved
    # the same controller as a file of a scenario
    npz = save_npz(tmp_path / "ctrl.npz", sys_)
    scenario = tmp_path / "s.toml"
    scenario.write_text(_toml({**data, "controller": {"type": "state-space", "file": npz.name}}))
    through_file = heli3dof.run(scenario)
    np.testing.assert_array_equal(angles(through_file), angles(through_api))


def _toml(data: dict[str, Any]) -> str:
    import tomli_w

    return tomli_w.dumps(data)


def test_mat_file_and_inline_matrices_give_the_npz_run(tmp_path: Path) -> None:
    sys_ = lqg()
    data = {**EXPERIMENT, "stop_time": 2.0}
    scipy.io.savemat(tmp_path / "ctrl.mat", {"A": sys_.A, "B": sys_.B, "C": sys_.C, "D": sys_.D,
                                            "inputs": np.array(sys_.input_labels, dtype=object),
                                            "outputs": np.array(sys_.output_labels, dtype=object),
                                            "dt": TS})
    save_npz(tmp_path / "ctrl.npz", sys_)
    runs = []
    for controller in ({"type": "state-space", "file": str(tmp_path / "ctrl.npz")},
                       {"type": "state-space", "file": str(tmp_path / "ctrl.mat")},
                       {"type": "state-space", "A": sys_.A.tolist(), "B": sys_.B.tolist(),
                        "C": sys_.C.tolist(), "D": sys_.D.tolist(), "inputs": list(sys_.input_labels)}):
        runs.append(heli3dof.run({**data, "controller": controller}))
    for r in runs[1:]:
        np.testing.assert_array_equal(r.data, runs[0].data)


def test_the_lq_servo_as_a_state_space_compiles_to_the_servo_s_own_map() -> None:
    """Design.to_ss().controller through the generic composition gives the paper servo's F bit for
    bit (two independent derivations of one map), so the run is the paper's run."""
    base = load_scenario("paper-exact", {"stop_time": 8.0})
    servo = heli3dof.design(base).to_ss(discrete=True).controller
    user = heli3dof.api.with_controller(base, servo)
    a, b = compile_loop(build_loop(base)), compile_loop(build_loop(user))
    assert (a.kind, b.kind) == ("lq-servo", "state-space") and a.layout == b.layout
    np.testing.assert_array_equal(a.F, b.F)
    ra, rb = heli3dof.run(base), heli3dof.run(user)
    np.testing.assert_array_equal(ra.data, rb.data)
    assert ra.metrics.elevation_dip == rb.metrics.elevation_dip > 0.03


def test_a_state_space_runs_in_the_kernel_alone_and_in_lockstep_as_on_the_numpy_path() -> None:
    scenario = load_scenario(SCENARIOS / "controllers" / "lqg.toml", {"stop_time": 4.0})
    loops = [build_loop(scenario) for _ in range(3)]
    assert compile_loop(loops[0]).kind == "state-space"
    assert master._kernel_refusal([], loops) == ""  # the kernel runs it

    def run(engine: str, members: list[int]) -> list[Any]:
        nominal = load_parameter_set("nominal")
        plants = [FMUPlant(resolve_fmu("builtin-fmi3" if i == 0 else "builtin"),
                           nominal.with_overrides({"K_t": 0.1188 * (1 + 0.1 * i)}).values,
                           initial_inputs=[4.2, 4.2, 0, 0, 0], instance_name=f"{engine}{i}") for i in members]
        try:
            return run_loops(plants, [loops[i] for i in members], engine=engine)
        finally:
            for p in plants:
                p.close()

    native, python = run("native", [0, 1, 2]), run("python", [0, 1, 2])
    for a, b in zip(native, python, strict=True):
        np.testing.assert_array_equal(a.data, b.data)
        assert a.metrics == b.metrics and a.status == "ok"
    np.testing.assert_array_equal(run("native", [1])[0].data, native[1].data)
    assert not np.array_equal(native[1].data, native[2].data)  # the plants differ


class LinearObject:
    """The LQG as a Python object (numpy per sample): the numpy path's reference."""

    def __init__(self, sys_: ct.StateSpace) -> None:
        self.inputs = list(sys_.input_labels)
        self.A, self.B, self.C, self.D = (np.asarray(m) for m in (sys_.A, sys_.B, sys_.C, sys_.D))
        self.resets = 0
        self.reset()

    def reset(self) -> None:
        self.z = np.zeros(self.A.shape[0])
        self.resets += 1

    def step(self, t: float, x: np.ndarray) -> np.ndarray:
        u = self.C @ self.z + self.D @ x
        self.z = self.A @ self.z + self.B @ x
        return u


def test_a_python_object_is_called_once_per_sample_with_the_inputs_at_that_sample() -> None:
    sys_ = lqg()
    obj = LinearObject(sys_)
    calls: list[float] = []
    step = obj.step
    obj.step = lambda t, x: (calls.append(t), step(t, x))[1]  # type: ignore[method-assign]
    data = {**EXPERIMENT, "stop_time": 3.0}
    by_object = heli3dof.run(data, controller=obj)
    by_matrices = heli3dof.run(data, controller=sys_)
    assert by_object.scenario.controller.type == "python" and obj.resets == 2  # built, then the run's reset
    np.testing.assert_allclose(np.array(calls), np.arange(3001) * TS, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(angles(by_object), angles(by_matrices), rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(by_object["u_f"], by_matrices["u_f"], rtol=0.0, atol=1e-9)


class Exploding:
    inputs = ["eps"]

    def __init__(self, at: float, kind: str) -> None:
        self.at, self.kind = at, kind

    def step(self, t: float, x: np.ndarray) -> Any:
        if t < self.at:
            return 0.0, 0.0
        if self.kind == "raise":
            raise RuntimeError("sensor read failed")
        return {"nan": (math.nan, 0.0), "shape": (1.0, 2.0, 3.0), "text": "volts"}[self.kind]


@pytest.mark.parametrize("kind, words", [("raise", "Exploding.step raised RuntimeError: sensor read failed"),
                                         ("nan", "returned (nan, 0.0); allowed: finite voltages"),
                                         ("shape", "an array of shape (3,)"),
                                         ("text", "returned 'volts'")])
def test_a_failing_python_controller_ends_its_run_as_failed(kind: str, words: str) -> None:
    r = heli3dof.run({**EXPERIMENT, "stop_time": 1.0}, controller=Exploding(0.25, kind))
    assert r.status == "failed"
    assert r.message.startswith("controller failed at t = 0.25 s: ") and words in r.message, r.message
    assert r.time[-1] == pytest.approx(0.249)  # the samples before the failure are kept


def test_the_design_report_gives_the_poles_of_the_loop_built_by_hand(tmp_path: Path) -> None:
    """`heli3dof design` of a state-space scenario: the closed-loop poles of the linear model with
    the controller, against the loop's A matrix written out here (plant ZOH, no observer)."""
    sys_ = lqg()
    save_npz(tmp_path / "ctrl.npz", sys_)
    data = {**EXPERIMENT, "controller": {"type": "state-space", "file": str(tmp_path / "ctrl.npz")}}
    scenario = heli3dof.load_scenario(data)
    from heli3dof.controller.design import report

    d = heli3dof.design(scenario)
    text = report(d, controller=(scenario.controller.describe(), scenario.controller.linear))
    plant = d.to_ss(discrete=True).plant
    Phi, Gamma, C = plant.A, plant.B[:, :2], plant.C
    A, B, Cc = sys_.A, sys_.B, sys_.C  # D = 0; inputs [r, eps, rho, lam]
    loop = np.block([[Phi, Gamma @ Cc], [B[:, 2:] @ C, A]])
    expected = np.linalg.eigvals(loop)
    import json

    got = json.loads(report(d, as_json=True, controller=("x", scenario.controller.linear)))
    poles = np.array([complex(re, im) for re, im in got["controller"]["closed_loop_poles_d"]])
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(expected), rtol=0.0, atol=1e-9)
    assert f"largest |z| = {np.abs(expected).max():.8f}: stable" in text


def test_a_study_runs_every_controller_with_its_name_in_the_summary(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="allow-code"):
        heli3dof.batch(SCENARIOS / "studies" / "controllers.toml", out=tmp_path, set={"stop_time": 6.0})
    o = heli3dof.batch(SCENARIOS / "studies" / "controllers.toml", out=tmp_path, workers=2,
                       set={"stop_time": 6.0}, allow_code=True, figures=False)
    assert o.runs == 15 and o.statuses == {"ok": 15}
    from heli3dof.studies.report import read_summary

    summary = read_summary(o.folder / "summary.csv")
    assert summary["controller"][:3] == ["lq-servo", "python pid.py:PID", "state-space lqg.npz"]
    assert summary["case"][:3] == ["lq-servo", "pid", "lqg"]
    dips = np.array(summary["elevation_dip"], dtype=float)
    assert len(set(dips.tolist())) == 15 and np.all(dips > 0.01)  # every run its own
    # on Dask: each worker imports the PID itself (only the study's data travels), the same numbers
    on_dask = heli3dof.batch(SCENARIOS / "studies" / "controllers.toml", out=tmp_path / "dask", workers=2,
                             backend="dask", set={"stop_time": 6.0}, allow_code=True, figures=False)
    assert on_dask.backend == "dask" and on_dask.computed == 15
    assert (on_dask.folder / "summary.csv").read_bytes() == (o.folder / "summary.csv").read_bytes()


def test_the_shipped_lqg_file_is_what_its_script_makes(tmp_path: Path) -> None:
    import runpy

    make = runpy.run_path(str(SCENARIOS / "controllers" / "make_lqg.py"))
    out = tmp_path / "lqg.npz"
    make["save"](make["lqg"](), out)
    with np.load(SCENARIOS / "controllers" / "lqg.npz") as shipped, np.load(out) as made:
        assert shipped.files == made.files
        for name in shipped.files:
            if shipped[name].dtype.kind in "US":
                assert shipped[name].tolist() == made[name].tolist()
            else:
                np.testing.assert_allclose(shipped[name], made[name], rtol=1e-10, atol=1e-12)


def test_a_changed_controller_file_recomputes_its_runs(tmp_path: Path) -> None:
    sys_ = lqg()
    save_npz(tmp_path / "c.npz", sys_)
    study = tmp_path / "study.toml"
    study.write_text(_toml({"name": "file-change", "scenario": {
        **{k: v for k, v in EXPERIMENT.items() if k != "name"}, "stop_time": 1.0,
        "controller": {"type": "state-space", "file": "c.npz"}}}))
    first = heli3dof.batch(study, out=tmp_path / "out", workers=0, figures=False)
    again = heli3dof.batch(study, out=tmp_path / "out", workers=0, figures=False)
    assert (first.computed, again.computed, again.reused) == (1, 0, 1)
    save_npz(tmp_path / "c.npz", ct.ss(sys_.A, sys_.B, 0.5 * sys_.C, sys_.D, TS, inputs=sys_.input_labels,
                                       outputs=sys_.output_labels))
    changed = heli3dof.batch(study, out=tmp_path / "out", workers=0, figures=False)
    assert changed.computed == 1
