"""The LQG controller of lqg.toml, designed with python-control on the nominal linear model and
saved as lqg.npz (the arrays `heli3dof` reads: A, B, C, D, inputs, outputs, dt).

    python scenarios/controllers/make_lqg.py [OUT.npz]

Plant: the design's discrete model at Ts = 1 ms (`heli3dof.design(...).to_ss(discrete=True)
.plant`, zero-order hold), states eps, rho, lam and their rates, inputs u_f, u_b (V about hover).
- LQ state feedback with integral action: `dlqr` on the plant extended by the integrators
  g[k+1] = g[k] + Ts (r[k] - [eps, lam][k]);
- a steady-state Kalman filter (`dlqe`) of the three encoder angles, white accelerations as
  process noise, the encoders' quantisation noise q^2/12 as measurement noise, in current-
  estimator form: x_hat[k] = x_bar[k] + M (y[k] - C x_bar[k]), x_bar[k+1] = Phi x_hat[k] + Gamma u[k].
The controller's state is z = [x_bar (6), g (2)]; its inputs r_eps, r_lam, eps, rho, lam; its
outputs u_f, u_b: u[k] = -Kx (x_hat[k] - x_ref[k]) - Kg g[k] (python-control's sign), x_ref the
references of eps and lam at rest: the reference enters directly, not only through the integrators.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import control as ct
import numpy as np

import heli3dof

TS = 1e-3
#: LQ weights over [g_eps, g_lam, eps, rho, lam, eps_dot, rho_dot, lam_dot] and the two voltages
Q = np.diag([10.0, 0.2, 200.0, 10.0, 100.0, 5.0, 1.0, 40.0])
R = 0.02 * np.eye(2)
#: Kalman: white accelerations on eps, rho, lam ((rad/s^2)^2 per sample) and the encoders
ACCELERATION_NOISE = (1e-6, 1e-5, 1e-6)
COUNTS = (4096, 4096, 8192)


def lqg(ts: float = TS) -> ct.StateSpace:
    """The LQG controller as a discrete python-control system with the interface's labels."""
    plant = heli3dof.design(params="nominal", sample_time=ts).to_ss(discrete=True).plant
    Phi, Gamma, C = plant.A, plant.B[:, :2], plant.C          # inputs u_f, u_b (w_d left out)
    Cs = C[[0, 2], :]                                           # the tracked angles: eps, lam
    Phi_e = np.block([[np.eye(2), -ts * Cs], [np.zeros((6, 2)), Phi]])
    Gamma_e = np.vstack([np.zeros((2, 2)), Gamma])
    K, _, _ = ct.dlqr(Phi_e, Gamma_e, Q, R)                     # u = -K [g, x]
    Kg, Kx = K[:, :2], K[:, 2:]
    G = np.vstack([np.zeros((3, 3)), np.eye(3)])               # accelerations enter the rates
    RN = np.diag([(2.0 * math.pi / n) ** 2 / 12.0 for n in COUNTS])
    _, P, _ = ct.dlqe(Phi, G, C, np.diag(ACCELERATION_NOISE), RN)
    M = P @ C.T @ np.linalg.inv(C @ P @ C.T + RN)              # current-estimator gain
    IMC = np.eye(6) - M @ C
    # x_hat = IMC x_bar + M y;  u = -Kx (x_hat - x_ref) - Kg g with x_ref = Cs^T r (eps and lam at
    # their references, at rest);  x_bar' = Phi x_hat + Gamma u;  g' = g + Ts (r - Cs y)
    Du_y = -Kx @ M                                              # u per measured angle
    Cu = np.hstack([-Kx @ IMC, -Kg])                            # u per controller state
    A = np.block([[Phi @ IMC + Gamma @ Cu[:, :6], Gamma @ Cu[:, 6:]], [np.zeros((2, 6)), np.eye(2)]])
    Du_r = Kx @ Cs.T                                            # u per reference: -Kx (x_hat - x_ref)
    B_r = np.vstack([Gamma @ Du_r, ts * np.eye(2)])
    B_y = np.vstack([Phi @ M + Gamma @ Du_y, -ts * np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])])
    D = np.hstack([Du_r, Du_y])
    return ct.ss(A, np.hstack([B_r, B_y]), Cu, D, ts, inputs=["r_eps", "r_lam", "eps", "rho", "lam"],
                 outputs=["u_f", "u_b"], states=[*(f"{n}_bar" for n in ("eps", "rho", "lam", "eps_dot",
                                                                       "rho_dot", "lam_dot")), "g_eps", "g_lam"],
                 name="lqg")


def save(sys_: ct.StateSpace, path: Path) -> None:
    np.savez(path, A=sys_.A, B=sys_.B, C=sys_.C, D=sys_.D, inputs=np.array(sys_.input_labels),
             outputs=np.array(sys_.output_labels), dt=np.array(sys_.dt))


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("lqg.npz")
    save(lqg(), out)
    print(out)
