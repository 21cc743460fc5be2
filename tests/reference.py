"""Independent reference solutions of the plant equations for the FMU tests.

The plant equations are those of `heli3dof.model.equations` (the contract stated in Python,
independently of the C sources); here they are integrated by scipy's DOP853 at rtol 1e-12, or,
for the linear model, by the matrix exponential of scipy.linalg.expm.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
from scipy.linalg import expm

from heli3dof.model.equations import FREE, apply_stops, initial_state
from heli3dof.model.params import elevation_inertia, hover_voltage, pitch_inertia
from heli3dof.sim.monolithic import integrate

Inputs = Callable[[float], np.ndarray]  # u(t_k) = [V_f, V_b, w_d, w_p, w_t], held over a step


def zoh_reference(p: Mapping[str, float], times: np.ndarray, inputs: Inputs) -> np.ndarray:
    """States at `times` with inputs held from each time to the next (DOP853, rtol 1e-12, the
    mechanical stops located by solve_ivp's events)."""
    x, contact = initial_state(p, inputs(times[0])), (FREE, FREE)
    x, contact, _ = apply_stops(x, inputs(times[0]), p, contact)
    out = np.empty((len(times), x.size))
    out[0] = x
    for k in range(len(times) - 1):
        x, contact, _ = integrate(p, x, contact, inputs(times[k]), times[k], times[k + 1], atol=1e-13)
        out[k + 1] = x
    return out


def paper_matrices(p: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B, D of the paper's Eq. (4)/(11), written out from the paper's formulas."""
    e1 = elevation_inertia(p)
    e2 = pitch_inertia(p)
    e3 = e1
    u0 = hover_voltage(p)
    a1 = -(u0 + u0) * p["K_t"] * p["L_a"]
    b1 = p["K_t"] * p["L_a"]
    b2 = p["K_t"] * p["L_h"]
    A0 = np.zeros((6, 6))
    A0[0, 3] = A0[1, 4] = A0[2, 5] = 1.0
    A0[5, 1] = a1
    B0 = np.array([[0, 0], [0, 0], [0, 0], [b1, b1], [b2, -b2], [0, 0]], dtype=float)
    E = np.diag([1, 1, 1, e1, e2, e3])
    Einv = np.linalg.inv(E)
    D = Einv @ np.array([0, 0, 0, -1, 0, 0], dtype=float)
    return Einv @ A0, Einv @ B0, D


def linear_reference(p: Mapping[str, float], times: np.ndarray, inputs: Inputs) -> np.ndarray:
    """The paper's linear model x' = A x + B (V - u0) + D w_d, exact ZOH by the matrix exponential
    (tau_m = 0, no friction, no pitch/travel torques, voltages inside the amplifier limit)."""
    A, B, D = paper_matrices(p)
    u0 = hover_voltage(p)
    Bw = np.column_stack([B, D])
    x = np.array([p["eps0"], p["rho0"], p["lambda0"], p["eps_dot0"], p["rho_dot0"], p["lambda_dot0"]])
    out = np.empty((len(times), 6))
    out[0] = x
    for k in range(len(times) - 1):
        h = times[k + 1] - times[k]
        M = np.zeros((9, 9))
        M[:6, :6] = A * h
        M[:6, 6:] = Bw * h
        E = expm(M)
        u = inputs(times[k])
        w = np.array([u[0] - u0, u[1] - u0, u[2]])
        x = E[:6, :6] @ x + E[:6, 6:] @ w
        out[k + 1] = x
    return out
