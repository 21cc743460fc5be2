"""The linear design model of the controller, from a plant parameter set (paper Eq. 2-7 and 11).

State `x = [eps, rho, lam, eps_dot, rho_dot, lam_dot]` (rad, rad/s), input `u = [V_f, V_b] - u0`
(V, deviation from the hover voltage), disturbance `w_d` (N m, positive pushes the body down).
About hover (eps = rho = 0, both motors at `u0`) the contract's plant equations give

    x_dot = A x + B u + B_w w_d,    y = C x + D u,
    A = E^-1 A0,  B = E^-1 B0,  B_w = E^-1 [0 0 0 -1 0 0]^T,  D = 0 (2x2)

with `E = diag(1, 1, 1, e1, e2, e3)`. Viscous friction `b_e, b_p, b_t` of the set (0 in the
paper) enters the diagonal of the velocity rows, so the design model is the Jacobian of the
plant whatever the set. The pitch coupling `p6 eps_ddot` of Eq. (1) and the pitch trim of an
unbalanced body (M_f != M_b) are not modelled, as in the paper's Eq. (4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DesignError
from .params import ParameterSet

#: Servo state names, in the order of `x_e` (paper Eq. 7).
SERVO_STATES = ("g_eps", "g_lam", "eps", "rho", "lam", "eps_dot", "rho_dot", "lam_dot")
#: Observer state names, in the order of `x_d` (paper Eq. 11).
OBSERVER_STATES = ("eps", "rho", "lam", "eps_dot", "rho_dot", "lam_dot", "w_d")

#: Servo outputs (paper Eq. 4): elevation and travel.
C_SERVO = np.array([[1.0, 0, 0, 0, 0, 0], [0, 0, 1.0, 0, 0, 0]])
#: Measured angles (paper Eq. 11): elevation, pitch, travel.
C_MEASURED = np.hstack([np.eye(3), np.zeros((3, 3))])


@dataclass(frozen=True)
class LinearModel:
    """The paper's linear model about hover. Matrices in SI units (see module docstring)."""

    A: np.ndarray  #: 6x6
    B: np.ndarray  #: 6x2, per volt of deviation from u0
    C: np.ndarray  #: 2x6, servo outputs (eps, lam)
    D: np.ndarray  #: 2x2 zeros: no feedthrough, so `control.ss(m.A, m.B, m.C, m.D)` is the model
    B_w: np.ndarray  #: 6x1, per N m of the disturbance w_d
    u0: float  #: hover voltage per motor, V (paper Eq. 2)
    K_t: float  #: thrust factor, N/V
    L_a: float  #: elevation axis to body, m
    J_e: float  #: elevation (= travel) inertia e1 = e3, kg m^2
    J_p: float  #: pitch inertia e2, kg m^2
    V_max: float  #: amplifier limit, V
    name: str = ""  #: the parameter set it comes from


def linear_model(params: ParameterSet, allow_negative_hover: bool = False) -> LinearModel:
    """The design model of a parameter set; refuses a set whose hover needs u0 <= 0 unless told.

    A set whose counterweight outweighs the body (e.g. `quanser-catalog`) hovers only with
    downward thrust, which the rotors of the rig cannot give; `allow_negative_hover=True`
    designs for it anyway (a study of the model, not of a rig).
    """
    p = params.values
    u0 = params.u0
    if not u0 > 0.0 and not allow_negative_hover:
        raise DesignError(
            f"parameter set '{params.name}': hover voltage u0 = {u0:.4g} V is not positive "
            "(paper Eq. 2: the counterweight torque M_w*L_w*g is at least the body's "
            "(M_f+M_b)*L_a*g, so hover needs downward thrust). Use a set with a lighter "
            "counterweight, or accept it explicitly (heli3dof design --allow-negative-hover; scenario key "
            "design.allow_negative_hover = true; allow_negative_hover=True in Python).")
    if u0 == 0.0:
        raise DesignError(f"parameter set '{params.name}': hover voltage u0 = 0 V leaves the travel "
                          "axis uncontrollable (a1 = 0 in paper Eq. 6); no design is possible")
    K_t, L_a, L_h = p["K_t"], p["L_a"], p["L_h"]
    e1 = e3 = params.J_e
    e2 = params.J_p
    a1 = -2.0 * u0 * K_t * L_a  # paper Eq. (6)
    b1, b2 = K_t * L_a, K_t * L_h
    E = np.diag([1.0, 1.0, 1.0, e1, e2, e3])
    A0 = np.zeros((6, 6))
    A0[0:3, 3:6] = np.eye(3)
    A0[5, 1] = a1
    A0[3, 3], A0[4, 4], A0[5, 5] = -p["b_e"], -p["b_p"], -p["b_t"]
    B0 = np.array([[0, 0], [0, 0], [0, 0], [b1, b1], [b2, -b2], [0, 0]], dtype=float)
    D0 = np.array([[0], [0], [0], [-1.0], [0], [0]])
    return LinearModel(
        A=np.linalg.solve(E, A0), B=np.linalg.solve(E, B0), C=C_SERVO.copy(), D=np.zeros((2, 2)),
        B_w=np.linalg.solve(E, D0), u0=float(u0), K_t=float(K_t), L_a=float(L_a),
        J_e=float(e1), J_p=float(e2), V_max=float(p["V_max"]), name=params.name)


def extended_system(model: LinearModel) -> tuple[np.ndarray, np.ndarray]:
    """The servo's extended system (paper Eq. 7): A_e (8x8), B_e (8x2).

    State `x_e = [g_eps, g_lam, x]` with `g` the integral of `r - y`, so `g_dot = -C x` for r = 0.
    """
    A_e = np.block([[np.zeros((2, 2)), -model.C], [np.zeros((6, 2)), model.A]])
    B_e = np.vstack([np.zeros((2, 2)), model.B])
    return A_e, B_e


def augmented_system(model: LinearModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The observer's augmented system (paper Eq. 11): A_d (7x7), B_d (7x2), C_d (3x7).

    State `x_d = [x, w_d]`, `w_d` constant in the model; `C_d = [I3 0]` measures the three angles.
    """
    A_d = np.block([[model.A, model.B_w], [np.zeros((1, 7))]])
    B_d = np.vstack([model.B, np.zeros((1, 2))])
    C_d = np.hstack([np.eye(3), np.zeros((3, 4))])
    return A_d, B_d, C_d
