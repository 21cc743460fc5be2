"""The native helpers (`orchestrator/native/`), built with CMake on first use into `build/native/`:

- the lockstep helper (`lockstep.c`): one ctypes call sets the inputs, steps and reads the
  outputs of every FMU instance of the master, through each FMU's own FMI functions;
- the closed-loop kernel (`kernel.c`): one call runs a chunk of samples of the whole loop
  (sensor, compiled affine map, amplifier limit, FMU step, divergence check, record) for one or
  many runs (`Kernel`)."""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..fmu.build import cmake_build
from ..paths import BUILD

SOURCE = Path(__file__).parent / "native"
LIBRARY = BUILD / "native" / "libheli_lockstep.so"


class HeliGroup(ctypes.Structure):
    """Mirror of `HeliGroup` in lockstep.c."""

    _fields_ = [("instances", ctypes.c_void_p), ("n", ctypes.c_size_t), ("h", ctypes.c_double),
                ("status", ctypes.c_void_p)]


class HeliInstance(ctypes.Structure):
    """Mirror of `HeliInstance` in lockstep.c."""

    _fields_ = [
        ("component", ctypes.c_void_p),
        ("set_real", ctypes.c_void_p),
        ("do_step", ctypes.c_void_p),
        ("get_real", ctypes.c_void_p),
        ("version", ctypes.c_int),
        ("n_in", ctypes.c_int),
        ("n_out", ctypes.c_int),
        ("vr_in", ctypes.c_void_p),
        ("in_index", ctypes.c_void_p),
        ("vr_out", ctypes.c_void_p),
        ("inputs", ctypes.c_void_p),
        ("outputs", ctypes.c_void_p),
    ]


def _stale() -> bool:
    if not LIBRARY.exists():
        return True
    built = LIBRARY.stat().st_mtime
    return any(p.stat().st_mtime > built for p in SOURCE.iterdir())


@functools.cache
def library() -> ctypes.CDLL:
    """The helper library, built when missing or older than its source."""
    if _stale():
        cmake_build(SOURCE, LIBRARY.parent / "cmake")
        (LIBRARY.parent / "cmake" / LIBRARY.name).replace(LIBRARY)
    lib = ctypes.CDLL(str(LIBRARY))
    lib.heli_step_all.restype = ctypes.c_int
    lib.heli_step_all.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_double, ctypes.c_double,
                                  ctypes.c_void_p]
    lib.heli_step_group.restype = ctypes.c_int
    lib.heli_step_group.argtypes = [ctypes.c_void_p, ctypes.c_double]
    lib.heli_kernel_run.restype = ctypes.c_long
    lib.heli_kernel_run.argtypes = [ctypes.c_void_p, ctypes.c_long, ctypes.c_long, ctypes.c_void_p,
                                    ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p, ctypes.c_long]
    return lib


def _instances(plants: Sequence[object], inputs: np.ndarray, outputs: np.ndarray,
               keep: list[object]) -> ctypes.Array[HeliInstance]:
    """The C view of the plants; plant i reads `inputs[i]` and writes `outputs[i]` (numpy rows)."""
    instances = (HeliInstance * len(plants))()
    for i, plant in enumerate(plants):
        spec = plant.native_spec()  # type: ignore[attr-defined]
        index = (ctypes.c_int * len(spec["in_index"]))(*spec["in_index"])
        keep += [index, spec]
        inst = instances[i]
        inst.component = spec["component"]
        inst.set_real, inst.do_step, inst.get_real = spec["set_real"], spec["do_step"], spec["get_real"]
        inst.version, inst.n_in, inst.n_out = spec["version"], len(spec["in_index"]), 6
        inst.vr_in = ctypes.addressof(spec["vr_in"])
        inst.in_index = ctypes.addressof(index)
        inst.vr_out = ctypes.addressof(spec["vr_out"])
        inst.inputs = inputs[i].ctypes.data
        inst.outputs = outputs[i].ctypes.data
    return instances


class NativeStepper:
    """Steps FMU plants together; plant i reads its inputs from `inputs[i]` (5 values:
    V_f, V_b, w_d, w_p, w_t) and writes its six outputs to `outputs[i]`, both numpy rows."""

    def __init__(self, plants: Sequence[object], inputs: np.ndarray, outputs: np.ndarray, h: float) -> None:
        self.plants = list(plants)
        n = len(self.plants)
        self._keep: list[object] = []
        self._instances = _instances(self.plants, inputs, outputs, self._keep)
        self._status = (ctypes.c_int * n)()
        self.inputs, self.outputs = inputs, outputs  # keep the buffers alive
        self._group = HeliGroup(ctypes.addressof(self._instances), n, h, ctypes.addressof(self._status))
        call, group = library().heli_step_group, ctypes.addressof(self._group)

        def step(t: float) -> int:
            """Advance every plant from t to t + h; the index of the first failure, or -1."""
            return call(group, t)

        self.step = step

    def status(self, i: int) -> int:
        return int(self._status[i])


class HeliKernel(ctypes.Structure):
    """Mirror of `HeliKernel` in kernel.c."""

    _fields_ = [(name, ctypes.c_size_t) for name in
                ("runs", "width", "s0", "ns", "out0", "nout", "xc", "nxg", "y", "counts", "v", "cmd", "exo")]
    _fields_ += [("quantised", ctypes.c_int), ("h", ctypes.c_double), ("n", ctypes.c_long)]
    _fields_ += [(name, ctypes.c_void_p) for name in
                 ("F", "q", "v_max", "limits", "hold_below", "off_sample", "W", "plants", "ended", "status",
                  "fmi_status", "y_end")]


MAX_COLUMNS = 128  # kernel.c: the widest input of the affine map


class Kernel:
    """The closed-loop kernel over prepared numpy arrays (all kept alive here).

    `W` (runs x width): the working rows, laid out as `heli3dof.sim.compiled.Layout`; `F` (runs x
    nout x ns, C order); `q` (runs x 3), `v_max` (runs), `limits` (runs x 6), `hold_below` (runs,
    rad) and `off_sample` (runs, int64: the gates of `heli3dof.sim.master.Loop`); `ended` (int64),
    `status` (int32), `fmi_status` (int32), `y_end` (runs x 6) are written by the kernel.
    """

    def __init__(self, plants: Sequence[object], layout: object, W: np.ndarray, F: np.ndarray,
                 q: np.ndarray, v_max: np.ndarray, limits: np.ndarray, hold_below: np.ndarray,
                 off_sample: np.ndarray, quantised: bool, h: float, n: int,
                 ended: np.ndarray, status: np.ndarray, fmi_status: np.ndarray, y_end: np.ndarray) -> None:
        L: Any = layout
        arrays = {"F": F, "q": q, "v_max": v_max, "limits": limits, "hold_below": hold_below,
                  "off_sample": off_sample, "W": W, "ended": ended, "status": status,
                  "fmi_status": fmi_status, "y_end": y_end}
        types = {"ended": np.int64, "off_sample": np.int64, "status": np.int32, "fmi_status": np.int32}
        for name, a in arrays.items():
            if a.dtype != types.get(name, np.float64) or not a.flags.c_contiguous:
                raise ValueError(f"Kernel: {name} must be a C-contiguous {types.get(name, np.float64)} array")
        runs, width = W.shape
        ns = L.out - L.counts
        if ns > MAX_COLUMNS or F.shape != (runs, L.nc + 4, ns):
            raise ValueError(f"Kernel: F has shape {F.shape}, the layout needs {(runs, L.nc + 4, ns)}")
        self._arrays = arrays
        self._keep: list[object] = []
        inputs, outputs = W[:, L.V:L.V + 5], W[:, L.y:L.y + 6]
        self._instances = _instances(plants, inputs, outputs, self._keep)
        k = HeliKernel(runs=runs, width=width, s0=L.counts, ns=ns, out0=L.out, nout=L.nc + 4, xc=L.xc,
                       nxg=L.nc + 2, y=L.y, counts=L.counts, v=L.V, cmd=L.cmd, exo=L.dist,
                       quantised=int(quantised), h=h, n=n, plants=ctypes.addressof(self._instances),
                       **{name: a.ctypes.data for name, a in arrays.items()})
        self._kernel = k
        self._call, self._address = library().heli_kernel_run, ctypes.addressof(k)

    def run(self, k0: int, count: int, exo: np.ndarray, offset: np.ndarray, offset_stride: int,
            rows: np.ndarray) -> int:
        """Samples k0 ... k0 + count - 1 (see kernel.c); the number done (< count: all runs ended).
        `exo` (>= count x runs x 7), `offset` (3 per run, `offset_stride` doubles per sample) and
        `rows` (runs x capacity x width) must be C-contiguous float64."""
        for a in (exo, offset, rows):
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError("Kernel.run: exo, offset and rows must be C-contiguous float64 arrays")
        return int(self._call(self._address, k0, count, exo.ctypes.data, offset.ctypes.data, offset_stride,
                              rows.ctypes.data, rows.shape[1]))
