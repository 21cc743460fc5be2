"""`heli3dof run`, `design` and `demo` end to end: files written and read back, clear errors."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from fmpy.util import read_csv

from heli3dof.cli import main
from heli3dof.paths import SCENARIOS
from heli3dof.sim.loop import PLAN_SIGNALS, SIGNALS

#: what a run of the paper's servo writes with output.signals = "all" (the plan: the tracking servo's)
WRITTEN = [name for name in SIGNALS if name not in PLAN_SIGNALS]

SHORT = """
name = "short"
description = "wind torque step, 1.5 s"
stop_time = 1.5

[compensation]
mode = "exact"

[[disturbance]]
type = "step"
time = 0.5
value = 0.647

[output]
formats = ["csv", "mat", "json", "png", "svg"]
"""


def heli3dof() -> list[str]:
    """The installed `heli3dof` command of this environment."""
    script = Path(sys.executable).with_name("heli3dof")
    found = str(script) if script.exists() else shutil.which("heli3dof")
    if found is None:
        pytest.skip("the heli3dof command is not installed")
    return [found]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory, fmus: dict[int, str]) -> tuple[Path, str]:
    """`main(['run', ...])` on a short scenario, once: (output folder, printed summary)."""
    tmp = tmp_path_factory.mktemp("cli")
    scenario = tmp / "short.toml"
    scenario.write_text(SHORT)
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["run", str(scenario), "--out", str(tmp / "results")])
    assert code == 0
    return tmp / "results" / "short", out.getvalue()


def test_run_writes_every_file(short_run: tuple[Path, str]):
    folder, printed = short_run
    for name in ("signals.csv", "signals.mat", "metrics.json", "run.png", "run.svg", "scenario.toml"):
        assert (folder / name).stat().st_size > 0, name
    assert not list(folder.glob(".*")), "temporary files left behind"
    assert "short: ok" in printed and "final w_d estimate" in printed and str(folder) in printed
    assert "disturbance onset 0.5 s" in printed


def test_summary_of_a_tracking_run_without_disturbance(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    """A run without a disturbance torque but with an elevation step then a travel step prints a
    line of figures per step (from each step's start) and no dip or disturbance settling time
    (they would measure nothing); its metrics.json holds the same, the disturbance figures null."""
    scenario = tmp_path / "calm.toml"
    text = SHORT[:SHORT.index("[[disturbance]]")] + SHORT[SHORT.index("[output]"):]
    text = text.replace('formats = ["csv", "mat", "json", "png", "svg"]', 'formats = ["json"]')
    steps = ('[reference.elevation]\ntype = "steps"\ntimes = [0.2]\nvalues = [0.05]\n\n'
             '[reference.travel]\ntype = "steps"\ntimes = [0.8]\nvalues = [0.1]\n\n[output]')
    text = text.replace("[output]", steps)
    scenario.write_text(text)
    assert main(["run", str(scenario), "--out", str(tmp_path / "results")]) == 0
    printed = capsys.readouterr().out
    assert "elevation step 0 -> 0.05 rad at 0.2 s: rise time " in printed
    assert "travel step 0 -> 0.1 rad at 0.8 s: rise time " in printed
    assert "dip" not in printed and "disturbance onset" not in printed and "w_d estimate" not in printed
    assert "whole run: max |elevation error| 0.05" in printed and "short: ok, t_end 1.5 s" in printed
    m = json.loads((tmp_path / "results" / "short" / "metrics.json").read_text())
    assert m["onset"] is None and m["elevation_dip"] is None and m["settling_time"] is None
    assert [(c["axis"], c["start"], c["final"]) for c in m["tracking"]] == [("elevation", 0.2, 0.05),
                                                                           ("travel", 0.8, 0.1)]
    assert m["limits"] == "" and m["tracking"][0]["rms_error"] > 0  # (the slow servo rises in 10 s)


def test_csv_reads_back_with_fmpy(short_run: tuple[Path, str]):
    folder, _ = short_run
    traj = read_csv(folder / "signals.csv")
    assert list(traj.dtype.names) == WRITTEN
    assert len(traj) == 1501
    np.testing.assert_allclose(traj["time"][[0, -1]], [0.0, 1.5])
    assert traj["w_d"][traj["time"] >= 0.5].min() == 0.647 and traj["w_d"][traj["time"] < 0.5].max() == 0.0
    assert traj["w_d_est"][-1] == pytest.approx(0.647, rel=0.05)


def test_mat_file_holds_signals_units_and_status(short_run: tuple[Path, str]):
    folder, _ = short_run
    mat = scipy.io.loadmat(folder / "signals.mat", squeeze_me=True, struct_as_record=False)
    csv = read_csv(folder / "signals.csv")
    for name in WRITTEN:
        np.testing.assert_array_equal(mat[name], csv[name])  # CSV is exact (shortest repr)
    assert mat["units"].elevation == "rad" and mat["units"].w_d == "N.m" and mat["units"].V_f == "V"
    assert mat["info"].status == "ok"


def test_metrics_json(short_run: tuple[Path, str]):
    folder, _ = short_run
    m = json.loads((folder / "metrics.json").read_text())
    assert m["scenario"] == "short" and m["status"] == "ok" and m["onset"] == 0.5
    assert 0.0 < m["elevation_dip"] < 0.1 and m["t_end"] == 1.5 and m["wall_time"] > 0
    assert m["tracking"] == [] and m["max_elevation_deviation"] == m["peak_elevation_deviation"]


def test_installed_command_runs_a_shipped_scenario_subset(tmp_path: Path, fmus: dict[int, str]):
    text = (SCENARIOS / "paper-off.toml").read_text().replace("stop_time = 30.0", "stop_time = 1.0")
    text = text.replace('formats = ["csv", "mat", "json", "png"]', 'formats = ["csv", "json"]')
    text = text.replace('[output]\n', '[output]\nsignals = ["elevation", "w_d_est", "V_f"]\n')
    scenario = tmp_path / "paper-off.toml"
    scenario.write_text(text)
    proc = subprocess.run([*heli3dof(), "run", str(scenario), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "paper-off: ok" in proc.stdout
    traj = read_csv(tmp_path / "out" / "paper-off" / "signals.csv")
    assert traj.dtype.names == ("time", "elevation", "w_d_est", "V_f")
    assert len(traj) == 101  # interval 0.01 s
    assert not (tmp_path / "out" / "paper-off" / "signals.mat").exists()


def _run_cli(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*heli3dof(), *args], capture_output=True, text=True, timeout=120)


def test_bad_scenario_gives_one_message_and_no_traceback(tmp_path: Path):
    bad = tmp_path / "bad.toml"
    bad.write_text("stop_time = 1\n[observer]\npoles = [1, 2]\n")
    proc = _run_cli(["run", str(bad)])
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert str(bad) in lines[0] and "observer.poles" in lines[0] and "[1, 2]" in lines[0]


def test_missing_fmu_and_missing_scenario_are_clear(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    scenario = tmp_path / "s.toml"
    scenario.write_text("stop_time = 1\n[plant]\nfmu = 'third-party/Plant.fmu'\n")
    assert main(["run", str(scenario)]) == 2
    err = capsys.readouterr().err
    assert "plant.fmu" in err and "third-party/Plant.fmu" in err and "existing .fmu" in err
    assert "Traceback" not in err
    assert main(["run", str(tmp_path / "none.toml")]) == 2
    assert "an existing scenario file" in capsys.readouterr().err


def test_fmu_that_is_not_an_fmu(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    (tmp_path / "fake.fmu").write_text("not a zip")
    scenario = tmp_path / "s.toml"
    scenario.write_text("stop_time = 1\n[plant]\nfmu = 'fake.fmu'\n")
    assert main(["run", str(scenario), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "fake.fmu" in err and "not a readable FMU" in err


def test_design_command(capsys: pytest.CaptureFixture[str]):
    assert main(["design", "--json", "--sample-time", "0.002"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["params"] == "nominal" and report["sample_time"] == 0.002
    assert np.array(report["K"]).shape == (2, 8)
    assert main(["design"]) == 0
    assert "servo gain K" in capsys.readouterr().out
    assert main(["design", "--params", "quanser-catalog"]) == 2
    err = capsys.readouterr().err
    assert "hover voltage" in err and "Traceback" not in err


def test_demo_on_short_scenarios(tmp_path: Path, fmus: dict[int, str], capsys: pytest.CaptureFixture[str]):
    """The demo's whole path (8 scenarios, figures, summary, checks) on 8 s versions of them."""
    from heli3dof.demo import run_demo

    folder = tmp_path / "scenarios"
    folder.mkdir()
    for path in SCENARIOS.glob("*.toml"):  # the demo's eight and any others (not run)
        text = re.sub(r"^stop_time = .*$", "stop_time = 8.0", path.read_text(), flags=re.M)
        (folder / path.name).write_text(text.replace('"png"', '"json"'))
    assert run_demo(tmp_path / "out", folder)
    printed = capsys.readouterr().out
    assert "exact/off = 0.4" in printed and "PASS" in printed and "FAIL" not in printed
    for fig in ("fig3-estimate-wind", "fig4-elevation-wind", "fig5-estimate-clay", "fig6-elevation-clay",
                "fig7-front-voltage-clay"):
        assert (tmp_path / "out" / f"{fig}.png").stat().st_size > 10_000
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["checks"]["wind"]["passed"] and summary["checks"]["clay"]["ratio_exact_off"] <= 0.5
    from heli3dof.demo import CLAY, PAPER, TRACKING

    assert set(summary["runs"]) == {*PAPER, *CLAY, *TRACKING}
