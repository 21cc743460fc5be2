"""Recording that streams: the files a FileRecorder writes while the run goes equal those the
in-memory writers make of the whole run (CSV byte for byte, MAT and Parquet value for value),
summary-only runs keep no samples, and a run's peak memory does not grow with its length."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from heli3dof.output.recording import FileRecorder, SummaryRecorder
from heli3dof.output.results import write_csv, write_mat
from heli3dof.sim.loop import SIGNALS, Result
from heli3dof.sim.master import run_loop

from .test_compiled import fmu, make_loop

SIGNALS_KEPT = ["elevation", "V_f", "w_d_est"]


def test_streamed_files_equal_the_whole_run_written_at_once(tmp_path: Path) -> None:
    loop = make_loop(stop_time=3.0)
    n, every = loop.n_samples, 7
    full = run_loop(fmu(name="full"), make_loop(stop_time=3.0))
    rec = FileRecorder(tmp_path / "run", ["csv", "mat", "parquet"], n, every, SIGNALS_KEPT, keep=True,
                       info={"title": "t"})
    streamed = run_loop(fmu(name="streamed"), loop, rec)
    kept = [i for i in range(n) if i % every == 0 or i == n - 1]
    sparse = Result(full.data[kept], full.status, full.message)
    assert np.array_equal(streamed.data, sparse.data)
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["signals.csv", "signals.mat",
                                                                     "signals.parquet"]
    write_csv(tmp_path / "ref.csv", sparse, SIGNALS_KEPT)
    assert (tmp_path / "run" / "signals.csv").read_bytes() == (tmp_path / "ref.csv").read_bytes()
    write_mat(tmp_path / "ref.mat", sparse, SIGNALS_KEPT, {"title": "t"})
    a, b = scipy.io.loadmat(tmp_path / "run" / "signals.mat"), scipy.io.loadmat(tmp_path / "ref.mat")
    for name in ["time", *SIGNALS_KEPT]:
        assert a[name].shape == (len(kept), 1) and np.array_equal(a[name], b[name]), name
    for struct in ("units", "info"):
        assert repr(a[struct]) == repr(b[struct])
    pq = pytest.importorskip("pyarrow.parquet")
    table = pq.read_table(tmp_path / "run" / "signals.parquet")
    assert table.column_names == ["time", *SIGNALS_KEPT]
    for name in table.column_names:
        assert np.array_equal(table.column(name).to_numpy(), sparse[name])


def test_summary_only_keeps_no_samples_and_the_metrics() -> None:
    full = run_loop(fmu(name="a"), make_loop(stop_time=2.0))
    summary = run_loop(fmu(name="b"), make_loop(stop_time=2.0), SummaryRecorder())
    assert summary.data.shape == (0, len(SIGNALS))
    assert summary.metrics == full.metrics and summary.status == "ok"


def test_a_failed_run_leaves_no_partial_file(tmp_path: Path) -> None:
    rec = FileRecorder(tmp_path, ["csv", "mat"], 10, 1)
    rec.add(0, np.zeros((3, len(SIGNALS))))
    rec.abort()
    assert list(tmp_path.iterdir()) == []


PROBE = """
import resource, sys
from heli3dof.sim.master import run_loop
from heli3dof.output.recording import FileRecorder
sys.path.insert(0, sys.argv[3])
from tests.test_compiled import fmu, make_loop
loop = make_loop(stop_time=float(sys.argv[1]))
run_loop(fmu(), loop, FileRecorder(sys.argv[2], ["csv"], loop.n_samples, 100, ["elevation"]))
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def test_peak_memory_does_not_grow_with_the_run(tmp_path: Path) -> None:
    """Peak RSS of a 2 s and a 120 s run (CSV every 0.1 s), each in a fresh process: the same
    within 10 MB (120 s kept in memory would be 120,001 x 31 doubles = 30 MB more)."""
    root = Path(__file__).resolve().parents[1]
    peaks = []
    for stop in (2.0, 120.0):
        out = subprocess.run([sys.executable, "-c", PROBE, str(stop), str(tmp_path / str(stop)), str(root)],
                             capture_output=True, text=True, check=True, cwd=root)
        peaks.append(int(out.stdout.split()[-1]) / 1024)  # MB
    assert abs(peaks[1] - peaks[0]) < 10, peaks
