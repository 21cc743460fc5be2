"""Whole-process figures for `benchmarks.bench_loop`, each measured in a fresh Python process:

- peak memory (VmHWM) of `heli3dof run` for runs of different lengths (CSV every 10 ms of a
  few signals, streamed): a 60 s and a 3600 s run, and 24 h of simulated time;
- wall time of `heli3dof run` of the 60 s experiment with CSV only, end to end (start of the
  process to its exit: imports, FMU, loop, CSV), against a plain fmpy script doing the same
  (`plain_script` below: imports fmpy and numpy, extracts and instantiates the FMU, runs the
  user's loop of `benchmarks.plain_loop`, writes the CSV with numpy);
- the 10,000-run summary-only study of `benchmarks.bench_batch` (main process and workers, PSS).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, cast

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BASE = ROOT / "scenarios" / "paper-exact.toml"
FEW_SIGNALS = ("elevation", "pitch", "travel", "V_f", "V_b", "w_d_est")
ONSET = 5.0  # s: the wind step of paper-exact.toml (checked in scenario_file)

PEAK_PROBE = """
import json, sys, time
t0 = time.perf_counter()
from heli3dof.cli import main
code = main(["run", sys.argv[1], "--out", sys.argv[2]])
hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))
print(json.dumps({"exit": code, "peak_rss_kb": hwm, "wall_s": time.perf_counter() - t0}))
"""

PLAIN_SCRIPT = '''"""A plain fmpy script: the experiment's closed loop end to end, CSV with numpy."""
import sys

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from benchmarks.plain_loop import Controller, user_loop

fmu_path, controller, parameters, out, horizon = sys.argv[1:6]
c = Controller.load(controller)
md = read_model_description(fmu_path)
vr = {v.name: v for v in md.modelVariables}
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu_path),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plain")
fmu.instantiate()
fmu.setupExperiment(startTime=0.0)
for name, value in np.load(parameters).items():
    if vr[name].type == "Integer":
        fmu.setInteger([vr[name].valueReference], [int(value)])
    else:
        fmu.setReal([vr[name].valueReference], [float(value)])
inputs = [vr[n].valueReference for n in ("V_f", "V_b", "w_d", "w_p", "w_t")]
outputs = [vr[n].valueReference for n in ("elevation", "pitch", "travel", "elevation_rate", "pitch_rate",
                                          "travel_rate")]
fmu.setReal(inputs, [c.u0, c.u0, 0.0, 0.0, 0.0])
fmu.enterInitializationMode()
fmu.exitInitializationMode()
steps = int(round(float(horizon) / 1e-3))
record = user_loop(fmu, c, steps, 1e-3, inputs, outputs)
fmu.terminate()
fmu.freeInstance()
np.savetxt(out, record, delimiter=",", fmt="%.17g")
'''


def scenario_file(folder: Path, name: str, stop_time: float, interval: float | None,
                  signals: tuple[str, ...] | None) -> Path:
    """paper-exact.toml with another name, stop time and output (CSV only)."""
    text = BASE.read_text()
    if f"time = {ONSET!r}" not in text:
        raise RuntimeError(f"{BASE} has changed: its wind step is no longer at {ONSET:g} s")
    replace = {'name = "paper-exact"': f'name = "{name}"', "stop_time = 30.0": f"stop_time = {stop_time!r}",
               'formats = ["csv", "mat", "json", "png"]': 'formats = ["csv"]' + (
                   "" if signals is None else "\nsignals = [" + ", ".join(f'"{s}"' for s in signals) + "]"),
               "interval = 0.01 ": "" if interval is None else f"interval = {interval!r} "}
    for old, new in replace.items():
        if old not in text:
            raise RuntimeError(f"{BASE} has changed: no {old!r} to replace")
        text = text.replace(old, new)
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


def peak_of_run(work: Path, name: str, stop_time: float) -> dict[str, Any]:
    """`heli3dof run` of `stop_time` s, CSV of FEW_SIGNALS every 10 ms, in a fresh process."""
    scenario = scenario_file(work, name, stop_time, 0.01, FEW_SIGNALS)
    out = work / f"out-{name}"
    proc = subprocess.run([sys.executable, "-c", PEAK_PROBE, str(scenario), str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=7200)
    if proc.returncode != 0:
        raise RuntimeError(f"{name} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    csv = out / name / "signals.csv"
    result = {"stop_time_s": stop_time, "steps": int(round(stop_time / 1e-3)), "exit": figures["exit"],
              "peak_rss_mb": figures["peak_rss_kb"] / 1024.0, "wall_s": figures["wall_s"],
              "csv_rows": sum(1 for _ in open(csv)) - 1, "csv_mb": csv.stat().st_size / 2**20}
    shutil.rmtree(out, ignore_errors=True)
    return result


def whole_process(work: Path, horizon: float, fmu: Path, controller: Any, parameters: dict[str, float],
                  repeats: int) -> dict[str, Any]:
    """Wall time, process start to exit, of `heli3dof run` (CSV only, every sample) and of the
    plain fmpy script (`controller`: our composed controller of the experiment, its wind step
    moved to the scenario's), interleaved; medians. Both CSVs are read back and compared."""
    import numpy as np

    scenario = scenario_file(work, "whole-process", horizon, None, None)
    script = work / "plain_script.py"
    script.write_text(PLAIN_SCRIPT)
    ctl, params = work / "controller.npz", work / "parameters.npz"
    dataclasses.replace(controller, onset=ONSET).save(str(ctl))
    np.savez(params, **cast("dict[str, Any]", parameters))  # (numpy's stub: allow_pickle)
    heli3dof = Path(sys.executable).with_name("heli3dof")
    commands = {"heli3dof_run": [str(heli3dof), "run", str(scenario), "--out", str(work / "ours")],
                "plain_fmpy_script": [sys.executable, str(script), str(fmu), str(ctl), str(params),
                                      str(work / "plain.csv"), repr(horizon)]}
    times: dict[str, list[float]] = {k: [] for k in commands}
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # the script imports benchmarks.plain_loop
    for _ in range(repeats):
        for key, command in commands.items():
            t0 = time.perf_counter()
            proc = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600,
                                  env=env)
            times[key].append(time.perf_counter() - t0)
            if proc.returncode != 0:
                raise RuntimeError(f"{key} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    ours = np.loadtxt(work / "ours" / "whole-process" / "signals.csv", delimiter=",", skiprows=1)
    plain = np.loadtxt(work / "plain.csv", delimiter=",")
    n = min(len(ours), len(plain))
    diff = float(np.abs(ours[:n, 1:4] - plain[:n, 1:4]).max()) if n else float("nan")
    return {"horizon_s": horizon, "repeats": repeats, "seconds": times,
            "median_s": {k: sorted(v)[len(v) // 2] for k, v in times.items()},
            "rows": {"heli3dof_run": len(ours), "plain_fmpy_script": len(plain)},
            "max_abs_diff_angles": diff}


def batch_pss(work: Path, runs: int) -> dict[str, Any]:
    """The summary-only study of benchmarks.bench_batch, 2 workers, in a fresh process."""
    from benchmarks.bench_batch import memory

    return memory(runs, 2, work)
