"""Start-up: `heli3dof run` of a CSV-only scenario imports neither matplotlib nor python-control
nor scipy.signal once its design is cached, and a cached design is the fresh one bit for bit."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from heli3dof.controller import cache as design_cache
from heli3dof.controller.observer import disturbance_observer
from heli3dof.controller.servo import lq_servo
from heli3dof.model.linear import linear_model
from heli3dof.model.params import load_parameter_set

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("matplotlib", "control", "scipy.signal", "scipy.optimize", "pandas", "pyarrow")
PROBE = """
import sys
from heli3dof.cli import main
code = main(["run", sys.argv[1], "--out", sys.argv[2]])
heavy = sorted(m for m in sys.modules if m in {heavy!r})
print("HEAVY", heavy, code)
"""


def test_run_with_csv_only_imports_no_plotting_or_design_library(tmp_path: Path) -> None:
    text = (ROOT / "scenarios" / "paper-exact.toml").read_text()
    text = text.replace('formats = ["csv", "mat", "json", "png"]', 'formats = ["csv"]')
    assert 'formats = ["csv"]' in text
    scenario = tmp_path / "csv-only.toml"
    text = text.replace("stop_time = 30.0", "stop_time = 2.0")
    text = text.replace('name = "paper-exact"', 'name = "csv-only"')
    scenario.write_text(text)
    probe = PROBE.format(heavy=set(HEAVY))
    runs = [subprocess.run([sys.executable, "-c", probe, str(scenario), str(tmp_path / "out")],
                           capture_output=True, text=True, cwd=ROOT) for _ in range(2)]
    last = runs[-1].stdout.strip().splitlines()[-1]
    assert last == "HEAVY [] 0", runs[-1].stdout + runs[-1].stderr  # the 2nd: the design is cached
    assert (tmp_path / "out" / "csv-only" / "signals.csv").is_file()


def same(a: object, b: object) -> None:
    for f in dataclasses.fields(a):  # type: ignore[arg-type]
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y, f.name


def test_a_cached_design_is_the_fresh_one(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(design_cache, "CACHE", tmp_path)
    model = linear_model(load_parameter_set("nominal"))
    first = lq_servo(model, sample_time=2e-3), disturbance_observer(model, sample_time=2e-3)
    files = sorted(tmp_path.glob("*.pickle"))
    assert len(files) == 2
    again = lq_servo(model, sample_time=2e-3), disturbance_observer(model, sample_time=2e-3)
    monkeypatch.setenv(design_cache.ENV, "0")
    fresh = lq_servo(model, sample_time=2e-3), disturbance_observer(model, sample_time=2e-3)
    for a, b, c in zip(first, again, fresh, strict=True):
        same(a, c)
        same(b, c)
    monkeypatch.delenv(design_cache.ENV)
    for f in files:
        f.write_bytes(b"truncated")  # an unreadable entry is designed again
    same(lq_servo(model, sample_time=2e-3), fresh[0])
    assert lq_servo(model, sample_time=3e-3).sample_time == 3e-3  # other inputs, other entry
    assert len(list(tmp_path.glob("*.pickle"))) == 3


def test_help_and_import_load_no_numerical_library() -> None:
    """`import heli3dof` (the API is imported on first use) and `heli3dof --help` (the subcommands'
    arguments only) load no scipy, python-control, matplotlib or pandas: the command answers at
    once, and a Ctrl-C while it starts meets main()'s handler rather than an import."""
    probe = """
import sys, heli3dof
first = sorted(m for m in ("numpy", "scipy", "fmpy") if m in sys.modules)
from heli3dof.cli import main
try:
    main(["--help"])
except SystemExit:
    pass
heavy = sorted(m for m in sys.modules if m.split(".")[0] in {"scipy", "control", "matplotlib", "pandas"})
print(first, heavy, callable(heli3dof.run), file=sys.stderr)
"""
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120,
                         check=True)
    assert out.stderr.strip() == "[] [] True", out.stderr
