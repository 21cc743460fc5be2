"""A scenario (one closed-loop run) as typed, validated values, and the vocabulary and limits of
its file (`config.scenario_schema` reads a file into a `Scenario`; what a scenario becomes, its
design, its blocks and its run, is `heli3dof.experiment`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..controller.interface import LinearController
from ..model.params import ParameterSet

DISTURBANCE_INPUTS = ("w_d", "w_p", "w_t")
DISTURBANCE_TYPES = ("step", "ramp", "gust", "clay")
REFERENCE_TYPES = ("constant", "steps", "ramp")
#: [controller] type: the paper's LQ servo, a user's discrete state space, a user's Python object.
CONTROLLER_TYPES = ("lq-servo", "state-space", "python", "tracking")
#: [controller] delay_samples: samples between the measurement and the voltage it gives.
DELAY_SAMPLES = (0, 1)
#: [controller] keys of the LQ servo alone (the tracking servo uses them all but the derivative
#: filter's, which runs only without the observer).
LQ_SERVO_KEYS = ("method", "Q", "R", "derivative_time_constant", "hold_integrators_on_stop")
#: [controller] keys of the tracking servo's plan.
TRACKING_KEYS = ("pitch_limit", "voltage_margin", "stop_margin")
#: [controller] keys of a state space given inline (`file` names a .npz or .mat file instead).
INLINE_STATE_SPACE = ("A", "B", "C", "D", "inputs", "outputs")
#: [controller] keys that only one controller type reads, and refuses for the others: its own
#: state space or class (the LQ servo's and the plan's keys are checked with every type and
#: ignored where they do not apply, so that a study may switch the type of a scenario that sets them).
OWN_KEYS = ("file", *INLINE_STATE_SPACE, "x0", "entry", "args")
EXCITATION_INPUTS = ("both", "V_f", "V_b")
EXCITATION_TYPES = ("step", "steps", "ramp", "chirp", "prbs")
OUTPUT_FORMATS = ("csv", "mat", "parquet", "json", "png", "svg")
DEFAULT_FORMATS = ("csv", "mat", "json", "png")
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
#: s: the longest controller sample time a scenario may ask for (at least 50 Hz; docs/scenarios.md).
MAX_SAMPLE_TIME = 0.02
#: rad: a travel reference stays within half a turn of the start (every heading is within it).
MAX_TRAVEL_REFERENCE = math.pi
#: The most samples (stop_time / sample_time) a run may have: 11.6 days of simulated time at 1 ms.
MAX_SAMPLES = 10**9


# --- the typed scenario ---------------------------------------------------------------------

@dataclass(frozen=True)
class PlantSpec:
    """[plant]: the FMU and its parameters (overrides applied)."""

    fmu: str                               # "builtin", "builtin-fmi3" or an absolute .fmu path
    parameters: ParameterSet               # the plant set with `overrides` applied
    overrides: Mapping[str, float]
    variables: Mapping[str, str]           # contract name -> FMU variable name


@dataclass(frozen=True)
class ControllerSpec:
    """[controller] and [design]: the controller and the set the design (hover voltage, observer,
    compensation, and the LQ servo) comes from. `type` (CONTROLLER_TYPES) says which controller
    runs: the LQ servo of `method`, `Q`, `R`; the state space `linear`; or the Python class of
    `entry` ("/abs/file.py:Class" or "module:Class") built with `args`, or the object `instance`
    given to `heli3dof.run`."""

    design_parameters: ParameterSet        # the design set with its overrides applied
    allow_negative_hover: bool
    sample_time: float                     # s
    method: str                            # riccati | lmi
    Q: tuple[tuple[float, ...], ...]       # 8x8
    R: tuple[tuple[float, ...], ...]       # 2x2
    derivative_time_constant: float        # s, used without the observer
    hold_integrators_on_stop: bool = False  # conditional integration while the arm rests on its stop
    motors_off_at: float = math.inf         # s: the motors are cut (0 V) from this time on
    delay_samples: int = 0                  # 0, or 1: the voltage computed at t_k acts over [t_k+1, t_k+2]
    type: str = "lq-servo"                  # lq-servo | state-space | python
    linear: LinearController | None = None  # state-space: the checked matrices
    entry: str = ""                         # python: "/abs/path.py:Class" or "module:Class"
    args: Mapping[str, Any] = field(default_factory=dict)  # python: the constructor's keyword arguments
    instance: Any = field(default=None, compare=False, repr=False)  # python: an object given to the API
    pitch_limit: float = 0.5                # tracking: rad, the plan's |pitch|
    voltage_margin: float = 10.0            # tracking: V, the plan's voltages within V_max - margin
    stop_margin: float = 0.05               # tracking: rad, the plan's elevation inside its stops

    def ignored_keys(self, data: Mapping[str, Any]) -> list[str]:
        """The keys of the LQ servo and of the tracking servo's plan that the scenario's content
        `data` sets for a controller that does not use them."""
        table = data.get("controller", {})
        if not isinstance(table, Mapping):
            return []
        unused = {"lq-servo": TRACKING_KEYS, "tracking": ("derivative_time_constant",)}.get(
            self.type, (*LQ_SERVO_KEYS, *TRACKING_KEYS))
        return [f"controller.{k}" for k in unused if k in table]

    def describe(self) -> str:
        """Which controller runs, in a few words (summary rows, the printed summary)."""
        if self.type == "state-space" and self.linear is not None:
            return f"state-space {self.linear.source}"
        if self.type == "python":
            if self.instance is not None:
                return f"python {type(self.instance).__name__}"
            file, _, name = self.entry.rpartition(":")
            return f"python {Path(file).name}:{name}" if file.endswith(".py") else f"python {self.entry}"
        return self.type  # lq-servo, tracking


@dataclass(frozen=True)
class ObserverSpec:
    """[observer]: the disturbance observer."""

    enabled: bool
    method: str                            # place | kalman
    poles: tuple[complex, ...]             # 1/s, for place
    process_noise: tuple[float, ...] | None
    measurement_noise: tuple[float, ...] | None
    start_at_plant_state: bool = False     # prior: the plant's initial state (default: hover)


@dataclass(frozen=True)
class SignalSpec:
    """A reference, disturbance or excitation signal; only the fields of its `type` are meaningful."""

    type: str                              # constant | steps | ramp | step | gust | clay | chirp | prbs
    value: float = 0.0                     # constant, step: the value (rad, N m or V)
    time: float = 0.0                      # step, clay: when, s
    times: tuple[float, ...] = ()          # steps: s
    values: tuple[float, ...] = ()         # steps
    initial: float = 0.0                   # steps, ramp: value before
    start: float = 0.0                     # ramp: s
    stop: float = math.inf                 # ramp: s
    slope: float = 0.0                     # ramp: unit/s
    mass: float = 0.1                      # clay: kg
    amplitude: float = 0.0                 # gust: N m; chirp, prbs: V
    duration: float = 1.0                  # gust, chirp, prbs: s
    rate: float = 1.0                      # gust: gusts/s
    seed: int = 0                          # gust, prbs
    f0: float = 0.0                        # chirp: start frequency, Hz
    f1: float = 1.0                        # chirp: end frequency, Hz
    bit_time: float = 0.1                  # prbs: s per bit
    mean: float = 0.0                      # gust: N m
    rate_limit: float | None = None        # reference: rad/s


@dataclass(frozen=True)
class DisturbanceSpec:
    """One [[disturbance]] entry: a signal on one plant torque input."""

    input: str                             # w_d | w_p | w_t
    signal: SignalSpec


@dataclass(frozen=True)
class ExcitationSpec:
    """One [[excitation]] entry: a voltage signal added to one motor's command, or to both."""

    input: str                             # both | V_f | V_b
    signal: SignalSpec                     # V


@dataclass(frozen=True)
class SensorSpec:
    """[sensor]: encoders."""

    quantise: bool
    counts: tuple[int, int, int]
    noise_std: tuple[float, float, float]  # rad
    seed: int


@dataclass(frozen=True)
class OutputSpec:
    """[output]: files written by `heli3dof run`."""

    formats: tuple[str, ...]
    signals: tuple[str, ...]               # always starts with "time"
    every: int = 1                         # write every n-th sample (from `interval`, s)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file."""

    name: str
    description: str
    stop_time: float                       # s
    plant: PlantSpec
    controller: ControllerSpec
    observer: ObserverSpec
    compensation: str                      # exact | paper-eq14 | off
    elevation: SignalSpec                  # reference, rad
    travel: SignalSpec                     # reference, rad
    disturbances: tuple[DisturbanceSpec, ...]
    sensor: SensorSpec
    max_angle: float                       # rad
    max_rate: float                        # rad/s
    output: OutputSpec
    excitations: tuple[ExcitationSpec, ...] = ()
    file: Path | None = field(default=None, compare=False)
    #: the content it was validated from (the file with any `--set` changes applied)
    data: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)
    #: the `--set` changes applied to the file, dotted key -> value (empty: the file as it is)
    changes: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)
