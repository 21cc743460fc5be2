"""Speed of the closed-loop co-simulation, side by side with the alternatives, in one run.

    python -m benchmarks.bench_loop [--quick] [--out benchmarks/results.json]

Every entry runs the paper's experiment on the same FMU (our FMI 2 `Heli3DoF.fmu`), with the
same communication step (Ts = 1 ms) and horizon (60 s; `--quick`: 5 s): nominal parameters,
hover start, observer on, exact compensation, a 0.647 N m wind step at 2 s, encoder
quantisation. The entries (see benchmarks/README.md for what each one times):

- `ours`: `heli3dof.sim.master.run_loop` with `FMUPlant`, recording every signal of SIGNALS;
- `ours_state_space`: the same with the servo given as a user's state space (the LQ servo as a
  python-control StateSpace), composed into the kernel's map; checked to give ours bitwise;
- `ours_python_pid`: the same with the PID object of scenarios/controllers/pid.py (numpy path);
- `ours_tracking`: the same experiment under the tracking servo (plan at rest), and
  `ours_tracking_moving` flying 3 rad of travel back and forth (the plan evaluated every chunk);
- `plain_fmpy`: the loop a user writes from fmpy's examples (FMU2Slave.setReal/doStep/getReal
  with lists), the controller as one numpy product of the same composed matrix as ours; checked
  to give our trajectory to 1e-12 rad (it gives it bitwise);
- `plain_fmpy_blocks`: the same loop with observer and servo as separate numpy products (the
  blocks' equations): the same mathematics in another order of operations; its rounding
  differences are never corrected through the quantised measurements and grow as t^2
  (2e-15 rad after 5 s, about 3e-11 rad after 60 s), checked to 1e-9 rad;
- `simulate_fmu`: fmpy's own driver, open loop, replaying our inputs from a table;
- `fmu_alone`: one doStep over the whole horizon (all internal RK4 steps in C);
- `c_driver`: a C program compiled on the fly that dlopens the FMU and calls doStep per 1 ms;
- `c_replay`: the same program replaying our inputs (setReal + doStep per step): the FMU's cost
  on the experiment's trajectory (at exact hover libm's sin/cos of 0 are cheap);
- `python_control`: the same sampled-data loop in python-control (`interconnect` and
  `input_output_response`), plant discretised by the FMU's own RK4 step;
- `lockstep_64` (every sample recorded), `lockstep_64_summary`, `lockstep_256_summary`: 64 and
  256 runs in lockstep by `heli3dof.sim.master.run_loops`, per run-step;
- `fresh_memory_64`, `fresh_memory_64_numpy`: no loop, the 64 record arrays of `lockstep_64`
  allocated and written once (as MemoryRecorder allocates them, and with np.empty): what the
  fresh memory alone costs per run-step.

Repetitions are interleaved (repetition 1 of every entry, then repetition 2, ...; every other
round in reverse order) so that a slow phase of a shared machine hits all entries alike, and the
in-process entries run pinned to one CPU; each figure is the median. The 256-vs-64 target is the
median of the rounds' paired ratios, its 64-run repetitions as long as its 256-run ones. Speed targets
are ratios (`TARGETS`); a missed target prints MISSED and a failed trajectory check FAILED,
but the exit status stays 0 (the JSON says which): the figures are for the lead to act on.

The experiment and the machinery are `benchmarks.loop_harness`; the Python baselines
`benchmarks.loop_baselines`, the C ones `benchmarks.loop_c_drivers`; the figures, targets and
Markdown `benchmarks.loop_report`. A new entry is one function of a `Context` that returns a
`Bench`, listed in `ENTRIES`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from heli3dof.sim.loop import SIGNALS, Result
from heli3dof.sim.plant import FMUPlant

from .loop_baselines import (
    fmu_alone,
    plain_controller,
    plain_fmpy,
    plain_fmpy_blocks,
    plain_fmpy_fast,
    python_control,
    simulate,
)
from .loop_c_drivers import c_driver, c_replay
from .loop_harness import (
    FULL_HORIZON,
    FULL_REPEATS,
    HERE,
    QUICK_HORIZON,
    TS,
    Bench,
    BenchFactory,
    Context,
    Sample,
    compare,
    make_context,
    ours_once,
    paper_loop,
    scenario_once,
)
from .loop_report import (
    RATIOS,
    TARGETS,
    checks_summary,
    evaluate,
    machine_info,
    markdown,
    process_values,
    ratio,
    report_lines,
    summarise,
    write_atomic,
)

# --- entry: ours ------------------------------------------------------------------------------

#: repetitions (at least) of the entries whose paired ratio is a target (256/64 summary-only
#: lockstep, state space / ours)
SUMMARY_REPEATS = 15


def ours(ctx: Context) -> Bench:
    """run_loop with FMUPlant: the loop of `heli3dof run`, in process (the native kernel)."""
    return Bench("ours", "run_loop, in process: FMUPlant, the native closed-loop kernel, every signal of "
                 "SIGNALS recorded in memory",
                 "run_loop, in process (setup: FMUPlant construction: model description, instantiate, "
                 "initialise)", ctx.steps, once=lambda: ours_once(ctx),
                 min_repeats=SUMMARY_REPEATS if ctx.repeats > 1 else 0)  # paired with ours_state_space


def ours_python(ctx: Context) -> Bench:
    """The master's Python path (the kernel's reference, and the fallback)."""
    return Bench("ours_python", "run_loop(engine='python'), in process: the Python path the kernel is "
                 "tested against, every signal recorded", "run_loop, in process (setup as ours)", ctx.steps,
                 once=lambda: ours_once(ctx, "python"),
                 check=lambda r: compare(ctx.reference, r.data, list(SIGNALS), 0.0, "Python path == ours"))


# --- entries: a user's controller ---------------------------------------------------------------

def ours_state_space(ctx: Context) -> Bench:
    """The paper's servo given as a user's state space (`Design.to_ss().controller`: 2 states, 10
    inputs), composed into the kernel's map: a user's linear controller of the servo's size."""
    from heli3dof.blocks.controllers import StateSpaceController
    from heli3dof.controller.interface import from_statespace

    linear = from_statespace(ctx.design.to_ss(discrete=True).controller, TS)
    return Bench("ours_state_space", "run_loop, in process, the native kernel, with the LQ servo as a "
                 "user's state space (python-control StateSpace, 2 states, 10 inputs) in place of the "
                 "servo block, every signal recorded", "run_loop, in process (setup as ours)", ctx.steps,
                 once=lambda: ours_once(ctx, "native", lambda: StateSpaceController(linear)),
                 check=lambda r: compare(ctx.reference, r.data, list(SIGNALS), 0.0, "state space == ours"),
                 min_repeats=SUMMARY_REPEATS if ctx.repeats > 1 else 0)


def ours_python_pid(ctx: Context) -> Bench:
    """The cascaded PID of scenarios/controllers/pid.py, a Python object called per sample (the
    numpy path), on the same experiment."""
    import runpy

    from heli3dof.blocks.controllers import PythonController
    from heli3dof.paths import SCENARIOS

    pid = runpy.run_path(str(SCENARIOS / "controllers" / "pid.py"))["PID"]
    return Bench("ours_python_pid", "run_loop, in process, with the PID object of "
                 "scenarios/controllers/pid.py (step(t, x) per sample, the numpy path), every signal "
                 "recorded",
                 "run_loop, in process (setup as ours)", ctx.steps,
                 once=lambda: ours_once(ctx, "auto", lambda: PythonController(pid())))


def ours_tracking(ctx: Context) -> Bench:
    """The same experiment under the tracking servo (paper-exact.toml with controller.type =
    "tracking"): its plan (here at rest) enters the kernel's map as time signals."""
    return Bench("ours_tracking", "run_loop, in process, the native kernel, the tracking servo "
                 "(controller.type = tracking: the plan's time signals, the deviation servo and observer) "
                 "on the same experiment, every signal recorded", "run_loop, in process (setup as ours)",
                 ctx.steps,
                 once=lambda: scenario_once(ctx, {"controller.type": "tracking"}),
                 min_repeats=SUMMARY_REPEATS if ctx.repeats > 1 else 0)


def ours_tracking_moving(ctx: Context) -> Bench:
    """The tracking servo flying half a turn of travel back and forth the whole horizon: the plan
    is evaluated in every chunk (its cost, beside the kernel's)."""
    period = 20.0
    times = [period * (i + 0.5) / 2.0 for i in range(max(1, int(ctx.horizon / (period / 2))))]
    values = [3.0 if i % 2 == 0 else 0.0 for i in range(len(times))]
    changes = {"controller.type": "tracking", "reference.travel": {"type": "steps", "times": times,
                                                                   "values": values}}
    return Bench("ours_tracking_moving", "run_loop, in process, the tracking servo flying 3 rad of travel "
                 "back and forth (a move every 10 s: the plan moving most of the time), every signal "
                 "recorded",
                 "run_loop, in process (setup as ours)", ctx.steps,
                 once=lambda: scenario_once(ctx, changes))


# --- entries: runs in lockstep ------------------------------------------------------------------

LOCKSTEP_RUNS = 64


def _lockstep_once(ctx: Context, runs: int, summary: bool, groups: int = 1) -> Sample:
    """`groups` groups of `runs` runs in lockstep, one group after the other (the times summed)."""
    from heli3dof.output.recording import SummaryRecorder
    from heli3dof.sim.master import run_loops

    seconds = setup = cpu = 0.0
    results: list[Result] = []
    for _ in range(groups):
        loops = [paper_loop(ctx.design, ctx.horizon) for _ in range(runs)]
        results = []  # the last group's results are the check's (one group of 64 recorded: ~1 GB)
        t0 = time.perf_counter()
        plants = [FMUPlant(ctx.fmu, ctx.params, initial_inputs=ctx.hover, instance_name=f"plant{i}")
                  for i in range(runs)]
        t1, c1 = time.perf_counter(), time.process_time()
        results = run_loops(plants, loops, recorders=[SummaryRecorder() for _ in loops] if summary else None)
        t2, c2 = time.perf_counter(), time.process_time()
        seconds, setup, cpu = seconds + (t2 - t1), setup + (t1 - t0), cpu + (c2 - c1)
        for plant in plants:
            plant.close()
        bad = [r for r in results if r.status != "ok"]
        if bad:
            raise RuntimeError(f"{len(bad)} lockstep runs ended '{bad[0].status}': {bad[0].message}")
    return Sample(seconds, setup, results, cpu_seconds=cpu)


def _check_lockstep(ctx: Context, results: list[Result]) -> dict[str, Any]:
    assert ctx.reference is not None
    if not len(results[0].data):  # summary only: the metrics
        same = all(r.metrics == ctx.reference.metrics for r in results)
        return {"what": "lockstep runs' metrics == ours", "passed": same, "max_abs_diff_angles": None}
    out = compare(ctx.reference, results[0].data, list(SIGNALS), 0.0, "lockstep run 0 == ours")
    out["runs_equal"] = all(np.array_equal(r.data, results[0].data) for r in results)
    out["passed"] = bool(out["passed"] and out["runs_equal"])
    return out


def _lockstep_bench(ctx: Context, runs: int, summary: bool, groups: int = 1) -> Bench:
    kept = ("summary only (no samples kept, metrics on the fly)" if summary
            else "every signal recorded in memory")
    name = f"lockstep_{runs}" + ("_summary" if summary else "")
    each = (f"; each repetition {groups} groups of {runs} one after the other (as much work and wall "
            f"time as one of {groups * runs})" if groups > 1 else "")
    return Bench(name, f"{runs} runs of the experiment in one process, stepped in lockstep by run_loops "
                 f"(native kernel), {kept}; per run-step{each}",
                 f"run_loops (setup: {runs} FMUPlant constructions" + (" per group)" if groups > 1 else ")"),
                 groups * runs * ctx.steps, once=lambda: _lockstep_once(ctx, runs, summary, groups),
                 check=lambda results: _check_lockstep(ctx, results),
                 # recorded: ~1 GB per repetition; summary only: the 256-vs-64 ratio sits at its
                 # target (equal costs per run-step), so its paired ratios get more rounds
                 max_repeats=None if summary else 3,
                 min_repeats=SUMMARY_REPEATS if summary and ctx.repeats > 1 else 0)


def lockstep_64(ctx: Context) -> Bench:
    """64 runs in lockstep, every sample recorded (the figure is per run-step)."""
    return _lockstep_bench(ctx, LOCKSTEP_RUNS, summary=False)


def lockstep_64_summary(ctx: Context) -> Bench:
    """64 runs in lockstep, summary only; a repetition is 4 groups of 64, as long as one of
    `lockstep_256_summary`: a repetition that lasts 4x as long meets more of the shared machine's
    interruptions, which the median of short repetitions leaves out."""
    return _lockstep_bench(ctx, LOCKSTEP_RUNS, summary=True, groups=4)


def lockstep_256_summary(ctx: Context) -> Bench:
    """256 runs in lockstep, summary only (256 recorded in memory would be 3.8 GB)."""
    return _lockstep_bench(ctx, 4 * LOCKSTEP_RUNS, summary=True)


def _fresh_once(ctx: Context, allocate: Callable[[tuple[int, int]], np.ndarray]) -> Sample:
    n = int(round(ctx.horizon / TS)) + 1
    t0 = time.perf_counter()
    arrays = [allocate((n, len(SIGNALS))) for _ in range(LOCKSTEP_RUNS)]
    for a in arrays:
        a[...] = 0.0
    return Sample(time.perf_counter() - t0)


def _fresh_bench(ctx: Context, name: str, allocate: Callable[[tuple[int, int]], np.ndarray],
                 how: str) -> Bench:
    return Bench(name, f"the memory alone of lockstep_64's records: {LOCKSTEP_RUNS} arrays of every sample "
                 f"x {len(SIGNALS)} signals, {how}, each written once (its first touch); per run-step",
                 "allocation and the one write", LOCKSTEP_RUNS * ctx.steps,
                 once=lambda: _fresh_once(ctx, allocate), max_repeats=3)


def fresh_memory_64(ctx: Context) -> Bench:
    """What lockstep_64's records cost as fresh memory, as MemoryRecorder allocates them."""
    from heli3dof.sim.recorder import fresh_array

    return _fresh_bench(ctx, "fresh_memory_64", fresh_array,
                        "as MemoryRecorder allocates them (sim.recorder.fresh_array: own memory map)")


def fresh_memory_64_numpy(ctx: Context) -> Bench:
    """The same with np.empty (numpy advises huge pages for large arrays)."""
    return _fresh_bench(ctx, "fresh_memory_64_numpy", np.empty, "np.empty (numpy's madvise huge pages)")


# --- whole-process figures (benchmarks/bench_process.py) -----------------------------------------

def process_figures(ctx: Context, quick: bool, log: Callable[[str], None]) -> dict[str, Any]:
    """Peak memory of long runs, heli3dof run against a plain fmpy script end to end, and the
    10,000-run summary-only study, each in fresh processes (after the timed entries)."""
    from benchmarks import bench_process as bp

    work = ctx.workdir / "process"
    work.mkdir(exist_ok=True)
    out: dict[str, Any] = {}
    long_runs = ((60.0, "run_60s"), (120.0 if quick else 3600.0, "run_long"),
                 (120.0 if quick else 86400.0, "run_24h"))
    # one run first, not measured: it caches the scenario's design (build/cache/design/), as a
    # user's first run does; the measured runs are then a user's every later run
    bp.peak_of_run(work, "warm-up", 1.0)
    for stop, key in long_runs:
        try:
            out[key] = bp.peak_of_run(work, key.replace("_", "-"), stop)
            log(f"{key}: {stop:g} s, peak RSS {out[key]['peak_rss_mb']:.0f} MB, {out[key]['wall_s']:.1f} s")
        except Exception as exc:
            out[key] = {"error": f"{type(exc).__name__}: {exc}"}
    try:
        out["whole_process"] = bp.whole_process(work, ctx.horizon, ctx.fmu, plain_controller(ctx), ctx.params,
                                                1 if quick else 3)
        log(f"whole process: {out['whole_process']['median_s']}")
    except Exception as exc:
        out["whole_process"] = {"error": f"{type(exc).__name__}: {exc}"}
    try:
        out["batch_10000"] = bp.batch_pss(work, 200 if quick else 10000)
        log(f"batch: {out['batch_10000'].get('sampled_sum_peak_mb')}")
    except Exception as exc:
        out["batch_10000"] = {"error": f"{type(exc).__name__}: {exc}"}
    return out


# --- the run ----------------------------------------------------------------------------------

#: The entries, in the order they run and are reported.
ENTRIES: tuple[BenchFactory, ...] = (
    ours, ours_state_space, ours_tracking, ours_tracking_moving, ours_python, ours_python_pid,
    plain_fmpy_blocks, plain_fmpy, plain_fmpy_fast, simulate, fmu_alone, c_driver, c_replay,
    python_control, lockstep_64, lockstep_64_summary, lockstep_256_summary, fresh_memory_64,
    fresh_memory_64_numpy,
)


def run_benchmarks(horizon: float, repeats: int, mode: str = "full",
                   log: Callable[[str], None] = print, process: bool = True) -> dict[str, Any]:
    """Every entry, repetitions interleaved; the results as a JSON-ready dict."""
    machine = machine_info()
    with tempfile.TemporaryDirectory(prefix="heli3dof-bench-") as tmp:
        ctx = make_context(horizon, repeats, Path(tmp))
        benches = [_prepare(factory, ctx) for factory in ENTRIES]
        rounds = max((b.repetitions(repeats) for b in benches), default=repeats)
        machine["pinned_cpu"], unpin = pin_to_one_cpu()
        try:
            for rep in range(rounds):
                done = []
                # every other round in reverse order: what runs next to what alternates (the paired
                # targets compare entries that run one after the other, in both orders)
                for bench in benches if rep % 2 == 0 else benches[::-1]:
                    if bench.once is not None and len(bench.samples) < bench.repetitions(repeats):
                        _run_once(bench)
                        if bench.samples and bench.status == "ok":
                            done.append(f"{bench.name} {bench.samples[-1].seconds:.3f} s")
                log(f"repetition {rep + 1}/{rounds}: " + ", ".join(done))
        finally:
            unpin()  # the whole-process figures run batches with 2 workers
        figures = {b.name: summarise(b) for b in benches}
        benches.clear()  # the lockstep results (about 1 GB) before the fresh processes
        proc = process_figures(ctx, mode == "quick", log) if process else {}
    values = process_values(proc)
    targets = [evaluate(t, figures, values) for t in TARGETS]
    return {"schema": 1, "mode": mode,
            "horizon_s": horizon, "sample_time_s": TS, "steps": ctx.steps, "repetitions": repeats,
            "machine": machine, "figures": figures, "process": proc, "process_values": values,
            "targets": targets,
            "ratios": {k: ratio(figures, n, d, f) for k, n, d, f in RATIOS},
            "checks": checks_summary(figures)}


def pin_to_one_cpu() -> tuple[int | None, Callable[[], None]]:
    """Pin this process (and the C drivers it starts) to its last usable CPU for the in-process
    entries: the scheduler then never moves a run between CPUs (on this 2-vCPU VM the paired
    256/64 ratios spread +-1 % pinned against +-3 % unpinned). The CPU (None where Linux's
    affinity call is missing) and the call that undoes it."""
    if not hasattr(os, "sched_setaffinity"):
        return None, lambda: None
    before = os.sched_getaffinity(0)
    cpu = max(before)
    os.sched_setaffinity(0, {cpu})
    return cpu, lambda: os.sched_setaffinity(0, before)


def _prepare(factory: BenchFactory, ctx: Context) -> Bench:
    try:
        return factory(ctx)
    except Exception as exc:  # one broken entry must not stop the others
        name = factory.__name__
        return Bench(name, name, "", ctx.steps, status="error", message=f"{type(exc).__name__}: {exc}")


def _run_once(bench: Bench) -> None:
    """One more sample; only the newest keeps its result (64 lockstep runs are ~1 GB each)."""
    assert bench.once is not None
    for sample in bench.samples:
        sample.result = None
    try:
        bench.samples.append(bench.once())
    except Exception as exc:  # recorded in the figure; the other entries go on
        bench.status, bench.message, bench.once = "error", f"{type(exc).__name__}: {exc}", None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_loop", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true",
                   help=f"1 repetition of a {QUICK_HORIZON:g} s horizon (smoke test), default output "
                        "benchmarks/results-quick.json")
    p.add_argument("--out", type=Path, default=None,
                   help="JSON file (default benchmarks/results.json); the markdown tables go beside it (.md)")
    p.add_argument("--repeats", type=int, default=None, help="repetitions (default 5, --quick 1)")
    p.add_argument("--horizon", type=float, default=None, help="seconds simulated (default 60, --quick 5)")
    p.add_argument("--no-process", action="store_true",
                   help="skip the whole-process figures (long runs' memory, end to end, the batch)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    horizon = args.horizon or (QUICK_HORIZON if args.quick else FULL_HORIZON)
    repeats = args.repeats or (1 if args.quick else FULL_REPEATS)
    out: Path = args.out or HERE / ("results-quick.json" if args.quick else "results.json")
    t0 = time.perf_counter()
    results = run_benchmarks(horizon, repeats, "quick" if args.quick else "full", process=not args.no_process)
    results["wall_seconds"] = time.perf_counter() - t0
    print("\n".join(report_lines(results["figures"], results["targets"], results["checks"])))
    write_atomic(out, json.dumps(results, indent=2) + "\n")
    write_atomic(out.with_suffix(".md"), markdown(results))
    print(f"\nwrote {out} and {out.with_suffix('.md')} ({results['wall_seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
