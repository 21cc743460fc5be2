"""The co-simulation master: the sampled-data loop, in one place.

At each controller sample `t_k = k Ts` (Gauss-Seidel, zero-order hold, no extrapolation):

1. read the plant outputs `y(t_k)` (angles and rates);
2. stop with status `diverged` if they are not finite or pass the limits (a rate limit; no angle limit
   by default: the plant's mechanical stops bound the angles);
3. sensor: measured angles (encoder quantisation, optional noise);
4. observer: estimate of the state and of the wind torque `w_d`, from the measured angles and
   the voltage deviations applied over the last sample;
5. servo: voltage deviations from hover; compensation: volts from the estimated torque;
6. motor voltages `u0 + u + compensation + excitation` (the scenario's added voltages, known in
   advance), clamped to the amplifier limit;
7. set the plant inputs (voltages, disturbance torques at `t_k`) and `doStep(t_k, Ts)`.

A voltage computed at `t_k` acts over `[t_k, t_k+1)`, so it shows in a measured angle one sample
later: the one-sample delay inherent to co-simulation, which a monolithic reference of the same
loop (`orchestrator.monolithic`) shares, so the two differ only by the plant's integration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy._core.umath import clip  # type: ignore[attr-defined]  # the ufunc; np.clip's wrapper costs 2 us

from .blocks import Compensator, DisturbanceObserver, LQServo, Reference, Saturation, Sensor, Signal
from .compiled import CompiledLoop, compile_loop, noise_block
from .errors import Heli3DoFError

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
    excitation: dict[str, Signal] = field(default_factory=dict)    # "V_f", "V_b": V added to the command
    max_angle: float = math.inf        # rad: |elevation|, |pitch| beyond: diverged (none: stops bound them)
    max_rate: float = 50.0             # rad/s
    # rad: while the measured elevation is at or below it (the arm on its lower stop), the servo's
    # integrators hold (conditional integration, no windup on the stop); -inf: always integrate
    integrator_hold_below: float = -math.inf
    motors_off_at: float = math.inf    # s: from the first sample at or after it, both motors get 0 V

    @property
    def n_samples(self) -> int:
        """Samples t_0 ... t_N recorded (N steps)."""
        return int(round(self.stop_time / self.sample_time)) + 1

    def reset(self) -> None:
        """Every block back to its initial state (for reuse across runs)."""
        for block in (self.servo, self.observer, self.sensor, self.reference, *self.disturbances.values(),
                      *self.excitation.values()):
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
    notes: list[str] = field(default_factory=list)  # things the user should know (e.g. skipped parameters)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, COLUMN[name]]

    @property
    def names(self) -> list[str]:
        return list(SIGNALS)

    @property
    def t_end(self) -> float:
        """Time of the last recorded sample, s."""
        return float(self.data[-1, 0]) if len(self.data) else 0.0


class _PythonStepper:
    """Steps plants that are not FMUs (the monolithic reference) one by one."""

    def __init__(self, plants: Sequence[Plant], inputs: np.ndarray, outputs: np.ndarray, h: float) -> None:
        self.plants, self.inputs, self.outputs, self.h = list(plants), inputs, outputs, h
        self.failures: dict[int, str] = {}

    def step(self, t: float) -> int:
        h = self.h
        first = -1
        for i, plant in enumerate(self.plants):
            if i in self.failures:
                continue
            try:
                plant.step(t, h, self.inputs[i])
                self.outputs[i] = plant.outputs()
            except PlantError as exc:
                self.failures[i] = str(exc)
                first = i if first < 0 else first
        return first


def _stepper(plants: Sequence[Plant], inputs: np.ndarray, outputs: np.ndarray, h: float) -> Any:
    if all(hasattr(p, "native_spec") for p in plants):
        from .native import NativeStepper

        return NativeStepper(plants, inputs, outputs, h)
    return _PythonStepper(plants, inputs, outputs, h)


def run_loop(plant: Plant, loop: Loop) -> Result:
    """Run the sampled-data loop from t = 0 to `loop.stop_time` (the plant is initialised)."""
    return run_loops([plant], [loop])[0]


def run_loops(plants: Sequence[Plant], loops: Sequence[Loop], record_every: int = 1,
              check_every: int = 50) -> list[Result]:
    """Run several loops in lockstep, one plant each; the control math of all runs is one matrix
    product per sample. The loops must share the sample time, the stop time and the structure
    of their controllers (observer on or off, quantisation, noise).

    `record_every`: keep every n-th sample (and the last); `check_every`: samples between the
    divergence checks (a diverged run is still cut at its first sample out of range when every
    sample is recorded).
    """
    compiled = [compile_loop(loop) for loop in loops]
    first = loops[0]
    R, n, Ts = len(loops), first.n_samples, first.sample_time
    for loop, c in zip(loops, compiled, strict=True):
        if loop.n_samples != n or loop.sample_time != Ts or c.structure() != compiled[0].structure():
            raise ValueError("run_loops: all loops must share sample time, stop time and the controller "
                             "structure")
    L = compiled[0].layout
    times = np.arange(n) * Ts

    # the working rows (one per run) and named views into them, made once
    W = np.zeros((R, L.width))
    Y, INPUTS = W[:, L.y:L.y + 6], W[:, L.V:L.V + 5]
    # per-sample views; for a single run, 1-D ones (numpy's small-array overhead is per dimension)
    def per_run(a: np.ndarray) -> np.ndarray:
        return a[0] if R == 1 else a

    Y3, C, XG = per_run(W[:, L.y:L.y + 3]), per_run(W[:, L.counts:L.counts + 3]), per_run(W[:, L.xc:L.g + 2])
    S, OUT = per_run(W[:, L.s]), per_run(W[:, L.out:L.width])
    XG_next, CMD = per_run(W[:, L.out:L.cmd]), per_run(W[:, L.cmd:L.cmd + 2])
    V, EXO = per_run(W[:, L.V:L.V + 2]), per_run(W[:, L.dist:L.exc + 2])
    W[:, L.one] = 1.0
    for i, c in enumerate(compiled):
        W[i, L.V:L.V + 2] = c.u0  # "previous" voltage: hover
        W[i, L.xc:L.xc + L.nc] = c.x0
        Y[i] = plants[i].outputs()

    # signals known in advance, per sample and run: [w_d, w_p, w_t, r_eps, r_lam, exc_f, exc_b]
    exo = np.zeros((n, R, 7))
    for i, loop in enumerate(loops):
        for name, signal in loop.disturbances.items():
            exo[:, i, PLANT_INPUTS.index(name) - 2] = signal.sample(times)
        exo[:, i, 3:5] = loop.reference.sample(times)
        for name, signal in loop.excitation.items():
            exo[:, i, 5 + EXCITATION_INPUTS.index(name)] = signal.sample(times)

    # One product per run, F^T as a transposed view: numpy then takes its own loop (no BLAS),
    # so a run's numbers do not depend on how many runs share the product, nor on their order.
    F3 = np.stack([c.F for c in compiled])
    FT, S_mm, OUT_mm = ((F3[0].T, S, OUT) if R == 1 else
                        (F3.transpose(0, 2, 1), S[:, None, :], OUT[:, None, :]))
    q = np.array([c.q for c in compiled])
    hi = per_run(np.array([[c.v_max, c.v_max] for c in compiled]))
    lo = -hi
    q_k = per_run(q)
    quantised, noisy = compiled[0].quantised, compiled[0].structure()[2]
    offset = np.repeat((q / 2.0)[None], 4096, axis=0)  # (block, R, 3): half a count (+ noise)
    rngs = [np.random.default_rng(c.seed) for c in compiled]
    if not compiled[0].observer:  # derivative filter starts at rest on the first measurement
        meas0 = q * np.floor((Y[:, :3] + q / 2.0) / q) if quantised else Y[:, :3].copy()  # as per sample
        W[:, L.xc + 3:L.xc + 6] = meas0

    hold_below = per_run(np.array([lp.integrator_hold_below for lp in loops]))
    holding = bool(np.isfinite(hold_below).any())
    g_now, g_next = (per_run(W[:, L.g:L.g + 2]), per_run(W[:, L.out + L.nc:L.cmd]))
    q_e = q_k[..., 0]
    # motors cut: from this sample on, the amplifier outputs 0 V (per run; n = never)
    off_sample = per_run(np.array([n if not math.isfinite(lp.motors_off_at)
                                   else int(math.ceil(lp.motors_off_at / Ts - 1e-9)) for lp in loops]))
    cutting = bool((off_sample < n).any())

    kept = np.unique(np.r_[np.arange(0, n, record_every), n - 1])
    data = np.zeros((R, len(kept), L.width))  # per run contiguous
    slot_array = np.full(n, -1)
    slot_array[kept] = np.arange(len(kept))
    slot = slot_array.tolist()  # list indexing is cheaper than numpy's per sample
    stepper = _stepper(plants, INPUTS, Y, Ts)
    step_all = stepper.step
    limits = np.array([[lp.max_angle, lp.max_angle, np.inf, lp.max_rate, lp.max_rate, lp.max_rate]
                       for lp in loops])
    outcome = _Outcome(n, loops)
    add, divide, floor, matmul = np.add, np.divide, np.floor, np.matmul
    exo = exo[:, 0] if R == 1 else exo
    offset_k = offset[:, 0] if R == 1 else offset
    noise_row = offset_k[0]

    for k in range(n):
        if noisy and k % 4096 == 0:
            for i, c in enumerate(compiled):
                offset[:, i] = noise_block(rngs[i], c.noise_std) + q[i] / 2.0
        if k % check_every == 0 or k == n - 1:
            for bad in np.nonzero(~(np.abs(Y) <= limits).all(axis=1))[0].tolist():
                outcome.diverge(bad, k, times[k], Y[bad])
            if outcome.all_ended():
                break
        # sensor
        if quantised:
            if noisy:
                noise_row = offset_k[k % 4096]
            add(Y3, noise_row, out=C)
            divide(C, q_k, out=C)  # (np.floor_divide is one call, but 5x slower on many runs)
            floor(C, out=C)
        else:
            C[...] = Y3
        # observer or derivative filter, servo, compensation: one product; then the amplifier limit
        EXO[...] = exo[k]
        matmul(S_mm, FT, out=OUT_mm)
        if holding:  # the arm on its stop: the integrators keep their value
            on_stop = C[..., 0] * q_e <= hold_below
            g_next[...] = np.where(on_stop[..., None] if R > 1 else on_stop, g_now, g_next)
        XG[...] = XG_next
        clip(CMD, lo, hi, out=V)
        if cutting:
            V[...] = np.where((k >= off_sample)[..., None] if R > 1 else k >= off_sample, 0.0, V)
        j = slot[k]
        if j >= 0:
            data[:, j] = W
        if k == n - 1:
            break
        if step_all(k * Ts) >= 0:
            for i in range(R):
                if _failed(stepper, i):
                    outcome.fail(i, k + 1, f"plant error at t = {times[k]:.6g} s: "
                                 f"{_failure_message(stepper, plants[i], i)}")
            if outcome.all_ended():
                break

    results = []
    for i in range(R):
        rows, row_times = data[i], times[kept]
        valid = kept < outcome.ended[i]
        if outcome.status[i] == "diverged" and record_every == 1:
            # cut at the first sample out of range, as a check at every sample would
            out_of_range = ~(np.abs(rows[:, :6]) <= limits[i]).all(axis=1) & (kept <= outcome.ended[i])
            if out_of_range.any():
                cut = int(np.argmax(out_of_range))
                valid = np.arange(len(kept)) < cut
                outcome.message[i] = _diverged_message(row_times[cut], rows[cut], loops[i])
        m = int(valid.sum())  # the valid samples are a prefix
        results.append(Result(_signals(rows[:m], row_times[:m], compiled[i]), outcome.status[i],
                              outcome.message[i]))
    return results


class _Outcome:
    """Per run: the first sample that is no longer valid, the status and its message."""

    def __init__(self, n: int, loops: Sequence[Loop]) -> None:
        self.n, self.loops = n, loops
        self.ended = np.full(len(loops), n)
        self.status = ["ok"] * len(loops)
        self.message = [""] * len(loops)

    def diverge(self, i: int, k: int, t: float, y: np.ndarray) -> None:
        if self.ended[i] == self.n:
            self.ended[i], self.status[i] = k, "diverged"
            self.message[i] = _diverged_message(t, y, self.loops[i])

    def fail(self, i: int, k: int, message: str) -> None:
        if self.ended[i] == self.n:
            self.ended[i], self.status[i], self.message[i] = k, "error", message

    def all_ended(self) -> bool:
        return bool((self.ended < self.n).all())


def _diverged_message(t: float, y: np.ndarray, loop: Loop) -> str:
    return (f"diverged at t = {t:.6g} s: elevation {y[0]:.4g} rad, pitch {y[1]:.4g} rad "
            f"(limits |angle| <= {loop.max_angle:.4g} rad, |rate| <= {loop.max_rate:.4g} rad/s)")


def _failed(stepper: Any, i: int) -> bool:
    if isinstance(stepper, _PythonStepper):
        return i in stepper.failures
    return int(stepper.status(i)) > 1


def _failure_message(stepper: Any, plant: Plant, i: int) -> str:
    if isinstance(stepper, _PythonStepper):
        return stepper.failures[i]
    messages = getattr(plant, "messages", [])
    return " | ".join(messages[-3:]) or "the FMU returned an error status"


def _signals(rows: np.ndarray, times: np.ndarray, c: CompiledLoop) -> np.ndarray:
    """The recorded working rows as the columns of SIGNALS (one gather, then the derived ones)."""
    L = c.layout
    est = list(range(L.xc, L.xc + 7)) if c.observer else [L.one] * 7
    source = ([L.one, *range(L.y, L.y + 6), *range(L.counts, L.counts + 3), L.r, L.r + 1, *est,
               L.cmd, L.cmd + 1, L.one, L.cmd, L.cmd + 1, L.V, L.V + 1, L.dist, L.dist + 1, L.dist + 2,
               L.exc, L.exc + 1])
    out = rows[:, source]
    out[:, COLUMN["time"]] = times
    meas = slice(COLUMN["elevation_meas"], COLUMN["elevation_meas"] + 3)
    out[:, meas] *= c.q
    if c.observer:
        comp = c.compensation_gain * out[:, COLUMN["w_d_est"]]
    else:
        out[:, COLUMN["elevation_est"]:COLUMN["w_d_est"] + 1] = 0.0
        comp = np.zeros(len(rows))
    out[:, COLUMN["u_f"]] -= c.u0 + comp + out[:, COLUMN["V_f_exc"]]
    out[:, COLUMN["u_b"]] -= c.u0 + comp + out[:, COLUMN["V_b_exc"]]
    out[:, COLUMN["V_comp"]] = comp
    return out
