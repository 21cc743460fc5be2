"""A thin test harness over fmpy's FMU classes: names instead of value references, and the
FMU's log messages captured so tests can check what it said."""

from __future__ import annotations

import functools
import tempfile
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Model, FMU3Slave

OK, WARNING, DISCARD, ERROR, FATAL = range(5)

#: The motors off (the FMU's voltages start at the nominal hover voltage, variables.toml).
MOTORS_OFF = {"V_f": 0.0, "V_b": 0.0}


@functools.cache
def unzipped(path: str) -> str:
    """Extract an FMU once per test session."""
    target = tempfile.mkdtemp(prefix="heli3dof-test-")
    extract(path, target)
    return target


class Harness:
    """One FMU instance (FMI 2 or 3, 'cs' or 'me') with its log messages in `messages`."""

    def __init__(self, path: str, version: int, kind: str = "cs", name: str = "plant") -> None:
        self.path, self.version, self.kind = path, version, kind
        self.directory = unzipped(path)
        self.md = read_model_description(self.directory)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.messages: list[tuple[int, str, str]] = []
        identifier = (self.md.coSimulation if kind == "cs" else self.md.modelExchange).modelIdentifier
        cls = {(2, "cs"): FMU2Slave, (2, "me"): FMU2Model, (3, "cs"): FMU3Slave, (3, "me"): FMU3Model}
        self.fmu: Any = cls[(version, kind)](guid=self.md.guid, unzipDirectory=self.directory,
                                             modelIdentifier=identifier, instanceName=name)
        if version == 2:
            def log2(env, instance, status, category, message):  # noqa: ANN001
                self.messages.append((status, category.decode(), message.decode()))

            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = fmi2CallbackLoggerTYPE(log2)
            self._callbacks.allocateMemory = self.fmu_alloc()
            self._callbacks.freeMemory = self.fmu_free()
            self.fmu.instantiate(callbacks=self._callbacks)
        else:
            def log3(env, status, category, message):  # noqa: ANN001
                self.messages.append((status, category.decode(), message.decode()))

            self.fmu.instantiate(logMessage=log3)
        self._freed = False

    @staticmethod
    def fmu_alloc():  # noqa: ANN205
        from fmpy.fmi2 import calloc, fmi2CallbackAllocateMemoryTYPE

        return fmi2CallbackAllocateMemoryTYPE(calloc)

    @staticmethod
    def fmu_free():  # noqa: ANN205
        from fmpy.fmi2 import fmi2CallbackFreeMemoryTYPE, free

        return fmi2CallbackFreeMemoryTYPE(free)

    # ---- life cycle ----------------------------------------------------------------------
    def initialize(self, start: dict[str, float] | None = None, start_time: float = 0.0) -> None:
        """Set start values, enter and leave initialisation (and enter continuous mode for ME)."""
        if self.version == 2:
            self.fmu.setupExperiment(startTime=start_time)
            self.set(start or {})
            self.fmu.enterInitializationMode()
        else:
            self.set(start or {})
            self.fmu.enterInitializationMode(startTime=start_time)
        self.fmu.exitInitializationMode()

    def free(self) -> None:
        if not self._freed:
            self._freed = True
            try:
                self.fmu.freeInstance()
            except Exception:  # noqa: BLE001 - the instance may be half-made in a failing test
                pass

    # ---- variables -----------------------------------------------------------------------
    def set(self, values: dict[str, float]) -> None:
        for name, value in values.items():
            if self.types[name] in ("Integer", "Int32"):
                set_int = self.fmu.setInteger if self.version == 2 else self.fmu.setInt32
                set_int([self.vr[name]], [int(value)])
            else:
                (self.fmu.setReal if self.version == 2 else self.fmu.setFloat64)([self.vr[name]], [value])

    def get(self, names: list[str]) -> list[float]:
        vrs = [self.vr[n] for n in names]
        return list((self.fmu.getReal if self.version == 2 else self.fmu.getFloat64)(vrs))

    def do_step(self, t: float, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def status_of(self, call) -> int:  # noqa: ANN001
        """The FMI status a call returns (fmpy raises on error; this turns it back into a status)."""
        try:
            call()
        except FMICallException as exc:
            return int(exc.status)
        return OK

    def errors(self) -> list[str]:
        """The messages of refused calls: Discard (a value out of range, a step too long) and Error."""
        return [m for s, _, m in self.messages if s >= DISCARD]

