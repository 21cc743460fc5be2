"""The controller interface: the signals every controller reads and gives, and a user's linear
controller as data (a discrete state space, from python-control or from a .npz/.mat file).

Inputs, sampled at `t_k` (SI units): the references `r_eps`, `r_lam` (rad), the measured angles
after the encoders `eps`, `rho`, `lam` (rad) and, with the observer on, its estimates at `t_k`
`eps_hat` ... `lam_dot_hat` (rad, rad/s) and `w_d_hat` (N m). Outputs: `u_f`, `u_b`, the motor
voltages about the design's hover voltage u0 (V), before the compensation and the amplifier
limit. A linear controller with state z runs as

    u[k] = C z[k] + D v[k],    z[k+1] = A z[k] + B v[k],

v[k] its inputs at t_k in the order of `inputs`; u[k] is held over [t_k, t_k+1].
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..model.linear import OBSERVER_STATES

#: The observer's estimates, in the order of its state `[x, w_d]`.
ESTIMATE_INPUTS = tuple(f"{n}_hat" for n in OBSERVER_STATES)
#: Every signal a controller may read, in this order.
INPUTS = ("r_eps", "r_lam", "eps", "rho", "lam", *ESTIMATE_INPUTS)
#: What a controller gives.
OUTPUTS = ("u_f", "u_b")
#: Array names of a controller file (.npz or .mat); `x0` and `dt` are optional.
FILE_ARRAYS = ("A", "B", "C", "D", "inputs", "outputs")


class ControllerSpecError(ValueError):
    """A linear controller that cannot run: `field` (A, B, C, D, inputs, outputs, x0, dt or the
    file) and `allowed` say what is wrong, for a message naming the scenario key."""

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field, self.value, self.allowed = field, value, allowed
        super().__init__(f"{field} = {value!r}: {allowed}")


@dataclass(frozen=True, eq=False)
class LinearController:
    """A discrete linear controller on the interface's signals (see the module docstring).

    `A` (nz x nz), `B` (nz x nv), `C` (2 x nz), `D` (2 x nv), `x0` (nz), `inputs` (nv names from
    INPUTS, no repeats); `source` says where it came from (a file, "inline", a python-control
    system)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    inputs: tuple[str, ...]
    x0: np.ndarray
    source: str = "inline"

    @property
    def states(self) -> int:
        return int(self.A.shape[0])

    def uses_estimates(self) -> bool:
        """Whether it reads any of the observer's estimates."""
        return any(name in ESTIMATE_INPUTS for name in self.inputs)

    def key(self) -> tuple[Any, ...]:
        """Its numbers, hashable (for caches and equality)."""
        return (self.inputs, *(m.tobytes() for m in (self.A, self.B, self.C, self.D, self.x0)),
                self.A.shape, self.B.shape)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LinearController) and self.key() == other.key()

    def __hash__(self) -> int:
        return hash(self.key())


def _names(field: str, value: Any, allowed_names: Sequence[str], what: str) -> tuple[str, ...]:
    items = list(np.asarray(value, dtype=object).ravel()) if not isinstance(value, str) else None
    if items is None or not all(isinstance(v, str) for v in items):
        raise ControllerSpecError(field, value, f"a list of {what} names from {', '.join(allowed_names)}")
    names = [str(v) for v in items]
    bad = [n for n in names if n not in allowed_names]
    if bad:
        raise ControllerSpecError(field, bad[0] if len(bad) == 1 else bad,
                                  f"{what} names from {', '.join(allowed_names)}")
    if len(set(names)) != len(names):
        raise ControllerSpecError(field, names, f"{what} names without repeats")
    return tuple(names)


def _matrix(field: str, value: Any, rows: int | None, cols: int | None, why: str) -> np.ndarray:
    try:
        m = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ControllerSpecError(field, value, "a matrix of numbers (a list of rows)") from None
    if m.ndim == 1 and m.size == 0:
        m = m.reshape(rows or 0, cols or 0)
    if m.ndim == 1 and (rows == 1 or cols == 1):
        m = m.reshape((1, -1) if rows == 1 else (-1, 1))
    if m.ndim != 2:
        raise ControllerSpecError(field, value, f"a 2-D matrix (a list of rows), got {m.ndim} dimension(s)")
    expected = (m.shape[0] if rows is None else rows, m.shape[1] if cols is None else cols)
    if m.shape != expected:
        raise ControllerSpecError(field, f"shape {m.shape[0]}x{m.shape[1]}",
                                  f"shape {expected[0]}x{expected[1]} ({why})")
    if not np.all(np.isfinite(m)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(m))[0])
        raise ControllerSpecError(field, f"{m[bad]} at [{bad[0]}, {bad[1]}]", "finite numbers only")
    return np.ascontiguousarray(m)


def linear_controller(A: Any, B: Any, C: Any, D: Any, inputs: Any, outputs: Any = OUTPUTS,
                      x0: Any = None, source: str = "inline") -> LinearController:
    """A checked LinearController; ControllerSpecError naming the matrix, the size expected and
    the size found, an unknown input name, outputs other than u_f, u_b, non-finite entries."""
    names = _names("inputs", inputs, INPUTS, "input")
    outs = _names("outputs", outputs, OUTPUTS, "output")
    if outs != OUTPUTS:
        raise ControllerSpecError("outputs", list(outs), "exactly ['u_f', 'u_b'] in this order")
    nv = len(names)
    A_ = _matrix("A", A, None, None, "square: states x states")
    nz = A_.shape[0]
    if A_.shape != (nz, nz):
        raise ControllerSpecError("A", f"shape {A_.shape[0]}x{A_.shape[1]}",
                                  "a square matrix (states x states)")
    B_ = _matrix("B", B, nz, nv, f"states x inputs: {nz} states (A), {nv} inputs")
    C_ = _matrix("C", C, 2, nz, f"outputs x states: u_f, u_b; {nz} states (A)")
    D_ = _matrix("D", D, 2, nv, f"outputs x inputs: u_f, u_b; {nv} inputs")
    z0 = np.zeros(nz) if x0 is None else _matrix("x0", np.reshape(np.asarray(x0, dtype=float), (1, -1))
                                                 if np.ndim(x0) <= 1 else x0, 1, nz,
                                                 f"one initial value per state: {nz} states (A)")[0]
    return LinearController(A_, B_, C_, D_, names, np.ascontiguousarray(z0), source)


def check_sample_time(dt: Any, sample_time: float, field: str = "dt") -> None:
    """ControllerSpecError unless `dt` is a discrete sample time equal to `sample_time` (s)."""
    if dt is None or dt is True:
        return  # python-control's "discrete, unspecified sampling period"
    try:
        value = float(dt)
    except (TypeError, ValueError):
        raise ControllerSpecError(field, dt, "the sample time in s") from None
    if value == 0.0:
        raise ControllerSpecError(field, 0, f"a discrete-time system with dt = controller.sample_time "
                                            f"({sample_time:g} s); this one is continuous: discretise it "
                                            f"with control.c2d(sys, {sample_time:g})")
    if not math.isclose(value, sample_time, rel_tol=1e-9, abs_tol=0.0):
        raise ControllerSpecError(field, value, f"dt = controller.sample_time ({sample_time:g} s): "
                                                f"resample the design with control.c2d for {sample_time:g} s")


def from_statespace(sys: Any, sample_time: float) -> LinearController:
    """A python-control `StateSpace` (discrete, dt = `sample_time`, input labels from INPUTS,
    output labels u_f, u_b) as a LinearController."""
    if not all(hasattr(sys, name) for name in ("A", "B", "C", "D", "dt")):
        raise ControllerSpecError("controller", type(sys).__name__,
                                  "a python-control StateSpace, or an object with inputs and step(t, x)")
    check_sample_time(sys.dt, sample_time)
    inputs = list(getattr(sys, "input_labels", []))
    outputs = list(getattr(sys, "output_labels", []))
    name = getattr(sys, "name", "") or "StateSpace"
    return linear_controller(sys.A, sys.B, sys.C, sys.D, inputs, outputs, source=f"python-control {name}")


def load_controller_file(path: Path, sample_time: float) -> LinearController:
    """The arrays of a .npz or .mat file (FILE_ARRAYS, optional `x0`, `dt`) as a LinearController."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as f:
                arrays: Mapping[str, Any] = {k: f[k] for k in f.files}
        elif suffix == ".mat":
            from scipy.io import loadmat

            arrays = {k: v for k, v in loadmat(path, simplify_cells=True).items() if not k.startswith("__")}
        else:
            raise ControllerSpecError("file", str(path), "a .npz (numpy.savez) or .mat (MATLAB) file")
    except ControllerSpecError:
        raise
    except Exception as exc:  # numpy and scipy raise several kinds for a broken file
        raise ControllerSpecError("file", str(path), f"a readable .npz or .mat file ({exc})") from None
    missing = [k for k in FILE_ARRAYS if k not in arrays]
    if missing:
        raise ControllerSpecError("file", str(path), f"arrays {', '.join(FILE_ARRAYS)} (optional x0, dt); "
                                                     f"missing: {', '.join(missing)}")
    extra = sorted(set(arrays) - {*FILE_ARRAYS, "x0", "dt"})
    if extra:
        raise ControllerSpecError("file", str(path), f"only the arrays {', '.join(FILE_ARRAYS)}, x0, dt; "
                                                     f"found also {', '.join(extra)}")
    if "dt" in arrays:
        dt = np.asarray(arrays["dt"], dtype=float).ravel()
        check_sample_time(dt[0] if dt.size == 1 else arrays["dt"], sample_time)

    def text(a: Any) -> list[str]:
        return [str(s).strip() for s in np.asarray(a).ravel()]

    return linear_controller(arrays["A"], arrays["B"], arrays["C"], arrays["D"], text(arrays["inputs"]),
                             text(arrays["outputs"]), arrays.get("x0"), source=path.name)
