"""Metrics of a run, on hand-made Results with known answers: the disturbance figures, the
whole-run figures (largest deviations, time saturated, time on each stop) and the tracking figures
of each reference change (rise, settling, overshoot, steady-state and RMS error), against closed
forms of exponential and second-order step responses and plain loops over the samples; the
chunked OnlineMetrics against compute_metrics bitwise; the reference changes of each signal."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from heli3dof.blocks.signals import (
    Chirp,
    Constant,
    PiecewiseLinear,
    RateLimited,
    Reference,
    Steps,
    ramp,
    step_signal,
)
from heli3dof.sim.loop import COLUMN, SIGNALS, Result
from heli3dof.sim.metrics import (
    DISTURBANCE_FIGURES,
    FINAL_WINDOW,
    SETTLING_BAND,
    STOP_TOLERANCE,
    Change,
    Metrics,
    MetricsSpec,
    OnlineMetrics,
    compute_metrics,
    disturbance_onset,
    is_metric,
    parse_step_column,
    reference_spec,
    settling_time,
    step_column,
)

TS = 0.01
STOPS = (-0.5, 0.5, -0.6, 0.6)


def blank(stop: float, ts: float = TS) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(int(round(stop / ts)) + 1) * ts
    data = np.zeros((len(t), len(SIGNALS)))
    data[:, COLUMN["time"]] = t
    return t, data


def make_result(stop: float = 10.0) -> Result:
    """Hover at 0 rad; w_d step of 0.5 N m at 2 s; the elevation dips linearly to -0.1 rad at 3 s,
    then recovers linearly to 0 at 6 s; the estimate is 0.49 N m over the last second."""
    t, data = blank(stop)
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
    # whole run: the same dip is the largest elevation error; nothing else moved
    assert m.max_elevation_deviation == pytest.approx(0.1)
    assert m.max_elevation_deviation_time == pytest.approx(3.0)
    assert m.max_travel_deviation == 0.0 and m.max_pitch == 0.0
    assert m.time_on_stop == 0.0 and m.tracking == () and m.limits() == "saturated 0.5 s"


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


def test_without_a_disturbance_there_are_no_disturbance_figures():
    """No torque: no onset, dip, settling or estimate (they would measure nothing); the whole-run
    figures still see the constant offset from t = 0; an onset given makes them."""
    r = make_result()
    r.data[:, COLUMN["elevation"]] = -0.05  # constant offset: never inside the band
    r.data[:, COLUMN["w_d"]] = 0.0
    assert disturbance_onset(r) is None
    m = compute_metrics(r)
    assert all(getattr(m, name) is None for name in DISTURBANCE_FIGURES)
    assert all(m.to_dict()[name] is None for name in DISTURBANCE_FIGURES)
    assert m.max_elevation_deviation == pytest.approx(0.05) and m.max_elevation_deviation_time == 0.0
    given = compute_metrics(r, onset=1.0)
    assert given.onset == 1.0 and given.settling_time is None and given.elevation_dip == pytest.approx(0.05)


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


# --- tracking figures against closed forms ---------------------------------------------------------

def spec_of(reference: Reference, stop: float, stops: tuple[float, ...] = STOPS) -> MetricsSpec:
    return reference_spec(reference, stop, stops)


def first_order(t: np.ndarray, start: float, initial: float, final: float, tau: float) -> np.ndarray:
    return np.where(t < start, initial, final + (initial - final) * np.exp(-(t - start) / tau))


def test_first_order_step_response_on_the_elevation():
    """y = 0.2 (1 - exp(-(t - 1)/tau)) after a 0.2 rad step at 1 s: rise time tau ln 9, settling
    (2 %) tau ln 50 from the step, no overshoot; the steady-state error the mean of 0.2 exp(..)
    over the last second; the RMS error the closed-form integral; the travel, which did not move,
    has no figure."""
    tau, stop, ts = 0.8, 12.0, 1e-3
    t, data = blank(stop, ts)
    data[:, COLUMN["elevation_ref"]] = np.where(t >= 1.0, 0.2, 0.0)
    y = first_order(t, 1.0, 0.0, 0.2, tau)
    data[:, COLUMN["elevation"]] = y
    spec = spec_of(Reference(step_signal(1.0, 0.2)), stop)
    m = compute_metrics(Result(data), spec)
    (c,) = m.tracking
    assert (c.axis, c.start, c.initial, c.final) == ("elevation", 1.0, 0.0, 0.2)
    assert c.rise_time == pytest.approx(tau * math.log(9.0), abs=ts + 1e-12)
    assert c.settling_band == pytest.approx(0.004)
    assert c.settling_time == pytest.approx(tau * math.log(50.0), abs=ts + 1e-12)
    assert c.overshoot == 0.0
    T = stop - 1.0
    mean_last = 0.2 * tau * (math.exp(-(T - FINAL_WINDOW) / tau) - math.exp(-T / tau)) / FINAL_WINDOW
    assert c.steady_state_error == pytest.approx(mean_last, rel=2e-3)
    rms = math.sqrt(0.04 * tau / 2.0 * (1.0 - math.exp(-2.0 * T / tau)) / T)
    assert c.rms_error == pytest.approx(rms, rel=2e-3)
    assert c.peak_pitch == 0.0 and c.time_saturated == 0.0 and c.time_on_stop == 0.0
    assert all(getattr(m, name) is None for name in DISTURBANCE_FIGURES)  # no torque
    assert m.max_elevation_deviation == pytest.approx(0.2) and m.max_elevation_deviation_time == 1.0


def second_order(t: np.ndarray, zeta: float, wn: float) -> np.ndarray:
    """The unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), 0 < zeta < 1."""
    wd = wn * math.sqrt(1.0 - zeta**2)
    return 1.0 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(wd * t))


@pytest.mark.parametrize(("initial", "final"), [(0.0, 1.0), (0.3, -0.5)], ids=["up", "down"])
def test_second_order_step_response_on_the_travel(initial: float, final: float):
    """An underdamped travel step at 2 s: overshoot 100 exp(-pi zeta / sqrt(1 - zeta^2)) %, rise and
    settling times where the closed form crosses 10 %, 90 % and the 2 % band for the last time
    (brentq on the formula), up and down."""
    zeta, wn, stop, ts, start = 0.4, 2.0, 20.0, 1e-3, 2.0
    t, data = blank(stop, ts)
    size = final - initial
    data[:, COLUMN["travel_ref"]] = np.where(t >= start, final, initial)
    unit = second_order(np.maximum(t - start, 0.0), zeta, wn)
    data[:, COLUMN["travel"]] = initial + size * unit
    data[:, COLUMN["elevation"]] = 0.0
    spec = spec_of(Reference(Constant(0.0), step_signal(start, final, initial)), stop)
    (c,) = compute_metrics(Result(data), spec).tracking
    assert c.axis == "travel" and (c.initial, c.final) == (initial, final)
    assert c.overshoot == pytest.approx(100.0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), rel=1e-4)

    def f(x: float, level: float) -> float:
        return float(second_order(np.array([x]), zeta, wn)[0]) - level

    t10, t90 = brentq(f, 0.0, 1.0, args=(0.1,)), brentq(f, 0.0, 2.0, args=(0.9,))
    assert c.rise_time == pytest.approx(t90 - t10, abs=ts + 1e-12)
    # the last exit from the band 2 % x |size| (> 2 mrad): the envelope bounds it, brentq finds it
    band = 0.02 * abs(size)
    wd = wn * math.sqrt(1 - zeta**2)
    grid = np.arange(0.0, 15.0, 1e-3)
    outside = np.nonzero(np.abs(second_order(grid, zeta, wn) - 1.0) * abs(size) > band)[0][-1]
    last = brentq(lambda x: abs(size) * abs(f(x, 1.0)) - band, grid[outside], grid[outside + 1])
    assert c.settling_time == pytest.approx(last, abs=ts + 1e-9) and last < 4.0 * math.pi / wd


def test_several_changes_each_in_its_window():
    """Two elevation steps and a travel ramp: each change measured from its own start over its
    own window, with its own levels; the first change's steady-state error over the second
    before the next change."""
    stop, ts = 30.0, 1e-3
    t, data = blank(stop, ts)
    elevation = Steps([2.0, 12.0], [0.3, 0.1])
    travel = ramp(10.0, 13.0, 0.5)  # 0 -> 1.5 rad over 3 s
    ref = Reference(elevation, travel)
    data[:, COLUMN["elevation_ref"]] = elevation.sample(t)
    data[:, COLUMN["travel_ref"]] = travel.sample(t)
    y = first_order(t, 2.0, 0.0, 0.3, 0.5)
    y = np.where(t < 12.0, y, first_order(t, 12.0, float(y[t < 12.0][-1]), 0.1, 0.5))
    data[:, COLUMN["elevation"]] = y
    data[:, COLUMN["travel"]] = np.interp(t, [0, 10.5, 13.5, stop], [0, 0, 1.5, 1.5])  # 0.5 s late
    m = compute_metrics(Result(data), spec_of(ref, stop))
    first, second, move = m.tracking
    assert (first.axis, first.start, first.initial, first.final) == ("elevation", 2.0, 0.0, 0.3)
    assert (second.axis, second.start, second.initial, second.final) == ("elevation", 12.0, 0.3, 0.1)
    assert (move.axis, move.start, move.initial, move.final) == ("travel", 10.0, 0.0, 1.5)
    assert first.settling_time == pytest.approx(0.5 * math.log(50.0), abs=ts + 1e-12)  # from 2 s
    assert second.settling_time == pytest.approx(0.5 * math.log(0.2 / 0.004), abs=ts + 1e-12)  # from 12 s
    assert second.rise_time == pytest.approx(0.5 * math.log(9.0), abs=ts + 1e-12)  # downward
    window = (t >= 11.0) & (t < 12.0)
    assert first.steady_state_error == pytest.approx(float(np.mean(0.3 - y[window])), rel=1e-9)
    # the travel lags the ramp by 0.5 s: the error is 0.25 rad while both move, so the RMS is known
    e = data[:, COLUMN["travel_ref"]] - data[:, COLUMN["travel"]]
    assert move.rms_error == pytest.approx(math.sqrt(np.mean(e[t >= 10.0] ** 2)), rel=1e-12)
    assert move.rise_time == pytest.approx(0.8 * 3.0, abs=ts + 1e-12)  # 10 % at 10.8 s, 90 % at 13.2 s
    assert move.settling_time == pytest.approx(13.5 - 0.02 * 3 - 10.0, abs=ts + 1e-12)
    assert move.steady_state_error == pytest.approx(0.0, abs=1e-15)
    flat = m.flat()
    assert flat["elevation_settling_time"] == first.settling_time
    assert flat["elevation_2_settling_time"] == second.settling_time
    assert flat["travel_rms_error"] == move.rms_error and "travel_2_rms_error" not in flat


def test_a_change_the_run_did_not_finish_has_no_steady_state_error():
    stop, ts = 10.0, 1e-2
    t, data = blank(stop, ts)
    data[:, COLUMN["elevation_ref"]] = np.where(t >= 1.0, 0.2, 0.0)
    data[:, COLUMN["elevation"]] = first_order(t, 1.0, 0.0, 0.2, 0.5)
    spec = spec_of(Reference(step_signal(1.0, 0.2)), stop)
    whole = compute_metrics(Result(data), spec).tracking[0]
    cut = compute_metrics(Result(data[:500], "diverged", "diverged"), spec).tracking[0]
    assert whole.steady_state_error is not None and cut.steady_state_error is None
    assert cut.rise_time == whole.rise_time  # reached before the end
    never = compute_metrics(Result(data[:100]), spec).tracking[0]  # ends at 0.99 s, before the step
    assert never.rms_error is None and never.rise_time is None and never.time_on_stop == 0.0


def test_time_on_each_stop_and_overshoot_into_a_stop():
    """The elevation rests on its lower stop for 1.5 s (within 1e-5 rad, as the FMU's resting arm),
    the pitch on its upper one for 0.7 s, overlapping 0.2 s: each stop's time, and the union."""
    stop = 5.0
    t, data = blank(stop)
    eps = np.zeros(len(t))
    lower = (t >= 1.0 - 1e-9) & (t < 2.5 - 1e-9)
    eps[lower] = STOPS[0] + 1e-5
    eps[(t >= 0.9) & (t < 1.0 - 1e-9)] = STOPS[0] + 2 * STOP_TOLERANCE  # near, not on it
    rho = np.zeros(len(t))
    upper = (t >= 2.3 - 1e-9) & (t < 3.0 - 1e-9)
    rho[upper] = STOPS[3]
    data[:, COLUMN["elevation"]], data[:, COLUMN["pitch"]] = eps, rho
    m = compute_metrics(Result(data), MetricsSpec(stops=STOPS))
    assert m.time_on_eps_min == pytest.approx(1.5) and m.time_on_rho_max == pytest.approx(0.7)
    assert m.time_on_eps_max == 0.0 and m.time_on_rho_min == 0.0
    assert m.time_on_stop == pytest.approx(2.0)  # 1.0 ... 3.0 s
    assert m.max_pitch == STOPS[3] and m.max_pitch_time == pytest.approx(2.3)
    assert m.limits() == "on the lower elevation stop 1.5 s, on the upper pitch stop 0.7 s"
    # no stops in the spec (or stops at +-1000 rad and beyond): never on one
    assert compute_metrics(Result(data)).time_on_stop == 0.0
    assert compute_metrics(Result(data), MetricsSpec(stops=(-1e3, 1e3, -2e3, 2e3))).time_on_stop == 0.0
    # a plant without stops that passes the stop angle counts as on it (the rig would lie there)
    data[:, COLUMN["elevation"]] = np.where(lower, STOPS[0] - 0.2, 0.0)
    assert compute_metrics(Result(data), MetricsSpec(stops=STOPS)).time_on_eps_min == pytest.approx(1.5)


# --- OnlineMetrics == compute_metrics, bitwise ---------------------------------------------------

def busy_result(stop: float = 12.0, ts: float = 1e-3, torque: bool = True) -> tuple[Result, MetricsSpec]:
    """A run with everything: two elevation steps, a rate-limited travel step, a wind torque at
    4 s, quantised-looking noise, a clamped voltage, time on a stop."""
    rng = np.random.default_rng(5)
    t, data = blank(stop, ts)
    elevation, travel = Steps([1.0, 6.0], [0.2, -0.1]), RateLimited(step_signal(2.0, 0.8), 0.5)
    ref = Reference(elevation, travel)
    data[:, COLUMN["elevation_ref"]] = elevation.sample(t)
    data[:, COLUMN["travel_ref"]] = travel.sample(t)
    q = 2 * math.pi / 4096
    eps = first_order(t, 1.0, -0.5, 0.2, 0.4)
    eps = np.where(t < 6.0, eps, first_order(t, 6.0, 0.2, -0.1, 0.6)) + q * rng.integers(-1, 2, len(t))
    eps[t < 0.5] = -0.5  # on the lower stop at first
    data[:, COLUMN["elevation"]] = eps
    data[:, COLUMN["travel"]] = np.interp(t, [0, 2.5, 4.5, stop], [0, 0, 0.85, 0.8])
    data[:, COLUMN["pitch"]] = 0.3 * np.sin(t)
    if torque:
        data[:, COLUMN["w_d"]] = np.where(t >= 4.0, 0.6, 0.0)
    data[:, COLUMN["w_d_est"]] = rng.standard_normal(len(t))
    v = 5.0 + rng.standard_normal((len(t), 2))
    data[:, COLUMN["V_f"]:COLUMN["V_b"] + 1] = v
    cmd = v.copy()
    cmd[(t > 7.0) & (t < 7.3), 1] += 1.0
    data[:, COLUMN["V_f_cmd"]:COLUMN["V_b_cmd"] + 1] = cmd
    return Result(data), spec_of(ref, float(t[-1]))


@pytest.mark.parametrize("torque", [True, False], ids=["disturbed", "calm"])
@pytest.mark.parametrize("chunk", [7, 500, 4096, 20000])
def test_online_metrics_equal_the_whole_run_bitwise(chunk: int, torque: bool):
    result, spec = busy_result(torque=torque)
    whole = compute_metrics(result, spec)
    online = OnlineMetrics(len(result.data), 1e-3, 1, spec)
    for k in range(0, len(result.data), chunk):
        online.add(result.data[k:k + chunk])
    assert online.finish("ok", "") == whole
    assert len(whole.tracking) == 3 and whole.time_on_eps_min > 0 and whole.time_saturated > 0
    assert (whole.onset is not None) == torque


def test_online_metrics_of_a_run_that_ended_early():
    result, spec = busy_result()
    cut = Result(result.data[:6500], "diverged", "diverged at t = 6.5 s")
    online = OnlineMetrics(len(result.data), 1e-3, 1, spec)
    for k in range(0, 6500, 999):
        online.add(cut.data[k:min(k + 999, 6500)])
    m = online.finish("diverged", "diverged at t = 6.5 s")
    assert m == compute_metrics(cut, spec)
    assert m.tracking[1].steady_state_error is None and m.tracking[0].steady_state_error is not None


def test_the_figures_against_plain_loops_over_the_samples():
    """Each tracking figure of the busy run by a plain Python loop over its samples."""
    result, spec = busy_result()
    m = compute_metrics(result, spec)
    t, pitch = result["time"].tolist(), result["pitch"].tolist()
    clamped = ((result["V_f_cmd"] != result["V_f"]) | (result["V_b_cmd"] != result["V_b"])).tolist()
    for c, s in zip(spec.changes, m.tracking, strict=True):
        y, r = result[c.axis].tolist(), result[f"{c.axis}_ref"].tolist()
        idx = [i for i in range(len(t)) if c.start <= t[i] < c.end]
        size = abs(c.final - c.initial)
        sign = 1.0 if c.final > c.initial else -1.0
        low = next(t[i] for i in idx if (y[i] - c.initial) * sign >= 0.1 * size)
        high = next(t[i] for i in idx if (y[i] - c.initial) * sign >= 0.9 * size)
        assert s.rise_time == high - low
        band = max(0.02 * size, SETTLING_BAND)
        last = max(i for i in idx if abs(y[i] - c.final) > band)
        assert s.settling_time == t[last + 1] - c.start
        over = max((y[i] - c.final) * sign for i in idx)
        assert s.overshoot == pytest.approx(100.0 * max(0.0, over) / size, rel=1e-12)
        rms = math.sqrt(sum((r[i] - y[i]) ** 2 for i in idx) / len(idx))
        assert s.rms_error == pytest.approx(rms, rel=1e-12)
        steady = [r[i] - y[i] for i in idx if t[i] >= c.close - FINAL_WINDOW]
        assert s.steady_state_error == pytest.approx(sum(steady) / len(steady), rel=1e-9)
        assert s.peak_pitch == max(abs(pitch[i]) for i in idx)
        assert s.time_saturated == pytest.approx(sum(clamped[i] for i in idx) * 1e-3, rel=1e-12)
    # the voltage clamped from 7 to 7.3 s: in the second elevation step's window and the travel's
    assert m.tracking[0].time_saturated == 0.0
    assert m.tracking[1].time_saturated == m.tracking[2].time_saturated == pytest.approx(0.3, abs=1.5e-3)


# --- the changes of a reference, known before the run --------------------------------------------

def test_reference_changes_of_each_signal():
    assert Constant(0.3).changes() == []
    steps = Steps([1.0, 2.0, 3.0], [0.2, 0.2, -0.1], initial=0.05)
    assert steps.changes() == [(1.0, 0.05, 0.2), (3.0, 0.2, -0.1)]  # 0.2 -> 0.2 is none
    assert ramp(2.0, 5.0, 0.1).changes() == [(2.0, 0.0, pytest.approx(0.3))]
    # a trapezoid: up (two segments, one change), hold, down
    trapezoid = PiecewiseLinear([0.0, 1.0, 2.0, 4.0, 5.0], [0.0, 0.5, 1.0, 1.0, 0.0])
    assert trapezoid.changes() == [(0.0, 0.0, 1.0), (4.0, 1.0, 0.0)]
    # the rate limiter: the target's changes; one at t = 0 the limiter starts on is none
    assert RateLimited(step_signal(1.0, 0.2), 0.5).changes() == [(1.0, 0.0, 0.2)]
    assert RateLimited(Steps([0.0, 4.0], [0.2, 0.1]), 0.5).changes() == [(4.0, 0.2, 0.1)]
    assert RateLimited(Steps([0.0], [0.2]), 0.5, initial=-0.1).changes() == [(0.0, -0.1, 0.2)]
    assert RateLimited(ramp(0.0, 2.0, 0.1), 0.5).changes() == [(0.0, 0.0, pytest.approx(0.2))]
    assert Chirp(1.0, 0.1, 1.0, 2.0).changes() is None  # not a reference's kind: no figures


def test_the_windows_of_a_spec():
    spec = reference_spec(Reference(Steps([1.0, 4.0, 50.0], [0.2, 0.0, 0.1]), Constant(0.1)), 10.0, STOPS)
    assert spec.changes == (Change("elevation", 1.0, 4.0, 4.0, 0.0, 0.2),
                            Change("elevation", 4.0, math.inf, 10.0, 0.2, 0.0))  # the step at 50 s is after
    tol = STOP_TOLERANCE
    assert spec.thresholds == (STOPS[0] + tol, STOPS[1] - tol, STOPS[2] + tol, STOPS[3] - tol)


def test_column_names_and_limits_text():
    assert step_column("elevation", 1, "rise_time") == "elevation_rise_time"
    assert step_column("travel", 3, "overshoot") == "travel_3_overshoot"
    assert parse_step_column("travel_3_overshoot") == ("travel", 3, "overshoot")
    assert parse_step_column("elevation_settling_time") == ("elevation", 1, "settling_time")
    assert parse_step_column("elevation_1_settling_time") is None
    assert parse_step_column("pitch_rise_time") is None
    assert is_metric("elevation_dip") and is_metric("time_on_eps_min") and not is_metric("dip")
    calm = (None,) * 8
    m = Metrics("ok", "", 1.0, *calm, peak_voltage=24.0, time_saturated=0.25, time_on_eps_max=2.0)
    assert m.limits() == "on the upper elevation stop 2 s, saturated 0.25 s"
    assert Metrics("ok", "", 1.0, *calm, peak_voltage=5.0, time_saturated=0.0).limits() == ""
