"""LQ servo and disturbance observer designs against independent optimality conditions and simulations."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from scipy.linalg import expm, solve_continuous_are, solve_continuous_lyapunov, solve_discrete_lyapunov

from heli3dof.blocks.control import DisturbanceObserver, LQServo
from heli3dof.blocks.signals import CLAY_TORQUE, ENCODER_COUNTS, Sensor
from heli3dof.controller.design import design_report
from heli3dof.controller.discrete import discrete_extended_system, discretise
from heli3dof.controller.observer import (
    DEFAULT_MEASUREMENT_NOISE,
    DEFAULT_OBSERVER_POLES,
    DEFAULT_PROCESS_NOISE,
    disturbance_observer,
)
from heli3dof.controller.servo import DEFAULT_Q, DEFAULT_R, dlq_riccati, lq_lmi, lq_servo
from heli3dof.errors import DesignError
from heli3dof.model.linear import linear_model
from heli3dof.model.params import load_parameter_set

TS = 1e-3


@pytest.fixture(scope="module")
def model():
    return linear_model(load_parameter_set("nominal"))


@pytest.fixture(scope="module")
def servo(model):
    return lq_servo(model, sample_time=TS)


@pytest.fixture(scope="module")
def observer(model):
    return disturbance_observer(model, sample_time=TS)


def _zoh(A: np.ndarray, B: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretisation by the block matrix exponential (independent of python-control)."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * ts)
    return E[:n, :n], E[:n, n:]


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def _extended(model) -> tuple[np.ndarray, np.ndarray]:
    C = np.zeros((2, 6))
    C[0, 0] = C[1, 2] = 1.0
    A_e = np.zeros((8, 8))
    A_e[:2, 2:] = -C
    A_e[2:, 2:] = model.A
    B_e = np.zeros((8, 2))
    B_e[2:] = model.B
    return A_e, B_e


# --- LQ servo -------------------------------------------------------------------------------

def test_riccati_gain_is_lq_optimal_in_the_paper_sign(model, servo):
    A_e, B_e = _extended(model)
    Q, R, K = DEFAULT_Q, DEFAULT_R, servo.K
    A_cl = A_e + B_e @ K  # paper: u = K x_e
    assert np.all(np.linalg.eigvals(A_cl).real < 0)
    # cost of this gain (Lyapunov), and the stationarity condition of the optimum
    P = solve_continuous_lyapunov(A_cl.T, -(Q + K.T @ R @ K))
    np.testing.assert_allclose(K, -np.linalg.solve(R, B_e.T @ P), rtol=1e-6, atol=1e-6)
    # the same from scipy's Riccati solver
    P_are = solve_continuous_are(A_e, B_e, Q, R)
    np.testing.assert_allclose(K, -np.linalg.solve(R, B_e.T @ P_are), rtol=1e-6, atol=1e-6)
    # the integrator block of the Riccati equation: K_I^T R K_I = Q_I (the integrals enter nothing)
    K_I = K[:, :2]
    np.testing.assert_allclose(K_I.T @ R @ K_I, Q[:2, :2], rtol=1e-8, atol=1e-10)
    # a positive integral of r - y (reference above) raises both voltages
    assert K[0, 0] > 0 and K[1, 0] > 0


def test_discrete_riccati_gain_is_optimal_for_the_sampled_loop(model, servo):
    Phi, Gam = _zoh(model.A, model.B, TS)
    Phi_e = np.eye(8)
    Phi_e[:2, 2:] = -TS * np.array([[1.0, 0, 0, 0, 0, 0], [0, 0, 1.0, 0, 0, 0]])
    Phi_e[2:, 2:] = Phi
    Gam_e = np.vstack([np.zeros((2, 2)), Gam])
    np.testing.assert_allclose(servo.Phi_e, Phi_e, rtol=1e-10, atol=1e-13)
    Q, R, K = DEFAULT_Q, DEFAULT_R, servo.K_d
    A_cl = Phi_e + Gam_e @ K
    assert np.abs(np.linalg.eigvals(A_cl)).max() < 1.0
    np.testing.assert_allclose(np.sort_complex(servo.poles_d), np.sort_complex(np.linalg.eigvals(A_cl)))
    P = solve_discrete_lyapunov(A_cl.T, Q + K.T @ R @ K)
    K_opt = -np.linalg.solve(R + Gam_e.T @ P @ Gam_e, Gam_e.T @ P @ Phi_e)
    assert _rel(K, K_opt) < 1e-6
    # at 1 ms the sampled design is close to the continuous one
    assert _rel(K, servo.K) < 0.01


def test_lmi_gain_equals_riccati_gain(model, servo):
    pytest.importorskip("cvxpy")
    lmi = lq_servo(model, sample_time=TS, method="lmi")
    rel_c, rel_d = _rel(lmi.K, servo.K), _rel(lmi.K_d, servo.K_d)
    assert rel_c < 1e-3, rel_c
    assert rel_d < 1e-3, rel_d
    assert np.all(lmi.poles.real < 0) and np.all(servo.poles.real < 0)
    assert np.abs(lmi.poles_d).max() < 1.0 and np.abs(servo.poles_d).max() < 1.0


def test_lmi_discrete_at_a_coarse_sample_time(model):
    pytest.importorskip("cvxpy")
    ts = 0.02
    Phi_e, Gam_e = discrete_extended_system(model, ts)
    K_lmi = lq_lmi(Phi_e, Gam_e, DEFAULT_Q, DEFAULT_R, sample_time=ts)
    K_ric = dlq_riccati(Phi_e, Gam_e, DEFAULT_Q, DEFAULT_R)
    assert _rel(K_lmi, K_ric) < 1e-3


def test_missing_lmi_extra_gives_a_clear_message(model, monkeypatch):
    monkeypatch.setitem(sys.modules, "cvxpy", None)  # import cvxpy -> ImportError
    with pytest.raises(DesignError, match=r"heli3dof\[lmi\]"):
        lq_servo(model, sample_time=TS, method="lmi")


def test_missing_clarabel_gives_a_clear_message(model, monkeypatch):
    cp = pytest.importorskip("cvxpy")
    monkeypatch.setattr(cp, "installed_solvers", lambda: ["SCS"])
    with pytest.raises(DesignError, match=r"Clarabel.*heli3dof\[lmi\]"):
        lq_servo(model, sample_time=TS, method="lmi")


# --- observer -------------------------------------------------------------------------------

def test_observer_poles_continuous_and_discrete(model, observer):
    p = np.array(DEFAULT_OBSERVER_POLES)
    A_d, C_d = observer.A_d, observer.C_d
    poles = np.linalg.eigvals(A_d - observer.G @ C_d)  # eigenvalues of a non-normal matrix: ~1e-7
    np.testing.assert_allclose(np.sort(poles.real), np.sort(p), rtol=1e-6)
    np.testing.assert_allclose(poles.imag, 0.0, atol=1e-6)
    np.testing.assert_allclose(np.sort(observer.poles.real), np.sort(poles.real))
    Phi_d, Gam_d = _zoh(A_d, observer.B_d, TS)
    np.testing.assert_allclose(observer.Phi_d, Phi_d, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(observer.Gamma_d, Gam_d, rtol=1e-10, atol=1e-15)
    # error dynamics of the current estimator: e[k+1] = (I - M C) Phi e[k]
    err = np.linalg.eigvals((np.eye(7) - observer.M @ C_d) @ Phi_d)
    np.testing.assert_allclose(np.sort(err.real), np.sort(np.exp(p * TS)), rtol=1e-8)
    np.testing.assert_allclose(err.imag, 0.0, atol=1e-8)
    assert np.abs(observer.poles_d).max() < 1.0


def test_observer_complex_poles(model):
    p = [-6 + 3j, -6 - 3j, -9, -10, -11 + 1j, -11 - 1j, -14]
    o = disturbance_observer(model, sample_time=0.01, poles=p)
    np.testing.assert_allclose(np.sort_complex(o.poles), np.sort_complex(np.array(p)), rtol=1e-6)
    np.testing.assert_allclose(np.sort_complex(o.poles_d), np.sort_complex(np.exp(np.array(p) * 0.01)),
                               rtol=1e-8)


def test_kalman_observer_is_the_steady_state_filter(model):
    o = disturbance_observer(model, sample_time=TS, method="kalman")
    assert np.all(o.poles.real < 0) and np.abs(o.poles_d).max() < 1.0
    # continuous: G = P C^T V^-1 with P of the filter Riccati equation (scipy, dual form)
    W = np.diag(DEFAULT_PROCESS_NOISE)
    V = np.diag(DEFAULT_MEASUREMENT_NOISE) * TS
    Gn = np.zeros((7, 4))
    Gn[3:, :] = np.eye(4)
    P = solve_continuous_are(o.A_d.T, o.C_d.T, Gn @ W @ Gn.T, V)
    np.testing.assert_allclose(o.G, P @ o.C_d.T @ np.linalg.inv(V), rtol=1e-5, atol=1e-8)
    # the sampled filter has (to first order in Ts) the continuous filter's poles
    s_d = np.log(o.poles_d.astype(complex)) / TS
    for s in o.poles:
        assert np.min(np.abs(s_d - s)) < 0.01 * abs(s)


def _closed_loop_estimate(model, servo, obs_design, quantise: bool,
                          t_end: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear plant (expm ZOH), sensor, observer, servo on the estimate; constant w_d from t = 0."""
    Phi, Gam = _zoh(model.A, np.hstack([model.B, model.B_w]), TS)
    sensor = Sensor(ENCODER_COUNTS if quantise else None)
    obs, ctl = DisturbanceObserver(obs_design), LQServo(servo)
    x, u, r = np.zeros(6), np.zeros(2), np.zeros(2)
    n = int(round(t_end / TS))
    w_hat = np.empty(n)
    for k in range(n):
        y = sensor.step(x[:3])
        xh = obs.step(y, u)
        u = ctl.step(r, y, xh).copy()
        x = Phi @ x + Gam @ np.array([u[0], u[1], CLAY_TORQUE])
        w_hat[k] = xh[6]
    return np.arange(n) * TS, w_hat


def _settling_time(t: np.ndarray, w: np.ndarray, tol: float = 0.01) -> float:
    outside = np.nonzero(np.abs(w - CLAY_TORQUE) > tol * CLAY_TORQUE)[0]
    assert outside.size < len(t), "never within tolerance"
    return float(t[outside[-1] + 1]) if outside.size else 0.0


def test_observer_converges_in_a_time_set_by_its_poles(model, servo, observer):
    t, w = _closed_loop_estimate(model, servo, observer, quantise=False, t_end=2.0)
    t1 = _settling_time(t, w)
    # slowest pole -8 1/s: exp(-8 t) reaches 1 % at 0.58 s; the sum of modes takes a little longer
    assert 0.5 < t1 < 1.2, t1
    assert abs(w[-1] - CLAY_TORQUE) < 1e-5
    fast = disturbance_observer(model, sample_time=TS, poles=2 * np.array(DEFAULT_OBSERVER_POLES))
    t2 = _settling_time(*_closed_loop_estimate(model, servo, fast, quantise=False, t_end=1.0))
    assert 1.7 < t1 / t2 < 2.3, (t1, t2)  # twice as fast poles, twice as fast


def test_observer_converges_with_encoder_quantisation(model, servo, observer):
    t, w = _closed_loop_estimate(model, servo, observer, quantise=True, t_end=3.0)
    # each 1.5 mrad step of the elevation encoder kicks the raw estimate (~1 % rms, peaks ~3 %);
    # its 0.5 s running mean settles within 1 % a little after the noise-free estimate (0.83 s)
    n = 500
    mean = np.convolve(w, np.ones(n) / n, mode="valid")
    assert _settling_time(t[n - 1:], mean) < 1.4
    late = t > 1.5
    assert np.abs(w[late] - CLAY_TORQUE).max() < 0.05 * CLAY_TORQUE
    assert abs(w[late].mean() - CLAY_TORQUE) < 0.003 * CLAY_TORQUE


# --- bad input ------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, match", [
    ({"R": [[0.05, 0.0], [0.0, -1.0]]}, "R must be positive definite"),
    ({"R": np.zeros((2, 2))}, "R must be positive definite"),
    ({"R": np.eye(3)}, r"R must be a 2x2 matrix, got shape \(3, 3\)"),
    ({"Q": np.eye(7)}, r"Q must be a 8x8 matrix, got shape \(7, 7\)"),
    ({"Q": -np.eye(8)}, "Q must be positive semi-definite"),
    ({"Q": np.triu(np.ones((8, 8)))}, "Q must be symmetric"),
    ({"sample_time": 0.0}, "sample_time"),
    ({"sample_time": -1e-3}, "sample_time"),
    ({"sample_time": float("nan")}, "sample_time"),
    ({"method": "hinf"}, "method must be one of"),
])
def test_servo_bad_input(model, kwargs, match):
    with pytest.raises(DesignError, match=match):
        lq_servo(model, **kwargs)


@pytest.mark.parametrize("kwargs, match", [
    ({"poles": [-8, -9, -10, -11, -12, -13, 0.5]}, "poles must all have a negative real part"),
    ({"poles": [-8, -9, -10, -11, -12, 1j, -1j]}, "poles must all have a negative real part"),
    ({"poles": [-8, -9, -10]}, "poles must be 7 numbers"),
    ({"poles": [-8, -9, -10, -11, -12, -13 + 1j, -14]}, "complex-conjugate pairs"),
    ({"poles": [-8, -8, -8, -8, -9, -10, -11]}, "observer poles: continuous pole placement failed"),
    ({"sample_time": 0}, "sample_time"),
    ({"method": "luenberger"}, "observer method must be one of"),
    ({"method": "kalman", "measurement_noise": [1e-7, 0.0, 1e-7]}, "measurement_noise"),
    ({"method": "kalman", "process_noise": [1.0, 1.0]}, "process_noise"),
])
def test_observer_bad_input(model, kwargs, match):
    with pytest.raises(DesignError, match=match):
        disturbance_observer(model, **kwargs)


def test_discretise_bad_sample_time(model):
    with pytest.raises(DesignError, match="sample_time"):
        discretise(model.A, model.B, -0.1)


# --- report ---------------------------------------------------------------------------------

def test_design_report_text_and_json(servo, observer):
    text = design_report("nominal", "riccati", TS, as_json=False)
    assert "u0 = 4.20386 V" in text
    for word in ("servo gain K", "observer gain G", "servo closed-loop poles", "observer poles", "g_eps"):
        assert word in text
    data = json.loads(design_report("nominal", "riccati", TS, as_json=True))
    assert data["u0"] == pytest.approx(4.2039, abs=1e-4)
    assert data["sample_time"] == TS and data["method"] == "riccati"
    assert np.array(data["K"]).shape == (2, 8) and np.array(data["G"]).shape == (7, 3)
    np.testing.assert_allclose(data["K"], servo.K)
    assert len(data["servo_poles_d"]) == 8 and len(data["observer_poles"]) == 7
    assert all(re < 0 for re, _ in data["servo_poles"])
    assert all(abs(complex(re, im)) < 1 for re, im in data["observer_poles_d"])


def test_design_report_refuses_negative_hover():
    with pytest.raises(DesignError, match="allow_negative_hover"):
        design_report("quanser-catalog", "riccati", TS, as_json=False)
