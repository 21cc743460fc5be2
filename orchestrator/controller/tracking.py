"""The tracking servo's plan: a smooth trajectory from the reference commands, planned before the
run within the amplifier and pitch limits, and the model inverse along it as feedforward.

Commands (`Command`): per axis (elevation, travel) an initial value and `Move`s, each taking the
command to a target at a time, as a step (duration 0) or a ramp. `plan` turns each move into a
blended move of the trajectory (`heli3dof.controller.profiles`): the command change convolved
with a smooth kernel of width `blend`, four times continuously differentiable, so that the
plant's inverse (`heli3dof.controller.flatness`) along it is continuous. Each blend is as short
as the limits allow, found by bisection on the inverse itself:

- pitch within +-pitch_limit (it bounds the travel acceleration, about 0.64 tan(rho) rad/s^2);
- both motor voltages within +-(V_max - voltage_margin) (it bounds the elevation acceleration;
  the margin is left to the feedback);
- elevation at least `stop_margin` inside its stops.

Moves are planned in the order of their command times (elevation first at equal times), each
against everything planned before it; the trajectory is the sum of them. A move starts at its
command time if the sum stays within the limits, else later: at the end of one of the moves
before it, whichever start ends it first (at the end of all of them everything rests, so some
start always works). A new command before the last move ended is thus superposed on it (a
reversal can start at once) or waits for it.

The `Trajectory` evaluates, vectorised over any array of times, the planned state `x_ref`, the
references the integrators track `r = [eps_ref, lam_ref]` and the feedforward `u_ff` (V about
the design hover voltage u0). Its storage grows with the number of moves only (piecewise
polynomials); a chunk of times evaluates to the same bits as the whole grid.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..errors import DesignError
from ..model.params import ParameterSet, hover_voltage
from .discrete import DEFAULT_SAMPLE_TIME, check_sample_time
from .flatness import gravity_torque, inverse
from .profiles import DEGREE, pieces

if TYPE_CHECKING:  # scipy.interpolate is imported where a plan is made (`heli3dof run` stays light)
    from scipy.interpolate import PPoly

AXES = ("elevation", "travel")
#: Defaults of the limits: pitch (rad), voltage margin (V), distance from the elevation stops (rad).
DEFAULT_PITCH_LIMIT = 0.5
DEFAULT_VOLTAGE_MARGIN = 10.0
DEFAULT_STOP_MARGIN = 0.05
#: The planner keeps the limits with this relative safety (its check grid is finite).
SAFETY = 1e-3
#: Shortest blend, in sample times (the feedforward is held over a sample).
MIN_BLEND_SAMPLES = 50
#: Longest blend the search tries, s.
MAX_BLEND = 1e4
#: Relative tolerance of the shortest blend.
BLEND_TOLERANCE = 1e-3
#: Check points per polynomial piece of a move.
CHECK_POINTS = 256
#: At most this many start times are tried for a move (its command time and ends of earlier moves).
MAX_STARTS = 8
#: The time signals of a trajectory (`Trajectory.sample` columns), with their units.
SIGNALS: dict[str, str] = {
    "r_eps": "rad", "r_rho": "rad", "r_lam": "rad",
    "r_eps_dot": "rad/s", "r_rho_dot": "rad/s", "r_lam_dot": "rad/s",
    "u_ff_f": "V", "u_ff_b": "V",
}


def _finite(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DesignError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise DesignError(f"{name} must be a finite number, got {value!r}")
    return v


@dataclass(frozen=True)
class Move:
    """The command goes to `target` (rad) from `time` (s) on: at once (`duration` 0) or along a
    ramp of `duration` s from the value it has then."""

    time: float
    target: float
    duration: float = 0.0

    def __post_init__(self) -> None:
        if _finite("move time", self.time) < 0.0:
            raise DesignError(f"move time must be >= 0 s, got {self.time!r}")
        _finite("move target", self.target)
        if not _finite("move duration", self.duration) >= 0.0:
            raise DesignError(f"move duration must be >= 0 s, got {self.duration!r}")


@dataclass(frozen=True)
class Command:
    """A reference command of one axis: `initial` (rad) and its `moves` (times non-decreasing).

    Moves superpose: each adds `target - (the previous target)` along its own ramp, so a move
    that starts before the previous one ended takes over from where that one heads."""

    initial: float = 0.0
    moves: tuple[Move, ...] = ()

    def __post_init__(self) -> None:
        _finite("initial", self.initial)
        times = [m.time for m in self.moves]
        if any(b < a for a, b in zip(times, times[1:], strict=False)):
            raise DesignError(f"move times must be non-decreasing, got {times}")

    @classmethod
    def constant(cls, value: float) -> Command:
        """A constant command."""
        return cls(float(value))

    @classmethod
    def steps(cls, times: Sequence[float], values: Sequence[float], initial: float = 0.0) -> Command:
        """`initial` before `times[0]`, then `values[i]` from `times[i]` on (times increasing)."""
        if len(times) != len(values):
            raise DesignError(f"steps need one value per time, got {len(times)} times and "
                              f"{len(values)} values")
        ts = [_finite("step time", t) for t in times]
        if any(b <= a for a, b in zip(ts, ts[1:], strict=False)):
            raise DesignError(f"step times must be strictly increasing, got {ts}")
        return cls(initial, tuple(Move(t, v) for t, v in zip(ts, values, strict=True)))

    @classmethod
    def ramp(cls, start: float, stop: float, slope: float, initial: float = 0.0) -> Command:
        """`initial` until `start`, then rising at `slope` (rad/s) until `stop` (s), then held."""
        if not _finite("ramp stop", stop) > _finite("ramp start", start):
            raise DesignError(f"ramp stop must be after start, got start={start!r}, stop={stop!r}")
        return cls(initial, (Move(start, initial + _finite("slope", slope) * (stop - start), stop - start),))

    def rate_limited(self, rate: float) -> Command:
        """The command through a rate limiter of `rate` rad/s (continuous time): each move goes
        from where the limited command is at its time to its target, over its duration or longer
        as the rate needs; a move still running at the next move's time ends there."""
        if not _finite("rate", rate) > 0.0:
            raise DesignError(f"rate must be > 0 rad/s, got {rate!r}")
        out: list[Move] = []
        value = self.initial
        for m in self.moves:
            if out:
                last = out[-1]
                if m.time < last.time + last.duration:  # still moving: cut it where it is
                    start = out[-2].target if len(out) > 1 else self.initial
                    reached = start + (last.target - start) * (m.time - last.time) / last.duration
                    out[-1] = Move(last.time, reached, m.time - last.time)
                value = out[-1].target
            out.append(Move(m.time, m.target, max(m.duration, abs(m.target - value) / rate)))
        return Command(self.initial, tuple(out))

    def value(self, t: np.ndarray) -> np.ndarray:
        """The command at times t (s), rad."""
        t = np.asarray(t, dtype=float)
        out = np.full(t.shape, self.initial)
        previous = self.initial
        for m in self.moves:
            h = m.target - previous
            if m.duration > 0.0:
                out = out + h * np.clip((t - m.time) / m.duration, 0.0, 1.0)
            else:
                out = out + np.where(t >= m.time, h, 0.0)
            previous = m.target
        return out


@dataclass(frozen=True)
class PlannedMove:
    """A move of the trajectory: `height` (rad) on `axis`, from `start` (s) along the command's
    ramp of `ramp` s blended over `blend` s; the command that asked for it came at `command_time`."""

    axis: str
    command_time: float
    start: float
    height: float
    ramp: float
    blend: float

    @property
    def end(self) -> float:
        """When the axis comes to rest (or, for a ramp, reaches the held value), s."""
        return self.start + self.ramp + self.blend


@dataclass(frozen=True)
class Limits:
    """What the plan keeps to: |pitch| <= pitch (rad), |V_f|, |V_b| <= voltage (V, absolute),
    elevation within [eps_low, eps_high] (rad)."""

    pitch: float
    voltage: float
    eps_low: float
    eps_high: float


@dataclass
class _Segment:
    """A move's contribution to its axis: 0 before `breaks[0]`, the polynomial pieces between the
    breakpoints, `move.height` after the last one."""

    move: PlannedMove
    breaks: np.ndarray = field(repr=False)  # absolute breakpoints, s
    coeffs: list[np.ndarray] = field(repr=False)  # per piece, lowest power first, in t - breakpoint
    poly: PPoly = field(init=False, repr=False)

    def __post_init__(self) -> None:
        c = np.zeros((DEGREE + 1, len(self.coeffs) + 2))
        for j, cj in enumerate(self.coeffs, start=1):
            c[DEGREE + 1 - len(cj):, j] = cj[::-1]
        c[DEGREE, -1] = self.move.height
        x = np.concatenate([[self.breaks[0] - 1.0], self.breaks, [self.breaks[-1] + 1.0]])
        from scipy.interpolate import PPoly

        self.poly = PPoly(c, x)


def _blend_segment(move: PlannedMove) -> _Segment:
    rel, coeffs = pieces(move.ramp, move.blend)
    return _Segment(move, move.start + rel, [move.height * c for c in coeffs])


def _taylor_shift(c: np.ndarray, d: float) -> np.ndarray:
    """Coefficients (lowest first) of p(w + d)."""
    return np.polynomial.polynomial.Polynomial(c)(np.polynomial.polynomial.Polynomial([d, 1.0])).coef


def _merge(initial: float, segments: list[_Segment]) -> PPoly:
    """One piecewise polynomial of `initial` plus all segments of an axis."""
    from scipy.interpolate import PPoly

    if not segments:
        return PPoly(np.array([[initial]]), np.array([0.0, 1.0]))
    b = np.unique(np.concatenate([s.breaks for s in segments]))
    m = len(b) - 1  # intervals between breakpoints; plus one before and one after
    c = np.zeros((DEGREE + 1, m + 2))  # lowest power first here, flipped at the end
    level = np.zeros(m + 2)  # heights of the moves that ended, as a difference array
    level[0] = initial
    for s in segments:
        level[1 + int(np.searchsorted(b, s.breaks[-1]))] += s.move.height
        for k, ck in enumerate(s.coeffs):
            lo, hi = np.searchsorted(b, [s.breaks[k], s.breaks[k + 1]])
            for j in range(int(lo), int(hi)):
                shifted = _taylor_shift(ck, float(b[j] - s.breaks[k]))
                c[:len(shifted), 1 + j] += shifted
    c[0, :] += np.cumsum(level)
    x = np.concatenate([[b[0] - 1.0], b, [b[-1] + 1.0]])
    return PPoly(c[::-1].copy(), x)


def _derivatives(poly: PPoly, t: np.ndarray) -> np.ndarray:
    """The piecewise polynomial and its first four derivatives at times t, (5, n): one interval
    search and one Horner pass with the derivatives alongside (five `PPoly` calls cost ten
    times more); pointwise, so any chunk of t gives the same bits. Outside the breakpoints the
    first and last pieces (constants here) extend."""
    x, c = poly.x, poly.c
    i = np.clip(np.searchsorted(x, t, side="right") - 1, 0, c.shape[1] - 1)
    w = t - x[i]
    cc = c[:, i]
    d = np.zeros((5, t.size))
    d[0] = cc[0]
    for k in range(1, c.shape[0]):
        for j in range(min(k, 4), 0, -1):
            d[j] *= w
            d[j] += d[j - 1]
        d[0] *= w
        d[0] += cc[k]
    d[2] *= 2.0
    d[3] *= 6.0
    d[4] *= 24.0
    return d


class Trajectory:
    """The planned trajectory and its feedforward (see the module docstring).

    `lead` (s): the feedforward at t is the inverse at t + lead (the sample's half hold time
    plus the motor lag tau_m of the design set), so that the voltage held over [t, t + Ts]
    matches the plan to second order."""

    def __init__(self, params: Mapping[str, float], elevation: Command, travel: Command,
                 segments: list[_Segment], start: tuple[float, float], limits: Limits,
                 sample_time: float, lead: float) -> None:
        self.params = dict(params)
        self.commands = {"elevation": elevation, "travel": travel}
        self.moves = tuple(s.move for s in segments)
        self.start = start
        self.limits = limits
        self.sample_time = sample_time
        self.lead = lead
        self.u0 = hover_voltage(params)
        self._eps = _merge(start[0], [s for s in segments if s.move.axis == "elevation"])
        self._lam = _merge(start[1], [s for s in segments if s.move.axis == "travel"])
        spans = sorted((s.move.start, s.move.end) for s in segments)
        merged: list[list[float]] = []
        for a, e in spans:
            if merged and a <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], e)
            else:
                merged.append([a, e])
        self._bounds = np.array([v for span in merged for v in span])  # motion: [start, end] pairs
        rest_t = np.concatenate([[self._bounds[0] - 1.0] if merged else [0.0], self._bounds[1::2]])
        eps_rest, lam_rest = self._eps(rest_t), self._lam(rest_t)
        self._rest = np.column_stack([eps_rest, lam_rest])  # [eps, lam] per rest interval
        zeros = np.zeros((4, len(rest_t)))
        inv = inverse(self.params, np.vstack([eps_rest, zeros]), np.vstack([lam_rest, zeros]))
        self._rest_v = np.column_stack([inv.V_f, inv.V_b])

    @property
    def end(self) -> float:
        """When the last move is over, s (0 without moves)."""
        return float(self._bounds[-1]) if self._bounds.size else 0.0

    def flat(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Elevation and travel with their first four derivatives at times t: two (5, n) arrays
        (rad, rad/s, ...)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return _derivatives(self._eps, t), _derivatives(self._lam, t)

    def _evaluate(self, t: np.ndarray, lead: float) -> np.ndarray:
        """x_ref at times t and the inverse's voltages at t + lead: (n, 8). Times outside every
        move take their rest interval's values; the others are evaluated in one pass (without
        masks when a chunk is all moving, the common case during a move)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        n = t.size
        out = np.zeros((n, 8))
        if n == 0:
            return out
        ends = np.searchsorted(self._bounds, [t.min(), t.max() + lead], side="right")
        if ends[0] == ends[1] and ends[0] % 2 == 0:  # all in one rest interval: one row
            j = ends[0] // 2
            out[:, 0], out[:, 2], out[:, 6:] = self._rest[j, 0], self._rest[j, 1], self._rest_v[j]
            return out
        both = np.concatenate([t, t + lead])
        i = np.searchsorted(self._bounds, both, side="right")
        moving = i % 2 == 1
        if not moving.all():
            rest = i // 2  # the rest interval at or before each time
            out[:, 0], out[:, 2] = self._rest[rest[:n], 0], self._rest[rest[:n], 1]
            out[:, 6:] = self._rest_v[rest[n:]]
        if not moving.any():
            return out
        every = bool(moving.all())
        e, m = self.flat(both if every else both[moving])
        inv = inverse(self.params, e, m)
        k = n if every else int(np.count_nonzero(moving[:n]))
        cols = np.stack([e[0, :k], inv.rho[:k], m[0, :k], e[1, :k], inv.rho_dot[:k], m[1, :k]], axis=1)
        volts = np.stack([inv.V_f[k:], inv.V_b[k:]], axis=1)
        if every:
            out[:, :6], out[:, 6:] = cols, volts
        else:
            out[moving[:n], :6] = cols
            out[moving[n:], 6:] = volts
        return out

    def state(self, t: np.ndarray) -> np.ndarray:
        """The planned state x_ref = [eps, rho, lam, eps_dot, rho_dot, lam_dot] at times t (s):
        shape (n, 6), rad and rad/s."""
        return self._evaluate(t, 0.0)[:, :6]

    def voltages(self, t: np.ndarray) -> np.ndarray:
        """The inverse's motor voltages [V_f, V_b] at times t (s), absolute V: shape (n, 2)."""
        return self._evaluate(t, 0.0)[:, 6:]

    def feedforward(self, t: np.ndarray) -> np.ndarray:
        """u_ff at sample times t (s): the voltages to hold over [t, t + Ts] about the design
        hover voltage u0, V, shape (n, 2) (the inverse at t + lead, minus u0)."""
        return self._evaluate(t, self.lead)[:, 6:] - self.u0

    def reference(self, t: np.ndarray) -> np.ndarray:
        """The references the integrators track, [eps_ref, lam_ref] (rad) at times t: (n, 2)."""
        x = self.state(t)
        return x[:, [0, 2]]

    def command(self, t: np.ndarray) -> np.ndarray:
        """The commands as given (before any rounding to the grid), [elevation, travel] (rad) at
        times t: (n, 2)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return np.column_stack([self.commands["elevation"].value(t), self.commands["travel"].value(t)])

    def sample(self, t: np.ndarray) -> np.ndarray:
        """All time signals at sample times t (s), columns as SIGNALS: x_ref (6) then u_ff (2)."""
        out = self._evaluate(t, self.lead)
        out[:, 6:] -= self.u0
        return out


@dataclass
class _Planner:
    params: Mapping[str, float]
    limits: Limits
    min_blend: float
    start: tuple[float, float]
    segments: list[_Segment] = field(default_factory=list)

    def _check_times(self, a: float, e: float, candidate: _Segment) -> np.ndarray:
        """Check points in [a, e]: dense on the polynomial pieces of every move there."""
        pts = [np.array([a, e])]
        for s in [*self.segments, candidate]:
            if s.breaks[-1] < a or s.breaks[0] > e:
                continue
            for k, ck in enumerate(s.coeffs):
                n = CHECK_POINTS if len(ck) > 2 else 4
                pts.append(np.linspace(s.breaks[k], s.breaks[k + 1], n))
        t = np.unique(np.concatenate(pts))
        return t[(t >= a) & (t <= e)]

    def _axis(self, axis: str, t: np.ndarray, extra: _Segment | None) -> np.ndarray:
        """The axis and its derivatives (5, n) at times t with a candidate segment added."""
        out = np.zeros((5, t.size))
        out[0] = self.start[AXES.index(axis)]
        for s in self.segments + ([extra] if extra is not None else []):
            if s.move.axis != axis:
                continue
            if s.breaks[-1] <= t[0]:
                out[0] += s.move.height
            elif s.breaks[0] <= t[-1]:
                out += _derivatives(s.poly, t)
        return out

    def feasible(self, seg: _Segment) -> bool:
        """Whether the plan with this segment added keeps the limits."""
        last = max([s.breaks[-1] for s in self.segments] + [seg.breaks[-1]])
        t = self._check_times(seg.move.start, last, seg)
        eps = self._axis("elevation", t, seg)
        lam = self._axis("travel", t, seg)
        return usage(self.params, self.limits, eps, lam) <= 1.0 - SAFETY

    def fastest(self, axis: str, command_time: float, start: float, height: float, ramp: float,
                longest: float) -> _Segment | None:
        """The move from `start` with the shortest blend (up to `longest` s) that keeps the
        limits: doubling from the shortest blend until one does, then bisection."""
        def make(blend: float) -> _Segment:
            return _blend_segment(PlannedMove(axis, command_time, start, height, ramp, blend))

        lo = self.min_blend
        if self.feasible(seg := make(lo)):
            return seg
        hi = 2.0 * lo
        while not self.feasible(seg := make(hi)):
            lo, hi = hi, 2.0 * hi
            if lo >= longest:
                return None
        while hi / lo > 1.0 + BLEND_TOLERANCE:
            mid = math.sqrt(lo * hi)
            if self.feasible(trial := make(mid)):
                hi, seg = mid, trial
            else:
                lo = mid
        return seg

    def add(self, axis: str, command_time: float, height: float, ramp: float) -> None:
        """Plan one move (see the module docstring) and add it: first starting when all moves
        before it are over (which always works), then at its command time and at the ends of
        the moves running then, each only if it can end earlier."""
        ends = sorted({s.move.end for s in self.segments if s.move.end > command_time})
        starts = [ends[-1]] if ends else []
        starts += [command_time, *ends[:MAX_STARTS - 2]]
        best: _Segment | None = None
        for start in dict.fromkeys(starts):
            longest = MAX_BLEND if best is None else best.move.end - start - ramp
            if longest <= self.min_blend:
                continue
            seg = self.fastest(axis, command_time, start, height, ramp, longest)
            if seg is not None and (best is None or seg.move.end < best.move.end):
                best = seg
        if best is None:
            raise DesignError(
                f"the {axis} move of {height:+.6g} rad (ramp {ramp:.6g} s) commanded at {command_time:.6g} s "
                f"cannot be planned within the limits (pitch {self.limits.pitch:.6g} rad, voltages "
                f"{self.limits.voltage:.6g} V, elevation in [{self.limits.eps_low:.6g}, "
                f"{self.limits.eps_high:.6g}] rad) with any blend up to {MAX_BLEND:g} s: a ramp too steep "
                "for the friction, or limits that leave no room")
        self.segments.append(best)


def usage(params: Mapping[str, float], limits: Limits, eps: np.ndarray, lam: np.ndarray) -> float:
    """Largest use of a limit (1 = at the limit) along the flat outputs eps, lam ((5, n) arrays)."""
    inv = inverse(params, eps, lam)
    mid, half = 0.5 * (limits.eps_low + limits.eps_high), 0.5 * (limits.eps_high - limits.eps_low)
    worst = max(float(np.max(np.abs(inv.rho))) / limits.pitch,
                float(np.max(np.maximum(np.abs(inv.V_f), np.abs(inv.V_b)))) / limits.voltage,
                float(np.max(np.abs(eps[0] - mid))) / half)
    return worst if math.isfinite(worst) else math.inf


def plan(params: ParameterSet | Mapping[str, float], elevation: Command, travel: Command, stop_time: float,
         pitch_limit: float = DEFAULT_PITCH_LIMIT, voltage_margin: float = DEFAULT_VOLTAGE_MARGIN,
         stop_margin: float = DEFAULT_STOP_MARGIN, sample_time: float = DEFAULT_SAMPLE_TIME,
         start: tuple[float, float] | None = None, grid: tuple[float, float] | None = None) -> Trajectory:
    """Plan the trajectory for the commands of elevation and travel (rad) up to `stop_time` (s).

    `params`: the design parameter set (a `ParameterSet` or a mapping with all plant
    parameters). `pitch_limit` (rad, 0 < it < the pitch stops), `voltage_margin` (V: the plan's
    voltages stay within V_max - margin), `stop_margin` (rad from the elevation stops).
    `start`: the trajectory's initial (eps, lam), default the set's eps0, lambda0 (the plant's
    initial angles); a command whose initial value differs is reached by a move at t = 0.
    `grid`: encoder quanta (rad) of elevation and travel, or None: every target is rounded to
    the nearest multiple, a code value of the encoder, so that the integrators can come to rest
    (a quantised loop with integral action dithers between the two codes around a target
    between them). Commands after `stop_time` are left out. DesignError for a request the plant
    cannot do.
    """
    p = dict(params.values) if isinstance(params, ParameterSet) else dict(params)
    ts = check_sample_time(sample_time)
    t_end = _finite("stop_time", stop_time)
    if not t_end > 0.0:
        raise DesignError(f"stop_time must be > 0 s, got {stop_time!r}")
    limits = _limits(p, pitch_limit, voltage_margin, stop_margin)
    if not gravity_torque(p) > 0.0:
        raise DesignError(
            f"the planner needs a body heavier than its counterweight: g((M_f+M_b) L_a - M_w L_w) = "
            f"{gravity_torque(p):.4g} N m is not > 0 (hover with downward thrust cannot pitch to travel)")
    s0 = (float(p["eps0"]), float(p["lambda0"])) if start is None else (
        _finite("start elevation", start[0]), _finite("start travel", start[1]))
    limits = Limits(limits.pitch, limits.voltage, min(limits.eps_low, s0[0]), max(limits.eps_high, s0[0]))
    given = (elevation, travel)
    if grid is not None:
        elevation, travel = (_snap(c, _finite("grid", q)) for c, q in zip(given, grid, strict=True))
    events: list[tuple[float, int, float, float]] = []  # (time, axis, height, ramp)
    for axis, cmd in enumerate((elevation, travel)):
        previous = s0[axis]
        if cmd.initial != previous:
            events.append((0.0, axis, cmd.initial - previous, 0.0))
        previous = cmd.initial
        for m in cmd.moves:
            if m.time > t_end:
                break
            if axis == 0:
                _check_elevation(m, limits, stop_margin)
            if m.target != previous:
                events.append((m.time, axis, m.target - previous, m.duration))
            previous = m.target
    if elevation.initial != s0[0]:
        _check_elevation(Move(0.0, elevation.initial), limits, stop_margin)
    _check_hover(p, limits, [s0[0], elevation.initial, *(m.target for m in elevation.moves)])
    planner = _Planner(p, limits, MIN_BLEND_SAMPLES * ts, s0)
    for time, axis, height, ramp in sorted(events, key=lambda e: (e[0], e[1])):
        planner.add(AXES[axis], time, height, ramp)
    lead = 0.5 * ts + float(p.get("tau_m", 0.0))
    return Trajectory(p, *given, planner.segments, s0, limits, ts, lead)


def _snap(cmd: Command, q: float) -> Command:
    """The command with every value rounded to the nearest multiple of q (rad)."""
    if not q > 0.0:
        raise DesignError(f"grid quanta must be > 0 rad, got {q!r}")
    def r(v: float) -> float:
        return round(v / q) * q

    return Command(r(cmd.initial), tuple(Move(m.time, r(m.target), m.duration) for m in cmd.moves))


def _limits(p: Mapping[str, float], pitch_limit: float, voltage_margin: float, stop_margin: float) -> Limits:
    rho_stop = min(-float(p["rho_min"]), float(p["rho_max"]))
    pl = _finite("pitch_limit", pitch_limit)
    if not 0.0 < pl < rho_stop:
        raise DesignError(f"pitch_limit must be > 0 rad and below the pitch stops ({p['rho_min']:.6g}, "
                          f"{p['rho_max']:.6g} rad), got {pitch_limit!r}")
    vm = _finite("voltage_margin", voltage_margin)
    if not 0.0 <= vm < p["V_max"]:
        raise DesignError(f"voltage_margin must be >= 0 V and below V_max = {p['V_max']:.6g} V, "
                          f"got {voltage_margin!r}")
    sm = _finite("stop_margin", stop_margin)
    lo, hi = float(p["eps_min"]) + sm, float(p["eps_max"]) - sm
    if not (sm >= 0.0 and lo < hi):
        raise DesignError(f"stop_margin must be >= 0 rad and leave room between the elevation stops "
                          f"({p['eps_min']:.6g}, {p['eps_max']:.6g} rad), got {stop_margin!r}")
    return Limits(pl, float(p["V_max"]) - vm, lo, hi)


def _check_elevation(m: Move, limits: Limits, stop_margin: float) -> None:
    if not limits.eps_low <= m.target <= limits.eps_high:
        raise DesignError(f"elevation target {m.target:.6g} rad (at {m.time:.6g} s) is beyond what the stops "
                          f"allow: [{limits.eps_low:.6g}, {limits.eps_high:.6g}] rad (stops less "
                          f"stop_margin = {stop_margin:.6g} rad)")


def _check_hover(p: Mapping[str, float], limits: Limits, levels: Sequence[float]) -> None:
    """Hovering at every commanded elevation must leave authority within the voltage limit."""
    e = np.zeros((5, len(levels)))
    e[0] = levels
    inv = inverse(p, e, np.zeros((5, len(levels))))
    need = np.maximum(np.abs(inv.V_f), np.abs(inv.V_b))
    i = int(np.argmax(need))
    if not need[i] < (1.0 - SAFETY) * limits.voltage:
        raise DesignError(
            f"voltage_margin leaves V_max - margin = {limits.voltage:.6g} V per motor, but hovering at "
            f"elevation {levels[i]:.6g} rad needs {need[i]:.6g} V: no authority is left to move; lower "
            "the margin")
