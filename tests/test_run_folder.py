"""A run folder holds exactly one run: re-runs, fewer formats, errors and interrupts (SIGINT at
random points of a real `heli3dof run`) leave the old complete folder or the new complete one."""

from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import subprocess
import time
from pathlib import Path

import pytest

from heli3dof.errors import Heli3DoFError
from heli3dof.output import run_folder
from heli3dof.output.run_folder import RECORD, replace_folder

from .test_cli import SHORT, heli3dof

OLD = SHORT.replace('name = "short"', 'name = "twice"')
#: The same name, another disturbance, fewer formats.
NEW = OLD.replace("value = 0.647", "value = 0.3").replace('"csv", "mat", "json", "png", "svg"',
                                                          '"csv", "json"')
OLD_FILES = {"signals.csv", "signals.mat", "metrics.json", "run.png", "run.svg", "scenario.toml", RECORD}
NEW_FILES = {"signals.csv", "metrics.json", "scenario.toml", RECORD}


def _run(tmp: Path, scenario: str, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*heli3dof(), "run", scenario, "--out", "out"], cwd=tmp, capture_output=True,
                          text=True, timeout=300, **kw)  # type: ignore[call-overload]


def _which_run(folder: Path, hashes: dict[str, str]) -> str:
    """'old' or 'new': the run the folder holds, checked complete (exactly its files, its hash)."""
    record = json.loads((folder / RECORD).read_text())
    which = next(k for k, h in hashes.items() if h == record["scenario_sha256"])
    files = {p.name for p in folder.iterdir()}
    assert files == (OLD_FILES if which == "old" else NEW_FILES), (which, files)
    assert set(record["files"]) == files - {RECORD}
    assert (folder / "scenario.toml").read_bytes() == (folder.parent.parent / f"{which}.toml").read_bytes()
    json.loads((folder / "metrics.json").read_text())  # complete JSON
    return which


@pytest.fixture
def two_scenarios(tmp_path: Path, fmus: dict[int, str]) -> tuple[Path, dict[str, str]]:
    """old.toml run into out/twice/, new.toml beside it; {which: SHA-256 of the file}."""
    (tmp_path / "old.toml").write_text(OLD)
    (tmp_path / "new.toml").write_text(NEW)
    proc = _run(tmp_path, "old.toml")
    assert proc.returncode == 0, proc.stderr
    return tmp_path, {w: hashlib.sha256((tmp_path / f"{w}.toml").read_bytes()).hexdigest()
                      for w in ("old", "new")}


def test_rerun_with_fewer_formats_leaves_exactly_the_new_files(two_scenarios: tuple[Path, dict[str, str]]):
    tmp, hashes = two_scenarios
    folder = tmp / "out" / "twice"
    assert _which_run(folder, hashes) == "old"
    proc = _run(tmp, "new.toml")
    assert proc.returncode == 0, proc.stderr
    assert _which_run(folder, hashes) == "new"
    record = json.loads((folder / RECORD).read_text())
    assert record["scenario_file"] == str((tmp / "new.toml").resolve()) and record["scenario"] == "twice"
    from heli3dof import __version__

    assert record["heli3dof_version"] == __version__
    assert [p.name for p in (tmp / "out").iterdir()] == ["twice"]  # no temporary folder left


def test_sigint_at_random_points_leaves_one_complete_run(two_scenarios: tuple[Path, dict[str, str]]):
    """SIGINT while `heli3dof run new.toml` computes or writes over the old run's folder."""
    tmp, hashes = two_scenarios
    folder = tmp / "out" / "twice"
    start = time.perf_counter()
    assert _run(tmp, "new.toml").returncode == 0
    duration = time.perf_counter() - start  # of a whole run, on this machine now
    rng = random.Random(10)
    outcomes = []
    for _ in range(6):
        before = _which_run(folder, hashes)
        after = "old" if before == "new" else "new"
        proc = subprocess.Popen([*heli3dof(), "run", f"{after}.toml", "--out", "out"], cwd=tmp,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        time.sleep(rng.uniform(0.5, 1.1) * duration)  # mostly the second half of the run: the writing
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=300)
        # -SIGINT: the signal came as the interpreter shut down after main() (Python then has its
        # handler removed); the shell shows it as 130 too
        assert proc.returncode in (0, 130, -signal.SIGINT) and "Traceback" not in err, err
        which = _which_run(folder, hashes)
        if proc.returncode == 0:
            assert which == after
        outcomes.append((proc.returncode, which == after))
        assert [p.name for p in (tmp / "out").iterdir()] == ["twice"], "temporary folder left"
    assert any(code == 130 for code, _ in outcomes), f"no run was interrupted: {outcomes}"


def test_error_inside_the_block_keeps_the_previous_folder(tmp_path: Path):
    folder = tmp_path / "run"
    with replace_folder(folder) as tmp:
        (tmp / "a.txt").write_text("first")
        (tmp / RECORD).write_text("{}")
    for exc in (RuntimeError("disk full"), KeyboardInterrupt()):
        with pytest.raises(type(exc)), replace_folder(folder) as tmp:
            (tmp / "b.txt").write_text("second")
            raise exc
        assert sorted(p.name for p in folder.iterdir()) == ["a.txt", RECORD]
        assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two-renames"])
def test_signal_during_the_swap_waits_until_it_is_done(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       exchange: bool):
    """A SIGINT that arrives between the renames is delivered after them: the new folder is in place."""
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / RECORD).write_text("old")
    real_rename, real_exchange = os.rename, run_folder._exchange

    def rename(a: Path, b: Path) -> None:
        os.kill(os.getpid(), signal.SIGINT)
        real_rename(a, b)

    def exchange_then_signal(a: Path, b: Path) -> bool:
        os.kill(os.getpid(), signal.SIGINT)
        return real_exchange(a, b) if exchange else False

    monkeypatch.setattr(run_folder, "_exchange", exchange_then_signal)
    monkeypatch.setattr(run_folder.os, "rename", rename)
    with pytest.raises(KeyboardInterrupt), replace_folder(folder) as tmp:
        (tmp / RECORD).write_text("new")
    assert (folder / RECORD).read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_only_run_folders_are_replaced(tmp_path: Path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    with pytest.raises(Heli3DoFError, match="not a heli3dof run's"), replace_folder(mine):
        pass
    assert (mine / "notes.txt").read_text() == "keep"
    older = tmp_path / "older"  # a run folder of a version before run.json: replaced
    older.mkdir()
    (older / "signals.csv").write_text("old")
    with replace_folder(older) as tmp:
        (tmp / RECORD).write_text("{}")
    assert [p.name for p in older.iterdir()] == [RECORD]


def test_temporary_folders_of_dead_processes_are_removed(tmp_path: Path):
    child = subprocess.Popen(["true"])  # a finished child: its pid is free
    child.wait()
    abandoned = tmp_path / f".run.{child.pid}.0123abcd.tmp"
    mine = tmp_path / f".run.{os.getpid()}.0123abcd.tmp"
    other = tmp_path / f".run.x.{child.pid}.0123abcd.tmp"  # a folder of the scenario 'run.x'
    for path in (abandoned, mine, other):
        path.mkdir()
    with replace_folder(tmp_path / "run") as tmp:
        (tmp / RECORD).write_text("{}")
    assert not abandoned.exists() and mine.exists() and other.exists()
