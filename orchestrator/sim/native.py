"""The native helpers (`orchestrator/sim/native/`), built with CMake on first use into `build/native/`:

- the lockstep helper (`lockstep.c`): one ctypes call sets the inputs, steps and reads the
  outputs of every FMU instance of the master, through each FMU's own FMI functions;
- the closed-loop kernel (`kernel.c`): one call runs a chunk of samples of the whole loop
  (sensor, compiled affine map, amplifier limit, FMU step, divergence check, record) for one or
  many runs (`Kernel`)."""

from __future__ import annotations

import ctypes
import functools
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..fmu.build import cmake_build
from ..paths import BUILD

SOURCE = Path(__file__).parent / "native"
NAME = "libheli_lockstep.so"
#: a wheel's (`python -m build`): built with the wheel, used as it is
SHIPPED = SOURCE / NAME
LIBRARY = BUILD / "native" / NAME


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


def build_library(target: Path, work: Path) -> Path:
    """Compile the helper library with CMake in the folder `work` and move it to `target`."""
    cmake_build(SOURCE, work)
    target.parent.mkdir(parents=True, exist_ok=True)
    (work / NAME).replace(target)
    return target


@functools.cache
def library() -> ctypes.CDLL:
    """The helper library: the wheel's, else the one in build/, built when missing or older than
    its source."""
    if SHIPPED.is_file():
        path = SHIPPED
    else:
        path = LIBRARY
        if _stale():
            build_library(LIBRARY, LIBRARY.parent / "cmake")
    lib = ctypes.CDLL(str(path))
    lib.heli_step_all.restype = ctypes.c_int
    lib.heli_step_all.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_double, ctypes.c_double,
                                  ctypes.c_void_p]
    lib.heli_step_group.restype = ctypes.c_int
    lib.heli_step_group.argtypes = [ctypes.c_void_p, ctypes.c_double]
    lib.heli_kernel_run.restype = ctypes.c_long
    lib.heli_kernel_run.argtypes = [ctypes.c_void_p, ctypes.c_long, ctypes.c_long, ctypes.c_void_p,
                                    ctypes.c_long, ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p]
    lib.heli_metrics_free.restype = None
    lib.heli_metrics_free.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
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


class HeliDeviation(ctypes.Structure):
    """Mirror of `HeliDeviation` in kernel.c (running figures of |elevation error|)."""

    _fields_ = [("peak", ctypes.c_double), ("peak_time", ctypes.c_double), ("max_error", ctypes.c_double),
                ("value", ctypes.POINTER(ctypes.c_double)), ("index", ctypes.POINTER(ctypes.c_long)),
                ("size", ctypes.c_long), ("capacity", ctypes.c_long)]


class HeliStep(ctypes.Structure):
    """Mirror of `HeliStep` in kernel.c (a change of a reference command and its running figures,
    `heli3dof.sim.metrics._StepState`)."""

    _fields_ = [("axis", ctypes.c_long)]
    _fields_ += [(name, ctypes.c_double) for name in
                 ("start", "end", "steady_from", "initial", "final", "sign", "band", "rise_low", "rise_high")]
    _fields_ += [(name, ctypes.c_long) for name in
                 ("count", "steady_count", "clamped", "on_stop", "have_low", "have_high")]
    _fields_ += [("t_low", ctypes.c_double), ("t_high", ctypes.c_double), ("over", ctypes.c_double),
                 ("outside", ctypes.c_long)]
    _fields_ += [(name, ctypes.c_double) for name in
                 ("settled_at", "sum_sq", "steady_sum", "peak_pitch", "peak_voltage")]


class HeliMetrics(ctypes.Structure):
    """Mirror of `HeliMetrics` in kernel.c (one run's metrics, `heli3dof.sim.metrics.OnlineMetrics`)."""

    _fields_ = [("count", ctypes.c_long), ("onset", ctypes.c_long), ("t_first", ctypes.c_double),
                ("t_second", ctypes.c_double), ("t_last", ctypes.c_double), ("clamped", ctypes.c_long),
                ("peak_voltage", ctypes.c_double), ("since", HeliDeviation),
                ("tail", ctypes.c_void_p), ("tail_capacity", ctypes.c_long), ("failed", ctypes.c_int),
                ("stop", ctypes.c_double * 4), ("max_dev", ctypes.c_double * 3),
                ("max_dev_time", ctypes.c_double * 3), ("on_stop", ctypes.c_long * 5),
                ("steps", ctypes.POINTER(HeliStep)), ("n_steps", ctypes.c_long)]


class HeliKernel(ctypes.Structure):
    """Mirror of `HeliKernel` in kernel.c."""

    _fields_ = [(name, ctypes.c_size_t) for name in
                ("runs", "width", "s0", "ns", "out0", "nout", "xc", "nxg", "ng", "y", "counts", "v", "cmd",
                 "exo", "nexo", "nplan", "ref")]
    _fields_ += [("quantised", ctypes.c_int), ("observer", ctypes.c_int), ("h", ctypes.c_double),
                 ("n", ctypes.c_long), ("every", ctypes.c_long)]
    _fields_ += [(name, ctypes.c_void_p) for name in
                 ("F", "q", "v_max", "u0", "gain", "limits", "hold_below", "off_sample", "source", "W",
                  "plants", "ended", "status", "fmi_status", "y_end", "metrics", "delay", "held")]


MAX_COLUMNS = 128  # kernel.c: the widest input of the affine map
N_SIGNALS = 36     # kernel.c: the columns of heli3dof.sim.loop.SIGNALS it records


class Kernel:
    """The closed-loop kernel over prepared numpy arrays (all kept alive here).

    `W` (runs x width): the working rows, laid out as `heli3dof.sim.compiled.Layout`; `F` (runs x
    nout x ns, C order); `q` (runs x 3), `v_max`, `u0` (V), `gain` (compensation, V per N m) per
    run, `limits` (runs x 6), `hold_below` (runs, rad) and `off_sample` (runs, int64: the gates of
    `heli3dof.sim.loop.Loop`), `source` (runs, int64: which of the exogenous blocks of `run` a run
    reads), `delay` (runs, int32: 1 where the plant gets the voltages of the sample before, which
    `held`, runs x 2, V, holds); `ended` (int64), `status` (int32), `fmi_status` (int32), `y_end`
    (runs x 6) are written by the kernel. The metrics of the samples `every` keeps are kept per run
    in `metrics` (HeliMetrics), their last `tail_capacity` samples' [t, w_d_est, w_d] in `tails`,
    against each run's `heli3dof.sim.metrics.MetricsSpec` of `specs` (its changes' figures in
    `steps[r]`, one HeliStep each).
    """

    def __init__(self, plants: Sequence[object], layout: object, W: np.ndarray, F: np.ndarray,
                 q: np.ndarray, v_max: np.ndarray, u0: np.ndarray, gain: np.ndarray, limits: np.ndarray,
                 hold_below: np.ndarray, off_sample: np.ndarray, source: np.ndarray, quantised: bool,
                 observer: bool, h: float, n: int, every: int, tail_capacity: int, ended: np.ndarray,
                 status: np.ndarray, fmi_status: np.ndarray, y_end: np.ndarray, specs: Sequence[Any],
                 delay: np.ndarray, held: np.ndarray) -> None:
        L: Any = layout
        arrays = {"F": F, "q": q, "v_max": v_max, "u0": u0, "gain": gain, "limits": limits,
                  "hold_below": hold_below, "off_sample": off_sample, "source": source, "W": W,
                  "ended": ended, "status": status, "fmi_status": fmi_status, "y_end": y_end,
                  "delay": delay, "held": held}
        types = {"ended": np.int64, "off_sample": np.int64, "source": np.int64, "status": np.int32,
                 "fmi_status": np.int32, "delay": np.int32}
        for name, a in arrays.items():
            if a.dtype != types.get(name, np.float64) or not a.flags.c_contiguous:
                raise ValueError(f"Kernel: {name} must be a C-contiguous {types.get(name, np.float64)} array")
        runs, width = W.shape
        ns = L.out - L.counts
        nout = L.nc + L.ng + 2
        if ns > MAX_COLUMNS or F.shape != (runs, nout, ns):
            raise ValueError(f"Kernel: F has shape {F.shape}, the layout needs {(runs, nout, ns)}")
        self._arrays = arrays
        self._keep: list[object] = []
        inputs, outputs = W[:, L.V:L.V + 5], W[:, L.y:L.y + 6]
        self._instances = _instances(plants, inputs, outputs, self._keep)
        self.tails = np.zeros((runs, max(1, tail_capacity), 3))
        self.metrics = (HeliMetrics * runs)()
        self.steps = [_steps(spec) for spec in specs]
        for r, m in enumerate(self.metrics):
            m.onset, m.peak_voltage = -1, -np.inf
            m.since.peak, m.since.peak_time, m.since.max_error = -np.inf, np.nan, -np.inf
            m.tail, m.tail_capacity = self.tails[r].ctypes.data, self.tails.shape[1]
            m.stop[:] = specs[r].thresholds
            m.max_dev[:] = [-np.inf] * 3
            m.steps, m.n_steps = self.steps[r], len(self.steps[r])
        k = HeliKernel(runs=runs, width=width, s0=L.counts, ns=ns, out0=L.out, nout=nout, xc=L.xc,
                       nxg=L.nc + L.ng, ng=L.ng, y=L.y, counts=L.counts, v=L.V, cmd=L.cmd, exo=L.dist,
                       nexo=L.nexo, nplan=L.nplan, ref=L.r,
                       quantised=int(quantised), observer=int(observer), h=h, n=n, every=max(1, int(every)),
                       plants=ctypes.addressof(self._instances), metrics=ctypes.addressof(self.metrics),
                       **{name: a.ctypes.data for name, a in arrays.items()})
        self._kernel = k
        lib = library()
        self._call, self._address = lib.heli_kernel_run, ctypes.addressof(k)
        self.dest = np.zeros(runs, dtype=np.uintp)  # per chunk: where each run's samples go (0: nowhere)
        self._free = weakref.finalize(self, lib.heli_metrics_free, self.metrics, runs)

    def run(self, k0: int, count: int, exo: np.ndarray, offset: np.ndarray, offset_stride: int) -> int:
        """Samples k0 ... k0 + count - 1 (see kernel.c); the number done (< count: all runs ended).
        `exo` (sources x capacity x layout.nexo, capacity >= count) and `offset` (3 per run, `offset_stride`
        doubles per sample) must be C-contiguous float64; run r's samples go to `dest[r]` (the
        address of rows of N_SIGNALS doubles, or 0)."""
        for a in (exo, offset):
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError("Kernel.run: exo and offset must be C-contiguous float64 arrays")
        done = int(self._call(self._address, k0, count, exo.ctypes.data, exo.shape[1], offset.ctypes.data,
                              offset_stride, self.dest.ctypes.data))
        if done < 0:
            raise MemoryError("the native kernel could not grow a run's metrics")
        return done

    def close(self) -> None:
        """Free the metrics' C buffers (read them before)."""
        self._free()


def _steps(spec: Any) -> ctypes.Array[HeliStep]:
    """The HeliSteps of a MetricsSpec's changes, their running figures at their start values
    (those of `heli3dof.sim.metrics._StepState`)."""
    steps = (HeliStep * len(spec.changes))()
    for s, c in zip(steps, spec.changes, strict=True):
        s.axis, s.start, s.end, s.steady_from = c.index, c.start, c.end, c.steady_from
        s.initial, s.final, s.sign, s.band = c.initial, c.final, c.sign, c.band
        s.rise_low, s.rise_high = c.rise_low, c.rise_high
        s.over = s.peak_pitch = s.peak_voltage = -np.inf
    return steps
