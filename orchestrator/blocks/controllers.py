"""A user's controller in the loop, in place of the paper's LQ servo (`heli3dof.controller.interface`
names its signals): a discrete state space, or any Python object with `inputs` and `step`.

Both read their inputs at t_k (references, measured angles, the observer's estimates at t_k) and
give `[u_f, u_b]`, the voltages about hover before the compensation and the amplifier limit.
The master composes a `StateSpaceController` into its affine map (native kernel); a
`PythonController` is called once per sample on the numpy path.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..controller.interface import INPUTS, LinearController
from ..controller.tracking import Trajectory
from ..controller.tracking_servo import TrackingServoDesign
from ..errors import Heli3DoFError


class ControllerError(Heli3DoFError):
    """A Python controller raised, or returned something other than two finite numbers."""


class StateSpaceController:
    """`u[k] = C z[k] + D v[k]`, `z[k+1] = A z[k] + B v[k]` (see `LinearController`)."""

    def __init__(self, controller: LinearController) -> None:
        self.controller = controller
        self._z = controller.x0.copy()

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.controller.inputs

    @property
    def state(self) -> np.ndarray:
        """z[k]."""
        return self._z

    def reset(self) -> None:
        """z back to x0."""
        self._z[:] = self.controller.x0

    def step(self, t: float, v: np.ndarray) -> np.ndarray:
        """u[k] (V) from v[k] (the inputs in the order of `inputs`); advances z."""
        c = self.controller
        u = c.C @ self._z + c.D @ v
        self._z = c.A @ self._z + c.B @ v
        return u


class TrackingServo:
    """The tracking servo (`heli3dof.controller.tracking_servo`): its LQ servo, integrators and
    observer act on the deviation from the planned `trajectory`, whose feedforward is added to
    the command. The master composes it into its affine map; the plan enters as time signals
    (`plan_sampler`: per sample the planned state, u_ff, and u_ff of the sample before)."""

    def __init__(self, design: TrackingServoDesign, trajectory: Trajectory) -> None:
        self.design = design
        self.trajectory = trajectory

    @property
    def state(self) -> np.ndarray:
        return np.zeros(0)

    def reset(self) -> None:
        """Stateless: the master holds the integrators."""

    def plan_sampler(self) -> Callable[[np.ndarray], np.ndarray]:
        """times (s, the samples k Ts in order) -> (n, 10): the plan's x_ref (6), u_ff (2) at each,
        and u_ff at the sample before (2), as `heli3dof.sim.compiled.PLAN_COLUMNS`."""
        trajectory, ts = self.trajectory, self.design.servo.sample_time

        def sample(times: np.ndarray) -> np.ndarray:
            if len(times) == 0:
                return np.zeros((0, 10))
            both = trajectory.sample(np.concatenate([[times[0] - ts], times]))
            return np.hstack([both[1:], both[:-1, 6:8]])

        return sample


class PythonController:
    """A user's object with `inputs` (names from INPUTS), `step(t, x) -> (u_f, u_b)` (x: a numpy
    array in the order of `inputs`; t in s) and an optional `reset()`."""

    def __init__(self, obj: Any, source: str = "") -> None:
        self.obj = obj
        self.source = source or f"{type(obj).__module__}.{type(obj).__qualname__}"
        self.inputs = check_inputs(obj)
        self._step = obj.step
        self._u = np.zeros(2)

    @property
    def name(self) -> str:
        return type(self.obj).__name__

    @property
    def state(self) -> np.ndarray:
        return np.zeros(0)

    def reset(self) -> None:
        """The object's own `reset()`, when it has one."""
        reset = getattr(self.obj, "reset", None)
        if callable(reset):
            try:
                reset()
            except Exception as exc:
                raise ControllerError(f"{self.name}.reset raised {type(exc).__name__}: {exc}") from None

    def step(self, t: float, x: np.ndarray) -> np.ndarray:
        """[u_f, u_b] (V, a reused array) from the object's step; ControllerError saying what went
        wrong when it raises or returns anything but two finite numbers."""
        try:
            out = self._step(t, x)
        except Exception as exc:
            raise ControllerError(f"{self.name}.step raised {type(exc).__name__}: {exc}") from None
        try:
            u = np.asarray(out, dtype=float)
        except (TypeError, ValueError):
            raise ControllerError(f"{self.name}.step returned {out!r}; allowed: two numbers "
                                    "(u_f, u_b) in V") from None
        if u.shape != (2,):
            raise ControllerError(f"{self.name}.step returned an array of shape {u.shape}; allowed: "
                                    "two numbers (u_f, u_b) in V")
        if not (math.isfinite(u[0]) and math.isfinite(u[1])):
            raise ControllerError(f"{self.name}.step returned ({float(u[0])!r}, {float(u[1])!r}); "
                                  "allowed: finite voltages")
        self._u[:] = u
        return self._u


def check_inputs(obj: Any) -> tuple[str, ...]:
    """The `inputs` of a Python controller object, checked (Heli3DoFError saying what is wrong)."""
    name = type(obj).__name__
    if not callable(getattr(obj, "step", None)):
        raise Heli3DoFError(f"controller {name} has no method step(t, x); a controller needs inputs (a "
                            "list of signal names) and step(t, x) -> (u_f, u_b)")
    inputs = getattr(obj, "inputs", None)
    if (isinstance(inputs, str) or not isinstance(inputs, (list, tuple))
            or not all(isinstance(n, str) for n in inputs)):
        raise Heli3DoFError(f"controller {name}: inputs is {inputs!r}; allowed: a list of signal names "
                            f"from {', '.join(INPUTS)}")
    bad = [n for n in inputs if n not in INPUTS]
    if bad:
        raise Heli3DoFError(f"controller {name}: unknown input {bad[0]!r}; allowed: {', '.join(INPUTS)}")
    if len(set(inputs)) != len(inputs):
        raise Heli3DoFError(f"controller {name}: inputs {list(inputs)} repeat a name")
    return tuple(inputs)
