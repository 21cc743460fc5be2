"""Smoke test of the benchmark suite: `python -m benchmarks.bench_loop --quick` runs and writes every
figure. Nothing is timed here: speed targets are the benchmark's business, not the test suite's."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ("ours", "ours_state_space", "ours_tracking", "ours_tracking_moving", "ours_python",
           "ours_python_pid", "plain_fmpy", "plain_fmpy_fast", "plain_fmpy_blocks", "simulate_fmu",
           "fmu_alone", "c_driver", "c_replay", "python_control", "lockstep_64", "lockstep_64_summary",
           "lockstep_256_summary")
OPTIONAL = ("c_driver", "c_replay")  # need a C compiler
TARGETS = ("ours_vs_plain_fmpy", "ours_vs_fmu_alone", "lockstep_vs_plain_fmpy", "lockstep_256_vs_64",
           "tracking_vs_ours", "state_space_vs_ours", "ours_vs_simulate_fmu", "run_24h_peak_rss",
           "long_run_peak_growth", "whole_process_vs_plain_script", "batch_10000_pss")


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str], Path]:
    out = tmp_path_factory.mktemp("bench") / "results.json"
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_loop", "--quick", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    return proc, out


def test_quick_run_exits_cleanly(quick: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    proc, out = quick
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert out.is_file() and out.with_suffix(".md").is_file()


def test_json_has_every_figure(quick: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    results = json.loads(quick[1].read_text())
    assert results["mode"] == "quick" and results["repetitions"] == 1
    assert results["steps"] == 5000
    for key in ("platform", "cpu_model", "python", "numpy", "fmpy", "date"):
        assert results["machine"][key], key
    figures = results["figures"]
    assert set(FIGURES) <= set(figures)
    for name in FIGURES:
        fig = figures[name]
        for key in ("us_per_step", "steps_per_s", "us_per_step_with_setup", "seconds", "steps", "status"):
            assert key in fig, (name, key)
        if fig["status"] == "ok":
            assert fig["us_per_step"] > 0 and fig["steps_per_s"] > 0, name
        else:  # only the optional entries may be missing, and then they say why
            assert name in OPTIONAL and fig["status"] in ("skipped", "pending"), name
            assert fig["message"], name
    for name in ("ours", "ours_state_space", "ours_python", "ours_python_pid", "plain_fmpy",
                 "plain_fmpy_fast", "simulate_fmu", "fmu_alone", "python_control", "lockstep_64",
                 "lockstep_64_summary", "lockstep_256_summary"):
        assert figures[name]["status"] == "ok", (name, figures[name]["message"])
    assert {t["key"] for t in results["targets"]} == set(TARGETS)
    for t in results["targets"]:
        assert t["verdict"] in ("met", "MISSED", "pending")
    assert figures["python_control"]["mixed_timebase"]
    # the whole-process figures are there (measured in fresh processes, not judged here)
    for key in ("run_24h.peak_rss_mb", "run_long_minus_60s_mb", "whole_process_ratio", "batch_10000.pss_mb"):
        assert results["process_values"][key] is not None, (key, results["process"])
    assert results["process"]["whole_process"]["max_abs_diff_angles"] == 0.0


def test_every_loop_gives_our_numbers(quick: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    figures = json.loads(quick[1].read_text())["figures"]
    for name in ("ours_state_space", "ours_python", "plain_fmpy", "plain_fmpy_fast", "lockstep_64",
                 "lockstep_64_summary", "lockstep_256_summary"):
        assert figures[name]["check"]["passed"] is True, (name, figures[name]["check"])


def test_plain_loop_reproduces_ours(quick: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    check = json.loads(quick[1].read_text())["figures"]["plain_fmpy"]["check"]
    assert check["passed"] is True
    assert check["max_abs_diff_angles"] <= 1e-12
    assert check["samples_compared"] == check["samples_reference"] == 5001
