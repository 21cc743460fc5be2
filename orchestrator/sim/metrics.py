"""Figures of merit of one run, computed from its `Result` alone.

- `onset` (s): the first sample at which an applied disturbance torque (w_d, w_p or w_t) is
  non-zero; 0 when the run has none (the metrics then cover the whole run).
- `peak_elevation_deviation` (rad): max |elevation_ref - elevation| from the onset on, with its
  time `peak_time` (s) and its sign (`elevation_dip`, rad: the largest drop *below* the
  reference, the paper's "dip"; 0 if the elevation never falls below it).
- `settling_time` (s, counted from the onset): the time after which |elevation_ref - elevation|
  stays within the band `max(SETTLING_FRACTION * peak, SETTLING_BAND)`, i.e. 2 % of the peak
  deviation but never less than 2 mrad. The fixed floor is about 1.3 encoder counts (4096
  counts/rev): a loop on quantised angles wanders within a count, so a tighter band would never
  be met. `None` when the run ends outside the band.
- `final_w_d_est` and `final_w_d` (N m): means of the estimated and applied w_d over the last
  second (`FINAL_WINDOW`) of the run.
- `peak_voltage` (V): max |V_f|, |V_b| as applied (after the amplifier limit).
- `time_saturated` (s): time during which a commanded voltage was clamped (V_cmd != V).
- `status`, `message`, `t_end` (s): as in the Result.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .loop import COLUMN, Result

SETTLING_FRACTION = 0.02
SETTLING_BAND = 2e-3  # rad
FINAL_WINDOW = 1.0  # s


@dataclass(frozen=True)
class Metrics:
    """The figures of one run (units in the module docstring)."""

    status: str
    message: str
    t_end: float
    onset: float
    peak_elevation_deviation: float
    peak_time: float
    elevation_dip: float
    settling_band: float
    settling_time: float | None
    final_w_d_est: float
    final_w_d: float
    peak_voltage: float
    time_saturated: float

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values (NaN becomes None)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}


def disturbance_onset(result: Result) -> float:
    """First time (s) at which an applied disturbance torque is non-zero; 0 without any."""
    if len(result.data) == 0:
        return 0.0
    torques = np.column_stack([result["w_d"], result["w_p"], result["w_t"]])
    active = np.nonzero(np.any(torques != 0.0, axis=1))[0]
    return float(result["time"][active[0]]) if active.size else 0.0


def settling_time(t: np.ndarray, error: np.ndarray, band: float, start: float) -> float | None:
    """Time from `start` (s) after which |error| stays <= band; None if the last sample is outside."""
    outside = np.nonzero(np.abs(error) > band)[0]
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == len(t) - 1:
        return None
    return max(0.0, float(t[last + 1]) - start)


def compute_metrics(result: Result, onset: float | None = None) -> Metrics:
    """The metrics of a run; `onset` (s) overrides the detected disturbance onset."""
    if len(result.data) == 0:
        nan = math.nan
        return Metrics(result.status, result.message, 0.0, 0.0 if onset is None else onset,
                       nan, nan, nan, nan, None, nan, nan, nan, 0.0)
    t = result["time"]
    t0 = disturbance_onset(result) if onset is None else float(onset)
    after = t >= t0
    if not after.any():
        after[-1] = True
    error = result["elevation_ref"] - result["elevation"]
    e_after, t_after = error[after], t[after]
    i_peak = int(np.argmax(np.abs(e_after)))
    peak = float(abs(e_after[i_peak]))
    dip = max(0.0, float(e_after.max()))  # ref - elevation > 0: the body is below its reference
    band = max(SETTLING_FRACTION * peak, SETTLING_BAND)
    last = t >= t[-1] - FINAL_WINDOW
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    clamped = (result["V_f_cmd"] != result["V_f"]) | (result["V_b_cmd"] != result["V_b"])
    return Metrics(
        status=result.status, message=result.message, t_end=result.t_end, onset=t0,
        peak_elevation_deviation=peak, peak_time=float(t_after[i_peak]), elevation_dip=dip,
        settling_band=band, settling_time=settling_time(t_after, e_after, band, t0),
        final_w_d_est=float(result["w_d_est"][last].mean()), final_w_d=float(result["w_d"][last].mean()),
        peak_voltage=float(max(np.abs(result["V_f"]).max(), np.abs(result["V_b"]).max())),
        time_saturated=float(np.count_nonzero(clamped)) * dt)


class OnlineMetrics:
    """`compute_metrics` of a run fed chunk by chunk (rows of the columns of SIGNALS, every sample
    in order), keeping only running figures: the same numbers, bitwise, without the trajectory.

    Before the onset is known, the figures from t = 0 and those from the onset on are kept side
    by side; the settling time needs the last sample outside a band known only at the end, so the
    samples that are outside every band below them ("suffix maxima" of |error| above
    SETTLING_BAND) are kept: a handful.
    """

    def __init__(self, n: int, sample_time: float, every: int = 1) -> None:
        self.n, self.ts, self.every = n, sample_time, max(1, int(every))
        self.count = 0
        self.onset_index: int | None = None
        self.whole, self.since_onset = _Deviation(), _Deviation()
        self.tail = np.zeros((0, 3))  # [time, w_d_est, w_d] of the last FINAL_WINDOW s
        self.t_first = self.t_second = self.t_last = 0.0
        self.clamped = 0
        self.peak_voltage = -math.inf

    def add(self, rows: np.ndarray) -> None:
        """The next samples (in order), rows of the columns of SIGNALS."""
        c = COLUMN
        self.add_parts(rows[:, c["time"]], rows[:, c["elevation_ref"]] - rows[:, c["elevation"]],
                       rows[:, c["w_d"]:c["w_t"] + 1], rows[:, c["w_d_est"]],
                       rows[:, c["V_f_cmd"]:c["V_b_cmd"] + 1], rows[:, c["V_f"]:c["V_b"] + 1])

    def add_parts(self, t: np.ndarray, error: np.ndarray, torques: np.ndarray, w_d_est: np.ndarray,
                  commands: np.ndarray, voltages: np.ndarray) -> None:
        """The next samples (in order) as the signals the metrics read: time (s), elevation_ref -
        elevation (rad), the applied torques (m x 3, N m), w_d_est (N m), the commanded and the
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
            # until the onset is known, the figures from t = 0 (needed only if it never comes)
            self.whole.add(start, t, error)
            if active.size:
                self.onset_index = start + int(active[0])
        if self.onset_index is not None:
            j = max(0, self.onset_index - start)
            self.since_onset.add(start + j, t[j:], error[j:])
        tail = np.column_stack([t, w_d_est, torques[:, 0]])
        self.tail = np.concatenate([self.tail, tail])
        self.tail = self.tail[self.tail[:, 0] >= self.t_last - FINAL_WINDOW]
        self.clamped += int(np.count_nonzero((commands != voltages).any(axis=1)))
        self.peak_voltage = max(self.peak_voltage, float(np.abs(voltages).max()))
        self.count += m

    def _time(self, j: int) -> float:
        return _kept_time(j, self.every, self.n, self.ts)

    def finish(self, status: str, message: str) -> Metrics:
        """The metrics of the samples added (those of `compute_metrics` on them as one Result)."""
        dev = self.whole if self.onset_index is None else self.since_onset
        return _online_metrics(status, message, self.count, self.onset_index, self._time, dev.peak,
                               dev.peak_time, dev.max_error, dev.settling_time, self.tail,
                               (self.t_first, self.t_second, self.t_last), self.peak_voltage, self.clamped)


def native_metrics(m: Any, ring: np.ndarray, n: int, sample_time: float, every: int, status: str,
                   message: str) -> Metrics:
    """`OnlineMetrics.finish` of the figures the native kernel kept (`heli3dof.sim.native.HeliMetrics`
    `m`; `ring`: its tail of [t, w_d_est, w_d], the last len(ring) samples added in a ring)."""
    count, onset = int(m.count), (None if m.onset < 0 else int(m.onset))
    dev = m.whole if onset is None else m.since

    def time(j: int) -> float:
        return _kept_time(j, max(1, int(every)), n, sample_time)

    def settling(band: float, start: float, count: int, time: Callable[[int], float]) -> float | None:
        # the stack's values fall from bottom to top: the last sample outside the band is the
        # topmost entry above it
        last = next((int(dev.index[i]) for i in range(dev.size - 1, -1, -1) if dev.value[i] > band), None)
        return _settled_after(last, start, count, time)

    kept = min(count, len(ring))
    tail = ring[np.arange(count - kept, count) % len(ring)]
    return _online_metrics(status, message, count, onset, time, dev.peak, dev.peak_time, dev.max_error,
                           settling, tail, (m.t_first, m.t_second, m.t_last), m.peak_voltage, int(m.clamped))


def _online_metrics(status: str, message: str, count: int, onset_index: int | None,
                    time: Callable[[int], float], peak: float, peak_time: float, max_error: float,
                    settling: Callable[[float, float, int, Callable[[int], float]], float | None],
                    tail: np.ndarray, times: tuple[float, float, float], peak_voltage: float,
                    clamped: int) -> Metrics:
    """The Metrics of running figures: `time(j)`, the time of the j-th sample added (s); peak,
    its time and the largest error of the samples from the onset on (all if none); `settling`
    (band, onset, count, time) their settling time; `tail` rows [t, w_d_est, w_d] covering the
    last FINAL_WINDOW; `times` those of the first, second and last samples added."""
    if count == 0:
        nan = math.nan
        return Metrics(status, message, 0.0, 0.0, nan, nan, nan, nan, None, nan, nan, nan, 0.0)
    t_first, t_second, t_last = times
    t0 = 0.0 if onset_index is None else time(onset_index)
    band = max(SETTLING_FRACTION * peak, SETTLING_BAND)
    last = tail[:, 0] >= t_last - FINAL_WINDOW
    dt = t_second - t_first if count > 1 else 0.0
    return Metrics(
        status=status, message=message, t_end=t_last, onset=t0, peak_elevation_deviation=peak,
        peak_time=peak_time, elevation_dip=max(0.0, max_error), settling_band=band,
        settling_time=settling(band, t0, count, time),
        final_w_d_est=float(tail[last, 1].mean()), final_w_d=float(tail[last, 2].mean()),
        peak_voltage=peak_voltage, time_saturated=float(clamped) * dt)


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
