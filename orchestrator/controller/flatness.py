"""The plant's inverse along a trajectory of the flat outputs elevation and travel.

The contract's nonlinear equations (`docs/plant-model.md`, `heli3dof.model.equations`) with
`T = T_f + T_b` and `dT = T_f - T_b` the rotor thrusts (N)::

    J_e eps''  = L_a T cos(rho) - G cos(eps) - b_e eps'                 G = g((M_f+M_b) L_a - M_w L_w)
    J_p rho''  = L_h dT - g (M_f - M_b) L_h cos(rho) - p6 eps'' - b_p rho'
    J_t lam''  = -L_a T sin(rho) cos(eps) - b_t lam'                    J_t = J_e

Given eps(t) and lam(t) with four derivatives, the first and third equations fix the thrust
vector in the pitch plane,

    T cos(rho) = a = (J_e eps'' + b_e eps' + G cos(eps)) / L_a
    T sin(rho) = b = -(J_t lam'' + b_t lam') / (L_a cos(eps)),

so `rho = atan(b / a)` (|rho| < pi/2; a < 0 means both rotors push down) and `T = a / cos(rho)`;
the second equation then gives dT from rho'' and the voltages are `V = T / K_t` per rotor
(the design model has no motor lag). Everything is vectorised over time; the disturbance
torques are zero (the feedforward plans the undisturbed plant).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from ..model.params import elevation_inertia, pitch_inertia


class Inverse(NamedTuple):
    """The pitch and the motor voltages that make the plant follow (eps, lam); arrays over time."""

    rho: np.ndarray       #: rad
    rho_dot: np.ndarray   #: rad/s
    rho_ddot: np.ndarray  #: rad/s^2
    V_f: np.ndarray       #: V, absolute
    V_b: np.ndarray       #: V, absolute


def gravity_torque(p: Mapping[str, float]) -> float:
    """G = g((M_f+M_b) L_a - M_w L_w), N m: the net weight torque at eps = 0 (hover needs G > 0)."""
    return p["g"] * ((p["M_f"] + p["M_b"]) * p["L_a"] - p["M_w"] * p["L_w"])


def inverse(p: Mapping[str, float], eps: np.ndarray, lam: np.ndarray) -> Inverse:
    """The inverse along eps and lam: arrays (5, n) of the angle (rad) and its first four time
    derivatives (rad/s^k) at n times."""
    J_e, J_p = elevation_inertia(p), pitch_inertia(p)
    J_t = J_e
    L_a, L_h, K_t = p["L_a"], p["L_h"], p["K_t"]
    G = gravity_torque(p)
    b_e, b_p, b_t = p["b_e"], p["b_p"], p["b_t"]
    e0, e1, e2, e3, e4 = eps
    _l0, l1, l2, l3, l4 = lam
    ce, se = np.cos(e0), np.sin(e0)
    # a = T cos(rho) and its derivatives
    a = (J_e * e2 + b_e * e1 + G * ce) / L_a
    da = (J_e * e3 + b_e * e2 - G * se * e1) / L_a
    dda = (J_e * e4 + b_e * e3 - G * (ce * e1 * e1 + se * e2)) / L_a
    # b = T sin(rho) = -n / (L_a c), n = J_t lam'' + b_t lam', c = cos(eps)
    n, dn, ddn = J_t * l2 + b_t * l1, J_t * l3 + b_t * l2, J_t * l4 + b_t * l3
    c, dc, ddc = ce, -se * e1, -ce * e1 * e1 - se * e2
    q = n / c
    dq = (dn - q * dc) / c
    ddq = (ddn - 2.0 * dq * dc - q * ddc) / c
    b, db, ddb = -q / L_a, -dq / L_a, -ddq / L_a
    # rho = atan(b / a) on the branch |rho| < pi/2, and its derivatives
    rho = np.arctan2(b * np.sign(a), np.abs(a))
    r2 = a * a + b * b
    num = a * db - b * da
    rho_dot = num / r2
    rho_ddot = (a * ddb - b * dda) / r2 - num * 2.0 * (a * da + b * db) / (r2 * r2)
    cr = np.cos(rho)
    T = a / cr
    dT = (J_p * rho_ddot + p["g"] * (p["M_f"] - p["M_b"]) * L_h * cr
          + (p["M_f"] - p["M_b"]) * L_a * L_h * e2 + b_p * rho_dot) / L_h
    return Inverse(rho, rho_dot, rho_ddot, (T + dT) / (2.0 * K_t), (T - dT) / (2.0 * K_t))
