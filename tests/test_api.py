"""`import heli3dof`: the Python API, --set changes, design from a scenario with margins, `info`."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import control as ct
import numpy as np
import pytest

import heli3dof
from heli3dof.cli import main
from heli3dof.controller.systems import open_loop
from heli3dof.errors import ConfigError
from heli3dof.model.linear import linear_model
from heli3dof.model.params import load_parameter_set
from heli3dof.model.variables import parameter_defaults
from heli3dof.paths import SCENARIOS

PAPER = SCENARIOS / "paper-exact.toml"


# --- the package -----------------------------------------------------------------------------

def test_installed_package_is_heli3dof_only(tmp_path: Path) -> None:
    """From another folder: `heli3dof` imports with its API functions; `orchestrator` does not exist."""
    code = ("import heli3dof, importlib.util as u; "
            "print(callable(heli3dof.design), callable(heli3dof.batch), callable(heli3dof.identify), "
            "u.find_spec('orchestrator') is None, heli3dof.__version__)")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                         check=True)
    assert out.stdout.split() == ["True", "True", "True", "True", heli3dof.__version__]


def test_linear_model_D_is_the_feedthrough() -> None:
    """control.ss(m.A, m.B, m.C, m.D) is the model: the response at s = 1j equals C (sI - A)^-1 B."""
    m = linear_model(load_parameter_set("nominal"))
    assert m.D.shape == (2, 2) and not m.D.any() and m.B_w.shape == (6, 1)
    sys_ = ct.ss(m.A, m.B, m.C, m.D)
    np.testing.assert_allclose(sys_(1j), m.C @ np.linalg.solve(1j * np.eye(6) - m.A, m.B), rtol=1e-12)


# --- scenarios with changes ------------------------------------------------------------------

def test_set_changes_validate_like_the_file() -> None:
    s = heli3dof.load_scenario(PAPER, set={"stop_time": 7.0, "disturbance.0.value": 0.3,
                                           "observer.poles": [-4, -5, -6, -7, -8, -9, -10]})
    assert s.stop_time == 7.0 and s.disturbances[0].signal.value == 0.3
    assert s.observer.poles[0] == -4
    same = heli3dof.load_scenario(PAPER, set={"disturbance[0].value": 0.3, "stop_time": 7.0,
                                              "observer.poles": [-4, -5, -6, -7, -8, -9, -10]})
    assert same == s
    with pytest.raises(ConfigError) as e:
        heli3dof.load_scenario(PAPER, set={"disturbance.0.value": "big"})
    assert e.value.key == "disturbance[0].value" and "--set" in str(e.value)
    assert "finite number" in str(e.value)
    with pytest.raises(ConfigError, match="known key"):
        heli3dof.load_scenario(PAPER, set={"observer.pols": [-1]})
    with pytest.raises(ConfigError, match=r"no \[3\]"):
        heli3dof.load_scenario(PAPER, set={"disturbance.3.value": 1.0})


def test_parse_assignments_reads_toml_values() -> None:
    from heli3dof.config.overrides import parse_assignments

    got = parse_assignments(["a=0.3", "b=true", "c=[-8, -9]", 'd="x y"', "e=quanser-catalog", "f=3"])
    assert got == {"a": 0.3, "b": True, "c": [-8, -9], "d": "x y", "e": "quanser-catalog", "f": 3}
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_assignments(["stop_time"])


def test_run_result_and_save_round_trip(tmp_path: Path) -> None:
    r = heli3dof.run("paper-exact", set={"stop_time": 5.5})
    assert r.status == "ok" and r.time[-1] == pytest.approx(5.5)
    assert np.array_equal(r["elevation"], r.data[:, r.names.index("elevation")])
    assert r.units["elevation"] == "rad" and r.metrics.onset == 5.0
    df = r.to_pandas()
    assert df.index.name == "time" and np.array_equal(df["elevation"].to_numpy(), r["elevation"])
    assert df.attrs["units"]["w_d"] == "N.m"
    folder = r.save(tmp_path, formats=["csv", "json"])
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["metrics.json", "run.json", "scenario.toml", "signals.csv"]
    # the written scenario is the one that ran: read back, it validates to the same scenario
    again = heli3dof.load_scenario(folder / "scenario.toml")
    assert again == r.scenario and again.stop_time == 5.5
    assert json.loads((folder / "metrics.json").read_text())["set"] == {"stop_time": 5.5}
    with pytest.raises(KeyError, match="no signal 'elev'"):
        r["elev"]


# --- design ----------------------------------------------------------------------------------

def test_design_of_a_scenario_uses_its_set_and_observer() -> None:
    poles = [-10.0, -9.0, -8.0, -7.0, -6.0, -5.0, -4.0]
    d = heli3dof.design(PAPER, set={"observer.poles": poles, "design.overrides.K_t": 0.1})
    np.testing.assert_allclose(np.sort(d.poles["observer"].real), poles, rtol=1e-6)
    assert d.model.K_t == 0.1
    # the paper's sign: the closed loop is A_e + B_e K (python-control's lqr gives -K)
    K_lqr, _, _ = ct.lqr(d.servo.A_e, d.servo.B_e, d.servo.Q, d.servo.R)
    np.testing.assert_allclose(d.K, -K_lqr, rtol=1e-9)


def test_named_systems() -> None:
    d = heli3dof.design(PAPER)
    s = d.to_ss()
    assert s.plant.input_labels == ["u_f", "u_b", "w_d"] and s.plant.output_labels == ["eps", "rho", "lam"]
    assert s.servo_loop.output_labels[-2:] == ["u_f", "u_b"]
    np.testing.assert_allclose(np.sort_complex(s.servo_loop.poles()), np.sort_complex(d.poles["servo"]),
                               rtol=1e-8)
    sd = d.to_ss(discrete=True)
    assert sd.observer.dt == d.servo.sample_time
    np.testing.assert_allclose(np.sort_complex(sd.observer.poles()), np.sort_complex(d.poles["observer_d"]),
                               rtol=1e-9)
    # wired by signal name, the observer follows a constant w_d step that it does not measure
    loop = ct.interconnect([s.plant, s.observer], inplist=["u_f", "u_b", "w_d"], outlist=["w_d_hat"],
                           inputs=["u_f", "u_b", "w_d"], outputs=["w_d_hat"], check_unused=False)
    t = np.linspace(0.0, 5.0, 501)
    w = np.vstack([np.zeros((2, t.size)), np.full(t.size, 0.1)])
    assert np.ravel(ct.forced_response(loop, t, w).outputs)[-1] == pytest.approx(0.1, rel=1e-4)


@pytest.mark.parametrize("observer", [True, False], ids=["observer", "derivative-filter"])
def test_margins_agree_with_the_closed_loop_eigenvalues(observer: bool) -> None:
    """The gain margin is where the loop with that channel's gain scaled loses stability, and at
    the gain crossover |L| = 1 with the phase 180 deg - PM from -180 (independent checks)."""
    changes = {} if observer else {"observer.enabled": False, "compensation.mode": "off"}
    d = heli3dof.design(PAPER, set=changes)
    A, B, C = open_loop(d)
    if observer:  # the loop cut nowhere has the servo's and the observer's discrete poles (separation)
        both = np.concatenate([d.poles["servo_d"], d.poles["observer_d"]])
        np.testing.assert_allclose(np.sort(np.abs(np.linalg.eigvals(A + B @ C))), np.sort(np.abs(both)),
                                   rtol=1e-9)
    else:  # stable, and not the observer loop's margins
        assert np.max(np.abs(np.linalg.eigvals(A + B @ C))) < 1.0
        assert d.margins()[0].phase_margin != pytest.approx(heli3dof.design(PAPER).margins()[0].phase_margin)
    ts = d.servo.sample_time
    for i, m in enumerate(d.margins()):
        j = 1 - i
        closed = A + np.outer(B[:, j], C[j])

        def radius(k: float, closed: np.ndarray = closed, i: int = i) -> float:
            return float(np.max(np.abs(np.linalg.eigvals(closed + k * np.outer(B[:, i], C[i])))))

        assert 0.0 < m.gain_margin < 1.0
        assert radius(m.gain_margin * 1.02) < 1.0 < radius(m.gain_margin * 0.98)
        z = np.exp(1j * m.gain_crossover * ts)
        L = -C[i] @ np.linalg.solve(z * np.eye(len(A)) - closed, B[:, i])
        assert abs(L) == pytest.approx(1.0, abs=1e-3)
        assert math.degrees(np.angle(-L)) == pytest.approx(-m.phase_margin, abs=0.2) or \
            math.degrees(np.angle(-L)) == pytest.approx(m.phase_margin, abs=0.2)


def test_cli_design_scenario_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", str(PAPER), "--json", "--set", "observer.poles=[-4,-5,-6,-7,-8,-9,-10]"]) == 0
    out = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(sorted(p[0] for p in out["observer_poles"]), [-10, -9, -8, -7, -6, -5, -4],
                               rtol=1e-6)
    assert "u = +K x_e" in out["sign_convention"] and [m["channel"] for m in out["margins"]] == ["V_f", "V_b"]
    assert main(["design", str(PAPER)]) == 0
    text = capsys.readouterr().out
    assert "margins at the plant input" in text and "u = +K x_e" in text
    assert main(["design", "--set", "stop_time=3"]) == 2
    assert "--set with a SCENARIO" in capsys.readouterr().err


def test_cli_run_writes_the_effective_scenario(tmp_path: Path) -> None:
    assert main(["run", "paper-off", "--out", str(tmp_path), "--set", "stop_time=5.2",
                 "--set", "output.formats=['json']"]) == 0
    written = tmp_path / "paper-off" / "scenario.toml"
    assert "--set stop_time=5.2" in written.read_text()
    s = heli3dof.load_scenario(written)
    assert s.stop_time == 5.2 and s.output.formats == ("json",) and s.compensation == "off"


# --- the command line ------------------------------------------------------------------------

def test_version_and_help(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"heli3dof {heli3dof.__version__}"
    for command in ("run", "batch", "design", "info", "demo", "identify", "export-ssp", "build-fmu"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = capsys.readouterr().out
        assert "exit status:" in text and "2: a bad command line" in text, command
    with pytest.raises(SystemExit):
        main(["batch", "--help"])
    assert "--set KEY=VALUE" in capsys.readouterr().out


def test_info_lists_parameters_types_and_platforms(fmus: dict[int, str],
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    import platform

    for version in (2, 3):
        assert main(["info", fmus[version]]) == 0
        text = capsys.readouterr().out
        assert f"FMI version    {version}.0" in text and "Co-Simulation, Model Exchange" in text
        assert ("x86_64-linux" if version == 3 else "linux64") in text or platform.machine() != "x86_64"
        rows = {line.split()[0]: line.split() for line in text.split("parameters (")[1].splitlines()[2:]}
        for name, start in parameter_defaults().items():
            assert float(rows[name][2]) == pytest.approx(start), name
        assert "Thrust factor" in text and "N/V" in text


def test_task_size_spreads_small_studies_over_every_worker() -> None:
    from heli3dof.studies.schedule import task_size

    assert task_size(8, 2, 16) == 1          # plant-swap: 8 tasks, both workers busy
    assert task_size(18, 2, 16) == 3         # 6 tasks of 3 (was 16 + 2)
    assert task_size(200, 2, 16) == 16       # large studies keep the lockstep groups
    assert task_size(5, 0, 16) == 2          # inline: as one worker


def test_the_chatter_the_figures_explain_is_the_quantisation() -> None:
    """The note under the estimate and voltage figures: without quantisation the chatter goes."""
    from heli3dof.output.plots import QUANTISATION_NOTE

    assert "sensor.quantise = false" in QUANTISATION_NOTE
    spread = {}
    for quantise in (True, False):
        r = heli3dof.run("clay-exact", set={"sensor.quantise": quantise, "stop_time": 15.0})
        late = r.time > 10.0
        spread[quantise] = (np.std(r["w_d_est"][late]), np.std(r["V_f"][late]))
    assert spread[True][0] > 1e-2 and spread[True][1] > 0.1            # N.m, V
    assert spread[False][0] < 1e-4 and spread[False][1] < 1e-2


def test_batch_console_names_each_failure_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Drawn disturbance times below zero fail their runs: the console gives the reason, its count
    and a run; --set changes the study (monte_carlo.runs) and the base scenario (stop_time)."""
    study = tmp_path / "neg.toml"
    study.write_text(f'''name = "neg"
base = "{PAPER}"
output = {{ figures = false }}
[monte_carlo]
runs = 40
seed = 1
[[monte_carlo.draw]]
name = "onset"
keys = ["disturbance[0].time"]
distribution = "uniform"
low = -9.0
high = -6.0
relative = false
''')
    code = main(["batch", str(study), "--workers", "0", "--quiet", "--out", str(tmp_path / "out"),
                 "--set", "monte_carlo.runs=3", "--set", "stop_time=0.05"])
    out = capsys.readouterr().out
    assert code == 1
    assert "neg: 3 runs (3 error)" in out
    reason = [line for line in out.splitlines() if line.startswith("  3 error like: ")]
    assert len(reason) == 1
    assert reason[0].startswith("  3 error like: run c000-s0000: disturbance[0].time = -")
    assert "allowed: a finite number >= 0 s" in reason[0]
    record = json.loads((tmp_path / "out" / "neg" / "batch.json").read_text())
    assert record["failures"][0]["count"] == 3 and record["runs"] == 3
    written = (tmp_path / "out" / "neg" / "study.toml").read_text()
    assert "# with --set monte_carlo.runs=3, stop_time=0.05" in written


def test_failure_reason_groups_run_specific_numbers() -> None:
    from heli3dof.studies.batch import failure_reason

    a = failure_reason("plant.overrides.M_f = -0.4313751651666652; allowed: a number > 0")
    assert a == failure_reason("plant.overrides.M_f = -0.39597; allowed: a number > 0")
    assert a == "plant.overrides.M_f = #; allowed: a number > 0"
    assert failure_reason("no result within batch.timeout = 0.02 s") == "no result within batch.timeout = # s"


def test_figure_labels_are_words_with_units() -> None:
    from heli3dof.config.study_schema import load_study
    from heli3dof.studies.report import key_label, metric_label

    sweep = load_study(SCENARIOS / "studies" / "compensation-sweep.toml")
    assert key_label(sweep, "disturbance[0].value") == "wind torque w_d step size [N·m]"
    assert key_label(sweep, "compensation.mode") == "compensation mode"
    assert key_label(sweep, "plant.overrides.K_t") == "plant K_t [N/V]"
    mc = load_study(SCENARIOS / "studies" / "mismatch-mc.toml")
    assert key_label(mc, "draw.mass") == "drawn mass: relative change of M_f, M_b, M_w (0.1 = +10 %)"
    assert metric_label("elevation_dip") == "elevation dip [rad]"
    assert metric_label("settling_time") == "settling time [s]"
    assert metric_label("elevation_settling_time") == "elevation settling time (2 %) [s]"
    assert metric_label("travel_2_overshoot") == "travel step 2: overshoot [%]"
    assert metric_label("time_on_eps_min") == "time on the lower elevation stop [s]"
    from heli3dof.sim.metrics import SCALARS
    from heli3dof.studies.report import UNITS

    assert set(UNITS) == set(SCALARS)  # every scalar figure has its unit
