"""The plant handle: any Co-Simulation FMU (FMI 2.0 or 3.0) as the plant of the master loop.

It checks the FMU against the plant interface (required inputs and outputs, their units),
maps differently named variables, applies a parameter set as start values and steps the FMU
through a fast path: value references resolved once, ctypes arrays allocated once, the FMI
functions of the binary called directly (fmpy's wrappers build lists and arrays per call).
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Slave
from fmpy.model_description import ModelDescription

from ..errors import FMUError
from ..model.variables import INPUT_UNITS, OUTPUT_UNITS
from .loop import PLANT_INPUTS, PLANT_OUTPUTS, PlantError

REQUIRED_INPUTS = ("V_f", "V_b", "w_d")
BUILTIN = {"builtin": 2, "builtin-fmi3": 3}


def resolve_fmu(spec: str | Path, base: Path | None = None) -> Path:
    """`builtin` (our FMI 2 FMU), `builtin-fmi3`, or a path (relative to `base`)."""
    if str(spec) in BUILTIN:
        from ..fmu.build import ensure_fmus

        return ensure_fmus()[BUILTIN[str(spec)]]
    path = Path(spec)
    if not path.is_absolute() and base is not None:
        path = base / path
    if not path.is_file():
        raise FMUError(f"plant FMU {path} does not exist (give 'builtin', 'builtin-fmi3' or the path "
                       "of an .fmu file)")
    return path


#: The folders this process extracted FMUs into, with the id of the process that made each (a
#: forked worker inherits the list; it removes only its own).
_EXTRACTED: list[tuple[int, str]] = []


@functools.cache
def _unzip(path: str, mtime: float) -> str:
    """Extract an FMU once per process (again when the file changes); removed at exit."""
    folder = tempfile.mkdtemp(prefix="heli3dof-fmu-")
    if not _EXTRACTED:
        atexit.register(remove_extracted)
    _EXTRACTED.append((os.getpid(), folder))
    return extract(path, folder)


def remove_extracted() -> None:
    """Remove the folders this process extracted FMUs into (at exit, or before a worker leaves
    with os._exit); those of the process it was forked from stay."""
    me = os.getpid()
    for owner, folder in _EXTRACTED:
        if owner == me:
            shutil.rmtree(folder, ignore_errors=True)
    _EXTRACTED[:] = [(owner, folder) for owner, folder in _EXTRACTED if owner != me]


def check_interface(md: ModelDescription, variable_map: Mapping[str, str],
                    required_inputs: Sequence[str], where: str) -> dict[str, int]:
    """Value references of the plant signals; FMUError listing everything missing or mis-unit."""
    variables = {v.name: v for v in md.modelVariables}
    problems: list[str] = []
    vrs: dict[str, int] = {}
    wanted = [(n, "input", INPUT_UNITS[n], n in required_inputs) for n in PLANT_INPUTS]
    wanted += [(n, "output", OUTPUT_UNITS[n], True) for n in PLANT_OUTPUTS]
    for name, causality, unit, required in wanted:
        fmu_name = variable_map.get(name, name)
        v = variables.get(fmu_name)
        label = name if fmu_name == name else f"{name} (mapped to '{fmu_name}')"
        if v is None:
            if required:
                problems.append(f"missing {causality} {label} [{unit}]")
            continue
        if v.causality != causality or v.type not in ("Real", "Float64"):
            problems.append(f"{label} must be a real {causality}, is a {v.type} {v.causality}")
        elif (v.unit or "") != unit:
            problems.append(f"{label} has unit '{v.unit or ''}', the plant interface needs '{unit}'")
        else:
            vrs[name] = v.valueReference
    if md.coSimulation is None:
        problems.append("no Co-Simulation interface")
    if problems:
        raise FMUError(f"{where} does not fit the plant interface:\n  - " + "\n  - ".join(problems))
    return vrs


def model_description(path: str | Path, what: str = "FMU") -> Any:
    """fmpy's model description of an FMU file; FMUError naming the file when it is missing, not
    a zip archive or has no valid modelDescription.xml."""
    file = Path(path)
    if not file.is_file():
        problem = "is a folder, not a file" if file.is_dir() else "does not exist"
        raise FMUError(f"{what} {file} {problem}; allowed: an .fmu file")
    try:
        return read_model_description(str(file))
    except Exception as exc:  # fmpy raises plain exceptions for unreadable files
        raise FMUError(f"{file} is not a readable FMU: {exc}; allowed: an FMI 2 or 3 .fmu file (a zip "
                       "archive holding modelDescription.xml)") from None


class FMUPlant:
    """One FMU instance stepped by the master (see `heli3dof.sim.loop.Plant`)."""

    def __init__(self, path: str | Path, parameters: Mapping[str, float] | None = None,
                 variable_map: Mapping[str, str] | None = None,
                 required_inputs: Sequence[str] = REQUIRED_INPUTS, instance_name: str = "plant",
                 initial_inputs: Sequence[float] | None = None) -> None:
        self.path = Path(path)
        self.md = model_description(self.path, "plant FMU")
        self.variable_map = dict(variable_map or {})
        self.vrs = check_interface(self.md, self.variable_map, required_inputs, str(self.path))
        self.version = 2 if self.md.fmiVersion.startswith("2") else 3
        self.messages: list[str] = []
        self.parameters: dict[str, float] = {}
        self.skipped_parameters: list[str] = []
        self._select_parameters(parameters or {})
        self._initial_inputs = list(initial_inputs) if initial_inputs is not None else [0.0] * 5
        self.fmu: Any = None
        self._load(instance_name)
        self._setup_fast_path()
        self.reset()

    # ---- loading ---------------------------------------------------------------------------
    def _select_parameters(self, parameters: Mapping[str, float]) -> None:
        variables = {v.name: v for v in self.md.modelVariables}
        for name, value in parameters.items():
            fmu_name = self.variable_map.get(name, name)
            v = variables.get(fmu_name)
            if v is None or v.causality != "parameter":
                self.skipped_parameters.append(name)
            else:
                self.parameters[fmu_name] = value
        self._parameter_vrs = {n: variables[n].valueReference for n in self.parameters}
        self._parameter_types = {n: variables[n].type for n in self.parameters}

    def _load(self, instance_name: str) -> None:
        directory = _unzip(str(self.path.resolve()), self.path.stat().st_mtime)
        cs = self.md.coSimulation
        assert cs is not None  # checked by check_interface
        if self.version == 2:
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=directory,
                                 modelIdentifier=cs.modelIdentifier, instanceName=instance_name)
            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = fmi2CallbackLoggerTYPE(self._log2)
            self.fmu.instantiate(callbacks=self._callbacks)
        else:
            self.fmu3 = FMU3Slave(guid=self.md.guid, unzipDirectory=directory,
                                  modelIdentifier=cs.modelIdentifier, instanceName=instance_name)
            self.fmu = self.fmu3
            self.fmu3.instantiate(logMessage=self._log3)

    def _log2(self, env: object, instance: bytes, status: int, category: bytes, message: bytes) -> None:
        self.messages.append(message.decode(errors="replace"))

    def _log3(self, env: object, status: int, category: bytes, message: bytes) -> None:
        self.messages.append(message.decode(errors="replace"))

    def _setup_fast_path(self) -> None:
        dll, c = self.fmu.dll, ctypes
        self._component = c.c_void_p(self.fmu.component)
        names_in = [n for n in PLANT_INPUTS if n in self.vrs]
        self._input_index = np.array([PLANT_INPUTS.index(n) for n in names_in], dtype=np.intp)
        self._n_in = len(names_in)
        self._vr_in = (c.c_uint32 * self._n_in)(*[self.vrs[n] for n in names_in])
        self._vr_out = (c.c_uint32 * 6)(*[self.vrs[n] for n in PLANT_OUTPUTS])
        self._in = (c.c_double * self._n_in)()
        self._set_args: tuple[Any, ...]
        self._get_args: tuple[Any, ...]
        self._out = (c.c_double * 6)()
        self._in_np = np.ctypeslib.as_array(self._in)
        self._out_np = np.ctypeslib.as_array(self._out)
        prefix = "fmi2" if self.version == 2 else "fmi3"
        self._set = getattr(dll, f"{prefix}SetReal" if self.version == 2 else "fmi3SetFloat64")
        self._get = getattr(dll, f"{prefix}GetReal" if self.version == 2 else "fmi3GetFloat64")
        self._do_step = getattr(dll, f"{prefix}DoStep")
        for f in (self._set, self._get, self._do_step):
            f.restype = c.c_int
        if self.version == 2:
            self._set.argtypes = [c.c_void_p, c.c_void_p, c.c_size_t, c.c_void_p]
            self._get.argtypes = [c.c_void_p, c.c_void_p, c.c_size_t, c.c_void_p]
            self._do_step.argtypes = [c.c_void_p, c.c_double, c.c_double, c.c_int]
            self._set_args = (self._component, self._vr_in, self._n_in, self._in)
            self._get_args = (self._component, self._vr_out, 6, self._out)
        else:
            self._set.argtypes = [c.c_void_p, c.c_void_p, c.c_size_t, c.c_void_p, c.c_size_t]
            self._get.argtypes = [c.c_void_p, c.c_void_p, c.c_size_t, c.c_void_p, c.c_size_t]
            self._do_step.argtypes = [c.c_void_p, c.c_double, c.c_double, c.c_bool, c.c_void_p,
                                      c.c_void_p, c.c_void_p, c.c_void_p]
            self._flags = (c.c_bool * 3)()
            self._last_time = c.c_double()
            self._set_args = (self._component, self._vr_in, self._n_in, self._in, self._n_in)
            self._get_args = (self._component, self._vr_out, 6, self._out, 6)
            self._step_flags = (c.byref(self._flags, 0), c.byref(self._flags, 1), c.byref(self._flags, 2),
                                c.byref(self._last_time))

    # ---- life cycle ------------------------------------------------------------------------
    def configure(self, parameters: Mapping[str, float],
                  initial_inputs: Sequence[float] | None = None) -> None:
        """Reuse this instance for another run: new start values, then `reset`."""
        self.parameters, self.skipped_parameters = {}, []
        self._select_parameters(parameters)
        if initial_inputs is not None:
            self._initial_inputs = list(initial_inputs)
        self.reset()

    def reset(self) -> None:
        """Back to a freshly initialised plant at t = 0 with the parameter set applied."""
        try:
            if getattr(self, "_initialised", False):
                self.fmu.reset()
            self._apply_start_values()
            if self.version == 2:
                self.fmu.setupExperiment(startTime=0.0)
                self.fmu.enterInitializationMode()
            else:
                self.fmu.enterInitializationMode(startTime=0.0)
            self.fmu.exitInitializationMode()
        except FMICallException as exc:
            raise FMUError(f"{self.path}: initialisation failed ({exc}); FMU says: "
                           f"{' | '.join(self.messages[-3:]) or 'nothing'}") from None
        self._initialised = True
        self._read()

    def _apply_start_values(self) -> None:
        set_real = self.fmu.setReal if self.version == 2 else self.fmu.setFloat64
        set_int = self.fmu.setInteger if self.version == 2 else self.fmu.setInt32
        for name, value in self.parameters.items():
            vr = [self._parameter_vrs[name]]
            if self._parameter_types[name] in ("Integer", "Int32", "Enumeration"):
                set_int(vr, [int(value)])
            else:
                set_real(vr, [float(value)])
        self._in_np[:] = np.asarray(self._initial_inputs, dtype=float)[self._input_index]
        self._check(self._set(*self._set_args), "set inputs")

    def close(self) -> None:
        """Terminate and free the instance."""
        if getattr(self, "fmu", None) is not None:
            try:
                self.fmu.terminate()
            except FMICallException:
                pass  # an instance in error cannot terminate; freeing it is still right
            self.fmu.freeInstance()
            self.fmu = None

    def __enter__(self) -> FMUPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- the fast path ---------------------------------------------------------------------
    def outputs(self) -> np.ndarray:
        """[elevation, pitch, travel, and their rates] at the current time (a reused buffer)."""
        return self._out_np

    def step(self, t: float, h: float, inputs: np.ndarray) -> None:
        """Set [V_f, V_b, w_d, w_p, w_t] (those the FMU has), doStep(t, h), read the outputs."""
        self._in_np[:] = inputs[self._input_index]
        if self._set(*self._set_args) > 1:
            self._fail("setting inputs", t)
        if self.version == 2:
            status = self._do_step(self._component, t, h, 1)
        else:
            status = self._do_step(self._component, t, h, True, *self._step_flags)
        if status > 1:
            self._fail("doStep", t)
        if self._get(*self._get_args) > 1:
            self._fail("getting outputs", t)

    def native_spec(self) -> dict[str, Any]:
        """What the lockstep helper needs to step this instance (heli3dof.sim.native)."""
        c = ctypes
        return {
            "component": self._component.value, "version": self.version,
            "set_real": c.cast(self._set, c.c_void_p).value,
            "do_step": c.cast(self._do_step, c.c_void_p).value,
            "get_real": c.cast(self._get, c.c_void_p).value,
            "vr_in": self._vr_in, "vr_out": self._vr_out, "in_index": [int(i) for i in self._input_index],
        }

    def _read(self) -> None:
        self._check(self._get(*self._get_args), "get outputs")

    def _check(self, status: int, what: str) -> None:
        if status > 1:
            raise FMUError(f"{self.path}: {what} failed; FMU says: {' | '.join(self.messages[-3:])}")

    def _fail(self, what: str, t: float) -> None:
        raise PlantError(f"{what} failed at t = {t:.6g} s: {' | '.join(self.messages[-3:]) or 'no message'}")
