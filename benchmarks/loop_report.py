"""The report of `benchmarks.bench_loop`: each entry's figures, the targets and ratios (issue 11),
the machine, and the Markdown of `benchmarks/results.md`."""

from __future__ import annotations

import math
import os
import statistics
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import control as ct
import fmpy
import numpy as np
import scipy

from heli3dof.sim.loop import Result

from .loop_harness import Bench
from .machine import machine_info as base_machine_info


def summarise(bench: Bench) -> dict[str, Any]:
    """The JSON figure of an entry: medians over its repetitions, per step (us) and per second."""
    fig: dict[str, Any] = {"name": bench.name, "description": bench.description, "timed": bench.timed,
                           "status": bench.status, "message": bench.message, "steps": bench.steps,
                           "repetitions": len(bench.samples), **bench.extra}
    fig["seconds"] = [s.seconds for s in bench.samples]
    fig["setup_seconds"] = [s.setup_seconds for s in bench.samples]
    if any(s.cpu_seconds is not None for s in bench.samples):
        fig["cpu_seconds"] = [s.cpu_seconds for s in bench.samples]
    for key in ("median_s", "median_setup_s", "us_per_step", "us_per_step_with_setup", "steps_per_s"):
        fig[key] = None
    if bench.samples:
        med = statistics.median(fig["seconds"])
        med_total = statistics.median(s.seconds + s.setup_seconds for s in bench.samples)
        fig.update(median_s=med, median_setup_s=statistics.median(fig["setup_seconds"]),
                   us_per_step=1e6 * med / bench.steps, us_per_step_with_setup=1e6 * med_total / bench.steps,
                   steps_per_s=bench.steps / med)
    last = bench.samples[-1].result if bench.samples else None
    fig["check"] = bench.check(last) if bench.check and last is not None else None
    fig["mb_kept_per_run"] = kept_mb(last)
    return fig


def kept_mb(result: Any) -> float | None:
    """MB of samples a run keeps when it ends (its recorded arrays), per run."""
    if isinstance(result, list) and result and isinstance(result[0], Result):
        return sum(r.data.nbytes for r in result) / len(result) / 2**20
    if isinstance(result, Result):
        return result.data.nbytes / 2**20
    if isinstance(result, np.ndarray) and result.size > 100:
        return result.nbytes / 2**20
    return None


@dataclass(frozen=True)
class Target:
    """ratio = figures[num][field] / figures[den][field], compared with `threshold`; or, when
    `paired`, the median over the rounds of num's time per step over den's in the same round."""

    key: str
    text: str
    num: str
    den: str
    field: str
    op: str                 # ">=" or "<="
    threshold: float
    paired: bool = False


TARGETS = (
    Target("ours_vs_plain_fmpy", "run_loop in process at least 15x the plain fmpy loop's step rate",
           "plain_fmpy", "ours", "us_per_step", ">=", 15.0),
    Target("ours_vs_fmu_alone", "run_loop in process within 5x of the C limit (one doStep over the horizon "
           "on a moving trajectory; cost per step, ours / limit)",
           "ours", "fmu_alone", "us_per_step", "<=", 5.0),
    Target("lockstep_vs_plain_fmpy", "64 runs in lockstep, every sample recorded, at least 40x the plain "
           "loop's per-run-step rate", "plain_fmpy", "lockstep_64", "us_per_step", ">=", 40.0),
    Target("lockstep_256_vs_64", "256 runs in lockstep no slower per run-step than 64 (both summary only; "
           "256 / 64, median of the rounds' paired ratios; equal costs, so within 2 %: targets.md)",
           "lockstep_256_summary", "lockstep_64_summary", "us_per_step", "<=", 1.02, paired=True),
    Target("tracking_vs_ours", "the tracking servo in the native kernel within 1.2x the paper servo's time "
           "per step, on the paper's experiment (median of the rounds' paired ratios)", "ours_tracking",
           "ours", "us_per_step", "<=", 1.2, paired=True),
    Target("state_space_vs_ours", "a user's state space of the LQ servo's size in the native kernel within "
           "1.2x the LQ servo's time per step (median of the rounds' paired ratios)", "ours_state_space",
           "ours", "us_per_step", "<=", 1.2, paired=True),
    Target("ours_vs_simulate_fmu", "ours at least 2x the steps/s of fmpy's simulate_fmu (both with setup)",
           "simulate_fmu", "ours", "us_per_step_with_setup", ">=", 2.0),
    Target("run_24h_peak_rss", "24 h simulated at Ts = 1 ms, CSV every 10 ms: peak RSS of the whole "
           "heli3dof run process, MB", "run_24h.peak_rss_mb", "", "", "<=", 250.0),
    Target("long_run_peak_growth", "peak RSS of a 3600 s run and that of a 60 s run differ by, MB",
           "run_long_minus_60s_mb", "", "", "<=", 20.0),
    Target("whole_process_vs_plain_script", "heli3dof run of the experiment, CSV only, whole process, over a "
           "plain fmpy script doing the same end to end (wall time)",
           "whole_process_ratio", "", "", "<=", 0.5),
    Target("batch_10000_pss", "10,000-run summary-only study, 2 workers: peak PSS of main process + workers, "
           "MB", "batch_10000.pss_mb", "", "", "<=", 300.0),
)
#: Further ratios, reported without a target: (key, numerator, denominator, field).
RATIOS = (
    ("plain_fmpy_over_ours", "plain_fmpy", "ours", "us_per_step"),
    ("plain_fmpy_fast_over_ours", "plain_fmpy_fast", "ours", "us_per_step"),
    ("plain_fmpy_blocks_over_ours", "plain_fmpy_blocks", "ours", "us_per_step"),
    ("plain_fmpy_over_plain_fmpy_fast", "plain_fmpy", "plain_fmpy_fast", "us_per_step"),
    ("ours_python_over_ours", "ours_python", "ours", "us_per_step"),
    ("ours_python_pid_over_plain_fmpy", "ours_python_pid", "plain_fmpy", "us_per_step"),
    ("ours_tracking_moving_over_ours", "ours_tracking_moving", "ours", "us_per_step"),
    ("ours_python_pid_over_ours", "ours_python_pid", "ours", "us_per_step"),
    ("simulate_fmu_over_ours_loop_only", "simulate_fmu", "ours", "us_per_step"),
    ("ours_over_fmu_alone", "ours", "fmu_alone", "us_per_step"),
    ("ours_over_c_driver", "ours", "c_driver", "us_per_step"),
    ("ours_over_c_replay", "ours", "c_replay", "us_per_step"),
    ("c_replay_over_fmu_alone", "c_replay", "fmu_alone", "us_per_step"),
    ("plain_fmpy_over_lockstep_64", "plain_fmpy", "lockstep_64", "us_per_step"),
    ("plain_fmpy_over_lockstep_64_summary", "plain_fmpy", "lockstep_64_summary", "us_per_step"),
    ("plain_fmpy_over_lockstep_256_summary", "plain_fmpy", "lockstep_256_summary", "us_per_step"),
    ("python_control_over_ours", "python_control", "ours", "us_per_step"),
    ("lockstep_64_over_fresh_memory_64", "lockstep_64", "fresh_memory_64", "us_per_step"),
    ("fresh_memory_64_numpy_over_fresh_memory_64", "fresh_memory_64_numpy", "fresh_memory_64", "us_per_step"),
)


def process_values(process: dict[str, Any]) -> dict[str, float | None]:
    """The whole-process figures the targets read, flat (None when missing)."""
    def get(key: str, field: str) -> float | None:
        value = process.get(key, {}).get(field)
        return None if value is None else float(value)

    long, short = get("run_long", "peak_rss_mb"), get("run_60s", "peak_rss_mb")
    whole = process.get("whole_process", {}).get("median_s", {})
    sampled = process.get("batch_10000", {}).get("sampled_sum_peak_mb") or {}
    return {
        "run_24h.peak_rss_mb": get("run_24h", "peak_rss_mb"),
        "run_long_minus_60s_mb": None if long is None or short is None else abs(long - short),
        "whole_process_ratio": (whole["heli3dof_run"] / whole["plain_fmpy_script"]
                                if {"heli3dof_run", "plain_fmpy_script"} <= set(whole) else None),
        "batch_10000.pss_mb": sampled.get("pss_sum_mb"),
    }


def ratio(figures: dict[str, dict[str, Any]], num: str, den: str, key: str) -> float | None:
    """figures[num][key] / figures[den][key], or None when either is missing."""
    a = figures.get(num, {}).get(key)
    b = figures.get(den, {}).get(key)
    return None if a is None or b is None or b == 0 else a / b


def paired_ratios(figures: dict[str, dict[str, Any]], num: str, den: str,
                  key: str = "seconds") -> list[float]:
    """Per round: num's time per step over den's (`key`: "seconds" wall, "cpu_seconds" CPU time).
    Entries run one after the other within a round (in both orders, alternately), so a round's
    ratio sees the same load on both sides; the load's drift between rounds cancels."""
    a, b = figures.get(num, {}), figures.get(den, {})
    if not a.get(key) or not b.get(key):
        return []
    return [(x / a["steps"]) / (y / b["steps"]) for x, y in zip(a[key], b[key], strict=False) if x and y]


def median_interval(values: Sequence[float], level: float = 0.95) -> list[float] | None:
    """A distribution-free interval of the median at `level` or more (order statistics: the
    k-th smallest and k-th largest value, k the largest with P(Binomial(n, 1/2) < k) <= (1 -
    level) / 2); None when there are too few values for it."""
    n = len(values)
    tail, k = 0.0, 0
    while k < n and tail + math.comb(n, k) / 2**n <= (1.0 - level) / 2:
        tail += math.comb(n, k) / 2**n
        k += 1
    if k == 0:
        return None
    ordered = sorted(values)
    return [ordered[k - 1], ordered[n - k]]


def paired_summary(figures: dict[str, dict[str, Any]], num: str, den: str) -> dict[str, Any]:
    """The paired ratios of wall and CPU time with their median, quartiles and the 95 % interval
    of the median, and the ratio of the medians, side by side."""
    out: dict[str, Any] = {"ratio_of_medians": ratio(figures, num, den, "us_per_step")}
    for key, label in (("seconds", "wall"), ("cpu_seconds", "cpu")):
        r = paired_ratios(figures, num, den, key)
        out[f"{label}_ratios"] = r
        out[f"{label}_median"] = statistics.median(r) if r else None
        out[f"{label}_quartiles"] = [float(q) for q in np.percentile(r, [25, 75])] if r else None
        out[f"{label}_median_interval_95"] = median_interval(r)
    return out


def evaluate(target: Target, figures: dict[str, dict[str, Any]],
             values: dict[str, float | None] | None = None) -> dict[str, Any]:
    """A target's ratio (or value, when it has no denominator) and verdict: met, MISSED or
    pending (a figure is missing)."""
    paired = paired_summary(figures, target.num, target.den) if target.paired else None
    if paired is not None:
        value = paired["wall_median"]
    elif not target.den:
        value = (values or {}).get(target.num)
    else:
        value = ratio(figures, target.num, target.den, target.field)

    def meets(x: float) -> bool:
        return x >= target.threshold if target.op == ">=" else x <= target.threshold

    met = None if value is None else meets(value)
    if paired is not None:
        paired["rounds_meeting"] = sum(meets(x) for x in paired["wall_ratios"])
    verdict = "pending" if met is None else "met" if met else "MISSED"
    return {"key": target.key, "text": target.text, "ratio": value,
            "target": f"{target.op} {target.threshold:g}",
            "numerator": f"{target.num}.{target.field}" if target.den else target.num,
            "denominator": f"{target.den}.{target.field}" if target.den else None,
            "met": met, "verdict": verdict, **({"paired": paired} if paired is not None else {})}


def machine_info() -> dict[str, Any]:
    """The machine record (`benchmarks.machine`) with the loop's libraries and BLAS setting."""
    return base_machine_info(numpy=np.__version__, scipy=scipy.__version__, fmpy=fmpy.__version__,
                             control=ct.__version__, OPENBLAS_CORETYPE=os.environ.get("OPENBLAS_CORETYPE"))


def checks_summary(figures: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The trajectory checks of all entries, flat (passed: True, False or None = reported only)."""
    out = []
    for name, fig in figures.items():
        check = fig.get("check")
        if not check:
            continue
        diff = check.get("max_abs_diff_angles", check.get("final_abs_diff_angles"))
        if diff is not None:
            out.append({"entry": name, "what": check.get("what"), "passed": check.get("passed"),
                        "max_abs_diff_angles": diff,
                        "tolerance": check.get("tolerance")})
    return out


def _fmt(value: float | None, spec: str) -> str:
    """`value` formatted by `spec`, or "n/a" padded to the width `spec` asks for."""
    if value is None:
        width = spec.split(".")[0].rstrip(",")
        return format("n/a", f">{width}") if width.isdigit() else "n/a"
    return format(value, spec)


def report_lines(figures: dict[str, dict[str, Any]], targets: list[dict[str, Any]],
                 checks: list[dict[str, Any]]) -> list[str]:
    """Plain-text summary for the terminal."""
    lines = [f"{'entry':<16}{'us/step':>11}{'steps/s':>13}{'with setup':>13}  reps  status"]
    for name, f in figures.items():
        lines.append(f"{name:<16}{_fmt(f['us_per_step'], '11.3f')}{_fmt(f['steps_per_s'], '13,.0f')}"
                     f"{_fmt(f['us_per_step_with_setup'], '13.3f')}  {f['repetitions']:>4}  {f['status']}"
                     + (f" ({f['message']})" if f["message"] else ""))
    lines.append("")
    for t in targets:
        lines.append(f"{t['verdict']:>7}  {t['text']}: ratio {_fmt(t['ratio'], '.2f')} "
                     f"(target {t['target']})")
    lines.append("")
    for c in checks:
        verdict = "reported" if c["passed"] is None else "passed" if c["passed"] else "FAILED"
        lines.append(f"{verdict:>8}  {c['what']}: max |diff| of angles "
                     f"{_fmt(c['max_abs_diff_angles'], '.3g')} rad"
                     + (f" (tolerance {c['tolerance']:g})" if c["tolerance"] is not None else ""))
    return lines


def markdown(results: dict[str, Any]) -> str:
    """benchmarks/results.md: the tables benchmarks/README.md quotes."""
    m, figures = results["machine"], results["figures"]
    lines = [
        "# Benchmark results", "",
        f"`python -m benchmarks.bench_loop{' --quick' if results['mode'] == 'quick' else ''}`, {m['date']}: "
        f"{results['horizon_s']:g} s at Ts = {results['sample_time_s'] * 1e3:g} ms "
        f"({results['steps']} steps), median of {results['repetitions']} repetition(s) (the summary-only "
        f"lockstep entries: of their own count, column `reps`).", "",
        f"Machine: {m['cpu_model']}, {m['cpus_usable']} usable CPUs, {m['platform']}; Python {m['python']}, "
        f"numpy {m['numpy']}, fmpy {m['fmpy']}, python-control {m['control']}; load average at start "
        f"{', '.join(f'{x:.2f}' for x in m['load_average'] or [])}"
        + (f"; the in-process entries pinned to CPU {m['pinned_cpu']}." if m.get("pinned_cpu") is not None
           else "."), "",
        "| entry | µs per step | steps/s | µs per step with setup | MB kept per run | reps | what runs | "
        "what is timed |",
        "| --- | ---: | ---: | ---: | ---: | ---: | --- | --- |",
    ]
    for name, f in figures.items():
        timed = f["timed"] if f["status"] == "ok" else f"{f['status']}: {f['message']}"
        lines.append(f"| {name} | {_fmt(f['us_per_step'], '.3f')} | {_fmt(f['steps_per_s'], ',.0f')} | "
                     f"{_fmt(f['us_per_step_with_setup'], '.3f')} | "
                     f"{_fmt(f.get('mb_kept_per_run'), '.1f')} | {f.get('repetitions', '')} | "
                     f"{f['description']} | {timed} |")
    lines += process_markdown(results.get("process", {}))
    lines += ["", "| target | ratio | wanted | verdict |", "| --- | ---: | ---: | --- |"]
    for t in results["targets"]:
        spec = ".3f" if t.get("paired") else ".2f"
        lines.append(f"| {t['text']} | {_fmt(t['ratio'], spec)} | {t['target']} | {t['verdict']} |")
    for t in results["targets"]:
        p = t.get("paired")
        if p and p["wall_ratios"]:
            ci = p.get("wall_median_interval_95")
            interval = f"95 % interval of the median {ci[0]:.3f}-{ci[1]:.3f}, " if ci else ""
            cpu = (f"; of CPU time: median {_fmt(p['cpu_median'], '.3f')}, quartiles "
                   + "-".join(_fmt(q, ".3f") for q in p["cpu_quartiles"]) if p["cpu_ratios"] else "")
            lines += ["", f"{t['key']}: {len(p['wall_ratios'])} rounds, each a paired ratio of the two "
                      f"entries run one after the other (in both orders, alternately): median "
                      f"{_fmt(p['wall_median'], '.3f')}, quartiles "
                      + "-".join(_fmt(q, ".3f") for q in p["wall_quartiles"])
                      + f", range {min(p['wall_ratios']):.3f}-{max(p['wall_ratios']):.3f}, "
                      + interval
                      + f"{p['rounds_meeting']} of them {t['target']}{cpu}; "
                      f"the ratio of the two medians {_fmt(p['ratio_of_medians'], '.3f')}."]
    lines += ["", "Load caveat: the machine is shared; every ratio above is of figures measured side by side "
              "in this run (repetitions interleaved), absolute figures move with the load average."]
    lines += ["", "| trajectory check | max abs difference of the angles (rad) | tolerance | verdict |",
              "| --- | ---: | ---: | --- |"]
    for c in results["checks"]:
        verdict = "reported" if c["passed"] is None else "passed" if c["passed"] else "FAILED"
        tol = "" if c["tolerance"] is None else f"{c['tolerance']:g}"
        lines.append(f"| {c['what']} | {_fmt(c['max_abs_diff_angles'], '.3g')} | {tol} | {verdict} |")
    lines += ["", "Further ratios (no target): " + ", ".join(
        f"{k.replace('_over_', ' / ')} {_fmt(v, '.2f')}" for k, v in results["ratios"].items()) + "."]
    mixed = figures.get("python_control", {}).get("mixed_timebase")
    if mixed:
        lines += ["", f"python-control, continuous plant wired to the 1 ms controller: `{mixed}`"]
    return "\n".join(lines) + "\n"


def process_markdown(p: dict[str, Any]) -> list[str]:
    """The whole-process figures as tables."""
    if not p:
        return []
    lines = ["", "Whole process, each in a fresh Python process (`benchmarks/bench_process.py`):", "",
             "| `heli3dof run`, CSV of 6 signals every 10 ms, streamed | simulated s | steps | peak RSS MB | "
             "wall s | CSV rows | CSV MB |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for key in ("run_60s", "run_long", "run_24h"):
        r = p.get(key, {})
        if "error" in r or not r:
            lines.append(f"| {key} | {r.get('error', 'not run')} | | | | | |")
            continue
        lines.append(f"| {key} | {r['stop_time_s']:g} | {r['steps']:,} | {r['peak_rss_mb']:.1f} | "
                     f"{r['wall_s']:.1f} | {r['csv_rows']:,} | {r['csv_mb']:.1f} |")
    w = p.get("whole_process", {})
    if "median_s" in w:
        med = w["median_s"]
        lines += ["", f"End to end, {w['horizon_s']:g} s experiment, CSV of every sample (median of "
                  f"{w['repeats']}, wall time from process start to exit): `heli3dof run` "
                  f"{med['heli3dof_run']:.2f} s, plain fmpy script {med['plain_fmpy_script']:.2f} s "
                  f"(ratio {med['heli3dof_run'] / med['plain_fmpy_script']:.2f}); max |diff| of the "
                  f"angles in the two CSVs {w['max_abs_diff_angles']:.3g} rad."]
    elif w:
        lines += ["", f"End to end: {w.get('error')}"]
    b = p.get("batch_10000", {})
    if "runs" in b:
        sampled = b.get("sampled_sum_peak_mb") or {}
        lines += ["", f"Summary-only study of {b['runs']:,} runs of {b['stop_time_s']:g} s, {b['workers']} "
                  f"workers: main peak {b['main_peak_mb']:.0f} MB "
                  f"(after imports {b['main_after_imports_mb']:.0f}), "
                  f"worker peaks {', '.join(f'{x:.0f}' for x in b['workers_peak_mb'])} MB; sampled peak sums "
                  f"RSS {sampled.get('rss_sum_mb', float('nan')):.0f} MB, PSS "
                  f"{sampled.get('pss_sum_mb', float('nan')):.0f} MB; {b['runs_per_s']:.0f} runs/s."]
    elif b:
        lines += ["", f"Batch: {b.get('error')}"]
    return lines


def write_atomic(path: Path, text: str) -> None:
    """Write `text` to `path` through a temporary file in the same folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)
