"""Bad controllers through the installed command: exit 2, one line naming the file, the key, the
value and what is allowed, no traceback, and no run folder."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from heli3dof.paths import SCENARIOS

from .test_cli import heli3dof
from .test_cli_errors import assert_one_line_error

HEAD = "stop_time = 1.0\n[output]\nformats = ['json']\n[controller]\n"
GOOD = {"A": [[1.0]], "B": [[0.0, 0.0]], "C": [[0.0], [0.0]], "D": [[1.0, 0.0], [0.0, 1.0]]}
PID = "class PID:\n    inputs = ['eps']\n    def __init__(self, kp=1.0):\n        self.kp = kp\n" \
      "    def step(self, t, x):\n        return (-self.kp * x[0], -self.kp * x[0])\n"


def npz(**changes: Any) -> dict[str, Any]:
    arrays = {**{k: np.array(v) for k, v in GOOD.items()}, "inputs": np.array(["eps", "lam"]),
              "outputs": np.array(["u_f", "u_b"]), "dt": np.array(1e-3)}
    arrays.update({k: np.array(v) for k, v in changes.items() if v is not None})
    return {k: v for k, v in arrays.items() if changes.get(k, 0) is not None}


# (id, scenario's [controller] lines, other files (text, or arrays for a .npz), extra arguments,
#  what the line must hold)
CASES = [
    ("size", "type = 'state-space'\nA = [[1.0]]\nB = [[0.0, 0.0, 0.0]]\nC = [[0.0], [0.0]]\n"
             "D = [[1.0, 0.0], [0.0, 1.0]]\ninputs = ['eps', 'lam']\n", {}, [],
     ["s.toml", "'controller.B'", "shape 1x3",
      "allowed: shape 1x2 (states x inputs: 1 states (A), 2 inputs)"]),
    ("unknown-input", "type = 'state-space'\nA = [[1.0]]\nB = [[0.0, 0.0]]\nC = [[0.0], [0.0]]\n"
                      "D = [[1.0, 0.0], [0.0, 1.0]]\ninputs = ['eps', 'theta']\n", {}, [],
     ["'controller.inputs'", "'theta'", "input names from r_eps, r_lam, eps, rho, lam, eps_hat"]),
    ("non-finite", "type = 'state-space'\nA = [[nan]]\nB = [[0.0, 0.0]]\nC = [[0.0], [0.0]]\n"
                   "D = [[1.0, 0.0], [0.0, 1.0]]\ninputs = ['eps', 'lam']\n", {}, [],
     ["'controller.A'", "nan at [0, 0]", "finite numbers only"]),
    ("outputs", "type = 'state-space'\nfile = 'c.npz'\n", {"c.npz": npz(outputs=["u_f", "V_b"])}, [],
     ["'controller.file'", "'c.npz'", "array outputs of c.npz is V_b", "output names from u_f, u_b"]),
    ("continuous", "type = 'state-space'\nfile = 'c.npz'\n", {"c.npz": npz(dt=0.0)}, [],
     ["'controller.file'", "array dt of c.npz", "continuous", "control.c2d(sys, 0.001)"]),
    ("other-dt", "type = 'state-space'\nfile = 'c.npz'\n", {"c.npz": npz(dt=0.01)}, [],
     ["array dt of c.npz is 0.01", "dt = controller.sample_time (0.001 s)", "control.c2d"]),
    ("missing-array", "type = 'state-space'\nfile = 'c.npz'\n", {"c.npz": npz(D=None)}, [],
     ["'controller.file'", "missing: D"]),
    ("not-a-file", "type = 'state-space'\nfile = 'none.npz'\n", {}, [],
     ["'controller.file'", "'none.npz'", "an existing .npz or .mat file"]),
    ("estimates-without-observer", "type = 'state-space'\nA = [[1.0]]\nB = [[0.0, 0.0]]\nC = [[0.0], [0.0]]\n"
                                   "D = [[1.0, 0.0], [0.0, 1.0]]\ninputs = ['eps', 'w_d_hat']\n"
                                   "[observer]\nenabled = false\n", {}, [],
     ["'controller.inputs'", "'w_d_hat'", "observer.enabled = false"]),
    ("code-not-allowed", "type = 'python'\nentry = 'pid.py:PID'\n", {"pid.py": PID}, [],
     ["'controller.entry'", "'pid.py:PID'", "--allow-code"]),
    ("entry-does-not-import", "type = 'python'\nentry = 'pid.py:PID'\n", {"pid.py": "def (:\n"},
     ["--allow-code"], ["'controller.entry'", "pid.py:PID", "SyntaxError"]),
    ("no-such-class", "type = 'python'\nentry = 'pid.py:Nope'\n", {"pid.py": PID}, ["--allow-code"],
     ["'controller.entry'", "pid.py has no class 'Nope'"]),
    ("no-such-module", "type = 'python'\nentry = 'no_such_module_xyz:PID'\n", {}, ["--allow-code"],
     ["'controller.entry'", "ModuleNotFoundError"]),
    ("bad-args", "type = 'python'\nentry = 'pid.py:PID'\nargs = { gain = 2 }\n", {"pid.py": PID},
     ["--allow-code"], ["'controller.args'", "{'gain': 2}", "unexpected keyword argument 'gain'"]),
    ("bad-inputs", "type = 'python'\nentry = 'pid.py:PID'\n", {"pid.py": PID.replace("['eps']", "['speed']")},
     ["--allow-code"], ["'controller.entry'", "unknown input 'speed'", "allowed: r_eps, r_lam"]),
    ("bad-type", "type = 'pid'\n", {}, [], ["'controller.type'", "'lq-servo', 'state-space', 'python'"]),
]


def _write(folder: Path, files: dict[str, Any]) -> None:
    for name, content in files.items():
        if isinstance(content, dict):
            np.savez(folder / name, **content)
        else:
            (folder / name).write_text(content)


@pytest.mark.parametrize("controller, files, extra, expected", [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_a_bad_controller_is_one_line_status_2_and_no_run_folder(tmp_path: Path, controller: str,
                                                                 files: dict[str, Any], extra: list[str],
                                                                 expected: list[str]) -> None:
    _write(tmp_path, {"s.toml": HEAD + controller, **files})
    proc = subprocess.run([*heli3dof(), "run", "s.toml", "--out", "out", *extra], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert_one_line_error(proc, expected)
    assert not (tmp_path / "out").exists()


def test_a_study_that_names_code_is_refused_without_allow_code(tmp_path: Path) -> None:
    proc = subprocess.run([*heli3dof(), "batch", str(SCENARIOS / "studies" / "controllers.toml"), "--out",
                           str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.splitlines()) == 1 and "--allow-code" in proc.stderr
    assert "controllers/pid.py:PID" in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_python_controller_runs_with_allow_code_and_a_failing_one_ends_failed(tmp_path: Path) -> None:
    _write(tmp_path, {"s.toml": HEAD + "type = 'python'\nentry = 'pid.py:PID'\nargs = { kp = 20.0 }\n",
                      "pid.py": PID, "bad.toml": HEAD + "type = 'python'\nentry = 'pid.py:PID'\n"
                                                        "args = { kp = 'x' }\n"})
    ok = subprocess.run([*heli3dof(), "run", "s.toml", "--out", "out", "--allow-code"], cwd=tmp_path,
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "out" / "s" / "metrics.json").is_file()
    bad = subprocess.run([*heli3dof(), "run", "bad.toml", "--out", "out", "--allow-code"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and "Traceback" not in bad.stderr + bad.stdout
    assert "bad: failed" in bad.stdout
    assert "controller failed at t = 0 s: PID.step raised TypeError" in bad.stdout
