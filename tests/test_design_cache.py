"""The design cache's key: the code a design runs, without what cannot change a number.

`code_version` of the cached design functions' modules stays the same for a comment, a
docstring, the layout or an edit of a module the design does not import, and changes for an
edit of the code it runs (the module itself or one it imports). The modules it counts are
checked against Python's own record of what a design imports (sys.modules in a fresh process)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from heli3dof.controller import cache as design_cache
from heli3dof.controller.cache import code_version

PACKAGE = Path(design_cache.__file__).resolve().parents[1]
SERVO = PACKAGE / "controller" / "servo.py"
LINEAR = PACKAGE / "model" / "linear.py"
SYSTEMS = PACKAGE / "controller" / "systems.py"
#: the cached designs: their modules
DESIGNS = ("controller.servo", "controller.observer")


def edited(target: Path, edit: Callable[[str], str]) -> Callable[[Path], str]:
    """A reader of the package's files that sees `target` edited."""
    def read(path: Path) -> str:
        text = path.read_text()
        if path.resolve() == target.resolve():
            changed = edit(text)
            assert changed != text, "the edit changed nothing"
            return changed
        return text
    return read


@pytest.mark.parametrize("target, edit", [
    (SERVO, lambda t: t + "\n# a comment at the end\n"),
    (SERVO, lambda t: t.replace('"""The LQ servo', '"""The linear-quadratic servo', 1)),
    (SERVO, lambda t: t.replace("\n\n\n", "\n\n\n\n", 1)),
    (LINEAR, lambda t: t.replace("def linear_model(", "# the design model\ndef linear_model(", 1)),
    (SYSTEMS, lambda t: t.replace("import math\n", "import math\nimport os\n", 1)),
], ids=["comment", "docstring", "layout", "comment-in-an-import", "module-not-imported"])
def test_an_edit_that_cannot_change_a_number_keeps_the_key(target: Path, edit: Callable[[str], str]) -> None:
    for module in DESIGNS:
        assert code_version(module, edited(target, edit)) == code_version(module)


@pytest.mark.parametrize("target, edit", [
    (SERVO, lambda t: t.replace("DEFAULT_R = 0.05 *", "DEFAULT_R = 0.06 *", 1)),
    (LINEAR, lambda t: t.replace("def linear_model(", "SCALE = 1.0\n\n\ndef linear_model(", 1)),
], ids=["a-weight", "an-imported-module"])
def test_an_edit_of_the_code_a_design_runs_changes_the_key(target: Path, edit: Callable[[str], str]) -> None:
    assert code_version("controller.servo", edited(target, edit)) != code_version("controller.servo")


def test_the_key_covers_every_module_a_design_imports() -> None:
    """Every heli3dof module loaded by designing (cache off) in a fresh process is counted."""
    probe = """
import os, sys
os.environ["HELI3DOF_DESIGN_CACHE"] = "0"
from heli3dof.model.params import load_parameter_set
from heli3dof.model.linear import linear_model
from heli3dof.controller.servo import lq_servo
from heli3dof.controller.observer import disturbance_observer
model = linear_model(load_parameter_set("nominal"))
lq_servo(model), disturbance_observer(model)
print(" ".join(sorted(m for m in sys.modules if m == "heli3dof" or m.startswith("heli3dof."))))
"""
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300,
                         check=True)
    loaded = {m.removeprefix("heli3dof").removeprefix(".") for m in out.stdout.split()}
    counted = set().union(*(design_cache._closure(m, lambda p: p.read_text()) for m in DESIGNS))
    assert loaded <= counted, f"not in the key: {sorted(loaded - counted)}"
    assert "controller.systems" not in counted and "sim.master" not in counted


def test_a_design_cached_before_a_comment_edit_is_reused(monkeypatch: pytest.MonkeyPatch,
                                                         tmp_path: Path) -> None:
    """The same inputs under a code version unchanged by a comment hit the same file."""
    from heli3dof.controller.servo import lq_servo
    from heli3dof.model.linear import linear_model
    from heli3dof.model.params import load_parameter_set

    monkeypatch.setattr(design_cache, "CACHE", tmp_path)
    model = linear_model(load_parameter_set("nominal"))
    lq_servo(model, sample_time=2e-3)
    (first,) = tmp_path.glob("*.pickle")
    design_cache._salt.cache_clear()
    reader = edited(SERVO, lambda t: t + "\n# a note\n")
    monkeypatch.setattr(design_cache, "code_version",
                        lambda module: code_version(module, reader))
    lq_servo(model, sample_time=2e-3)
    assert list(tmp_path.glob("*.pickle")) == [first]
    design_cache._salt.cache_clear()
    monkeypatch.setattr(design_cache, "code_version",
                        lambda module: code_version(module, edited(SERVO, lambda t: t + "\nX = 1\n")))
    lq_servo(model, sample_time=2e-3)
    assert len(list(tmp_path.glob("*.pickle"))) == 2
    design_cache._salt.cache_clear()


def test_the_noted_version_is_reused_only_while_the_files_are_the_same(monkeypatch: pytest.MonkeyPatch,
                                                                      tmp_path: Path) -> None:
    """code_version notes its result beside the cache; a note whose files' bytes still match is
    used as it is, an edit of any of those files (here a comment) makes it work the version out
    again (the same version: a comment), an edit of the code a different one."""
    copy = tmp_path / "heli3dof"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__", "*.so", "_data"))
    monkeypatch.setattr(design_cache, "PACKAGE", copy)
    monkeypatch.setattr(design_cache, "CACHE", tmp_path / "cache")
    first = code_version("controller.servo")
    assert first == code_version("controller.servo", lambda p: p.read_text())
    note = tmp_path / "cache" / "code-controller.servo.json"
    noted = json.loads(note.read_text())
    assert "model.linear" in noted["modules"] and "controller.systems" not in noted["modules"]
    note.write_text(json.dumps({**noted, "version": "noted"}))
    assert code_version("controller.servo") == "noted"  # the files are as noted: not parsed again
    servo = copy / "controller" / "servo.py"
    servo.write_text(servo.read_text() + "\n# a comment\n")
    assert code_version("controller.servo") == first
    servo.write_text(servo.read_text().replace("DEFAULT_R = 0.05 *", "DEFAULT_R = 0.06 *", 1))
    assert code_version("controller.servo") != first
