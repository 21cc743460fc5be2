"""The lockstep helper (`orchestrator/native/lockstep.c`): one ctypes call sets the inputs,
steps and reads the outputs of every FMU instance of the master, through each FMU's own FMI
functions. Built with CMake on first use into `build/native/`."""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .fmu_build import cmake_build
from .paths import BUILD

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
    return lib


class NativeStepper:
    """Steps FMU plants together; plant i reads its inputs from `inputs[i]` (5 values:
    V_f, V_b, w_d, w_p, w_t) and writes its six outputs to `outputs[i]`, both numpy rows."""

    def __init__(self, plants: Sequence[object], inputs: np.ndarray, outputs: np.ndarray, h: float) -> None:
        self.plants = list(plants)
        n = len(self.plants)
        self._keep: list[object] = []
        self._instances = (HeliInstance * n)()
        for i, plant in enumerate(self.plants):
            spec = plant.native_spec()  # type: ignore[attr-defined]
            index = (ctypes.c_int * len(spec["in_index"]))(*spec["in_index"])
            self._keep += [index, spec]
            inst = self._instances[i]
            inst.component = spec["component"]
            inst.set_real, inst.do_step, inst.get_real = spec["set_real"], spec["do_step"], spec["get_real"]
            inst.version, inst.n_in, inst.n_out = spec["version"], len(spec["in_index"]), 6
            inst.vr_in = ctypes.addressof(spec["vr_in"])
            inst.in_index = ctypes.addressof(index)
            inst.vr_out = ctypes.addressof(spec["vr_out"])
            inst.inputs = inputs[i].ctypes.data
            inst.outputs = outputs[i].ctypes.data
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
