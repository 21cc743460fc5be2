"""Metrics of a run, on hand-made Results with known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from heli3dof.sim.loop import COLUMN, SIGNALS, Result
from heli3dof.sim.metrics import SETTLING_BAND, compute_metrics, disturbance_onset, settling_time

TS = 0.01


def make_result(stop: float = 10.0) -> Result:
    """Hover at 0 rad; w_d step of 0.5 N m at 2 s; the elevation dips linearly to -0.1 rad at 3 s,
    then recovers linearly to 0 at 6 s; the estimate is 0.49 N m over the last second."""
    t = np.arange(int(round(stop / TS)) + 1) * TS
    data = np.zeros((len(t), len(SIGNALS)))
    data[:, COLUMN["time"]] = t
    data[:, COLUMN["w_d"]] = np.where(t >= 2.0, 0.5, 0.0)
    data[:, COLUMN["elevation"]] = np.interp(t, [0.0, 2.0, 3.0, 6.0, stop], [0.0, 0.0, -0.1, 0.0, 0.0])
    data[:, COLUMN["w_d_est"]] = np.where(t >= stop - 1.0 - 1e-9, 0.49, 0.2)
    v = np.full(len(t), 5.0)
    v[(t >= 4.0) & (t < 4.5 - 1e-9)] = 24.0  # clamped for 0.5 s: 50 samples
    data[:, COLUMN["V_f"]] = v
    data[:, COLUMN["V_b"]] = np.full(len(t), -7.0)
    cmd = v.copy()
    cmd[v == 24.0] = 30.0
    data[:, COLUMN["V_f_cmd"]] = cmd
    data[:, COLUMN["V_b_cmd"]] = data[:, COLUMN["V_b"]]
    return Result(data)


def test_known_answers():
    m = compute_metrics(make_result())
    assert m.status == "ok" and m.message == "" and m.t_end == pytest.approx(10.0)
    assert m.onset == pytest.approx(2.0)
    assert m.peak_elevation_deviation == pytest.approx(0.1)
    assert m.elevation_dip == pytest.approx(0.1)
    assert m.peak_time == pytest.approx(3.0)
    # band = max(2 % of 0.1, 2 mrad) = 2 mrad; the recovery |e| = 0.1 (6 - t)/3 <= 2e-3 from t = 5.94 s
    assert m.settling_band == pytest.approx(SETTLING_BAND)
    assert m.settling_time == pytest.approx(5.94 - 2.0, abs=TS + 1e-9)
    assert m.final_w_d_est == pytest.approx(0.49)
    assert m.final_w_d == pytest.approx(0.5)
    assert m.peak_voltage == pytest.approx(24.0)
    assert m.time_saturated == pytest.approx(0.5)


def test_relative_band_for_a_large_deviation():
    r = make_result()
    r.data[:, COLUMN["elevation"]] *= 10.0  # peak 1 rad: band 2 % = 20 mrad
    m = compute_metrics(r)
    assert m.settling_band == pytest.approx(0.02)
    assert m.settling_time == pytest.approx(6.0 - 0.06 - 2.0, abs=TS + 1e-9)


def test_a_rise_above_the_reference_is_not_a_dip():
    r = make_result()
    r.data[:, COLUMN["elevation"]] *= -1.0
    m = compute_metrics(r)
    assert m.peak_elevation_deviation == pytest.approx(0.1)
    assert m.elevation_dip == 0.0


def test_not_settled_and_no_disturbance():
    r = make_result()
    r.data[:, COLUMN["elevation"]] = -0.05  # constant offset: never inside the band
    r.data[:, COLUMN["w_d"]] = 0.0
    assert disturbance_onset(r) == 0.0
    m = compute_metrics(r)
    assert m.onset == 0.0 and m.settling_time is None
    assert m.to_dict()["settling_time"] is None
    assert compute_metrics(r, onset=1.0).onset == 1.0


def test_settling_time_helper():
    t = np.arange(5.0)
    assert settling_time(t, np.array([0.0, 0.0, 0.0, 0.0, 0.0]), 0.1, 0.0) == 0.0
    assert settling_time(t, np.array([1.0, 1.0, 0.0, 0.0, 0.0]), 0.1, 0.0) == 2.0
    assert settling_time(t, np.array([1.0, 0.0, 0.0, 0.0, 1.0]), 0.1, 0.0) is None


def test_diverged_and_empty_results_and_json():
    r = make_result()
    cut = Result(r.data[:300], "diverged", "diverged at t = 3 s")
    m = compute_metrics(cut)
    assert m.status == "diverged" and m.t_end == pytest.approx(2.99) and m.settling_time is None
    empty = compute_metrics(Result(np.zeros((0, len(SIGNALS))), "error", "plant error at t = 0 s"))
    assert empty.status == "error" and empty.t_end == 0.0 and math.isnan(empty.peak_voltage)
    text = json.dumps(empty.to_dict(), allow_nan=False)  # NaN became null
    assert json.loads(text)["peak_voltage"] is None
