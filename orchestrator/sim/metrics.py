"""Figures of merit of one run: `compute_metrics` from a whole `Result` (the reference),
`OnlineMetrics` chunk by chunk as the master runs (bitwise the same numbers), and `native_metrics`
(the native kernel's running figures, finished here). What a run is measured against is known
before it runs (`MetricsSpec`, from its `Loop`: `metrics_spec`): the changes of its reference
command and the plant set's stops. Units: s, rad, V, N m.

Disturbance figures, only when a disturbance torque acts (w_d, w_p or w_t non-zero at some
sample; all None otherwise):

- `onset` (s): the first sample at which an applied disturbance torque is non-zero.
- `peak_elevation_deviation` (rad): max |elevation_ref - elevation| from the onset on, with its
  time `peak_time` (s) and its sign (`elevation_dip`, rad: the largest drop *below* the
  reference, the paper's "dip"; 0 if the elevation never falls below it).
- `settling_time` (s, counted from the onset): the time after which |elevation_ref - elevation|
  stays within the band `settling_band` = `max(SETTLING_FRACTION * peak, SETTLING_BAND)`, i.e.
  2 % of the peak deviation but never less than 2 mrad. The fixed floor is about 1.3 encoder
  counts (4096 counts/rev): a loop on quantised angles wanders within a count, so a tighter band
  would never be met. `None` when the run ends outside the band.
- `final_w_d_est` and `final_w_d` (N m): means of the estimated and applied w_d over the last
  second (`FINAL_WINDOW`) of the run.

Whole-run figures, every run, every sample from t = 0 (the start-up transient included):

- `peak_voltage` (V): max |V_f|, |V_b| as applied (after the amplifier limit).
- `time_saturated` (s): time during which a commanded voltage was clamped (V_cmd != V).
- `max_elevation_deviation`, `max_travel_deviation` (rad): max |reference - angle|, and
  `max_pitch` (rad): max |pitch| (its reference is 0), each with its time (`..._time`, s).
- `time_on_eps_min`, `time_on_eps_max`, `time_on_rho_min`, `time_on_rho_max` (s): time on each
  stop of the plant set, and `time_on_stop` (s) on any. On a stop means the plant's angle (not
  the measured one) at or past the stop angle less `STOP_TOLERANCE`: a resting arm lies on it
  (within 1e-5 rad, docs/plant-model.md), a plant without stops (the linear model) past it.
  A stop at or beyond +-1000 rad is none.

Tracking figures (`tracking`): one `StepMetrics` per change of a reference command (`Change`:
the axis, elevation or travel, its start, the levels from and to), over its window, from its
start to the next change of the same axis (or the end of the run); none for an axis whose
reference does not move. Against the command `Loop.reference` (recorded as `elevation_ref`,
`travel_ref`; a rate limit is part of it), with `step` = to - from:

- `rise_time` (s): from the first sample at 10 % of the step to the first at 90 % (None: never
  at 90 %).
- `settling_time` (s, from the change's start): until the angle stays within `settling_band` of
  the level `to`, `max(SETTLING_FRACTION * |step|, SETTLING_BAND)`: the first sample inside after
  the last one outside (0 if never outside, None if the window's last sample is outside).
- `overshoot` (% of |step|): the largest excursion beyond `to`, 0 if none.
- `steady_state_error` (rad): mean of reference - angle over the last FINAL_WINDOW of the window
  (None when the run ended before the window did).
- `rms_error` (rad): RMS of reference - angle over the window.
- `peak_pitch` (rad), `peak_voltage` (V), `time_saturated` (s), `time_on_stop` (s): as the
  whole-run figures, over the window.

Sums run sample by sample in order (numpy's add.accumulate, as the kernel adds), so the three
ways give the same bits. `status`, `message`, `t_end` (s): as in the Result.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..blocks.signals import Reference
from .loop import COLUMN, Loop, Result

SETTLING_FRACTION = 0.02
SETTLING_BAND = 2e-3  # rad
FINAL_WINDOW = 1.0  # s
RISE_LOW, RISE_HIGH = 0.1, 0.9  # of the step: the rise time's ends
STOP_TOLERANCE = 1e-4  # rad: an angle this close to its stop (or past it) is on it
NO_STOP = 1000.0  # rad: a stop at or beyond it is none (as in the plant FMU)
AXES = ("elevation", "travel")  # the axes with a reference command
STOPS = ("eps_min", "eps_max", "rho_min", "rho_max")
#: The stops in words (the status line).
STOP_WORDS = {"eps_min": "lower elevation stop", "eps_max": "upper elevation stop",
              "rho_min": "lower pitch stop", "rho_max": "upper pitch stop"}


@dataclass(frozen=True)
class Change:
    """One change of a reference command, known before the run: the window [start, end) (s; end
    is inf for the axis's last change) from level `initial` to `final` (rad); `close` (s): the time
    of the window's last sample (the next change's start, or the run's last sample)."""

    axis: str
    start: float
    end: float
    close: float
    initial: float
    final: float

    @property
    def index(self) -> int:
        return AXES.index(self.axis)

    @property
    def sign(self) -> float:
        return 1.0 if self.final > self.initial else -1.0

    @property
    def size(self) -> float:
        return abs(self.final - self.initial)

    @property
    def band(self) -> float:
        return max(SETTLING_FRACTION * self.size, SETTLING_BAND)

    @property
    def rise_low(self) -> float:
        return RISE_LOW * self.size

    @property
    def rise_high(self) -> float:
        return RISE_HIGH * self.size

    @property
    def steady_from(self) -> float:
        return self.close - FINAL_WINDOW


@dataclass(frozen=True)
class MetricsSpec:
    """What a run's figures measure against: the changes of its reference commands and the stop
    angles of its plant set (rad: eps_min, eps_max, rho_min, rho_max; infinite: none)."""

    changes: tuple[Change, ...] = ()
    stops: tuple[float, float, float, float] = (-math.inf, math.inf, -math.inf, math.inf)

    @property
    def thresholds(self) -> tuple[float, float, float, float]:
        """On a stop: elevation <= [0] or >= [1], pitch <= [2] or >= [3] (rad)."""
        lo_e, hi_e, lo_p, hi_p = (s if abs(s) < NO_STOP else math.copysign(math.inf, s) for s in self.stops)
        return (lo_e + STOP_TOLERANCE, hi_e - STOP_TOLERANCE, lo_p + STOP_TOLERANCE, hi_p - STOP_TOLERANCE)


def reference_changes(signal: Any) -> list[tuple[float, float, float]] | None:
    """The changes (start s, from, to) of a reference signal (`Signal.changes`); None when the
    signal cannot say (a signal class of its own without `changes`)."""
    changes = getattr(signal, "changes", None)
    return None if changes is None else changes()


def metrics_spec(loop: Loop) -> MetricsSpec:
    """The MetricsSpec of a loop: the changes of its reference signals within the run, and its
    plant's stops (`Loop.stops`)."""
    return reference_spec(loop.reference, (loop.n_samples - 1) * loop.sample_time, loop.stops)


def reference_spec(reference: Reference, t_stop: float,
                   stops: Sequence[float] = (-math.inf, math.inf, -math.inf, math.inf)) -> MetricsSpec:
    """The MetricsSpec of a run whose last sample is at `t_stop` (s) with these references and stops
    (rad: eps_min, eps_max, rho_min, rho_max): the changes that start by `t_stop`."""
    changes: list[Change] = []
    for axis, sig in zip(AXES, (reference.elevation, reference.travel), strict=True):
        found = [c for c in (reference_changes(sig) or []) if c[0] <= t_stop and c[1] != c[2]]
        for i, (start, initial, final) in enumerate(found):
            end = found[i + 1][0] if i + 1 < len(found) else math.inf
            changes.append(Change(axis, float(start), end, min(end, t_stop), float(initial), float(final)))
    lo_e, hi_e, lo_p, hi_p = (float(x) for x in stops)
    return MetricsSpec(tuple(changes), (lo_e, hi_e, lo_p, hi_p))


@dataclass(frozen=True)
class StepMetrics:
    """The tracking figures of one reference change (units and meaning in the module docstring);
    None where the window has no sample or the figure is not reached."""

    axis: str
    start: float
    initial: float
    final: float
    rise_time: float | None
    settling_band: float
    settling_time: float | None
    overshoot: float | None
    steady_state_error: float | None
    rms_error: float | None
    peak_pitch: float | None
    peak_voltage: float | None
    time_saturated: float
    time_on_stop: float


#: The numbers of a StepMetrics (its summary columns, `step_column`).
STEP_FIGURES = tuple(f for f in StepMetrics.__dataclass_fields__ if f != "axis")


@dataclass(frozen=True)
class Metrics:
    """The figures of one run (units in the module docstring)."""

    status: str
    message: str
    t_end: float
    onset: float | None
    peak_elevation_deviation: float | None
    peak_time: float | None
    elevation_dip: float | None
    settling_band: float | None
    settling_time: float | None
    final_w_d_est: float | None
    final_w_d: float | None
    peak_voltage: float
    time_saturated: float
    max_elevation_deviation: float | None = None
    max_elevation_deviation_time: float | None = None
    max_travel_deviation: float | None = None
    max_travel_deviation_time: float | None = None
    max_pitch: float | None = None
    max_pitch_time: float | None = None
    time_on_stop: float = 0.0
    time_on_eps_min: float = 0.0
    time_on_eps_max: float = 0.0
    time_on_rho_min: float = 0.0
    time_on_rho_max: float = 0.0
    tracking: tuple[StepMetrics, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values (NaN becomes None); `tracking` a list of dicts."""
        return _plain(asdict(self))

    def flat(self) -> dict[str, Any]:
        """Every number under its summary column: the scalars, then each change's figures
        (`step_column`)."""
        out = {name: getattr(self, name) for name in SCALARS}
        seen: dict[str, int] = {}
        for s in self.tracking:
            k = seen[s.axis] = seen.get(s.axis, 0) + 1
            out.update({step_column(s.axis, k, f): getattr(s, f) for f in STEP_FIGURES})
        return _plain(out)

    def stop_times(self) -> dict[str, float]:
        """Time on each stop (s), by the stop's parameter name."""
        return {name: getattr(self, f"time_on_{name}") for name in STOPS}

    def limits(self) -> str:
        """The limits the run met, in words ("" if none): "on the lower elevation stop 12.3 s,
        saturated 0.4 s"."""
        parts = [f"on the {STOP_WORDS[name]} {t:.4g} s" for name, t in self.stop_times().items() if t > 0]
        if self.time_saturated > 0:
            parts.append(f"saturated {self.time_saturated:.4g} s")
        return ", ".join(parts)


#: The scalar figures of Metrics (summary columns, `[report].metrics`), in order.
SCALARS = tuple(f for f in Metrics.__dataclass_fields__ if f not in ("status", "message", "tracking"))
#: The disturbance figures (None without a disturbance torque).
DISTURBANCE_FIGURES = ("onset", "peak_elevation_deviation", "peak_time", "elevation_dip", "settling_band",
                       "settling_time", "final_w_d_est", "final_w_d")
_STEP_COLUMN = re.compile(rf"^({'|'.join(AXES)})(?:_([2-9]|[1-9][0-9]+))?_({'|'.join(STEP_FIGURES)})$")


def step_column(axis: str, k: int, figure: str) -> str:
    """The summary column of a figure of the k-th change (from 1) of an axis: `elevation_rise_time`
    for the first, `elevation_2_rise_time` for the second."""
    return f"{axis}_{figure}" if k == 1 else f"{axis}_{k}_{figure}"


def parse_step_column(name: str) -> tuple[str, int, str] | None:
    """(axis, k, figure) of a `step_column` name, else None."""
    m = _STEP_COLUMN.match(name)
    return None if m is None else (m.group(1), int(m.group(2) or 1), m.group(3))


def is_metric(name: str) -> bool:
    """A scalar figure or a change's figure (`step_column`)."""
    return name in SCALARS or parse_step_column(name) is not None


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return None if isinstance(value, float) and not math.isfinite(value) else value


# --- from a whole Result (the reference) ----------------------------------------------------------

def disturbance_onset(result: Result) -> float | None:
    """First time (s) at which an applied disturbance torque is non-zero; None without any."""
    if len(result.data) == 0:
        return None
    torques = np.column_stack([result["w_d"], result["w_p"], result["w_t"]])
    active = np.nonzero(np.any(torques != 0.0, axis=1))[0]
    return float(result["time"][active[0]]) if active.size else None


def settling_time(t: np.ndarray, error: np.ndarray, band: float, start: float) -> float | None:
    """Time from `start` (s) after which |error| stays <= band; None if the last sample is outside."""
    outside = np.nonzero(np.abs(error) > band)[0]
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == len(t) - 1:
        return None
    return max(0.0, float(t[last + 1]) - start)


def _first_max(t: np.ndarray, size: np.ndarray) -> tuple[float, float]:
    i = int(np.argmax(size))
    return float(size[i]), float(t[i])


def _ordered_sum(x: np.ndarray) -> float:
    """x[0] + x[1] + ... in order (as the kernel adds), 0 for none."""
    return float(np.add.accumulate(x)[-1]) if len(x) else 0.0


def _peak_voltage(v: np.ndarray) -> float:
    return float(np.abs(v).max())


def compute_metrics(result: Result, spec: MetricsSpec | None = None, onset: float | None = None) -> Metrics:
    """The metrics of a run against `spec` (default: no reference change, no stops); `onset` (s)
    overrides the detected disturbance onset."""
    spec = spec or MetricsSpec()
    if len(result.data) == 0:
        nan = math.nan
        return Metrics(result.status, result.message, 0.0, onset, None, None, None, None, None, None, None,
                       nan, 0.0, tracking=tuple(_empty_step(c) for c in spec.changes))
    t = result["time"]
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    voltages = np.column_stack([result["V_f"], result["V_b"]])
    clamped: np.ndarray = (result["V_f_cmd"] != result["V_f"]) | (result["V_b_cmd"] != result["V_b"])
    angles = np.column_stack([result["elevation"], result["pitch"], result["travel"]])
    refs = np.column_stack([result["elevation_ref"], result["travel_ref"]])
    th = spec.thresholds
    stops = np.column_stack([angles[:, 0] <= th[0], angles[:, 0] >= th[1], angles[:, 1] <= th[2],
                             angles[:, 1] >= th[3]])
    on_stop = np.logical_or.reduce(stops, axis=1)
    e_dev, e_time = _first_max(t, np.abs(refs[:, 0] - angles[:, 0]))
    l_dev, l_time = _first_max(t, np.abs(refs[:, 1] - angles[:, 2]))
    p_max, p_time = _first_max(t, np.abs(angles[:, 1]))
    whole = dict(peak_voltage=_peak_voltage(voltages), time_saturated=float(np.count_nonzero(clamped)) * dt,
                 max_elevation_deviation=e_dev, max_elevation_deviation_time=e_time,
                 max_travel_deviation=l_dev, max_travel_deviation_time=l_time, max_pitch=p_max,
                 max_pitch_time=p_time, time_on_stop=float(np.count_nonzero(on_stop)) * dt,
                 **{f"time_on_{name}": float(np.count_nonzero(stops[:, i])) * dt
                    for i, name in enumerate(STOPS)})
    tracking = []
    for c in spec.changes:
        inside = (t >= c.start) & (t < c.end)
        if not inside.any():
            tracking.append(_empty_step(c))
            continue
        tw, y, r = t[inside], angles[inside, 2 * c.index], refs[inside, c.index]
        error = r - y
        progress = (y - c.initial) * c.sign
        low, high = np.nonzero(progress >= c.rise_low)[0], np.nonzero(progress >= c.rise_high)[0]
        steady = tw >= c.steady_from
        complete = float(t[-1]) >= c.close
        tracking.append(StepMetrics(
            c.axis, c.start, c.initial, c.final,
            rise_time=float(tw[high[0]]) - float(tw[low[0]]) if high.size else None,
            settling_band=c.band, settling_time=settling_time(tw, y - c.final, c.band, c.start),
            overshoot=100.0 * max(0.0, float(((y - c.final) * c.sign).max())) / c.size,
            steady_state_error=(_ordered_sum(error[steady]) / int(np.count_nonzero(steady))
                                if complete and steady.any() else None),
            rms_error=math.sqrt(_ordered_sum(error * error) / len(error)),
            peak_pitch=float(np.abs(angles[inside, 1]).max()), peak_voltage=_peak_voltage(voltages[inside]),
            time_saturated=float(np.count_nonzero(clamped[inside])) * dt,
            time_on_stop=float(np.count_nonzero(on_stop[inside])) * dt))
    disturbance: dict[str, Any] = dict.fromkeys(DISTURBANCE_FIGURES)
    t0 = disturbance_onset(result) if onset is None else float(onset)
    if t0 is not None:
        after = t >= t0
        if not after.any():
            after[-1] = True
        error = result["elevation_ref"] - result["elevation"]
        e_after, t_after = error[after], t[after]
        i_peak = int(np.argmax(np.abs(e_after)))
        peak = float(abs(e_after[i_peak]))
        band = max(SETTLING_FRACTION * peak, SETTLING_BAND)
        last = t >= t[-1] - FINAL_WINDOW
        disturbance = dict(
            onset=t0, peak_elevation_deviation=peak, peak_time=float(t_after[i_peak]),
            elevation_dip=max(0.0, float(e_after.max())),  # ref - elevation > 0: below the reference
            settling_band=band, settling_time=settling_time(t_after, e_after, band, t0),
            final_w_d_est=float(result["w_d_est"][last].mean()), final_w_d=float(result["w_d"][last].mean()))
    return Metrics(status=result.status, message=result.message, t_end=result.t_end, **disturbance, **whole,
                   tracking=tuple(tracking))


def _empty_step(c: Change) -> StepMetrics:
    """A change whose window has no sample (the run ended before it)."""
    return StepMetrics(c.axis, c.start, c.initial, c.final, None, c.band, None, None, None, None, None, None,
                       0.0, 0.0)


# --- chunk by chunk ------------------------------------------------------------------------------

class _StepState:
    """The running figures of one change (the fields of kernel.c's HeliStep)."""

    def __init__(self) -> None:
        self.count = self.steady_count = self.clamped = self.on_stop = 0
        self.have_low = self.have_high = 0
        self.t_low = self.t_high = 0.0
        self.over = -math.inf
        self.outside = 0  # 0: never outside the band; 1: the last sample was; 2: inside since settled_at
        self.settled_at = 0.0
        self.sum_sq = self.steady_sum = 0.0
        self.peak_pitch = self.peak_voltage = -math.inf


class OnlineMetrics:
    """`compute_metrics` of a run fed chunk by chunk (every sample in order), keeping only running
    figures: the same numbers, bitwise, without the trajectory.

    The settling time after a disturbance needs the last sample outside a band known only at the
    end, so the samples that are outside every band below them ("suffix maxima" of |error| above
    SETTLING_BAND) are kept: a handful. A change's band is known before the run.
    """

    def __init__(self, n: int, sample_time: float, every: int = 1, spec: MetricsSpec | None = None) -> None:
        self.n, self.ts, self.every = n, sample_time, max(1, int(every))
        self.spec = spec or MetricsSpec()
        self.count = 0
        self.onset_index: int | None = None
        self.since_onset = _Deviation()
        self.tail = np.zeros((0, 3))  # [time, w_d_est, w_d] of the last FINAL_WINDOW s
        self.t_first = self.t_second = self.t_last = 0.0
        self.clamped = 0
        self.peak_voltage = -math.inf
        self.max_dev = [-math.inf] * 3  # |r_eps - eps|, |r_lam - lam|, |rho|
        self.max_dev_time = [0.0] * 3
        self.stop_count = [0] * 5  # eps_min, eps_max, rho_min, rho_max, any
        self.steps = [_StepState() for _ in self.spec.changes]

    def add(self, rows: np.ndarray) -> None:
        """The next samples (in order), rows of the columns of SIGNALS."""
        c = COLUMN
        self.add_parts(rows[:, c["time"]], rows[:, c["elevation"]:c["travel"] + 1],
                       rows[:, c["elevation_ref"]:c["travel_ref"] + 1], rows[:, c["w_d"]:c["w_t"] + 1],
                       rows[:, c["w_d_est"]], rows[:, c["V_f_cmd"]:c["V_b_cmd"] + 1],
                       rows[:, c["V_f"]:c["V_b"] + 1])

    def add_parts(self, t: np.ndarray, angles: np.ndarray, refs: np.ndarray, torques: np.ndarray,
                  w_d_est: np.ndarray, commands: np.ndarray, voltages: np.ndarray) -> None:
        """The next samples (in order) as the signals the metrics read: time (s), the plant's
        angles (m x 3: elevation, pitch, travel, rad), the reference commands (m x 2: elevation,
        travel, rad), the applied torques (m x 3, N m), w_d_est (N m), the commanded and the
        applied voltages (m x 2 each, V)."""
        m = len(t)
        if m == 0:
            return
        start = self.count
        if start == 0:
            self.t_first = float(t[0])
        if start <= 1 < start + m:
            self.t_second = float(t[1 - start])
        self.t_last = float(t[-1])
        if self.onset_index is None:
            active = np.nonzero(np.any(torques != 0.0, axis=1))[0]
            if active.size:
                self.onset_index = start + int(active[0])
        if self.onset_index is not None:
            j = max(0, self.onset_index - start)
            self.since_onset.add(start + j, t[j:], refs[j:, 0] - angles[j:, 0])
        tail = np.column_stack([t, w_d_est, torques[:, 0]])
        self.tail = np.concatenate([self.tail, tail])
        self.tail = self.tail[self.tail[:, 0] >= self.t_last - FINAL_WINDOW]
        clamped: np.ndarray = (commands != voltages).any(axis=1)
        self.clamped += int(np.count_nonzero(clamped))
        self.peak_voltage = max(self.peak_voltage, _peak_voltage(voltages))
        for i, size in enumerate((np.abs(refs[:, 0] - angles[:, 0]), np.abs(refs[:, 1] - angles[:, 2]),
                                  np.abs(angles[:, 1]))):
            value, when = _first_max(t, size)
            if value > self.max_dev[i]:  # strictly: the first sample of the largest, as argmax
                self.max_dev[i], self.max_dev_time[i] = value, when
        th = self.spec.thresholds
        stops = np.column_stack([angles[:, 0] <= th[0], angles[:, 0] >= th[1], angles[:, 1] <= th[2],
                                 angles[:, 1] >= th[3]])
        on_stop = np.logical_or.reduce(stops, axis=1)
        for i in range(4):
            self.stop_count[i] += int(np.count_nonzero(stops[:, i]))
        self.stop_count[4] += int(np.count_nonzero(on_stop))
        for c, s in zip(self.spec.changes, self.steps, strict=True):
            a, b = np.searchsorted(t, [c.start, c.end], side="left")  # t >= start and t < end
            if b > a:
                _step_add(c, s, t[a:b], angles[a:b], refs[a:b, c.index], voltages[a:b], clamped[a:b],
                          on_stop[a:b])
        self.count += m

    def _time(self, j: int) -> float:
        return _kept_time(j, self.every, self.n, self.ts)

    def finish(self, status: str, message: str) -> Metrics:
        """The metrics of the samples added (those of `compute_metrics` on them as one Result)."""
        dev = self.since_onset
        return _online_metrics(status, message, self.count, self.onset_index, self._time, dev.peak,
                               dev.peak_time, dev.max_error, dev.settling_time, self.tail,
                               (self.t_first, self.t_second, self.t_last), self.peak_voltage, self.clamped,
                               (self.max_dev, self.max_dev_time, self.stop_count), self.spec, self.steps)


def _step_add(c: Change, s: _StepState, t: np.ndarray, angles: np.ndarray, r: np.ndarray,
              voltages: np.ndarray, clamped: np.ndarray, on_stop: np.ndarray) -> None:
    """The next samples of a change's window into its running figures (kernel.c: step_add)."""
    y = angles[:, 2 * c.index]
    s.count += len(t)
    progress = (y - c.initial) * c.sign
    if not s.have_low:
        hit = np.flatnonzero(progress >= c.rise_low)
        if hit.size:
            s.have_low, s.t_low = 1, float(t[hit[0]])
    if not s.have_high:
        hit = np.flatnonzero(progress >= c.rise_high)
        if hit.size:
            s.have_high, s.t_high = 1, float(t[hit[0]])
    s.over = max(s.over, float(((y - c.final) * c.sign).max()))
    outside = np.flatnonzero(np.abs(y - c.final) > c.band)
    if outside.size:
        last = int(outside[-1])
        if last == len(t) - 1:
            s.outside = 1
        else:
            s.outside, s.settled_at = 2, float(t[last + 1])
    elif s.outside == 1:
        s.outside, s.settled_at = 2, float(t[0])
    error = r - y
    s.sum_sq = float(np.add.accumulate(np.concatenate([[s.sum_sq], error * error]))[-1])
    steady = t >= c.steady_from
    if steady.any():
        s.steady_sum = float(np.add.accumulate(np.concatenate([[s.steady_sum], error[steady]]))[-1])
        s.steady_count += int(np.count_nonzero(steady))
    s.peak_pitch = max(s.peak_pitch, float(np.abs(angles[:, 1]).max()))
    s.peak_voltage = max(s.peak_voltage, _peak_voltage(voltages))
    s.clamped += int(np.count_nonzero(clamped))
    s.on_stop += int(np.count_nonzero(on_stop))


def native_metrics(m: Any, ring: np.ndarray, n: int, sample_time: float, every: int, status: str,
                   message: str, spec: MetricsSpec | None = None, steps: Any = ()) -> Metrics:
    """`OnlineMetrics.finish` of the figures the native kernel kept (`heli3dof.sim.native.HeliMetrics`
    `m`; `ring`: its tail of [t, w_d_est, w_d], the last len(ring) samples added in a ring; `steps`:
    its HeliStep of each change of `spec`)."""
    count, onset = int(m.count), (None if m.onset < 0 else int(m.onset))
    dev = m.since

    def time(j: int) -> float:
        return _kept_time(j, max(1, int(every)), n, sample_time)

    def settling(band: float, start: float, count: int, time: Callable[[int], float]) -> float | None:
        # the stack's values fall from bottom to top: the last sample outside the band is the
        # topmost entry above it
        last = next((int(dev.index[i]) for i in range(dev.size - 1, -1, -1) if dev.value[i] > band), None)
        return _settled_after(last, start, count, time)

    kept = min(count, len(ring))
    tail = ring[np.arange(count - kept, count) % len(ring)]
    whole = (list(m.max_dev), list(m.max_dev_time), list(m.on_stop))
    return _online_metrics(status, message, count, onset, time, dev.peak, dev.peak_time, dev.max_error,
                           settling, tail, (m.t_first, m.t_second, m.t_last), m.peak_voltage, int(m.clamped),
                           whole, spec or MetricsSpec(), steps)


def _online_metrics(status: str, message: str, count: int, onset_index: int | None,
                    time: Callable[[int], float], peak: float, peak_time: float, max_error: float,
                    settling: Callable[[float, float, int, Callable[[int], float]], float | None],
                    tail: np.ndarray, times: tuple[float, float, float], peak_voltage: float,
                    clamped: int, whole: tuple[Sequence[float], Sequence[float], Sequence[int]],
                    spec: MetricsSpec, steps: Any) -> Metrics:
    """The Metrics of running figures: `time(j)`, the time of the j-th sample added (s); peak,
    its time and the largest error of the samples from the onset on; `settling` (band, onset,
    count, time) their settling time; `tail` rows [t, w_d_est, w_d] covering the last
    FINAL_WINDOW; `times` those of the first, second and last samples added; `whole`: the
    largest deviations, their times and the samples on each stop (and on any); `steps`: the
    running figures of each change of `spec` (_StepState or HeliStep)."""
    if count == 0:
        return compute_metrics(Result(np.zeros((0, len(COLUMN))), status, message), spec)
    t_first, t_second, t_last = times
    dt = t_second - t_first if count > 1 else 0.0
    max_dev, max_time, on_stop = whole
    disturbance: dict[str, Any] = dict.fromkeys(DISTURBANCE_FIGURES)
    if onset_index is not None:
        t0 = time(onset_index)
        band = max(SETTLING_FRACTION * peak, SETTLING_BAND)
        last = tail[:, 0] >= t_last - FINAL_WINDOW
        disturbance = dict(onset=t0, peak_elevation_deviation=peak, peak_time=peak_time,
                           elevation_dip=max(0.0, max_error), settling_band=band,
                           settling_time=settling(band, t0, count, time),
                           final_w_d_est=float(tail[last, 1].mean()), final_w_d=float(tail[last, 2].mean()))
    return Metrics(
        status=status, message=message, t_end=t_last, **disturbance, peak_voltage=peak_voltage,
        time_saturated=float(clamped) * dt, max_elevation_deviation=float(max_dev[0]),
        max_elevation_deviation_time=float(max_time[0]), max_travel_deviation=float(max_dev[1]),
        max_travel_deviation_time=float(max_time[1]), max_pitch=float(max_dev[2]),
        max_pitch_time=float(max_time[2]), time_on_stop=float(on_stop[4]) * dt,
        **{f"time_on_{name}": float(on_stop[i]) * dt for i, name in enumerate(STOPS)},
        tracking=tuple(_step_metrics(c, s, dt, t_last) for c, s in zip(spec.changes, steps, strict=True)))


def _step_metrics(c: Change, s: Any, dt: float, t_last: float) -> StepMetrics:
    """The StepMetrics of a change's running figures `s` (_StepState or kernel.c's HeliStep)."""
    if s.count == 0:
        return _empty_step(c)
    settling = 0.0 if s.outside == 0 else None if s.outside == 1 else max(0.0, s.settled_at - c.start)
    complete = t_last >= c.close
    return StepMetrics(
        c.axis, c.start, c.initial, c.final, rise_time=s.t_high - s.t_low if s.have_high else None,
        settling_band=c.band, settling_time=settling, overshoot=100.0 * max(0.0, s.over) / c.size,
        steady_state_error=s.steady_sum / s.steady_count if complete and s.steady_count else None,
        rms_error=math.sqrt(s.sum_sq / s.count), peak_pitch=s.peak_pitch, peak_voltage=s.peak_voltage,
        time_saturated=float(s.clamped) * dt, time_on_stop=float(s.on_stop) * dt)


def _kept_time(j: int, every: int, n: int, sample_time: float) -> float:
    """Time of the j-th sample kept (s): sample j * every of the run, the last one n - 1; the
    time column's value."""
    return min(j * every, n - 1) * sample_time


def _settled_after(last: int | None, start: float, count: int, time: Callable[[int], float]) -> float | None:
    """The settling time when `last` is the last of `count` samples kept outside the band (None:
    none was): 0, None when it is the last sample (not settled), else from `start` to the next."""
    if last is None:
        return 0.0
    if last == count - 1:
        return None
    return max(0.0, time(last + 1) - start)


class _Deviation:
    """Running figures of the elevation error from some sample on."""

    def __init__(self) -> None:
        self.peak, self.peak_time, self.max_error = -math.inf, math.nan, -math.inf
        # per chunk, the samples whose |error| is above every later one and above the smallest
        # band the run can still get (the settling band only grows with the peak): (|error|, sample)
        self.records: list[tuple[np.ndarray, np.ndarray]] = []

    def add(self, start: int, t: np.ndarray, error: np.ndarray) -> None:
        if not len(error):
            return
        size = np.abs(error)
        i = int(np.argmax(size))
        if size[i] > self.peak:  # strictly: the first sample of the largest deviation, as argmax
            self.peak, self.peak_time = float(size[i]), float(t[i])
        self.max_error = max(self.max_error, float(error.max()))
        floor = max(SETTLING_FRACTION * self.peak, SETTLING_BAND)
        later = np.maximum.accumulate(size[::-1])[::-1]  # max of |error| from each sample on
        record = size > floor
        record[:-1] &= size[:-1] > later[1:]
        mark = np.flatnonzero(record)
        cut = max(float(size[i]), floor)  # what earlier samples must exceed to stay records
        self.records = [(v[keep], k[keep]) for v, k in self.records if (keep := v > cut).any()]
        if mark.size:
            self.records.append((size[mark], start + mark))

    def settling_time(self, band: float, start: float, n: int, time: Callable[[int], float]) -> float | None:
        """`settling_time` of these samples: from the last one outside the band."""
        outside = [int(k[v > band][-1]) for v, k in self.records if (v > band).any()]
        return _settled_after(outside[-1] if outside else None, start, n, time)
