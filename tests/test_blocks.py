"""Each block on its own, against hand-computable cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from heli3dof.blocks import control, signals
from heli3dof.controller.observer import disturbance_observer
from heli3dof.controller.servo import lq_servo
from heli3dof.errors import DesignError
from heli3dof.model.linear import linear_model
from heli3dof.model.params import load_parameter_set

TS = 1e-3


@pytest.fixture(scope="module")
def model():
    return linear_model(load_parameter_set("nominal"))


# --- sensor ---------------------------------------------------------------------------------

def test_encoder_quantisation_of_known_angles():
    s = signals.Sensor()
    q4, q8 = 2 * math.pi / 4096, 2 * math.pi / 8192
    y = s.step(np.array([0.01, -0.01, 0.01]))
    # 0.01 / q4 = 6.52 -> 7 counts; -6.52 -> -7; 0.01 / q8 = 13.04 -> 13 counts
    np.testing.assert_allclose(y, [7 * q4, -7 * q4, 13 * q8], rtol=1e-15)
    assert y[0] == pytest.approx(0.0107379, abs=1e-7) and y[2] == pytest.approx(0.0099709, abs=1e-7)
    np.testing.assert_array_equal(s.step(np.array([0.4 * q4, 0.6 * q4, -0.6 * q8])), [0.0, q4, -q8])
    np.testing.assert_allclose(signals.quantise(np.array([[0.01, -0.01, 0.01]])),
                               [[7 * q4, -7 * q4, 13 * q8]])
    assert signals.Sensor(counts=None).step(np.array([0.01, 0.02, 0.03])).tolist() == [0.01, 0.02, 0.03]


def test_sensor_noise_is_seeded_and_reset_repeats_it():
    angles = np.array([0.1, 0.2, 0.3])
    s = signals.Sensor(counts=None, noise_std=(1e-3, 2e-3, 0.0), seed=42)
    first = np.array([s.step(angles).copy() for _ in range(5000)])
    s.reset()
    again = np.array([s.step(angles).copy() for _ in range(5000)])
    np.testing.assert_array_equal(first, again)
    other = signals.Sensor(counts=None, noise_std=(1e-3, 2e-3, 0.0), seed=43).step(angles)
    assert not np.array_equal(other, first[0])
    np.testing.assert_allclose(first.std(axis=0), [1e-3, 2e-3, 0.0], rtol=0.05, atol=1e-12)
    np.testing.assert_allclose(first.mean(axis=0), angles, atol=1e-4)
    # the same as numpy's generator with that seed, in blocks of (n, 3)
    ref = np.random.default_rng(42).standard_normal((4096, 3))[:5] * [1e-3, 2e-3, 0.0]
    np.testing.assert_allclose(first[:5] - angles, ref, atol=1e-15)


def test_sensor_bad_input():
    with pytest.raises(DesignError, match="encoder counts"):
        signals.Sensor(counts=(4096, 0, 8192))
    with pytest.raises(DesignError, match="noise_std"):
        signals.Sensor(noise_std=(1e-3, -1.0, 0.0))


# --- signals --------------------------------------------------------------------------------

def test_step_disturbance_timing_and_clay_torque():
    assert signals.CLAY_TORQUE == pytest.approx(0.1 * 9.81 * 0.66)
    assert signals.CLAY_TORQUE == pytest.approx(0.647, abs=5e-4)
    d = signals.clay_mass(time=2.0)
    assert d.step(1.999) == 0.0 and d.step(2.0) == pytest.approx(0.64746) and d.step(50.0) == d.step(2.0)
    t = np.arange(4000) * TS
    w = d.sample(t)
    assert np.nonzero(w)[0][0] == 2000
    np.testing.assert_array_equal(w, [d.step(x) for x in t])


def test_steps_and_ramp():
    s = signals.Steps([1.0, 3.0], [0.2, -0.1], initial=0.05)
    assert [s.step(x) for x in (0.0, 1.0, 2.9, 3.0, 9.0)] == [0.05, 0.2, 0.2, -0.1, -0.1]
    r = signals.ramp(start=1.0, stop=3.0, slope=0.5)
    t = np.array([0.0, 1.0, 2.0, 2.5, 3.0, 4.0])
    np.testing.assert_allclose(r.sample(t), [0.0, 0.0, 0.5, 0.75, 1.0, 1.0])
    np.testing.assert_allclose([r.step(x) for x in t], r.sample(t))
    assert signals.Constant(0.3).sample(t).tolist() == [0.3] * 6
    with pytest.raises(DesignError, match="strictly increasing"):
        signals.Steps([2.0, 1.0], [0.0, 1.0])


def test_rate_limiter_ramps_a_step_at_the_rate():
    # step of 1 rad at t = 0.5 s (sample 500), limited to 0.5 rad/s: 0.5 mrad more per sample
    # from sample 500 on (as a discrete rate limiter does), 1 rad reached at sample 2499
    r = signals.RateLimited(signals.step_signal(0.5, 1.0), rate=0.5)
    k = np.arange(3001)
    t = k * TS
    expected = np.clip(0.5e-3 * (k - 499), 0.0, 1.0)
    assert expected[2498] < 1.0 and expected[2499] == 1.0
    out = r.sample(t)
    np.testing.assert_allclose(out, expected, atol=1e-12)
    stepped = np.array([r.step(x) for x in t])
    np.testing.assert_allclose(stepped, expected, atol=1e-12)
    np.testing.assert_allclose(r.state, [1.0, 3.0])
    r.reset()
    assert r.step(0.0) == 0.0 and r.step(0.6) == pytest.approx(0.3) and r.step(0.8) == pytest.approx(0.4)
    # going down at the same rate, from an explicit initial value
    down = signals.RateLimited(signals.Constant(-1.0), rate=2.0, initial=1.0)
    np.testing.assert_allclose(down.sample(np.array([0.0, 0.25, 0.5, 1.0, 2.0])), [1.0, 0.5, 0.0, -1.0, -1.0])


def test_reference_pairs_two_signals():
    ref = signals.Reference(elevation=signals.step_signal(1.0, 0.1), travel=signals.ramp(0.0, 2.0, 0.2))
    np.testing.assert_allclose(ref.step(1.5), [0.1, 0.3])
    np.testing.assert_allclose(ref.sample(np.array([0.5, 1.5])), [[0.0, 0.1], [0.1, 0.3]])


def test_gusts_are_seeded_bounded_and_sample_equals_step():
    g = signals.Gusts(amplitude=0.5, duration=0.4, rate=2.0, t_end=10.0, seed=7, mean=0.1)
    t = np.arange(10000) * TS
    w = g.sample(t)
    np.testing.assert_allclose([g.step(x) for x in t[::7]], w[::7], atol=1e-12)
    np.testing.assert_array_equal(signals.Gusts(0.5, 0.4, 2.0, 10.0, seed=7, mean=0.1).sample(t), w)
    assert not np.array_equal(signals.Gusts(0.5, 0.4, 2.0, 10.0, seed=8, mean=0.1).sample(t), w)
    assert w.min() >= 0.1 - 1e-12 and w.max() > 0.2
    assert 8 <= g.starts.size <= 35  # Poisson, mean 20
    # one gust by hand: peak a at t0 + d/2
    t0, a, d = g.starts[0], g.peaks[0], g.lengths[0]
    if g.starts.size < 2 or g.starts[1] > t0 + d:
        assert g.step(t0 + d / 2) == pytest.approx(0.1 + a)


def test_chirp_is_a_linear_frequency_sweep_zero_outside_its_interval():
    c = signals.Chirp(amplitude=0.5, f0=0.2, f1=3.0, duration=10.0, start=1.0)
    t = np.arange(12001) * TS
    v = c.sample(t)
    np.testing.assert_allclose([c.step(x) for x in t[::13]], v[::13], rtol=0, atol=1e-15)
    assert (v[t < 1.0] == 0.0).all() and (v[t > 11.0] == 0.0).all()
    assert np.abs(v).max() == pytest.approx(0.5, abs=1e-4)
    # instantaneous frequency f0 + (f1 - f0) tau / duration: zero crossings at phase k pi
    tau = 4.0
    phase = 2 * math.pi * (0.2 * tau + 0.5 * 2.8 / 10.0 * tau**2)
    assert c.step(1.0 + tau) == pytest.approx(0.5 * math.sin(phase), abs=1e-15)
    on = (t >= 1.0) & (t <= 11.0)
    crossings = np.count_nonzero(np.diff(np.sign(v[on])) != 0)
    assert abs(crossings - 2 * (0.2 + 3.0) / 2 * 10.0) <= 2  # 2 x the mean frequency x duration
    down = signals.Chirp(1.0, 3.0, 0.5, 2.0)  # a falling sweep is allowed
    assert down.step(0.0) == 0.0 and down.step(2.5) == 0.0
    for bad in ({"f1": 0.0}, {"f0": -1.0}, {"duration": -1.0}, {"amplitude": math.nan}):
        with pytest.raises(DesignError):
            signals.Chirp(**{"amplitude": 1.0, "f0": 0.1, "f1": 1.0, "duration": 1.0, **bad})


def test_prbs_is_seeded_binary_and_sample_equals_step():
    p = signals.PRBS(amplitude=0.2, bit_time=0.05, duration=3.0, start=0.5, seed=4)
    t = np.arange(4001) * TS
    v = p.sample(t)
    np.testing.assert_array_equal([p.step(x) for x in t], v)
    assert (v[t < 0.5] == 0.0).all() and (v[t >= 3.5] == 0.0).all()
    assert set(np.unique(v[(t >= 0.5) & (t < 3.5)]).tolist()) == {-0.2, 0.2}
    np.testing.assert_array_equal(signals.PRBS(0.2, 0.05, 3.0, 0.5, seed=4).sample(t), v)
    assert not np.array_equal(signals.PRBS(0.2, 0.05, 3.0, 0.5, seed=5).sample(t), v)
    with pytest.raises(DesignError):
        signals.PRBS(0.2, 0.0, 1.0)


# --- compensator and saturation -------------------------------------------------------------

def test_compensator_volts_in_each_mode(model):
    w = 0.647
    assert control.Compensator(model, "exact").step(w) == pytest.approx(w / (2 * 0.1188 * 0.66))
    assert control.Compensator(model, "exact").step(w) == pytest.approx(4.126, abs=1e-3)
    J_e = 1.44 * 0.66**2 + 1.92 * 0.46**2
    assert control.Compensator(model, "paper-eq14").step(w) == pytest.approx(w / J_e)
    assert control.Compensator(model, "off").step(w) == 0.0
    with pytest.raises(DesignError, match="compensation mode"):
        control.Compensator(model, "half")


def test_exact_compensation_cancels_the_torque(model):
    # the two motors' extra thrust torque equals w_d: B u_c + D w_d = 0 on the elevation row
    u_c = control.Compensator(model, "exact").step(0.647)
    assert model.B[3] @ [u_c, u_c] + model.B_w[3, 0] * 0.647 == pytest.approx(0.0, abs=1e-14)


def test_saturation_clamps():
    s = control.Saturation(24.0)
    assert s.step(np.array([30.0, -30.0])).tolist() == [24.0, -24.0]
    assert s.step(np.array([4.2, -1.0])).tolist() == [4.2, -1.0]
    with pytest.raises(DesignError, match="V_max"):
        control.Saturation(0.0)


# --- servo and observer blocks --------------------------------------------------------------

def test_servo_feedback_and_integrators(model):
    design = lq_servo(model, sample_time=TS)
    K = design.K_d
    servo = control.LQServo(design)
    r = np.array([0.2, 0.5])
    y = np.array([0.05, 0.01, 0.1])
    xh = np.array([0.05, 0.01, 0.1, 0.3, -0.2, 0.1])
    u1 = servo.step(r, y, xh).copy()
    np.testing.assert_allclose(u1, K[:, 2:] @ xh)  # integrators start at 0
    np.testing.assert_allclose(servo.state, [TS * 0.15, TS * 0.4])
    u2 = servo.step(r, y, xh).copy()
    np.testing.assert_allclose(u2, K @ np.concatenate([[TS * 0.15, TS * 0.4], xh]))
    servo.reset()
    np.testing.assert_allclose(servo.step(r, y, xh), u1)


def test_servo_filtered_derivative_without_observer(model):
    design = lq_servo(model, sample_time=TS)
    servo = control.LQServo(design, derivative_time_constant=0.01)
    rates = np.array([0.2, -0.1, 0.05])
    r = np.zeros(2)
    for k in range(200):  # 20 filter time constants
        y = rates * k * TS
        u = servo.step(r, y)
    # after the filter settles, x = [y, rates] exactly (the filter passes ramps' slopes)
    g = servo.state.copy() - TS * np.array([-y[0], -y[2]])  # integrators before the last update
    x = np.concatenate([y, rates])
    np.testing.assert_allclose(u, design.K_d @ np.concatenate([g, x]), rtol=1e-6)
    # first sample: zero derivative
    servo.reset()
    np.testing.assert_allclose(servo.step(r, np.array([0.1, 0.0, 0.0])), design.K_d[:, 2] * 0.1)


def test_observer_block_is_the_current_estimator(model):
    o = disturbance_observer(model, sample_time=TS)
    obs = control.DisturbanceObserver(o)
    rng = np.random.default_rng(1)
    x_hat = np.zeros(7)
    for k in range(50):
        # u_prev: the input applied over the last sample (none before the first one)
        y, u_prev = rng.normal(size=3) * 0.01, (rng.normal(size=2) if k else np.zeros(2))
        x_bar = o.Phi_d @ x_hat + o.Gamma_d @ u_prev  # prediction
        x_hat = x_bar + o.M @ (y - o.C_d @ x_bar)  # correction with y[k]
        np.testing.assert_allclose(obs.step(y, u_prev), x_hat, rtol=1e-9, atol=1e-14)
    assert obs.w_d == pytest.approx(x_hat[6])
    obs.reset(np.array([0, 0, 0, 0, 0, 0, 0.5]))
    np.testing.assert_allclose(obs.state[6], 0.5)
    y = np.zeros(3)
    np.testing.assert_allclose(obs.step(y, np.zeros(2)), [0, 0, 0, 0, 0, 0, 0.5] + o.M @ (y - 0.0),
                               atol=1e-12)
    with pytest.raises(DesignError, match="x0"):
        obs.reset(np.zeros(6))


def test_block_steps_are_cheap(model):
    """Budget check of the per-sample cost (generous, shared machines): all blocks < 60 us."""
    import time

    servo = control.LQServo(lq_servo(model, sample_time=TS))
    obs = control.DisturbanceObserver(disturbance_observer(model, sample_time=TS))
    sensor, comp, sat = signals.Sensor(), control.Compensator(model), control.Saturation()
    ref, dist = signals.Reference(signals.step_signal(1.0, 0.1)), signals.clay_mass(1.0)
    angles, u, v = np.zeros(3), np.zeros(2), np.zeros(2)
    n = 5000
    t0 = time.perf_counter()
    for k in range(n):
        t = k * TS
        y = sensor.step(angles)
        xh = obs.step(y, u)
        uc = servo.step(ref.step(t), y, xh)
        c = comp.step(xh[6])
        v[0] = model.u0 + uc[0] + c
        v[1] = model.u0 + uc[1] + c
        sat.step(v)
        dist.step(t)
    per_step = (time.perf_counter() - t0) / n
    assert per_step < 60e-6, per_step
