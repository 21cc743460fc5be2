"""The plant equations of the contract, in Python: the independent reference for the FMU.

The FMU integrates the same equations in C (`fmu_src/model.c`). This module states them a second
time, written from the contract (`docs/plant-model.md`), so that tests and the monolithic
reference of the closed loop can integrate them with scipy at high accuracy and compare.

State `x = [eps, rho, lam, eps_dot, rho_dot, lam_dot, T_f, T_b]` (rad, rad/s, N); the two
thrust states matter only when `tau_m > 0`. Inputs `u = [V_f, V_b, w_d, w_p, w_t]` (V, N m).

Mechanical stops (nonlinear model only): `contact = (elevation, pitch)`, each `FREE`,
`ON_LOWER` or `ON_UPPER`. An axis on a stop has zero acceleration while the free acceleration
pushes it in; `stop_indicators` are the functions whose zeros are the impacts and lift-offs,
`apply_stops` the changes at such an instant.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .params import elevation_inertia, hover_voltage, pitch_inertia

N_STATES = 8
FREE, ON_LOWER, ON_UPPER = 0, -1, 1
NO_STOP = 1000.0   # rad: a stop at or beyond it is no stop
REST_RATE = 1e-3   # rad/s: an impact leaving the axis slower than this, pushed in, ends at rest
Contact = tuple[int, int]


def saturate(v: float, v_max: float) -> float:
    """Amplifier limit, V."""
    return min(max(v, -v_max), v_max)


def thrusts(x: np.ndarray, u: np.ndarray, p: Mapping[str, float]) -> tuple[float, float]:
    """Rotor thrusts, N: the lag states when tau_m > 0, else K_t times the clamped voltage."""
    if p["tau_m"] > 0.0:
        return float(x[6]), float(x[7])
    return p["K_t"] * saturate(u[0], p["V_max"]), p["K_t"] * saturate(u[1], p["V_max"])


def accelerations(x: np.ndarray, u: np.ndarray, p: Mapping[str, float],
                  contact: Contact = (FREE, FREE)) -> tuple[np.ndarray, tuple[float, float]]:
    """[eps'', rho'', lam''] of the nonlinear plant (rad/s2), and the free eps'' and rho'' (as if
    no stop held the axis)."""
    eps, rho, _lam, deps, drho, dlam = x[:6]
    tf, tb = thrusts(x, u, p)
    J_e = elevation_inertia(p)
    J_p = pitch_inertia(p)
    J_t = J_e
    M_f, M_b, M_w = p["M_f"], p["M_b"], p["M_w"]
    L_a, L_h, L_w, g = p["L_a"], p["L_h"], p["L_w"], p["g"]
    free_eps = (L_a * (tf + tb) * np.cos(rho)
                - g * ((M_f + M_b) * L_a - M_w * L_w) * np.cos(eps)
                - p["b_e"] * deps - u[2]) / J_e
    dd_eps = _held(contact[0], free_eps)
    p6 = (M_f - M_b) * L_a * L_h
    free_rho = (L_h * (tf - tb) - g * (M_f - M_b) * L_h * np.cos(rho)
                - p6 * dd_eps - p["b_p"] * drho + u[3]) / J_p
    dd_lam = (-L_a * (tf + tb) * np.sin(rho) * np.cos(eps) - p["b_t"] * dlam + u[4]) / J_t
    return np.array([dd_eps, _held(contact[1], free_rho), dd_lam]), (float(free_eps), float(free_rho))


def _held(contact: int, accel: float) -> float:
    """The stop's reaction: no acceleration into the stop the axis rests on."""
    if (contact == ON_LOWER and accel < 0.0) or (contact == ON_UPPER and accel > 0.0):
        return 0.0
    return accel


def derivatives(x: np.ndarray, u: np.ndarray, p: Mapping[str, float],
                contact: Contact = (FREE, FREE)) -> np.ndarray:
    """dx/dt of the nonlinear (model = 1) or linear (model = 0) plant."""
    if int(p["model"]) == 0:
        return linear_derivatives(x, u, p)
    acc, _free = accelerations(x, u, p, contact)
    rates = [0.0 if contact[a] != FREE and acc[a] == 0.0 else x[3 + a] for a in (0, 1)]
    return np.array([rates[0], rates[1], x[5], *acc, *_lag_rates(x, u, p)])


def stops(p: Mapping[str, float], axis: int) -> tuple[float, float]:
    """(lower, upper) stop of axis 0 (elevation) or 1 (pitch), rad; +-inf where there is none."""
    lo, hi = (p["eps_min"], p["eps_max"]) if axis == 0 else (p["rho_min"], p["rho_max"])
    return (lo if lo > -NO_STOP else -np.inf), (hi if hi < NO_STOP else np.inf)


def stop_indicators(x: np.ndarray, u: np.ndarray, p: Mapping[str, float],
                    contact: Contact) -> list[tuple[int, int, float]]:
    """(axis, side, z) for every stop: z > 0 away from its event (free: the distance to the stop;
    resting on it: the free acceleration, signed positive while it pushes in)."""
    _acc, free = accelerations(x, u, p, contact)
    out = []
    for a in (0, 1):
        for side, stop in zip((ON_LOWER, ON_UPPER), stops(p, a), strict=True):
            if np.isfinite(stop):
                z = side * free[a] if contact[a] == side else -side * (x[a] - stop)
                out.append((a, side, float(z)))
    return out


def _free_accel_on(x: np.ndarray, u: np.ndarray, p: Mapping[str, float], contact: list[int],
                   axis: int, stop: float) -> float:
    xs = np.array(x, dtype=float)
    xs[axis], xs[3 + axis] = stop, 0.0
    c = list(contact)
    c[axis] = FREE
    return accelerations(xs, u, p, (c[0], c[1]))[1][axis]


def apply_stops(x: np.ndarray, u: np.ndarray, p: Mapping[str, float], contact: Contact,
                tol: float = 0.0) -> tuple[np.ndarray, Contact, list[tuple[int, str, float, float]]]:
    """The stops' changes at an event: new state, new contact, and (axis, kind, rate before, rate
    after) per event, kind one of bounce, rest, lift-off."""
    x = np.array(x, dtype=float)
    c = list(contact)
    events: list[tuple[int, str, float, float]] = []
    if int(p["model"]) == 0:
        return x, contact, events
    e = p["restitution"]
    for a in (0, 1):  # elevation first: the pitch equation feels its reaction
        lo, hi = stops(p, a)
        v = float(x[3 + a])
        if c[a] == FREE:
            for side, stop, hit in ((ON_LOWER, lo, x[a] <= lo + tol and v <= 0.0),
                                    (ON_UPPER, hi, x[a] >= hi - tol and v >= 0.0)):
                if not hit:
                    continue
                pushed = side * _free_accel_on(x, u, p, c, a, stop)
                x[a] = stop
                if abs(e * v) < REST_RATE and pushed >= 0.0:
                    x[3 + a], c[a] = 0.0, side
                    events.append((a, "rest", v, 0.0))
                else:
                    x[3 + a] = -e * v
                    if v != 0.0:
                        events.append((a, "bounce", v, -e * v))
                break
        else:
            stop = lo if c[a] == ON_LOWER else hi
            if c[a] * _free_accel_on(x, u, p, c, a, stop) < 0.0:
                events.append((a, "lift-off", v, v))
                c[a] = FREE
    return x, (c[0], c[1]), events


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
