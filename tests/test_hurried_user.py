"""What a hurried new user met, each through the installed `heli3dof` command, from a folder of
the user's own: the message names the key the user wrote (or the rule that ties the key it
names to it), a shipped study is found by name as a shipped scenario is, a path typed on the
command line is where the user is, a Monte Carlo range that cannot be meant is refused or warned
about, an elevation reference beyond the stops is refused, and the FMU's voltages start at hover."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from heli3dof.model.params import load_parameter_set
from heli3dof.paths import SCENARIOS

from .test_cli import heli3dof

QUICK = ["--set", "stop_time=0.5"]
BATCH = ["--workers", "1", "--quiet", "--no-figures"]


def command(folder: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*heli3dof(), *args], cwd=folder, capture_output=True, text=True, timeout=300)


def one_line_error(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


def study(folder: Path, draw: str) -> Path:
    path = folder / "mine.toml"
    path.write_text(f'''name = "mine"
base = "{SCENARIOS / 'paper-exact.toml'}"
[set]
stop_time = 0.5
[monte_carlo]
runs = 2
[[monte_carlo.draw]]
name = "mass"
parameters = ["M_f", "M_b", "M_w"]
distribution = "uniform"
{draw}
''')
    return path


# ---- the message names the key the user wrote --------------------------------------------------

@pytest.mark.parametrize("args", [["run", "paper-exact"], ["batch", "mismatch-mc"]], ids=["run", "batch"])
def test_a_bad_set_value_is_named_by_the_key_the_user_wrote(tmp_path: Path, args: list[str]) -> None:
    line = one_line_error(command(tmp_path, *args, "--set", "controller.sample_time=-1"))
    assert "--set: key 'controller.sample_time' has value -1; allowed: a finite number > 0 s" in line
    assert "matrix" not in line and "compensation.mode" not in line


@pytest.mark.parametrize("args", [["run", "paper-exact"], ["batch", "mismatch-mc"]], ids=["run", "batch"])
def test_a_key_refused_because_of_a_set_key_names_the_rule_and_the_change(tmp_path: Path,
                                                                         args: list[str]) -> None:
    """paper-exact records every 10 ms; 3 ms does not divide it: the message names the file's
    output.interval, the rule (a multiple of controller.sample_time) and the --set change."""
    line = one_line_error(command(tmp_path, *args, "--set", "controller.sample_time=0.003"))
    assert "key 'output.interval' has value 0.01" in line
    assert "a multiple of controller.sample_time (0.003 s)" in line
    assert "the rule ties it to --set controller.sample_time=0.003" in line
    assert "matrix" not in line


# ---- the same lookup for both commands ---------------------------------------------------------

def test_run_and_batch_find_a_shipped_file_by_name(tmp_path: Path) -> None:
    run = command(tmp_path, "run", "paper-exact", "--out", "out", *QUICK)
    assert run.returncode == 0, run.stderr
    batch = command(tmp_path, "batch", "mismatch-mc", "--out", "out", *BATCH, "--set", "monte_carlo.runs=1",
                    *QUICK)
    assert batch.returncode == 0, batch.stderr
    assert batch.stdout.startswith("mismatch-mc: 2 runs (2 ok)")
    assert (tmp_path / "out" / "paper-exact" / "signals.csv").is_file()
    assert (tmp_path / "out" / "mismatch-mc" / "summary.csv").is_file()


@pytest.mark.parametrize("kind, shipped", [("run", "paper-exact"), ("batch", "mismatch-mc")])
def test_a_name_that_is_nothing_lists_the_shipped_ones(tmp_path: Path, kind: str, shipped: str) -> None:
    line = one_line_error(command(tmp_path, kind, "paper-exakt"))
    what = "scenario" if kind == "run" else "study"
    assert f"paper-exakt: no such file, nor a shipped {what} of that name" in line
    assert shipped in line


# ---- a path typed on the command line is where the user is -------------------------------------

@pytest.mark.parametrize("kind", ["run", "batch"])
def test_a_set_path_is_relative_to_the_working_folder(tmp_path: Path, fmus: dict[int, str],
                                                      kind: str) -> None:
    shutil.copy(fmus[2], tmp_path / "colleague.fmu")
    args = ["run", "paper-exact"] if kind == "run" else ["batch", "mismatch-mc", *BATCH, "--set",
                                                         "monte_carlo.runs=1"]
    proc = command(tmp_path, *args, "--out", "out", *QUICK, "--set", "plant.fmu=colleague.fmu")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.startswith("paper-exact: ok, t_end 0.5 s" if kind == "run" else
                                  "mismatch-mc: 2 runs (2 ok)"), proc.stdout
    name = "paper-exact" if kind == "run" else "mismatch-mc"
    effective = (tmp_path / "out" / name / ("scenario.toml" if kind == "run" else "study.toml")).read_text()
    assert str((tmp_path / "colleague.fmu").resolve()) in effective
    missing = command(tmp_path, "run", "paper-exact", "--set", "plant.fmu=nobody.fmu")
    assert f"no file {(tmp_path / 'nobody.fmu').resolve()}" in one_line_error(missing)


# ---- Monte Carlo ranges that cannot be meant ---------------------------------------------------

def test_a_relative_range_that_reaches_a_mass_at_or_below_zero_is_refused(tmp_path: Path) -> None:
    line = one_line_error(command(tmp_path, "batch", str(study(tmp_path, "low = -10.0\nhigh = 0.1")), *BATCH))
    assert "key 'monte_carlo.draw[0].low' has value -10.0" in line
    assert "M_f = 0.72 kg x (1 + draw) within [1e-06, 1000] kg" in line and "reaches -6.48 kg" in line


def test_a_spread_beyond_fifty_percent_runs_with_a_warning_line(tmp_path: Path) -> None:
    proc = command(tmp_path, "batch", str(study(tmp_path, "low = -0.1\nhigh = 10.0")), *BATCH, "--out", "out")
    assert proc.returncode == 0, proc.stderr
    warnings = [line for line in proc.stderr.splitlines() if line.startswith("heli3dof: warning: ")]
    assert len(warnings) == 1, proc.stderr
    assert "monte_carlo.draw[0] (mass) is relative (low = -0.1, high = 10)" in warnings[0]
    assert "by up to 1000 %" in warnings[0] and "0.1 for 10 %" in warnings[0]
    quiet = command(tmp_path, "batch", str(study(tmp_path, "low = -0.1\nhigh = 0.1")), *BATCH, "--out", "out")
    assert quiet.returncode == 0 and "warning" not in quiet.stderr


# ---- an elevation reference beyond the stops ---------------------------------------------------

@pytest.mark.parametrize("value, stop", [("1.2", "eps_max"), ("-0.6", "eps_min")])
def test_an_elevation_reference_beyond_a_stop_is_refused_naming_it(tmp_path: Path, value: str,
                                                                  stop: str) -> None:
    line = one_line_error(command(tmp_path, "run", "paper-exact", "--set", f"reference.elevation={value}"))
    assert f"key 'reference.elevation' has value {value}" in line
    assert "between the plant's elevation stops eps_min = -0.5541 rad and eps_max = 0.5541 rad" in line
    assert f"beyond {stop} the arm rests on the stop" in line and "reference.beyond_stops = true" in line


def test_beyond_stops_runs_it_all_the_same(tmp_path: Path) -> None:
    proc = command(tmp_path, "run", "paper-exact", "--out", "out", *QUICK, "--set", "reference.elevation=1.2",
                   "--set", "reference.beyond_stops=true")
    assert proc.returncode == 0, proc.stderr


# ---- the FMU's voltages start at hover ---------------------------------------------------------

def test_info_shows_the_voltages_starting_at_the_hover_voltage(tmp_path: Path, fmus: dict[int, str]) -> None:
    out = command(tmp_path, "info", fmus[2])
    assert out.returncode == 0, out.stderr
    rows = {line.split()[0]: line.split() for line in out.stdout.splitlines() if line.startswith("  V_")}
    u0 = load_parameter_set("nominal").u0
    for name in ("V_f", "V_b"):
        assert float(rows[name][2]) == pytest.approx(u0, rel=1e-12)
        assert "starts at the default parameter set's hover voltage" in " ".join(rows[name])
