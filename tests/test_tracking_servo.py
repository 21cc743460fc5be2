"""The tracking servo's feedback design against independent references: the discrete Riccati
equation (scipy) on a ZOH by the matrix exponential, the placed observer poles, the cheap-control
limit of the integrator poles, and its affine map against the sample done block by block."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, solve_discrete_are

from heli3dof.blocks.control import DisturbanceObserver
from heli3dof.controller.observer import DEFAULT_OBSERVER_POLES
from heli3dof.controller.tracking_servo import (
    MAP_INPUTS,
    MAP_OUTPUTS,
    TRACKING_DEVIATIONS,
    affine_map,
    tracking_servo,
)
from heli3dof.model.linear import linear_model
from heli3dof.model.params import load_parameter_set

TS = 1e-3


@pytest.fixture(scope="module")
def design():
    return tracking_servo(linear_model(load_parameter_set("nominal")), sample_time=TS)


def _zoh(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * TS)
    return E[:n, :n], E[:n, n:]


def test_gain_solves_the_discrete_riccati_equation_of_bryson_weights(design):
    model = linear_model(load_parameter_set("nominal"))
    Phi, Gam = _zoh(model.A, model.B)
    C = np.zeros((2, 6))
    C[0, 0] = C[1, 2] = 1.0
    Phi_e = np.block([[np.eye(2), -TS * C], [np.zeros((6, 2)), Phi]])
    Gam_e = np.vstack([np.zeros((2, 2)), Gam])
    Q = np.diag(1.0 / np.asarray(TRACKING_DEVIATIONS) ** 2)
    R = np.eye(2)  # 1 V of motor voltage per listed deviation
    P = solve_discrete_are(Phi_e, Gam_e, Q, R)
    K = -np.linalg.solve(R + Gam_e.T @ P @ Gam_e, Gam_e.T @ P @ Phi_e)
    np.testing.assert_allclose(design.servo.K_d, K, rtol=1e-6, atol=1e-9 * np.abs(K).max())


def test_observer_poles_are_twice_the_papers(design):
    o = design.observer
    achieved = np.sort_complex(np.linalg.eigvals(o.Phi_d - o.Phi_d @ o.M @ o.C_d))
    wanted = np.sort_complex(np.exp(2.0 * np.array(DEFAULT_OBSERVER_POLES) * TS).astype(complex))
    np.testing.assert_allclose(achieved, wanted, atol=1e-9)


def test_integrator_poles_follow_the_weight_ratios(design):
    """With weights this much larger than the input weight, the slow integrator poles approach
    -sqrt(q_g / q_angle) of each axis (the documented reason for the deviations chosen)."""
    s = np.log(design.servo.poles_d.astype(complex)) / TS
    slow = np.sort(s[np.abs(s.imag) < 1e-9].real)[::-1][:2]
    d = TRACKING_DEVIATIONS
    expect = np.sort([-d[2] / d[0], -d[4] / d[1]])[::-1]  # -sqrt(q_g/q) = -dev_angle/dev_g
    np.testing.assert_allclose(slow, expect, rtol=0.05)
    assert np.abs(design.servo.poles_d).max() < 1.0


def test_affine_map_is_the_sample_done_block_by_block(design):
    rng = np.random.default_rng(7)
    F = affine_map(design)
    assert F.shape == (len(MAP_OUTPUTS), len(MAP_INPUTS))
    obs = DisturbanceObserver(design.observer)
    K, kc, u0 = design.servo.K_d, design.compensation_gain, design.u0
    g = rng.normal(size=2) * 1e-2
    du_prev = np.zeros(2)
    V_prev, uff_prev = np.full(2, u0), np.zeros(2)
    xc = obs.state.copy()
    for _ in range(50):
        y, r = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.1
        uff = rng.normal(size=2)
        s = np.concatenate([y, xc, g, V_prev, [1.0], r, uff, uff_prev])
        out = F @ s
        # the same sample with the observer block and the documented equations
        xhat = obs.step(y - r, du_prev).copy()
        cmd = u0 + uff + K[:, :2] @ g + K[:, 2:] @ xhat[:6] + kc * xhat[6]
        g_next = g + TS * (r[[0, 2]] - y[[0, 2]])
        np.testing.assert_allclose(out, np.concatenate([xhat, g_next, cmd]), rtol=1e-10, atol=1e-12)
        V = np.clip(cmd, -24.0, 24.0) + rng.normal(size=2) * 0.01  # any applied voltage
        du_prev = V - u0 - uff
        xc, g, V_prev, uff_prev = xhat, g_next, V, uff
