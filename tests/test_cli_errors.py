"""Every user error of every subcommand, through the installed `heli3dof` command: one line on
stderr naming the file or key, the value and what is allowed, exit status 2, no traceback;
Ctrl-C exits 130 with one line; a closed output pipe exits 141 without a word."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from heli3dof.paths import MODELS, SCENARIOS

from .test_cli import heli3dof

SHORT = "stop_time = 1.0\n[output]\nformats = ['json']\n"
#: A log of 1.5 s at 1 ms at rest (enough for one window of 1 s), and one of 0.5 s.
LOG_HEADER = "time,V_f,V_b,elevation,pitch,travel\n"
LONG_LOG = LOG_HEADER + "".join(f"{i * 0.001!r},1.0,1.0,0.0,0.0,0.0\n" for i in range(1501))
SHORT_LOG = LOG_HEADER + "".join(f"{i * 0.001!r},1.0,1.0,0.0,0.0,0.0\n" for i in range(501))
STUDY = f"""name = "mini"
base = "{SCENARIOS / 'paper-exact.toml'}"
[set]
stop_time = 1.0
"""

# (id, files to write: name -> text, arguments, every string the one line must hold)
CASES = [
    ("info-missing", {}, ["info", "none.fmu"], ["none.fmu", "does not exist", "allowed: an .fmu file"]),
    ("info-folder", {"d.fmu/x": ""}, ["info", "d.fmu"], ["FMU d.fmu is a folder, not a file"]),
    ("info-not-zip", {"fake.fmu": "not a zip"}, ["info", "fake.fmu"],
     ["fake.fmu", "not a readable FMU", "File is not a zip file", "allowed:"]),
    ("run-missing", {}, ["run", "none.toml"], ["none.toml", "no such file", "an existing scenario file"]),
    ("run-folder", {"dir.toml/x": ""}, ["run", "dir.toml"], ["dir.toml: a folder, not a file"]),
    ("run-toml-syntax", {"s.toml": "stop_time = 1\n[observer\nenabled = true\n"}, ["run", "s.toml"],
     ["s.toml:2:10: not valid TOML: Expected ']' at the end of a table declaration"]),
    ("run-degrees", {"s.toml": "stop_time = 1\n[reference]\nelevation = 30\n"}, ["run", "s.toml"],
     ["s.toml", "'reference.elevation'", "30.0", "within ±1.571 rad", "radians, not degrees"]),
    ("run-travel-steps", {"s.toml": "stop_time = 1\n[reference.travel]\ntype = 'steps'\ntimes = [0.5]\n"
                                    "values = [90]\n"}, ["run", "s.toml"],
     ["'reference.travel.values'", "[90.0]", "within ±3.142 rad"]),
    ("run-travel-ramp", {"s.toml": "stop_time = 10\n[reference.travel]\ntype = 'ramp'\nslope = 0.5\n"},
     ["run", "s.toml"], ["'reference.travel.slope'", "0.5", "reaches 5 rad at t = 10 s"]),
    ("run-sample-time", {"s.toml": "stop_time = 1\n[controller]\nsample_time = 0.5\n"}, ["run", "s.toml"],
     ["'controller.sample_time'", "0.5", "<= 0.02 s", "50 Hz"]),
    ("run-stop-time", {"s.toml": "stop_time = 1.0015\n"}, ["run", "s.toml"],
     ["'stop_time'", "1.0015", "a multiple of controller.sample_time (0.001 s)", "1.001 or 1.002"]),
    ("run-too-many-samples", {"s.toml": "stop_time = 1e300\n"}, ["run", "s.toml"],
     ["'stop_time'", "1e+300", "at most 1e+09 samples", "stop_time <= 1e+06 s"]),
    ("run-interval-too-long", {"s.toml": "stop_time = 1\n[output]\ninterval = 2\n"}, ["run", "s.toml"],
     ["'output.interval'", "2.0", "<= stop_time (1 s)"]),
    ("run-gust-rate", {"s.toml": "stop_time = 1\n[[disturbance]]\ntype = 'gust'\namplitude = 1\n"
                                 "duration = 1\nrate = 1e300\n"}, ["run", "s.toml"],
     ["'disturbance[0].rate'", "1e+300", "<= 1 / controller.sample_time (1000 gusts/s)"]),
    ("run-prbs-bit-time", {"s.toml": "stop_time = 1\n[[excitation]]\ntype = 'prbs'\namplitude = 1\n"
                                     "bit_time = 1e-300\nduration = 1\n"}, ["run", "s.toml"],
     ["'excitation[0].bit_time'", "1e-300", ">= controller.sample_time (0.001 s)"]),
    ("run-chirp-nyquist", {"s.toml": "stop_time = 1\n[[excitation]]\ntype = 'chirp'\namplitude = 1\n"
                                     "f0 = 0\nf1 = 600\nduration = 1\n"}, ["run", "s.toml"],
     ["'excitation[0].f1'", "600", "<= 500 Hz, the Nyquist frequency"]),
    ("run-kalman-poles", {"s.toml": "stop_time = 1\n[observer]\nmethod = 'kalman'\n"
                                    "poles = [-8, -9, -10, -11, -12, -13, -14]\n"}, ["run", "s.toml"],
     ["'observer.poles'", "no 'poles' with observer.method = 'kalman'", "applies to method = 'place'"]),
    ("run-foreign-folder", {"s.toml": "name = 'mine'\n" + SHORT, "out/mine/notes.txt": "my notes"},
     ["run", "s.toml", "--out", "out"], ["out/mine", "not a heli3dof run's", "not replaced"]),
    ("run-out-is-file", {"s.toml": SHORT, "out": "a file"}, ["run", "s.toml", "--out", "out"],
     ["out is a file, not a folder; allowed: a folder for the results (--out)"]),
    ("run-no-argument", {}, ["run"], ["heli3dof run: error:", "scenario", "heli3dof run --help"]),
    ("design-unknown-set", {}, ["design", "--params", "nope"],
     ["no parameter set named 'nope'", "nominal, quanser-catalog", str(MODELS)]),
    ("design-sample-time", {}, ["design", "--sample-time", "-1"], ["sample_time", "-1", "> 0"]),
    ("identify-short-log", {"short.csv": SHORT_LOG, "long.csv": LONG_LOG},
     ["identify", "short.csv", "long.csv", "--out", "x.toml"],
     ["short.csv (501 samples, 0.5 s)", "too short for one window of 1 s", "leave the short log out"]),
    ("identify-no-excitation", {"long.csv": LONG_LOG}, ["identify", "long.csv", "--out", "x.toml"],
     ["long.csv does not excite the plant enough", "asked for: thrust_e (", "; gravity_e ("]),
    ("identify-unknown-prior", {"long.csv": LONG_LOG}, ["identify", "long.csv", "--prior", "nope"],
     ["no parameter set named 'nope'"]),
    ("export-ssp-unknown-set", {}, ["export-ssp", "nope", "--out", "x.ssp"],
     ["no parameter set named 'nope'"]),
    ("batch-negative-workers", {"study.toml": STUDY}, ["batch", "study.toml", "--workers", "-1"],
     ["'--workers'", "-1", ">= 1, or 0 to run every run in this process"]),
    ("batch-dask-zero-workers", {"study.toml": STUDY},
     ["batch", "study.toml", "--workers", "0", "--backend", "dask"], ["'--workers'", "0", ">= 1"]),
    ("batch-too-many-runs", {"study.toml": STUDY + "[monte_carlo]\nruns = 1000000000000\n"},
     ["batch", "study.toml"], ["'monte_carlo.runs'", "1000000000000", "at most 1,000,000 runs"]),
    ("batch-missing", {}, ["batch", "none.toml"], ["none.toml", "no such file"]),
    ("build-fmu-out-is-file", {"out": "a file"}, ["build-fmu", "--out", "out"], ["out", "Not a directory"]),
    ("demo-out-is-file", {"out": "a file"}, ["demo", "--out", "out"],
     ["out is a file, not a folder; allowed: a folder for the results (--out)"]),
]


def _write(folder: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text(text)


@pytest.mark.parametrize("files, args, expected", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_user_error_is_one_line_and_status_2(tmp_path: Path, files: dict[str, str], args: list[str],
                                             expected: list[str]):
    _write(tmp_path, files)
    proc = subprocess.run([*heli3dof(), *args], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert_one_line_error(proc, expected)


def assert_one_line_error(proc: subprocess.CompletedProcess[str], expected: list[str]) -> None:
    """Exit 2, one line on stderr holding every text of `expected`, nothing on stdout, no traceback."""
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    for text in expected:
        assert text in lines[0], (text, lines[0])


def test_foreign_folder_is_left_alone(tmp_path: Path):
    """A scenario named like a folder of the user's is refused, and that folder is not touched."""
    _write(tmp_path, {"s.toml": "name = 'mine'\n" + SHORT, "out/mine/notes.txt": "my notes"})
    proc = subprocess.run([*heli3dof(), "run", "s.toml", "--out", "out"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["mine"]
    assert [p.name for p in (tmp_path / "out" / "mine").iterdir()] == ["notes.txt"]


@pytest.mark.parametrize("args", [["design"], ["info", "FMU"], ["run", "s.toml", "--out", "out"]],
                         ids=["design", "info", "run"])
def test_closed_pipe_exits_quietly(tmp_path: Path, fmus: dict[int, str], args: list[str]):
    """stdout is a pipe whose reader is gone (as `| head -1` leaves it): no message, status 141."""
    _write(tmp_path, {"s.toml": SHORT})
    args = [fmus[2] if a == "FMU" else a for a in args]
    read, write = os.pipe()
    os.close(read)
    try:
        proc = subprocess.run([*heli3dof(), *args], cwd=tmp_path, stdout=write, stderr=subprocess.PIPE,
                              text=True, timeout=120)
    finally:
        os.close(write)
    assert proc.returncode == 141
    assert proc.stderr == ""
    if args[0] == "run":  # the files are written before the summary is printed
        assert (tmp_path / "out" / "s" / "metrics.json").is_file()


def test_ctrl_c_during_a_run_is_one_line_and_status_130(tmp_path: Path, fmus: dict[int, str]):
    # 3000 s with 100 RK4 substeps per sample: half a minute of computing in the native kernel
    _write(tmp_path, {"long.toml": "stop_time = 3000.0\n[plant]\noverrides = { step_size = 1e-5 }\n"
                                   "[output]\nformats = ['json']\n"})
    proc = subprocess.Popen([*heli3dof(), "run", "long.toml", "--out", "out"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2.5)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert err == "heli3dof: interrupted\n" and out == ""
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_out_of_memory_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]):
    """A run too long for the memory (numpy's allocation error is a MemoryError) is a message."""
    from heli3dof.cli import main
    from heli3dof.experiment import run as experiment_run

    def too_big(*_: object) -> None:
        raise MemoryError("Unable to allocate 74.5 GiB for an array with shape (10000000001,)")

    monkeypatch.setattr(experiment_run, "run_scenario", too_big)
    _write(tmp_path, {"s.toml": SHORT})
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err == ("heli3dof: error: not enough memory (Unable to allocate 74.5 GiB for an array with shape "
                   "(10000000001,)); a shorter stop_time, fewer runs or a larger output.interval need less\n")
