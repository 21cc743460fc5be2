"""Time signals (references, disturbances, voltage excitations) and the sensor block, discrete-time.

Every signal has `step(t) -> float` (value at the sample time `t`, s, called with increasing `t`),
a vectorised `sample(t_array) -> ndarray` giving the same values for the whole run at once
(so the master can precompute), `reset()` and `state` (an array; empty for a stateless signal).
The signals a reference can be made of also say, before the run, where their value changes
(`changes()`: the run's figures measure the response to each change, `heli3dof.sim.metrics`).
Values are in the unit of what they feed: rad for references, N m for disturbance torques, V for
voltage excitations.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence

import numpy as np

from ..errors import DesignError

#: The paper's disturbance: 100 g of clay at the body, m g L_a (N m).
CLAY_MASS = 0.1
CLAY_TORQUE = CLAY_MASS * 9.81 * 0.66
#: Encoder resolutions of the rig, counts per revolution: elevation, pitch, travel.
ENCODER_COUNTS = (4096, 4096, 8192)

_EMPTY = np.zeros(0)


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise DesignError(f"{name} must be a finite number, got {value!r}")
    return v


def _times(name: str, times: Sequence[float]) -> list[float]:
    ts = [_finite(name, t) for t in times]
    if any(b <= a for a, b in zip(ts, ts[1:], strict=False)):
        raise DesignError(f"{name} must be strictly increasing, got {ts}")
    return ts


class Signal:
    """Base of the time signals: a stateless function of time unless a subclass says otherwise."""

    def step(self, t: float) -> float:
        """Value at sample time t (s)."""
        raise NotImplementedError

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Values at all sample times `t` (increasing), as one array."""
        raise NotImplementedError

    def changes(self) -> list[tuple[float, float, float]] | None:
        """The changes of the value a run starting at t = 0 sees, known in advance: (start s, from,
        to) in time order, each a step or a monotone ramp between held levels; None when the
        signal cannot say (it is not a reference's kind: noise, gusts)."""
        return None

    def sampler(self) -> Callable[[np.ndarray], np.ndarray]:
        """A function that samples consecutive chunks of one time grid: called with `t[a:b]`,
        then `t[b:c]`, ..., it returns what `sample(t)` gives for them (the master's chunks).
        A stateless signal's `sample` already does; a signal with a recursion carries it over."""
        return self.sample

    def reset(self) -> None:
        """Back to the initial state (nothing for a stateless signal)."""

    @property
    def state(self) -> np.ndarray:
        """Internal state (empty for a stateless signal)."""
        return _EMPTY


class Constant(Signal):
    """A constant value."""

    def __init__(self, value: float = 0.0) -> None:
        self.value = _finite("value", value)

    def step(self, t: float) -> float:
        return self.value

    def sample(self, t: np.ndarray) -> np.ndarray:
        return np.full(np.shape(t), self.value)

    def changes(self) -> list[tuple[float, float, float]]:
        return []


class Steps(Signal):
    """Piecewise constant: `initial` before `times[0]`, then `values[i]` from `times[i]` on."""

    def __init__(self, times: Sequence[float], values: Sequence[float], initial: float = 0.0) -> None:
        self.times = _times("times", times)
        self.values = [_finite("values", v) for v in values]
        if len(self.values) != len(self.times):
            raise DesignError(f"values must have one entry per time ({len(self.times)}), "
                              f"got {len(self.values)}")
        self.initial = _finite("initial", initial)
        self._levels = [self.initial, *self.values]

    def step(self, t: float) -> float:
        return self._levels[bisect.bisect_right(self.times, t)]

    def sample(self, t: np.ndarray) -> np.ndarray:
        idx = np.searchsorted(np.asarray(self.times), np.asarray(t, dtype=float), side="right")
        return np.asarray(self._levels)[idx]

    def changes(self) -> list[tuple[float, float, float]]:
        """Every step to a new level (a step to the level it has is none)."""
        levels = self._levels
        return [(t, a, b) for t, a, b in zip(self.times, levels, levels[1:], strict=False) if a != b]


def step_signal(time: float, magnitude: float, initial: float = 0.0) -> Steps:
    """One step from `initial` to `magnitude` at `time` (s)."""
    return Steps([time], [magnitude], initial)


def clay_mass(time: float = 0.0, mass: float = CLAY_MASS, L_a: float = 0.66, g: float = 9.81) -> Steps:
    """The paper's disturbance: a mass (kg) put on the body at `time` (s), torque m g L_a (N m)."""
    return step_signal(time, mass * g * L_a)


class PiecewiseLinear(Signal):
    """Linear interpolation through (times, values), held constant outside them."""

    def __init__(self, times: Sequence[float], values: Sequence[float]) -> None:
        self.times = _times("times", times)
        self.values = [_finite("values", v) for v in values]
        if len(self.values) != len(self.times) or not self.times:
            raise DesignError(f"values must have one entry per time ({len(self.times)} >= 1), "
                              f"got {len(self.values)}")

    def step(self, t: float) -> float:
        ts, vs = self.times, self.values
        i = bisect.bisect_right(ts, t)
        if i == 0:
            return vs[0]
        if i == len(ts):
            return vs[-1]
        return vs[i - 1] + (vs[i] - vs[i - 1]) * (t - ts[i - 1]) / (ts[i] - ts[i - 1])

    def sample(self, t: np.ndarray) -> np.ndarray:
        return np.interp(np.asarray(t, dtype=float), self.times, self.values)

    def changes(self) -> list[tuple[float, float, float]]:
        """Each run of segments that move the same way without a hold in between: from its
        first point to its last."""
        out: list[tuple[float, float, float]] = []
        direction = 0.0
        for i in range(len(self.times) - 1):
            a, b = self.values[i], self.values[i + 1]
            d = math.copysign(1.0, b - a) if b != a else 0.0
            if d and d == direction:
                out[-1] = (out[-1][0], out[-1][1], b)
            elif d:
                out.append((self.times[i], a, b))
            direction = d
        return out


def ramp(start: float, stop: float, slope: float, initial: float = 0.0) -> PiecewiseLinear:
    """`initial` until `start`, then rising at `slope` (unit/s) until `stop`, then held."""
    if not stop > start:
        raise DesignError(f"ramp stop must be after start, got start={start}, stop={stop}")
    return PiecewiseLinear([start, stop], [initial, initial + slope * (stop - start)])


class Chirp(Signal):
    """A linear-frequency sine sweep: 0 outside [start, start + duration] (s), inside it
    `amplitude sin(2 pi (f0 tau + (f1 - f0) tau^2 / (2 duration)))`, `tau = t - start`: the
    frequency rises (or falls) linearly from `f0` to `f1` (Hz) over `duration`."""

    def __init__(self, amplitude: float, f0: float, f1: float, duration: float, start: float = 0.0) -> None:
        self.amplitude = _finite("amplitude", amplitude)
        self.f0 = _finite("f0", f0)
        self.f1 = _finite("f1", f1)
        self.duration = _finite("duration", duration)
        self.start = _finite("start", start)
        if not (self.f0 >= 0.0 and self.f1 > 0.0 and self.duration > 0.0):
            raise DesignError(f"chirp needs f0 >= 0 Hz, f1 > 0 Hz and duration > 0 s, got f0={f0!r}, "
                              f"f1={f1!r}, duration={duration!r}")
        self.stop = self.start + self.duration
        self._half_rate = 0.5 * (self.f1 - self.f0) / self.duration  # Hz/s, halved

    def step(self, t: float) -> float:
        if not self.start <= t <= self.stop:
            return 0.0
        tau = t - self.start
        return self.amplitude * math.sin(2.0 * math.pi * tau * (self.f0 + self._half_rate * tau))

    def sample(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape)
        on = (t >= self.start) & (t <= self.stop)
        tau = t[on] - self.start
        out[on] = self.amplitude * np.sin(2.0 * math.pi * tau * (self.f0 + self._half_rate * tau))
        return out


class PRBS(Signal):
    """A seeded pseudo-random binary sequence: 0 outside [start, start + duration) (s), inside it
    `+amplitude` or `-amplitude`, a new random sign every `bit_time` s (from
    `numpy.random.default_rng(seed)`); the sequence depends only on the seed."""

    def __init__(self, amplitude: float, bit_time: float, duration: float, start: float = 0.0,
                 seed: int | None = 0) -> None:
        self.amplitude = _finite("amplitude", amplitude)
        self.bit_time = _finite("bit_time", bit_time)
        self.duration = _finite("duration", duration)
        self.start = _finite("start", start)
        if not (self.bit_time > 0.0 and self.duration > 0.0):
            raise DesignError(f"prbs needs bit_time > 0 s and duration > 0 s, got bit_time={bit_time!r}, "
                              f"duration={duration!r}")
        self.stop = self.start + self.duration
        n = int(math.ceil(self.duration / self.bit_time)) + 1
        bits = np.random.default_rng(seed).integers(0, 2, n)
        self.levels = self.amplitude * (2.0 * bits - 1.0)
        self._levels = self.levels.tolist()

    def step(self, t: float) -> float:
        if not self.start <= t < self.stop:
            return 0.0
        return self._levels[int(math.floor((t - self.start) / self.bit_time))]

    def sample(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape)
        on = (t >= self.start) & (t < self.stop)
        out[on] = self.levels[np.floor((t[on] - self.start) / self.bit_time).astype(int)]
        return out


class RateLimited(Signal):
    """A target signal passed through a rate limiter (as the setpoint limiter of the Quanser rig).

    Discrete: `r[k] = r[k-1] + clip(target(t_k) - r[k-1], -rate dt, rate dt)`, `dt = t_k - t_{k-1}`,
    starting at `initial` (default: the target's first value). `rate` in unit/s.
    """

    def __init__(self, target: Signal, rate: float, initial: float | None = None) -> None:
        self.target = target
        self.rate = _finite("rate", rate)
        if not self.rate > 0.0:
            raise DesignError(f"rate must be > 0 (unit/s), got {rate!r}")
        self.initial = None if initial is None else _finite("initial", initial)
        self._state = np.zeros(2)  # [last value, last time]
        self.reset()

    def changes(self) -> list[tuple[float, float, float]] | None:
        """The target's changes, at the target's times (the limiter's ramp is the response the
        command asks for). The limiter starts at the target's value at t = 0 (or at `initial`: then
        a change at 0 to it), so a change the target has completed by then is none."""
        target = self.target.changes()
        if target is None:
            return None
        first = float(self.target.sample(np.zeros(1))[0])
        kept = [c for c in target if c[0] > 0.0 or c[2] != first]
        if self.initial is None or self.initial == first:
            return kept
        return [(0.0, self.initial, first), *kept]

    def reset(self) -> None:
        self.target.reset()
        self._started = False
        self._value = 0.0 if self.initial is None else self.initial
        self._t = 0.0

    @property
    def state(self) -> np.ndarray:
        self._state[0], self._state[1] = self._value, self._t
        return self._state

    def step(self, t: float) -> float:
        goal = self.target.step(t)
        if not self._started:
            self._started = True
            self._value = goal if self.initial is None else self.initial
        else:
            dv = self.rate * (t - self._t)
            self._value += min(max(goal - self._value, -dv), dv)
        self._t = t
        return self._value

    def sample(self, t: np.ndarray) -> np.ndarray:
        """The same recursion over the whole time grid (independent of the block's own state)."""
        t = np.asarray(t, dtype=float)
        goal = self.target.sample(t)
        out = np.empty_like(goal)
        if out.size == 0:
            return out
        value = float(goal[0]) if self.initial is None else self.initial
        out[0] = value
        rate = self.rate
        dts = np.diff(t).tolist()
        for k, (g, dt) in enumerate(zip(goal[1:].tolist(), dts, strict=True), start=1):
            dv = rate * dt
            value += min(max(g - value, -dv), dv)
            out[k] = value
        return out

    def sampler(self) -> Callable[[np.ndarray], np.ndarray]:
        """Chunks of `sample`'s recursion: the last value and time carry over to the next chunk."""
        target = self.target.sampler()
        carry: list[float] = []  # [value, time] after the first chunk

        def chunk(t: np.ndarray) -> np.ndarray:
            t = np.asarray(t, dtype=float)
            goal = target(t)
            out = np.empty_like(goal)
            if not goal.size:
                return out
            start = 0
            if not carry:  # the grid's first sample starts the recursion, as in `sample`
                out[0] = float(goal[0]) if self.initial is None else self.initial
                carry[:] = [float(out[0]), float(t[0])]
                start = 1
            value, last, rate = carry[0], carry[1], self.rate
            for k, (g, tk) in enumerate(zip(goal[start:].tolist(), t[start:].tolist(), strict=True),
                                        start=start):
                dv = rate * (tk - last)
                value += min(max(g - value, -dv), dv)
                out[k], last = value, tk
            carry[:] = [value, last]
            return out

        return chunk


class Gusts(Signal):
    """Random wind gusts, seeded: "1 - cos" bumps on top of a `mean` value (N m).

    Gusts start at the times of a Poisson process of `rate` gusts/s on [0, t_end); each has a
    peak drawn uniformly in [0, `amplitude`] and a length uniformly in [0.5, 1.5] x `duration` s:
    `w(t) = mean + sum_i a_i (1 - cos(2 pi (t - t_i) / d_i)) / 2` over the gusts active at t.
    The profile depends only on the seed.
    """

    def __init__(self, amplitude: float, duration: float, rate: float, t_end: float,
                 seed: int | None = 0, mean: float = 0.0) -> None:
        self.amplitude = _finite("amplitude", amplitude)
        self.duration = _finite("duration", duration)
        self.rate = _finite("rate", rate)
        self.mean = _finite("mean", mean)
        if not (self.duration > 0.0 and self.rate > 0.0):
            raise DesignError(f"gust duration and rate must be > 0, got {duration!r}, {rate!r}")
        rng = np.random.default_rng(seed)
        n_max = int(self.rate * t_end + 10.0 * math.sqrt(self.rate * t_end + 1.0) + 10.0)
        starts = np.cumsum(rng.exponential(1.0 / self.rate, n_max))
        keep = starts < t_end
        self.starts = starts[keep]
        self.peaks = rng.uniform(0.0, self.amplitude, n_max)[keep]
        self.lengths = rng.uniform(0.5, 1.5, n_max)[keep] * self.duration
        self._starts = self.starts.tolist()
        self._gusts = list(zip(self._starts, self.peaks.tolist(), self.lengths.tolist(), strict=True))
        self._longest = float(self.lengths.max()) if self.lengths.size else 0.0

    def step(self, t: float) -> float:
        w = self.mean
        i = bisect.bisect_right(self._starts, t)
        j = bisect.bisect_left(self._starts, t - self._longest)
        for t0, a, d in self._gusts[j:i]:
            if t - t0 < d:
                w += 0.5 * a * (1.0 - math.cos(2.0 * math.pi * (t - t0) / d))
        return w

    def sample(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        w = np.full(t.shape, self.mean)
        if not t.size:
            return w
        # only the gusts that overlap t (a chunk of a long run meets a few of many)
        first = bisect.bisect_left(self._starts, float(t[0]) - self._longest)
        last = bisect.bisect_right(self._starts, float(t[-1]))
        for t0, a, d in self._gusts[first:last]:
            lo, hi = np.searchsorted(t, [t0, t0 + d], side="left")
            s = t[lo:hi] - t0
            w[lo:hi] += 0.5 * a * (1.0 - np.cos(2.0 * math.pi * s / d))
        return w


class Sum(Signal):
    """The sum of several signals (several disturbances or excitations on one input)."""

    def __init__(self, parts: Sequence[Signal]) -> None:
        self.parts = list(parts)

    def step(self, t: float) -> float:
        return sum((p.step(t) for p in self.parts), 0.0)

    def sample(self, t: np.ndarray) -> np.ndarray:
        out = np.zeros(np.shape(t))
        for p in self.parts:
            out = out + p.sample(t)
        return out

    def sampler(self) -> Callable[[np.ndarray], np.ndarray]:
        """`sample` chunk by chunk (see `Signal.sampler`)."""
        parts = [p.sampler() for p in self.parts]

        def chunk(t: np.ndarray) -> np.ndarray:
            out = np.zeros(np.shape(t))
            for part in parts:
                out = out + part(t)
            return out

        return chunk

    def reset(self) -> None:
        for p in self.parts:
            p.reset()

    @property
    def state(self) -> np.ndarray:
        return np.concatenate([np.zeros(0), *(p.state for p in self.parts)])


class Reference:
    """The servo's references `r = [r_eps, r_lam]` (rad) from two signals."""

    def __init__(self, elevation: Signal | None = None, travel: Signal | None = None) -> None:
        self.elevation = elevation if elevation is not None else Constant(0.0)
        self.travel = travel if travel is not None else Constant(0.0)
        self._r = np.zeros(2)

    def reset(self) -> None:
        self.elevation.reset()
        self.travel.reset()

    @property
    def state(self) -> np.ndarray:
        return np.concatenate([self.elevation.state, self.travel.state])

    def step(self, t: float) -> np.ndarray:
        """r at t (s), in a reused 2-array (copy it to keep it)."""
        r = self._r
        r[0] = self.elevation.step(t)
        r[1] = self.travel.step(t)
        return r

    def sample(self, t: np.ndarray) -> np.ndarray:
        """r at all times, shape (len(t), 2)."""
        return np.column_stack([self.elevation.sample(t), self.travel.sample(t)])

    def sampler(self) -> Callable[[np.ndarray], np.ndarray]:
        """`sample` chunk by chunk (see `Signal.sampler`)."""
        elevation, travel = self.elevation.sampler(), self.travel.sampler()
        return lambda t: np.column_stack([elevation(t), travel(t)])


class Sensor:
    """Encoders of the three angles: optional seeded Gaussian noise, then quantisation.

    Each angle (rad) becomes `q * round(angle / q)` with `q = 2 pi / counts` (an encoder whose
    edges sit half a count off the zero; no bias). With `noise_std` (rad per angle) the noise is
    added before quantising, drawn from `numpy.random.default_rng(seed)` in blocks; `reset()`
    restarts the stream, so a run after reset repeats. `counts=None` turns quantisation off.
    """

    _BLOCK = 4096

    def __init__(self, counts: Sequence[int] | None = ENCODER_COUNTS,
                 noise_std: Sequence[float] | None = None, seed: int | None = 0) -> None:
        self.q: tuple[float, ...]
        if counts is None:
            self.q = (0.0, 0.0, 0.0)
        else:
            if len(counts) != 3 or any(int(c) != c or c <= 0 for c in counts):
                raise DesignError(f"encoder counts must be 3 positive integers per revolution, "
                                  f"got {counts!r}")
            self.q = tuple(2.0 * math.pi / int(c) for c in counts)
        std = (0.0, 0.0, 0.0) if noise_std is None else tuple(float(s) for s in noise_std)
        if len(std) != 3 or not all(math.isfinite(s) and s >= 0.0 for s in std):
            raise DesignError(f"noise_std must be 3 numbers >= 0 (rad), got {noise_std!r}")
        self.noise_std = std
        self.seed = seed
        self._noisy = any(s > 0.0 for s in std)
        self._y = np.zeros(3)
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._noise: list[list[float]] = []
        self._i = self._BLOCK

    @property
    def state(self) -> np.ndarray:
        return _EMPTY

    def _next_noise(self) -> list[float]:
        if self._i >= self._BLOCK:
            self._noise = (self._rng.standard_normal((self._BLOCK, 3)) * self.noise_std).tolist()
            self._i = 0
        n = self._noise[self._i]
        self._i += 1
        return n

    def step(self, angles: np.ndarray) -> np.ndarray:
        """Measured [eps, rho, lam] (rad) of the true angles, in a reused 3-array."""
        y = self._y
        a0, a1, a2 = float(angles[0]), float(angles[1]), float(angles[2])
        if self._noisy:
            n = self._next_noise()
            a0, a1, a2 = a0 + n[0], a1 + n[1], a2 + n[2]
        q0, q1, q2 = self.q
        y[0] = q0 * math.floor(a0 / q0 + 0.5) if q0 else a0
        y[1] = q1 * math.floor(a1 / q1 + 0.5) if q1 else a1
        y[2] = q2 * math.floor(a2 / q2 + 0.5) if q2 else a2
        return y


def quantise(angles: np.ndarray, counts: Sequence[int] = ENCODER_COUNTS) -> np.ndarray:
    """Vectorised encoder quantisation of angles (..., 3) in rad, as `Sensor` without noise."""
    q = 2.0 * math.pi / np.asarray(counts, dtype=float)
    return q * np.floor(np.asarray(angles, dtype=float) / q + 0.5)
