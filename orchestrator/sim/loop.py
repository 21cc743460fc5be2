"""What the master runs and what it returns: the plant's interface (inputs, outputs, `Plant`), the
`Loop` of one run (its blocks and signals at the sample time), the recorded signals with their
units (`SIGNALS`), and the `Result` of a run."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..blocks.control import Compensator, DisturbanceObserver, LQServo, Saturation
from ..blocks.controllers import PythonController, StateSpaceController, TrackingServo
from ..blocks.signals import Reference, Sensor, Signal
from ..errors import Heli3DoFError

PLANT_OUTPUTS = ("elevation", "pitch", "travel", "elevation_rate", "pitch_rate", "travel_rate")
PLANT_INPUTS = ("V_f", "V_b", "w_d", "w_p", "w_t")
EXCITATION_INPUTS = ("V_f", "V_b")  # the motors a voltage excitation can act on
ESTIMATES = ("elevation_est", "pitch_est", "travel_est", "elevation_rate_est", "pitch_rate_est",
             "travel_rate_est", "w_d_est")
#: Every recorded signal, in column order, with its unit.
SIGNALS: dict[str, str] = {
    "time": "s",
    **{name: ("rad" if i < 3 else "rad/s") for i, name in enumerate(PLANT_OUTPUTS)},
    "elevation_meas": "rad", "pitch_meas": "rad", "travel_meas": "rad",
    "elevation_ref": "rad", "travel_ref": "rad",
    **{name: ("rad" if i < 3 else "rad/s" if i < 6 else "N.m") for i, name in enumerate(ESTIMATES)},
    "u_f": "V", "u_b": "V",                   # servo output: deviation from hover
    "V_comp": "V",                            # compensation voltage per motor
    "V_f_cmd": "V", "V_b_cmd": "V",           # before the amplifier limit
    "V_f": "V", "V_b": "V",                   # after it: what the plant receives
    "w_d": "N.m", "w_p": "N.m", "w_t": "N.m",  # applied disturbance torques
    # added last, so that the columns before keep their indices:
    "V_f_exc": "V", "V_b_exc": "V",           # voltage excitation (part of V_f_cmd, V_b_cmd)
    # what the controller tracks: the tracking servo's planned trajectory and feedforward (part of
    # u_f, u_b); for the other controllers the reference itself, no pitch, no feedforward
    "elevation_plan": "rad", "pitch_plan": "rad", "travel_plan": "rad", "u_ff_f": "V", "u_ff_b": "V",
}
#: The signals of the plan, recorded by every run but written to files only for the tracking
#: servo's (`output.signals = "all"`).
PLAN_SIGNALS = ("elevation_plan", "pitch_plan", "travel_plan", "u_ff_f", "u_ff_b")
COLUMN = {name: i for i, name in enumerate(SIGNALS)}


class Plant(Protocol):
    """What the master needs of a plant: an FMU (`heli3dof.sim.plant.FMUPlant`) or the
    monolithic reference (`heli3dof.sim.monolithic.ScipyPlant`)."""

    def outputs(self) -> np.ndarray:
        """The six outputs at the current time (rad, rad/s); may be a reused buffer."""
        ...

    def step(self, t: float, h: float, inputs: np.ndarray) -> None:
        """Hold `inputs` ([V_f, V_b, w_d, w_p, w_t]) over [t, t + h] and advance."""
        ...


class PlantError(Heli3DoFError):
    """The plant refused a step (FMU error status); the message says why."""


def n_samples(stop_time: float, sample_time: float) -> int:
    """Samples t_0 ... t_N of a run from 0 to `stop_time` at `sample_time` (s)."""
    return int(round(stop_time / sample_time)) + 1


@dataclass
class Loop:
    """The orchestrator side of one run: blocks and signals at the sample time `sample_time`."""

    sample_time: float                 # s
    stop_time: float                   # s
    u0: float                          # V, hover voltage of the design model
    controller: LQServo | StateSpaceController | PythonController | TrackingServo
    observer: DisturbanceObserver | None
    compensator: Compensator
    saturation: Saturation
    sensor: Sensor
    reference: Reference
    disturbances: dict[str, Signal] = field(default_factory=dict)  # "w_d", "w_p", "w_t"
    excitation: dict[str, Signal] = field(default_factory=dict)    # "V_f", "V_b": V added to the command
    max_angle: float = math.inf        # rad: |elevation|, |pitch| beyond: diverged (none: stops bound them)
    max_rate: float = 50.0             # rad/s
    # rad: while the measured elevation is at or below it (the arm on its lower stop), the servo's
    # integrators hold (conditional integration, no windup on the stop); -inf: always integrate
    integrator_hold_below: float = -math.inf
    motors_off_at: float = math.inf    # s: from the first sample at or after it, both motors get 0 V
    # rad: the plant set's stops (eps_min, eps_max, rho_min, rho_max; infinite: none), for the run's
    # figures only (time on a stop, heli3dof.sim.metrics); the plant has its own
    stops: tuple[float, float, float, float] = (-math.inf, math.inf, -math.inf, math.inf)
    # samples of computation delay: 0, the voltage computed at t_k acts over [t_k, t_k+1]; 1, over
    # [t_k+1, t_k+2] (hover u0 over the first sample), as a parallel co-simulation master runs it
    delay_samples: int = 0

    @property
    def n_samples(self) -> int:
        """Samples t_0 ... t_N recorded (N steps)."""
        return n_samples(self.stop_time, self.sample_time)

    def reset(self) -> None:
        """Every block back to its initial state (for reuse across runs)."""
        for block in (self.controller, self.observer, self.sensor, self.reference,
                      *self.disturbances.values(), *self.excitation.values()):
            if block is not None:
                block.reset()


@dataclass
class Result:
    """A run: named signals (arrays with units), status and message.

    `status` is `ok`, `diverged` (outputs left the physical range or stopped being finite),
    `error` (the plant refused a step) or `failed` (a Python controller raised or returned a
    wrong value); the arrays then end at the last good sample.
    """

    data: np.ndarray                   # (samples, len(SIGNALS))
    status: str = "ok"
    message: str = ""
    units: dict[str, str] = field(default_factory=lambda: dict(SIGNALS))
    notes: list[str] = field(default_factory=list)  # things the user should know (e.g. skipped parameters)
    metrics: Any = None  # heli3dof.sim.metrics.Metrics of every sample, computed by the master on the fly

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, COLUMN[name]]

    @property
    def names(self) -> list[str]:
        return list(SIGNALS)

    @property
    def t_end(self) -> float:
        """Time of the last recorded sample, s."""
        return float(self.data[-1, 0]) if len(self.data) else 0.0
