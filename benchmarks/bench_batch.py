"""Batch throughput and memory, side by side in one run.

    python -m benchmarks.bench_batch [--quick] [--out benchmarks/batch_results.json]

1. Throughput: one Monte Carlo study (the paper's experiment, wind torque step at 1 s, plant
   masses and K_t drawn +-20 % around the nominal design; 960 runs of 5 s at Ts = 1 ms,
   `--quick`: 192 runs of 2 s), run by the process pool with 1 worker and with 2 workers, and by
   a Dask LocalCluster of 2 worker processes. Repetitions are interleaved (1 worker, 2 workers,
   dask, then again), each into a fresh folder; each figure is the median. Timed: the batch
   without starting the workers (`BatchOutcome.compute_time`: from the first task sent, workers
   already imported, to the last result written), and the whole `run_batch` call (start-up,
   keys, summary) beside it. The three summaries must be byte for byte the same.
2. Memory: a summary-only study of 10,000 runs (`--quick`: 2,000) of 0.2 s each (201 samples),
   2 workers, in a fresh Python process so that nothing else inflates it; the same with 1,000
   runs (`--quick`: 500) to show that memory does not grow with the number of runs. Measured:
   the peak resident set (ru_maxrss) of the main process and of every worker process (each
   reports its own), the main process's resident set after its imports (the floor), and, when
   psutil is there, the peak of the sum over main + workers sampled every 50 ms (RSS, and PSS,
   which counts shared library pages once).

Targets (docs/targets.md): 2 workers at least 1.7x the throughput of 1; Dask within 15 % of the
pool (dask / pool >= 0.85); peak RSS below 300 MB. A missed target prints MISSED; the exit status
stays 0 (the JSON says which).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .machine import machine_info as base_machine_info

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BASE = ROOT / "scenarios" / "paper-exact.toml"
RSS_LIMIT_MB = 300.0
SPEEDUP_TARGET = 1.7
DASK_TARGET = 0.85

STUDY = """
name = "{name}"
description = "batch benchmark: paper experiment, masses and K_t +-20 %, nominal design"
base = "{base}"

[set]
stop_time = {stop_time}
disturbance = [{{ type = "step", time = {onset}, value = 0.647 }}]

[monte_carlo]
runs = {runs}
seed = 2024
design = "nominal"

[[monte_carlo.draw]]
name = "mass"
parameters = ["M_f", "M_b", "M_w"]
distribution = "uniform"
low = -0.2
high = 0.2

[[monte_carlo.draw]]
name = "thrust"
parameters = ["K_t"]
distribution = "uniform"
low = -0.2
high = 0.2

[output]
figures = false
"""


def study_text(name: str, runs: int, stop_time: float, onset: float) -> str:
    return STUDY.format(name=name, base=BASE, runs=runs, stop_time=stop_time, onset=onset)


def max_rss_mb() -> float:
    """Peak RSS of this process (VmHWM: ru_maxrss would include the parent's peak, see studies/worker.py)."""
    from heli3dof.studies.worker import max_rss_kb

    return max_rss_kb() / 1024.0


def machine_info() -> dict[str, Any]:
    """The machine record (`benchmarks.machine`) with numpy's and dask's versions."""
    import dask
    import numpy

    return base_machine_info(numpy=numpy.__version__, dask=dask.__version__)


# --- throughput -------------------------------------------------------------------------------

CONFIGS = (("pool_1", "process", 1), ("pool_2", "process", 2), ("dask_2", "dask", 2))


def throughput(runs: int, stop_time: float, repeats: int, work: Path) -> dict[str, Any]:
    from heli3dof.config.study_schema import load_study
    from heli3dof.studies.batch import run_batch

    path = work / "throughput.toml"
    path.write_text(study_text("throughput", runs, stop_time, onset=min(1.0, stop_time / 2)))
    samples: dict[str, list[dict[str, float]]] = {name: [] for name, _, _ in CONFIGS}
    summaries: dict[str, bytes] = {}
    for rep in range(repeats):
        for name, backend, workers in CONFIGS:
            out = work / f"{name}-{rep}"
            o = run_batch(load_study(path), out, workers=workers, backend=backend, progress=False)
            assert o.computed == runs, (name, o.statuses)
            samples[name].append({"compute_s": o.compute_time, "total_s": o.elapsed,
                                  "runs_per_s": o.compute_runs_per_second,
                                  "runs_per_s_total": o.runs_per_second})
            summaries.setdefault(name, (out / "throughput" / "summary.csv").read_bytes())
            print(f"  {name:<7} rep {rep + 1}: {o.compute_runs_per_second:7.1f} runs/s "
                  f"({o.compute_time:.2f} s computing, {o.elapsed:.2f} s in all)", flush=True)
    figures = {}
    for name, backend, workers in CONFIGS:
        s = samples[name]
        figures[name] = {"backend": backend, "workers": workers,
                         "runs_per_s": statistics.median(x["runs_per_s"] for x in s),
                         "runs_per_s_total": statistics.median(x["runs_per_s_total"] for x in s),
                         "compute_s": statistics.median(x["compute_s"] for x in s),
                         "total_s": statistics.median(x["total_s"] for x in s),
                         "run_steps_per_s": statistics.median(x["runs_per_s"] for x in s) * stop_time / 1e-3,
                         "samples": s}
    identical = len(set(summaries.values())) == 1
    return {"runs": runs, "stop_time_s": stop_time, "steps_per_run": round(stop_time / 1e-3),
            "repetitions": repeats, "figures": figures, "summaries_identical": identical}


# --- a small study on every worker -----------------------------------------------------------

PLANT_SWAP = ROOT / "scenarios" / "studies" / "plant-swap.toml"
SMALL_STUDY_TARGET = 0.65


def _busy_cpu_s() -> float:
    """CPU seconds the whole machine has spent busy since boot (/proc/stat: all but idle and iowait)."""
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:9]]
    return (sum(fields) - fields[3] - fields[4]) / os.sysconf("SC_CLK_TCK")


def _own_cpu_s() -> float:
    """CPU seconds of this process and of its finished children (the batch's workers)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def plant_swap(repeats: int, work: Path) -> dict[str, Any]:
    """The shipped plant-swap study (8 runs, 4 plants) with 1 and with 2 workers, interleaved:
    the whole `run_batch` call (worker start-up included), how busy each worker was, the longest
    single run, and the CPUs that other processes took meanwhile (the machine is shared)."""
    import time

    from heli3dof.config.study_schema import load_study
    from heli3dof.studies.batch import run_batch

    samples: dict[int, list[dict[str, Any]]] = {1: [], 2: []}
    for rep in range(repeats):
        for workers in (1, 2):
            busy0, own0, t0 = _busy_cpu_s(), _own_cpu_s(), time.perf_counter()
            o = run_batch(load_study(PLANT_SWAP), work / f"swap-{workers}-{rep}", workers=workers,
                          progress=False, figures=False)
            wall = time.perf_counter() - t0
            foreign = max(0.0, (_busy_cpu_s() - busy0) - (_own_cpu_s() - own0)) / wall
            assert o.computed == o.runs and not o.failed, o.statuses
            samples[workers].append({"total_s": o.elapsed, "compute_s": o.compute_time, "tasks": o.tasks,
                                     "task_size": o.task_size, "workers_used": len(o.worker_tasks),
                                     "worker_tasks": sorted(o.worker_tasks.values()),
                                     "worker_busy_s": sorted(o.worker_busy_s.values()),
                                     "utilisation": o.utilisation, "other_cpus": foreign})
            print(f"  plant-swap, {workers} worker(s), rep {rep + 1}: {o.elapsed:.2f} s in all, "
                  f"{o.compute_time:.2f} s computing, tasks per worker {sorted(o.worker_tasks.values())}, "
                  f"busy {', '.join(f'{b:.2f}' for b in sorted(o.worker_busy_s.values()))} s, utilisation "
                  f"{o.utilisation:.2f}, other processes {foreign:.2f} CPUs", flush=True)
    med = {w: {k: statistics.median(x[k] for x in s) for k in ("total_s", "compute_s", "utilisation",
                                                                 "other_cpus")}
           for w, s in samples.items()}
    return {"runs": 8, "repetitions": repeats, "median": {str(w): v for w, v in med.items()},
            "ratio_total": med[2]["total_s"] / med[1]["total_s"],
            "ratio_compute": med[2]["compute_s"] / med[1]["compute_s"],
            "samples": {str(w): s for w, s in samples.items()}}


# --- memory -----------------------------------------------------------------------------------

def _sampler(stop: threading.Event, peak: dict[str, float]) -> None:
    """Peak of RSS and PSS summed over this process and its children, every 50 ms (psutil)."""
    import psutil

    me = psutil.Process()
    while not stop.is_set():
        rss = pss = 0.0
        for p in [me, *me.children(recursive=True)]:
            try:
                info = p.memory_full_info()
            except (psutil.Error, OSError):
                continue
            rss += info.rss / 2**20
            pss += getattr(info, "pss", info.rss) / 2**20
        peak["rss_sum_mb"] = max(peak.get("rss_sum_mb", 0.0), rss)
        peak["pss_sum_mb"] = max(peak.get("pss_sum_mb", 0.0), pss)
        stop.wait(0.05)


def memory_child(runs: int, workers: int, out: Path) -> dict[str, Any]:
    """In a fresh process: a summary-only study of `runs` short runs; what memory it took."""
    from heli3dof.config.study_schema import load_study
    from heli3dof.studies.batch import run_batch

    path = out / f"memory-{runs}.toml"
    path.write_text(study_text(f"memory-{runs}", runs, 0.2, onset=0.05))
    study = load_study(path)
    floor = max_rss_mb()
    peak: dict[str, float] = {}
    stop = threading.Event()
    thread = None
    try:
        import psutil  # noqa: F401

        thread = threading.Thread(target=_sampler, args=(stop, peak), daemon=True)
        thread.start()
    except ImportError:
        pass
    o = run_batch(study, out, workers=workers, progress=False)
    stop.set()
    if thread is not None:
        thread.join()
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0  # includes our peak
    return {"runs": runs, "workers": workers, "stop_time_s": 0.2, "statuses": o.statuses,
            "main_after_imports_mb": floor, "main_peak_mb": max_rss_mb(),
            "workers_peak_mb": sorted(o.peak_rss_workers_mb.values()),
            "largest_child_peak_mb": children, "worker_processes": len(o.peak_rss_workers_mb),
            "sampled_sum_peak_mb": peak or None, "total_s": o.elapsed, "compute_s": o.compute_time,
            "runs_per_s": o.compute_runs_per_second,
            "summary_bytes": (o.folder / "summary.csv").stat().st_size}


def memory(runs: int, workers: int, work: Path) -> dict[str, Any]:
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_batch", "--memory-child", str(runs),
                           "--workers", str(workers), "--work", str(work)],
                          cwd=ROOT, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(f"memory child failed:\n{proc.stdout}\n{proc.stderr}")
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


# --- report -------------------------------------------------------------------------------------

def targets(t: dict[str, Any], big: dict[str, Any]) -> list[dict[str, Any]]:
    f = t["figures"]
    speedup = f["pool_2"]["runs_per_s"] / f["pool_1"]["runs_per_s"]
    dask = f["dask_2"]["runs_per_s"] / f["pool_2"]["runs_per_s"]
    worst = max([big["main_peak_mb"], *big["workers_peak_mb"]])
    out = [
        {"key": "pool_2_vs_pool_1", "text": "2 workers at least 1.7x the throughput of 1 worker",
         "value": speedup, "target": f">= {SPEEDUP_TARGET}", "met": speedup >= SPEEDUP_TARGET},
        {"key": "dask_vs_pool", "text": "Dask LocalCluster (2 workers) within 15 % of the pool (2 workers)",
         "value": dask, "target": f">= {DASK_TARGET}", "met": dask >= DASK_TARGET},
        {"key": "peak_rss_per_process", "text": f"{big['runs']:,}-run summary-only study: peak RSS of the "
         "main process and of each worker below 300 MB", "value": worst, "target": f"< {RSS_LIMIT_MB:g} MB",
         "met": worst < RSS_LIMIT_MB},
    ]
    return out


def swap_target(swap: dict[str, Any]) -> dict[str, Any]:
    v = swap["ratio_total"]
    return {"key": "plant_swap_2_vs_1", "text": "plant-swap (8 runs) with 2 workers: wall time (whole batch) "
            "at most 0.65x that of 1 worker", "value": v, "target": f"<= {SMALL_STUDY_TARGET}",
            "met": v <= SMALL_STUDY_TARGET}


def verdicts(out: list[dict[str, Any]]) -> list[dict[str, Any]]:
    for x in out:
        x["verdict"] = "met" if x["met"] else "MISSED"
    return out


def markdown(r: dict[str, Any]) -> str:
    m, t = r["machine"], r["throughput"]
    small, big = r["memory"]["small"], r["memory"]["large"]
    lines = [
        "# Batch benchmark results", "",
        f"`python -m benchmarks.bench_batch{' --quick' if r['mode'] == 'quick' else ''}`, {m['date']}. "
        f"Machine: {m['cpu_model']}, {m['cpus_usable']} usable CPUs, {m['platform']}; Python {m['python']}, "
        f"numpy {m['numpy']}, dask {m['dask']}; load average at start "
        f"{', '.join(f'{x:.2f}' for x in m['load_average'])}.", "",
        "## Throughput", "",
        f"Study: the paper's experiment under mass and thrust-factor mismatch (+-20 %, nominal design), "
        f"{t['runs']} Monte Carlo runs of {t['stop_time_s']:g} s at Ts = 1 ms ({t['steps_per_run']} steps "
        f"each), summary only; median of {t['repetitions']} interleaved repetition(s). *Computing*: the "
        "batch with the workers already started (first task sent to last result on disk); *in all*: the "
        "whole `run_batch` call, worker start-up included.", "",
        "| configuration | runs/s computing | run-steps/s | s computing | runs/s in all | s in all |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, f in t["figures"].items():
        lines.append(f"| {name} ({f['backend']}, {f['workers']} worker{'s' if f['workers'] > 1 else ''}) | "
                     f"{f['runs_per_s']:.1f} | {f['run_steps_per_s']:,.0f} | {f['compute_s']:.2f} | "
                     f"{f['runs_per_s_total']:.1f} | {f['total_s']:.2f} |")
    lines += ["", f"Summaries of the three configurations byte for byte identical: "
                  f"**{'yes' if t['summaries_identical'] else 'NO'}**.", "",
              "## Memory", "",
              "Summary-only studies of 0.2 s runs (201 samples each), 2 worker processes (replaced "
              "every 500 tasks of 16 runs, the default), each in a fresh Python process. Peak RSS is "
              "each process's own high-water mark (`VmHWM`; `ru_maxrss` of a process started by "
              "vfork + exec includes its parent's peak); the sampled sums add main and workers every "
              "50 ms (PSS counts shared library pages once).", "",
              "| runs | main after imports MB | main peak MB | worker peaks MB | worker processes | "
              "sampled peak RSS sum MB | sampled peak PSS sum MB | runs/s | s in all |",
              "| ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: |"]
    for x in (small, big):
        sampled = x["sampled_sum_peak_mb"] or {}
        rss_sum, pss_sum = sampled.get("rss_sum_mb", float("nan")), sampled.get("pss_sum_mb", float("nan"))
        lines.append(f"| {x['runs']:,} | {x['main_after_imports_mb']:.0f} | {x['main_peak_mb']:.0f} | "
                     f"{', '.join(f'{v:.0f}' for v in x['workers_peak_mb'])} | {x['worker_processes']} | "
                     f"{rss_sum:.0f} | {pss_sum:.0f} | {x['runs_per_s']:.0f} | {x['total_s']:.1f} |")
    swap = r.get("plant_swap")
    if swap:
        m1, m2 = swap["median"]["1"], swap["median"]["2"]
        last = swap["samples"]["2"][-1]
        lines += ["", "## A small study on every worker", "",
                  "`scenarios/studies/plant-swap.toml` (8 runs of the 30 s paper experiment on four "
                  f"plants), the whole batch with 1 and with 2 workers, interleaved, median of "
                  f"{swap['repetitions']}: tasks are "
                  f"sized from the runs and the workers (`studies.schedule.task_size`: "
                  f"{last['task_size']} run(s) per task, {last['tasks']} tasks), so both workers get work "
                  f"(tasks per worker {last['worker_tasks']}; `batch.json` records `worker_tasks`, "
                  "`worker_busy_s` and `worker_utilisation`).", "",
                  "| workers | s in all | s computing | worker utilisation | CPUs taken by other processes |",
                  "| ---: | ---: | ---: | ---: | ---: |",
                  f"| 1 | {m1['total_s']:.2f} | {m1['compute_s']:.2f} | {m1['utilisation']:.2f} | "
                  f"{m1.get('other_cpus', float('nan')):.2f} |",
                  f"| 2 | {m2['total_s']:.2f} | {m2['compute_s']:.2f} | {m2['utilisation']:.2f} | "
                  f"{m2.get('other_cpus', float('nan')):.2f} |", "",
                  f"2 workers / 1 worker: {swap['ratio_total']:.2f} of the wall time in all, "
                  f"{swap['ratio_compute']:.2f} of the computing time."]
        pairs = list(zip(swap["samples"]["1"], swap["samples"]["2"], strict=True))
        if pairs and "other_cpus" in pairs[0][1]:
            lines += ["", "Each repetition (2 workers / 1 worker, wall time in all; CPUs that other "
                          "processes took during the 1-worker and the 2-worker batch; the two workers' "
                          "busy seconds):", "",
                      "| rep | ratio | other CPUs, 1 worker | other CPUs, 2 workers | busy s per worker |",
                      "| ---: | ---: | ---: | ---: | --- |"]
            for n, (a, b) in enumerate(pairs, 1):
                lines.append(f"| {n} | {b['total_s'] / a['total_s']:.2f} | {a['other_cpus']:.2f} | "
                             f"{b['other_cpus']:.2f} | {', '.join(f'{x:.2f}' for x in b['worker_busy_s'])} |")
        sm = swap.get("machine")
        if sm:
            other = max(m1.get("other_cpus", float("nan")), m2.get("other_cpus", float("nan")))
            lines += ["", f"Measured {sm['date']}, load average at start "
                          f"{', '.join(f'{x:.2f}' for x in sm['load_average'])} on {sm['cpus_usable']} "
                          f"CPUs (it lags by a minute); other processes took {other:.2f} CPUs (median) "
                          "during the batches (busy time in /proc/stat minus that of this process and its "
                          "workers). With one other CPU-bound process on the machine, two workers share "
                          "one free core, and the ratio says more about the load than about the "
                          "scheduling. Workers are forked with the main process's imports done and start "
                          "while it prepares the batch: 's in all' minus 's computing' is the preparation, "
                          "the keys and the start-up together."]
    lines += ["", "## Targets", "", "| target | value | wanted | verdict |", "| --- | ---: | ---: | --- |"]
    for x in r["targets"]:
        unit = " MB" if "rss" in x["key"] else ""
        lines.append(f"| {x['text']} | {x['value']:.2f}{unit} | {x['target']} | {x['verdict']} |")
    growth = r["memory"]["main_growth_kb_per_run"]
    lines += ["", "Each process's floor is its imports (python-control pulls in scipy.signal and "
                  "matplotlib: about 135 MB before any run; writing the Parquet summary imports pyarrow, "
                  "about 47 MB more). Results are streamed to disk per task: workers keep none, the main "
                  "process keeps each run's key and the place of its result on disk. Between the small "
                  f"and the large study the main process's peak grows by {growth:.2f} kB per run.", ""]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_batch", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small studies, one repetition (a smoke run)")
    parser.add_argument("--out", default=str(HERE / "batch_results.json"),
                        help="JSON file (the .md beside it)")
    parser.add_argument("--only-plant-swap", action="store_true",
                        help="measure the plant-swap section alone and update it in the existing results")
    parser.add_argument("--swap-repeats", type=int, default=3, metavar="N",
                        help="interleaved repetitions of the plant-swap section (default 3; median)")
    parser.add_argument("--memory-child", type=int, metavar="RUNS", help=argparse.SUPPRESS)
    parser.add_argument("--workers", type=int, default=2, help=argparse.SUPPRESS)
    parser.add_argument("--work", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.memory_child:
        print(json.dumps(memory_child(args.memory_child, args.workers, Path(args.work))))
        return 0

    from heli3dof.fmu.build import ensure_fmus
    from heli3dof.sim.native import library

    ensure_fmus()
    library()
    quick = args.quick
    machine = machine_info()
    out = Path(args.out)
    if args.only_plant_swap:
        results = json.loads(out.read_text())
        with tempfile.TemporaryDirectory(prefix="heli3dof-bench-batch-") as tmp:
            results["plant_swap"] = plant_swap(1 if quick else args.swap_repeats, Path(tmp))
        results["plant_swap"]["machine"] = machine
        results["targets"] = verdicts([x for x in results["targets"] if x["key"] != "plant_swap_2_vs_1"]
                                      + [swap_target(results["plant_swap"])])
        out.write_text(json.dumps(results, indent=2) + "\n")
        out.with_suffix(".md").write_text(markdown(results))
        print(f"results: {out}, {out.with_suffix('.md')}")
        return 0
    with tempfile.TemporaryDirectory(prefix="heli3dof-bench-batch-") as tmp:
        work = Path(tmp)
        print("plant-swap: 8 runs, 1 and 2 workers", flush=True)
        swap = plant_swap(1 if quick else args.swap_repeats, work)
        runs, stop, repeats = (192, 2.0, 1) if quick else (960, 5.0, 3)
        print(f"throughput: {runs} runs of {stop:g} s, {repeats} repetition(s)", flush=True)
        t = throughput(runs, stop, repeats, work)
        sizes = (500, 2000) if quick else (1000, 10000)
        mem = {}
        for label, n in zip(("small", "large"), sizes, strict=True):
            print(f"memory: {n:,} runs of 0.2 s, 2 workers, fresh process", flush=True)
            mem[label] = memory(n, 2, work)
            print(f"  main peak {mem[label]['main_peak_mb']:.0f} MB (after imports "
                  f"{mem[label]['main_after_imports_mb']:.0f}), workers "
                  f"{', '.join(f'{v:.0f}' for v in mem[label]['workers_peak_mb'])} MB, "
                  f"{mem[label]['runs_per_s']:.0f} runs/s", flush=True)
    mem["main_growth_kb_per_run"] = ((mem["large"]["main_peak_mb"] - mem["small"]["main_peak_mb"]) * 1024.0
                                     / (mem["large"]["runs"] - mem["small"]["runs"]))
    results = {"mode": "quick" if quick else "full", "machine": machine, "throughput": t, "memory": mem,
               "plant_swap": swap}
    results["targets"] = verdicts([*targets(t, mem["large"]), swap_target(swap)])
    for x in results["targets"]:
        print(f"{x['verdict']:>7}  {x['text']}: {x['value']:.3g} (target {x['target']})")
    if not t["summaries_identical"]:
        print(" FAILED  the three configurations wrote different summaries")
    out.write_text(json.dumps(results, indent=2) + "\n")
    out.with_suffix(".md").write_text(markdown(results))
    print(f"results: {out}, {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
