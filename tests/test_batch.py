"""Batches: the same numbers whatever the worker count, backend or interruption; failures are
recorded and the rest is right; plants swap; the summary, Parquet and figures are written."""

from __future__ import annotations

import argparse
import csv
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from heli3dof.config.study import Study
from heli3dof.config.study_schema import load_study
from heli3dof.errors import FMUError, Heli3DoFError
from heli3dof.experiment.run import run_scenario
from heli3dof.fmu.third_party import PYTHON_PLANT_VARIABLES
from heli3dof.output.numbers import number
from heli3dof.paths import ROOT, SCENARIOS
from heli3dof.sim.metrics import compute_metrics
from heli3dof.studies.batch import run_batch
from heli3dof.studies.command import add_batch_arguments, batch_main

BASE = SCENARIOS / "paper-exact.toml"
#: A 50-run study: 2 compensation modes x 25 Monte Carlo plants (mass, thrust factor), 3 s each.
FIFTY = f"""
name = "fifty"
base = "{BASE}"
[set]
stop_time = 3.0
disturbance = [{{ type = "step", time = 0.5, value = 0.647 }}]
[matrix]
"compensation.mode" = ["off", "exact"]
[monte_carlo]
runs = 25
seed = 5
[[monte_carlo.draw]]
name = "mass"
parameters = ["M_f", "M_b", "M_w"]
distribution = "uniform"
low = -0.2
high = 0.2
[[monte_carlo.draw]]
name = "thrust"
parameters = ["K_t"]
distribution = "normal"
std = 0.05
[output]
figures = false
"""
#: HeliPy's [plant.variables], as an inline TOML table.
HELIPY_MAP = "{ " + ", ".join(f'{k} = "{v}"' for k, v in PYTHON_PLANT_VARIABLES.items()) + " }"


def study_file(folder: Path, text: str, name: str) -> Path:
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


def summary(folder: Path, name: str) -> bytes:
    return (folder / name / "summary.csv").read_bytes()


def rows(folder: Path, name: str) -> list[dict[str, str]]:
    with open(folder / name / "summary.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def fifty(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, bytes]:
    """The 50-run study and its summary computed in this process (workers = 0)."""
    folder = tmp_path_factory.mktemp("fifty")
    path = study_file(folder, FIFTY, "fifty")
    outcome = run_batch(load_study(path), folder / "inline", workers=0, progress=False)
    assert outcome.statuses == {"ok": 50} and outcome.computed == 50
    return path, summary(folder / "inline", "fifty")


def test_workers_and_backends_give_bitwise_identical_summaries(fifty: tuple[Path, bytes],
                                                               tmp_path: Path) -> None:
    path, reference = fifty
    # one worker, replaced after every second task; two workers; dask LocalCluster of two processes
    recycled = study_file(tmp_path, path.read_text() + "[batch]\nrecycle_after = 2\n", "recycled")
    one = run_batch(load_study(recycled), tmp_path / "one", workers=1, progress=False)
    assert one.workers == 1 and one.computed == 50 and len(one.peak_rss_workers_mb) == 2  # recycled once
    two = run_batch(load_study(path), tmp_path / "two", workers=2, backend="process", progress=False)
    assert two.workers == 2 and len(two.peak_rss_workers_mb) == 2
    pytest.importorskip("distributed")
    dask = run_batch(load_study(path), tmp_path / "dask", workers=2, backend="dask", progress=False)
    assert dask.backend == "dask" and dask.computed == 50
    assert summary(tmp_path / "one", "fifty") == reference  # the study name, not the file name
    assert summary(tmp_path / "two", "fifty") == reference
    assert summary(tmp_path / "dask", "fifty") == reference
    again = run_batch(load_study(path), tmp_path / "two", workers=2, progress=False)
    assert again.computed == 0 and again.reused == 50 and summary(tmp_path / "two", "fifty") == reference


def test_killed_and_resumed_batch_gives_the_same_summary(fifty: tuple[Path, bytes], tmp_path: Path) -> None:
    path, reference = fifty
    slow = study_file(tmp_path, path.read_text() + "[batch]\ngroup_size = 1\n", "slow")  # 50 tasks
    parts = tmp_path / "out" / "fifty" / "parts"
    command = [sys.executable, "-m", "heli3dof", "batch", str(slow), "--workers", "1", "--out",
               str(tmp_path / "out"), "--quiet", "--no-figures"]
    proc = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    limit = time.monotonic() + 120
    while time.monotonic() < limit and proc.poll() is None:
        if parts.is_dir() and sum(1 for p in parts.iterdir() if not p.name.startswith(".")) >= 5:
            break
        time.sleep(0.002)
    assert proc.poll() is None, "the batch finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()  # its worker stops after its task: only the main process writes results
    done = sum(1 for p in parts.iterdir() if p.suffix == ".jsonl" and not p.name.startswith("."))
    assert 5 <= done < 50 and not (tmp_path / "out" / "fifty" / "summary.csv").exists()
    resumed = run_batch(load_study(slow), tmp_path / "out", workers=2, progress=False)
    assert resumed.reused == done and resumed.computed == 50 - done
    assert summary(tmp_path / "out", "fifty") == reference


FAILING = f"""
name = "failing"
base = "{BASE}"
[set]
stop_time = 2.0
design.parameters = "nominal"
disturbance = [{{ type = "step", time = 0.2, value = 0.647 }}]
[matrix]
"plant.overrides.K_t" = [0.1188, 0.01]
"plant.fmu" = ["builtin", "no/such/plant.fmu"]
[batch]
group_size = 4
[output]
figures = false
"""


def test_failing_runs_are_recorded_and_the_rest_is_right(tmp_path: Path) -> None:
    study = load_study(study_file(tmp_path, FAILING, "failing"))
    outcome = run_batch(study, tmp_path, workers=2, progress=False)
    assert outcome.statuses == {"ok": 2, "error": 2} and outcome.failed == 2
    table = {(r["plant.overrides.K_t"], r["plant.fmu"]): r for r in rows(tmp_path, "failing")}
    missing = table[("0.1188", "no/such/plant.fmu")]
    assert missing["status"] == "error" and "plant.fmu" in missing["message"]
    assert missing["elevation_dip"] == ""
    weak = table[("0.01", "builtin")]
    # too weak to hover: the arm falls onto its stop and lies there (finite, so not diverged)
    assert weak["status"] == "ok" and float(weak["t_end"]) == 2.0
    good = table[("0.1188", "builtin")]
    direct = compute_metrics(run_scenario(study.scenario(study.run(0)))).to_dict()
    for name in ("elevation_dip", "peak_voltage", "final_w_d_est", "t_end"):
        assert float(good[name]) == direct[name], name  # bitwise: repr round-trips
    assert float(weak["t_end"]) == compute_metrics(run_scenario(study.scenario(study.run(2)))).t_end


def test_batch_runs_equal_single_scenario_runs(fifty: tuple[Path, bytes]) -> None:
    """The worker's designed-loop cache and plant reuse give the numbers of `heli3dof run`."""
    path, _ = fifty
    study = load_study(path)
    table = rows(_inline_folder(path), "fifty")
    for index in (0, 7, 31, 49):
        direct = compute_metrics(run_scenario(study.scenario(study.run(index)))).to_dict()
        for name in ("elevation_dip", "peak_elevation_deviation", "final_w_d_est", "time_saturated"):
            assert float(table[index][name]) == direct[name], (index, name)


def _inline_folder(path: Path) -> Path:
    return path.parent / "inline"


class CrashingStudy(Study):
    """A study whose run 3 kills the worker process that builds it."""

    def run(self, index: int) -> Any:
        if index == 3 and os.environ.get("HELI3DOF_TEST_PARENT") != str(os.getpid()):
            os._exit(3)
        return super().run(index)


def test_a_worker_that_dies_is_replaced_and_only_its_run_is_marked(fifty: tuple[Path, bytes], tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    path, _ = fifty
    monkeypatch.setenv("HELI3DOF_TEST_PARENT", str(os.getpid()))
    base = load_study(path)
    study = CrashingStudy(**{f.name: getattr(base, f.name) for f in dataclasses.fields(base)})
    study = dataclasses.replace(study, batch=dataclasses.replace(study.batch, group_size=8))
    outcome = run_batch(study, tmp_path, workers=2, progress=False)
    table = rows(tmp_path, "fifty")
    assert table[3]["status"] == "crashed" and "exit code 3" in table[3]["message"]
    assert outcome.statuses == {"ok": 49, "crashed": 1}
    reference = rows(_inline_folder(path), "fifty")
    assert [r for i, r in enumerate(table) if i != 3] == [r for i, r in enumerate(reference) if i != 3]


def test_an_exception_in_a_run_is_recorded(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from heli3dof.studies.worker import WorkerState

    original = WorkerState.loop

    def failing(self: Any, scenario: Any) -> Any:
        if scenario.compensation == "off":
            raise RuntimeError("a bug in the blocks")
        return original(self, scenario)

    monkeypatch.setattr(WorkerState, "loop", failing)
    study = load_study(study_file(tmp_path, FAILING.replace('"plant.fmu" = ["builtin", "no/such/plant.fmu"]',
                                                            '"compensation.mode" = ["off", "exact"]'), "bug"))
    outcome = run_batch(study, tmp_path, workers=0, progress=False)
    table = rows(tmp_path, "failing")
    assert outcome.statuses == {"exception": 2, "ok": 2}
    messages = [r["message"] for r in table if r["compensation.mode"] == "off"]
    assert messages == ["RuntimeError: a bug in the blocks"] * 2


def test_a_run_over_its_time_is_marked_timeout(tmp_path: Path) -> None:
    text = f"""
name = "slow"
base = "{BASE}"
[set]
stop_time = 600.0  # s: about a second per run in the native kernel, far over the timeout
[matrix]
"compensation.mode" = ["off", "exact"]
[batch]
timeout = 0.02
[output]
figures = false
"""
    outcome = run_batch(load_study(study_file(tmp_path, text, "slow")), tmp_path, workers=0, progress=False)
    assert outcome.statuses == {"timeout": 2}
    assert rows(tmp_path, "slow")[0]["message"] == "no result within batch.timeout = 0.02 s"


def test_a_timeout_beyond_the_platforms_timers_is_no_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    """batch.timeout = 1e300 is accepted (a finite number >= 0): it must mean no limit, not a timer
    thread that dies of an OverflowError (threading.Timer cannot wait that long) and leaves the
    run without its deadline and the log with a traceback."""
    from heli3dof.studies.tasks import Deadline, RunTimeout

    raised: list[BaseException | None] = []
    monkeypatch.setattr(threading, "excepthook", lambda args: raised.append(args.exc_value))
    for seconds in (1e300, threading.TIMEOUT_MAX * 2):
        with Deadline(seconds) as d:
            time.sleep(0.05)
        assert not d.fired
    time.sleep(0.05)
    assert raised == []
    with Deadline(0.01) as d:  # a time the timers can wait still fires
        with pytest.raises(RunTimeout):
            for _ in range(200):  # the exception comes between bytecodes
                time.sleep(0.005)
    assert d.fired


def test_plant_swap_fmi2_fmi3_linear_and_an_independent_pythonfmu(tmp_path: Path) -> None:
    pytest.importorskip("pythonfmu")
    text = f"""
name = "swap"
base = "{BASE}"
[set]
stop_time = 3.0
disturbance = [{{ type = "step", time = 0.5, value = 0.647 }}]
[set.plant.overrides]
tau_m = 0.02          # motor lag and friction on: both plants have them
b_e = 0.2
[[case]]
name = "fmi2"
[[case]]
name = "fmi3"
set.plant.fmu = "builtin-fmi3"
[[case]]
name = "linear"
set.plant.overrides.model = 0
[[case]]
name = "helipy"
set.plant.fmu = "helipy"
set.plant.variables = {HELIPY_MAP}
[output]
figures = true
"""
    outcome = run_batch(load_study(study_file(tmp_path, text, "swap")), tmp_path, workers=0, progress=False)
    assert outcome.statuses == {"ok": 4}
    r = {row["case"]: row for row in rows(tmp_path, "swap")}
    assert r["fmi3"]["elevation_dip"] == r["fmi2"]["elevation_dip"]
    helipy, fmi2 = float(r["helipy"]["elevation_dip"]), float(r["fmi2"]["elevation_dip"])
    assert abs(helipy - fmi2) < 1e-9 and helipy != 0.0  # own integrator, same equations
    assert abs(float(r["linear"]["elevation_dip"]) - fmi2) > 1e-7  # the linear model differs a little
    assert (tmp_path / "swap" / "metrics-by-case.png").is_file()


def test_an_fmu_that_does_not_fit_is_refused_before_the_batch(tmp_path: Path) -> None:
    pytest.importorskip("pythonfmu")
    text = f"""
name = "unfit"
base = "{BASE}"
[set]
stop_time = 1.0
plant.fmu = "helipy"
plant.variables = {{ V_f = "u_front", elevation = "eps" }}
"""
    with pytest.raises(FMUError) as info:
        run_batch(load_study(study_file(tmp_path, text, "unfit")), tmp_path, workers=1, progress=False)
    message = str(info.value)
    for missing in ("input V_b", "input w_d", "output pitch", "output travel_rate"):
        assert f"missing {missing}" in message, message
    assert "V_f (mapped" not in message and not (tmp_path / "unfit" / "summary.csv").exists()
    import multiprocessing

    assert multiprocessing.active_children() == []  # the workers started early are stopped


def test_summary_parquet_traces_and_figures(fifty: tuple[Path, bytes], tmp_path: Path) -> None:
    path, reference = fifty
    text = path.read_text().replace("figures = false",
                                    'figures = true\ntraces = ["csv"]\nfigure_formats = ["png", "svg"]')
    out = run_batch(load_study(study_file(tmp_path, text, "fifty")), tmp_path, workers=0, progress=False)
    folder = tmp_path / "fifty"
    assert summary(tmp_path, "fifty") == reference
    for name in ("distributions.png", "distributions.svg", "map-elevation_dip.png",
                 "metrics-by-compensation-mode.png", "batch.json", "study.toml"):
        assert (folder / name).is_file(), name
    assert len(list((folder / "traces").glob("*.csv"))) == 50
    from fmpy.util import read_csv

    trace = read_csv(folder / "traces" / "c001-s0024.csv")
    assert trace["time"][-1] == 3.0 and "w_d_est" in trace.dtype.names
    pa = pytest.importorskip("pyarrow.parquet")
    table = pa.read_table(folder / "summary.parquet").to_pylist()
    csv_rows = rows(tmp_path, "fifty")
    assert len(table) == 50 and out.runs == 50
    for a, b in zip(table, csv_rows, strict=True):
        assert a["run_id"] == b["run_id"] and float(b["elevation_dip"]) == a["elevation_dip"]
        assert float(b["draw.mass"]) == a["draw.mass"] and a["seed"] == int(b["seed"])
        assert b["draw.mass"] == number(a["draw.mass"])  # the signal CSVs' notation


def test_sweep_figure_over_a_numeric_key(tmp_path: Path) -> None:
    text = f"""
name = "sweep"
base = "{BASE}"
[set]
stop_time = 2.0
disturbance = [{{ type = "step", time = 0.5, value = 0.647 }}]
[matrix]
"compensation.mode" = ["off", "exact"]
"disturbance[0].value" = [0.2, 0.647]
"""
    run_batch(load_study(study_file(tmp_path, text, "sweep")), tmp_path, workers=0, progress=False)
    assert (tmp_path / "sweep" / "metrics-vs-disturbance-0--value.png").is_file()
    assert (tmp_path / "sweep" / "map-elevation_dip.png").is_file() is False  # one numeric key: no map
    dips = {(r["compensation.mode"], r["disturbance[0].value"]): float(r["elevation_dip"])
            for r in rows(tmp_path, "sweep")}
    assert dips[("exact", "0.647")] < dips[("off", "0.647")] and dips[("off", "0.2")] < dips[("off", "0.647")]


def test_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                      monkeypatch: pytest.MonkeyPatch) -> None:
    parser = argparse.ArgumentParser()
    add_batch_arguments(parser)
    path = study_file(tmp_path, FAILING, "failing")
    code = batch_main(parser.parse_args([str(path), "--workers", "0", "--out", str(tmp_path), "--quiet"]))
    out = capsys.readouterr().out
    assert code == 1 and "4 runs (2 error, 2 ok)" in out and "summary:" in out
    with pytest.raises(Heli3DoFError, match="only with --backend dask"):
        batch_main(parser.parse_args([str(path), "--scheduler", "tcp://127.0.0.1:1"]))
    monkeypatch.setitem(sys.modules, "distributed", None)  # the optional extra is not installed
    with pytest.raises(Heli3DoFError, match=r"pip install 'heli3dof\[dask\]'"):
        batch_main(parser.parse_args([str(path), "--backend", "dask", "--out", str(tmp_path / "d"), "--quiet",
                                      "--retry-failed"]))
    proc = subprocess.run([sys.executable, "-m", "heli3dof", "batch", str(tmp_path / "nope.toml")],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 2 and "nope.toml" in proc.stderr and "Traceback" not in proc.stderr


FORKED = """
import sys, threading
from pathlib import Path
from heli3dof.studies.batch import ProcessBackend, run_batch
from heli3dof.fmu.build import ensure_fmus
from heli3dof.sim.plant import _unzip
from heli3dof.config.study_schema import load_study

if __name__ == "__main__":
    fmu = ensure_fmus()[2]
    extracted = Path(_unzip(str(fmu), fmu.stat().st_mtime))  # removed at this process's exit
    study = load_study(sys.argv[1])
    assert ProcessBackend(study, None, 1)._context().get_start_method() == "fork"
    outcome = run_batch(study, Path(sys.argv[2]), workers=2, progress=False)
    print(outcome.statuses, extracted.is_dir(), threading.active_count())
"""


@pytest.mark.skipif(sys.platform != "linux", reason="workers are forked on Linux only")
def test_forked_workers_leave_the_main_process_its_extracted_fmu(tmp_path: Path) -> None:
    """Workers forked from a process that has extracted an FMU (its folder is removed at its
    exit): a worker removes only the folders it extracted, so the folder is still there after them."""
    text = f"""
name = "forked"
base = "{BASE}"
[set]
stop_time = 0.2
[matrix]
"compensation.mode" = ["off", "exact"]
[output]
figures = false
"""
    script = tmp_path / "forked.py"
    script.write_text(FORKED)
    proc = subprocess.run([sys.executable, str(script), str(study_file(tmp_path, text, "forked")),
                           str(tmp_path / "out")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["{'ok':", "2}", "True", "1"], proc.stdout


@pytest.mark.parametrize("workers", [0, 2])
def test_a_batch_leaves_no_extracted_fmu_behind(tmp_path: Path, workers: int) -> None:
    """Every process of a batch (the main one, and workers that end with os._exit) removes the
    folders it extracted FMUs into: none is left in the temporary folder afterwards."""
    text = f"""
name = "clean"
base = "{BASE}"
[set]
stop_time = 0.2
[matrix]
"compensation.mode" = ["off", "exact"]
[[case]]
name = "fmi2"
set = {{ plant = {{ fmu = "builtin" }} }}
[[case]]
name = "fmi3"
set = {{ plant = {{ fmu = "builtin-fmi3" }} }}
[output]
figures = false
"""
    temp = tmp_path / "tmp"
    temp.mkdir()
    study = study_file(tmp_path, text, "clean")
    proc = subprocess.run([sys.executable, "-m", "heli3dof", "batch", str(study), "--workers", str(workers),
                           "--out", str(tmp_path / "out"), "--quiet"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, env={**os.environ, "TMPDIR": str(temp)})
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "out" / "clean" / "summary.csv") as f:
        assert [row["status"] for row in csv.DictReader(f)] == ["ok"] * 4
    assert sorted(p.name for p in temp.iterdir() if p.name.startswith("heli3dof-fmu-")) == []


ON_STOP = f"""
name = "on-stop"
base = "{BASE}"
[set]
stop_time = 2.0
disturbance = [{{ type = "step", time = 0.5, value = 0.647 }}]
[[case]]
name = "free"
set = {{}}
[[case]]
name = "stopped"   # the lower stop 10 mrad above the reference: the arm lies on it, never below 0
set = {{ plant = {{ overrides = {{ eps_min = 0.01, eps0 = 0.01 }} }}, reference = {{ beyond_stops = true }} }}
[report]
metrics = ["elevation_dip", "max_elevation_deviation"]
"""


def test_a_run_on_its_stop_says_so_and_is_ranked_worst(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """A run that lies on its stop the whole time has dip 0 (it is never below the reference): its
    summary row says so (`limits`, `time_on_eps_min`), and the worst-case list ranks it first, not
    last, by dip; the batch command prints it as the worst."""
    parser = argparse.ArgumentParser()
    add_batch_arguments(parser)
    path = study_file(tmp_path, ON_STOP, "on-stop")
    assert batch_main(parser.parse_args([str(path), "--workers", "0", "--out", str(tmp_path), "--quiet",
                                         "--no-figures"])) == 0
    printed = capsys.readouterr().out
    free, stopped = rows(tmp_path, "on-stop")
    assert float(stopped["elevation_dip"]) == 0.0 < float(free["elevation_dip"])
    assert float(stopped["time_on_eps_min"]) == pytest.approx(2.001) and float(free["time_on_stop"]) == 0.0
    assert stopped["limits"].startswith("on the lower elevation stop 2.001 s") and free["limits"] == ""
    with open(tmp_path / "on-stop" / "worst.csv", newline="") as f:
        worst = [r for r in csv.DictReader(f) if r["metric"] == "elevation_dip"]
    assert [r["run_id"] for r in worst] == [stopped["run_id"], free["run_id"]]
    assert f"worst elevation_dip: run {stopped['run_id']}, 0.0 (on the lower elevation stop" in printed
    # no reference moves and a disturbance acts: the disturbance figures, no tracking columns
    assert "settling_time" in free and not any(k.startswith(("elevation_rise", "travel_")) for k in free)


TRACKING_STUDY = f"""
name = "tracking"
base = "{SCENARIOS / 'elevation-step.toml'}"
[set]
stop_time = 3.0
reference.travel = {{ type = "steps", times = [1.5, 2.5], values = [0.1, 0.0] }}
[matrix]
"reference.elevation.values" = [[0.1], [0.2]]
[report]
metrics = ["elevation_overshoot", "travel_2_rms_error"]
[output]
figures = false
"""


def test_a_tracking_study_has_the_tracking_columns_and_no_disturbance_ones(tmp_path: Path) -> None:
    outcome = run_batch(load_study(study_file(tmp_path, TRACKING_STUDY, "tracking")), tmp_path, workers=0,
                        progress=False)
    assert outcome.statuses == {"ok": 2}
    header = next(csv.reader(open(tmp_path / "tracking" / "summary.csv")))
    assert "elevation_dip" not in header and "onset" not in header and "settling_time" not in header
    for column in ("elevation_rise_time", "elevation_settling_time", "elevation_overshoot",
                   "travel_rms_error", "travel_2_rms_error", "travel_2_final", "max_travel_deviation",
                   "time_on_stop", "limits"):
        assert column in header, column
    assert "elevation_2_rise_time" not in header
    low, high = rows(tmp_path, "tracking")
    assert float(low["elevation_final"]) == 0.1 and float(high["elevation_final"]) == 0.2
    assert float(low["travel_2_initial"]) == 0.1 and float(low["travel_2_start"]) == 2.5
    study = load_study(tmp_path / "tracking.toml")
    direct = run_scenario(study.scenario(study.run(1))).metrics.flat()  # the run alone, every column
    assert all(v is None for k, v in direct.items() if k not in header)
    assert {k: "" if v is None else number(v) for k, v in direct.items() if k in header} == {
        k: high[k] for k in direct if k in header}
    assert set(outcome.worst) == {"elevation_overshoot", "travel_2_rms_error"}


def test_worst_runs_order() -> None:
    """Diverged, then on a stop (longest first), then saturated, then by the figure (a settling
    time never reached first, a missing figure last); failed runs are not ranked."""
    from heli3dof.studies.report import worst_runs

    data = {"run": [str(i) for i in range(7)],
            "status": ["ok", "ok", "ok", "error", "diverged", "ok", "ok"],
            "time_on_stop": ["0.0", "1.0", "0.0", "", "0.0", "3.0", "0.0"],
            "time_saturated": ["0.0", "0.0", "0.2", "", "0.0", "0.0", "0.0"],
            "settling_time": ["5.0", "1.0", "2.0", "", "", "0.5", ""],
            "travel_2_steady_state_error": ["-0.3", "0.0", "0.1", "", "", "0.0", "0.2"]}
    assert worst_runs(data, "settling_time", count=10) == [4, 5, 1, 2, 6, 0]
    assert worst_runs(data, "travel_2_steady_state_error", count=3) == [4, 5, 1]
    calm = {**data, "time_on_stop": ["0.0"] * 7, "time_saturated": ["0.0"] * 7, "status": ["ok"] * 7}
    # by size; the empty ones last
    assert worst_runs(calm, "travel_2_steady_state_error", count=10) == [0, 6, 2, 1, 5, 3, 4]
