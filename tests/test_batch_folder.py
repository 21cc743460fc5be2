"""A batch folder re-used by a changed study holds that study's outputs only, and says which
study file (its SHA-256) and which heli3dof version made it."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from heli3dof import __version__
from heli3dof.config.study_schema import load_study
from heli3dof.paths import SCENARIOS
from heli3dof.studies.batch import run_batch

FIRST = f"""name = "again"
base = "{SCENARIOS / 'paper-exact.toml'}"
[set]
stop_time = 0.5
[matrix]
"compensation.mode" = ["off", "exact"]
[output]
traces = ["csv", "mat"]
figures = true
"""
#: The same study name: one run fewer, only CSV traces, no figures.
SECOND = FIRST.replace('["off", "exact"]', '["exact"]').replace('["csv", "mat"]', '["csv"]').replace(
    "figures = true", "figures = false")


def test_changed_study_leaves_only_its_own_outputs(tmp_path: Path, fmus: dict[int, str]):
    path = tmp_path / "again.toml"
    path.write_text(FIRST)
    first = run_batch(load_study(path), tmp_path / "out", workers=0, progress=False)
    folder = first.folder
    figures = {p.name for p in folder.glob("*.png")}
    assert figures and len(list((folder / "traces").iterdir())) == 4  # 2 runs x csv, mat
    path.write_text(SECOND)
    second = run_batch(load_study(path), tmp_path / "out", workers=0, progress=False)
    assert second.runs == 1 and not list(folder.glob("*.png"))
    study = load_study(path)
    assert sorted(p.name for p in (folder / "traces").iterdir()) == [f"{study.run_id(0, 0)}.csv"]
    info = json.loads((folder / "batch.json").read_text())
    assert info["study_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert info["heli3dof_version"] == __version__
    top = {p.name for p in folder.iterdir() if p.is_file()}
    assert set(info["files"]) == top - {"batch.json", "study.toml"}
