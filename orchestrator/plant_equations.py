"""The plant equations of the contract, in Python: the independent reference for the FMU.

The FMU integrates the same equations in C (`fmu_src/model.c`). This module states them a second
time, written from the contract (`docs/plant-model.md`), so that tests and the monolithic
reference of the closed loop can integrate them with scipy at high accuracy and compare.

State `x = [eps, rho, lam, eps_dot, rho_dot, lam_dot, T_f, T_b]` (rad, rad/s, N); the two
thrust states matter only when `tau_m > 0`. Inputs `u = [V_f, V_b, w_d, w_p, w_t]` (V, N m).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .params import elevation_inertia, hover_voltage, pitch_inertia

N_STATES = 8


def saturate(v: float, v_max: float) -> float:
    """Amplifier limit, V."""
    return min(max(v, -v_max), v_max)


def thrusts(x: np.ndarray, u: np.ndarray, p: Mapping[str, float]) -> tuple[float, float]:
    """Rotor thrusts, N: the lag states when tau_m > 0, else K_t times the clamped voltage."""
    if p["tau_m"] > 0.0:
        return float(x[6]), float(x[7])
    return p["K_t"] * saturate(u[0], p["V_max"]), p["K_t"] * saturate(u[1], p["V_max"])


def derivatives(x: np.ndarray, u: np.ndarray, p: Mapping[str, float]) -> np.ndarray:
    """dx/dt of the nonlinear (model = 1) or linear (model = 0) plant."""
    if int(p["model"]) == 0:
        return linear_derivatives(x, u, p)
    eps, rho, _lam, deps, drho, dlam = x[:6]
    tf, tb = thrusts(x, u, p)
    J_e = elevation_inertia(p)
    J_p = pitch_inertia(p)
    J_t = J_e
    M_f, M_b, M_w = p["M_f"], p["M_b"], p["M_w"]
    L_a, L_h, L_w, g = p["L_a"], p["L_h"], p["L_w"], p["g"]
    dd_eps = (L_a * (tf + tb) * np.cos(rho)
              - g * ((M_f + M_b) * L_a - M_w * L_w) * np.cos(eps)
              - p["b_e"] * deps - u[2]) / J_e
    p6 = (M_f - M_b) * L_a * L_h
    dd_rho = (L_h * (tf - tb) - g * (M_f - M_b) * L_h * np.cos(rho)
              - p6 * dd_eps - p["b_p"] * drho + u[3]) / J_p
    dd_lam = (-L_a * (tf + tb) * np.sin(rho) * np.cos(eps) - p["b_t"] * dlam + u[4]) / J_t
    return np.array([deps, drho, dlam, dd_eps, dd_rho, dd_lam, *_lag_rates(x, u, p)])


def linear_derivatives(x: np.ndarray, u: np.ndarray, p: Mapping[str, float]) -> np.ndarray:
    """The paper's Eq. (4) with D of Eq. (11), friction and the pitch/travel torques."""
    tf, tb = thrusts(x, u, p)
    J_e = elevation_inertia(p)
    J_p = pitch_inertia(p)
    u0 = hover_voltage(p)
    K_t, L_a, L_h = p["K_t"], p["L_a"], p["L_h"]
    dv_f = tf / K_t - u0  # voltage deviations from hover
    dv_b = tb / K_t - u0
    a1 = -2.0 * u0 * K_t * L_a
    dd_eps = (K_t * L_a * (dv_f + dv_b) - p["b_e"] * x[3] - u[2]) / J_e
    dd_rho = (K_t * L_h * (dv_f - dv_b) - p["b_p"] * x[4] + u[3]) / J_p
    dd_lam = (a1 * x[1] - p["b_t"] * x[5] + u[4]) / J_e
    return np.array([x[3], x[4], x[5], dd_eps, dd_rho, dd_lam, *_lag_rates(x, u, p)])


def _lag_rates(x: np.ndarray, u: np.ndarray, p: Mapping[str, float]) -> tuple[float, float]:
    tau = p["tau_m"]
    if tau <= 0.0:
        return 0.0, 0.0
    v_max = p["V_max"]
    return ((p["K_t"] * saturate(u[0], v_max) - x[6]) / tau,
            (p["K_t"] * saturate(u[1], v_max) - x[7]) / tau)


def initial_state(p: Mapping[str, float], u: np.ndarray) -> np.ndarray:
    """Initial state from the parameters; thrust states at steady state for the inputs `u`."""
    v_max = p["V_max"]
    return np.array([p["eps0"], p["rho0"], p["lambda0"], p["eps_dot0"], p["rho_dot0"],
                     p["lambda_dot0"], p["K_t"] * saturate(u[0], v_max),
                     p["K_t"] * saturate(u[1], v_max)])
