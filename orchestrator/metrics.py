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
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .master import Result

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
