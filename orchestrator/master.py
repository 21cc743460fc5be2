"""The co-simulation master: the sampled-data loop, in one place.

At each controller sample `t_k = k Ts` (Gauss-Seidel, zero-order hold, no extrapolation):

1. read the plant outputs `y(t_k)` (angles and rates);
2. stop with status `diverged` if they are not finite or leave the physical range;
3. sensor: measured angles (encoder quantisation, optional noise);
4. observer: estimate of the state and of the wind torque `w_d`, from the measured angles and
   the voltage deviations applied over the last sample;
5. servo: voltage deviations from hover; compensation: volts from the estimated torque;
6. motor voltages `u0 + u + compensation`, clamped to the amplifier limit;
7. set the plant inputs (voltages, disturbance torques at `t_k`) and `doStep(t_k, Ts)`.

A voltage computed at `t_k` acts over `[t_k, t_k+1)`, so it shows in a measured angle one sample
later: the one-sample delay inherent to co-simulation, which a monolithic reference of the same
loop (`orchestrator.monolithic`) shares, so the two differ only by the plant's integration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .blocks import Compensator, DisturbanceObserver, LQServo, Reference, Saturation, Sensor, Signal
from .errors import Heli3DoFError

PLANT_OUTPUTS = ("elevation", "pitch", "travel", "elevation_rate", "pitch_rate", "travel_rate")
PLANT_INPUTS = ("V_f", "V_b", "w_d", "w_p", "w_t")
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
}
COLUMN = {name: i for i, name in enumerate(SIGNALS)}


class Plant(Protocol):
    """What the master needs of a plant: an FMU (`orchestrator.plant.FMUPlant`) or the
    monolithic reference (`orchestrator.monolithic.ScipyPlant`)."""

    def outputs(self) -> np.ndarray:
        """The six outputs at the current time (rad, rad/s); may be a reused buffer."""
        ...

    def step(self, t: float, h: float, inputs: np.ndarray) -> None:
        """Hold `inputs` ([V_f, V_b, w_d, w_p, w_t]) over [t, t + h] and advance."""
        ...


class PlantError(Heli3DoFError):
    """The plant refused a step (FMU error status); the message says why."""


@dataclass
class Loop:
    """The orchestrator side of one run: blocks and signals at the sample time `sample_time`."""

    sample_time: float                 # s
    stop_time: float                   # s
    u0: float                          # V, hover voltage of the design model
    servo: LQServo
    observer: DisturbanceObserver | None
    compensator: Compensator
    saturation: Saturation
    sensor: Sensor
    reference: Reference
    disturbances: dict[str, Signal] = field(default_factory=dict)  # "w_d", "w_p", "w_t"
    max_angle: float = math.pi / 2     # rad: |elevation| or |pitch| beyond it is a diverged run
    max_rate: float = 50.0             # rad/s

    @property
    def n_samples(self) -> int:
        """Samples t_0 ... t_N recorded (N steps)."""
        return int(round(self.stop_time / self.sample_time)) + 1

    def reset(self) -> None:
        """Every block back to its initial state (for reuse across runs)."""
        for block in (self.servo, self.observer, self.sensor, self.reference, *self.disturbances.values()):
            if block is not None:
                block.reset()


@dataclass
class Result:
    """A run: named signals (arrays with units), status and message.

    `status` is `ok`, `diverged` (outputs left the physical range or stopped being finite) or
    `error` (the plant refused a step); the arrays then end at the last good sample.
    """

    data: np.ndarray                   # (samples, len(SIGNALS))
    status: str = "ok"
    message: str = ""
    units: dict[str, str] = field(default_factory=lambda: dict(SIGNALS))

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, COLUMN[name]]

    @property
    def names(self) -> list[str]:
        return list(SIGNALS)

    @property
    def t_end(self) -> float:
        """Time of the last recorded sample, s."""
        return float(self.data[-1, 0]) if len(self.data) else 0.0


def run_loop(plant: Plant, loop: Loop) -> Result:
    """Run the sampled-data loop from t = 0 to `loop.stop_time` (the plant is initialised)."""
    n = loop.n_samples
    Ts = loop.sample_time
    times = np.arange(n) * Ts
    data = np.zeros((n, len(SIGNALS)))
    data[:, COLUMN["time"]] = times
    data[:, COLUMN["elevation_ref"]:COLUMN["travel_ref"] + 1] = loop.reference.sample(times)
    inputs = np.zeros((n, 5))
    for name, signal in loop.disturbances.items():
        column = PLANT_INPUTS.index(name)
        inputs[:, column] = signal.sample(times)
        data[:, COLUMN[name]] = inputs[:, column]

    servo, observer, compensator = loop.servo, loop.observer, loop.compensator
    saturation, sensor = loop.saturation, loop.sensor
    u0, max_angle, max_rate = loop.u0, loop.max_angle, loop.max_rate
    c_out, c_meas = COLUMN["elevation"], COLUMN["elevation_meas"]
    c_ref, c_est, c_u = COLUMN["elevation_ref"], COLUMN["elevation_est"], COLUMN["u_f"]
    u_applied = np.zeros(2)  # deviation from hover applied over the last sample
    v_cmd = np.zeros(2)
    status, message = "ok", ""
    k = 0
    for k in range(n):
        row = data[k]
        y = plant.outputs()
        row[c_out:c_out + 6] = y
        if not (abs(y[0]) <= max_angle and abs(y[1]) <= max_angle
                and abs(y[3]) <= max_rate and abs(y[4]) <= max_rate and abs(y[5]) <= max_rate
                and math.isfinite(y[2])):
            status = "diverged"
            message = (f"diverged at t = {times[k]:.6g} s: elevation {y[0]:.4g} rad, pitch {y[1]:.4g} rad "
                       f"(limits |angle| <= {max_angle:.4g} rad, |rate| <= {max_rate:.4g} rad/s)")
            break
        y_meas = sensor.step(y[:3])
        row[c_meas:c_meas + 3] = y_meas
        r = row[c_ref:c_ref + 2]
        if observer is not None:
            x_hat = observer.step(y_meas, u_applied)
            row[c_est:c_est + 7] = x_hat
            u = servo.step(r, y_meas, x_hat)
            comp = compensator.step(x_hat[6])
        else:
            u = servo.step(r, y_meas)
            comp = 0.0
        v_cmd[0] = u0 + u[0] + comp
        v_cmd[1] = u0 + u[1] + comp
        v = saturation.step(v_cmd)
        u_applied[0] = v[0] - u0
        u_applied[1] = v[1] - u0
        row[c_u] = u[0]
        row[c_u + 1] = u[1]
        row[c_u + 2] = comp
        row[c_u + 3] = v_cmd[0]
        row[c_u + 4] = v_cmd[1]
        row[c_u + 5] = v[0]
        row[c_u + 6] = v[1]
        if k == n - 1:
            break
        u_in = inputs[k]
        u_in[0] = v[0]
        u_in[1] = v[1]
        try:
            plant.step(times[k], Ts, u_in)
        except PlantError as exc:
            status, message = "error", f"plant error at t = {times[k]:.6g} s: {exc}"
            k += 1
            break
    if status != "ok":
        data = data[:k]
    return Result(data, status, message)
