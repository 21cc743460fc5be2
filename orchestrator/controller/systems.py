"""A design as python-control systems with named signals, and the loop margins at the plant input.

Signals (SI units): plant inputs `u_f`, `u_b` (V, deviation of each motor from the hover
voltage u0) and `w_d` (N m); measured angles `eps`, `rho`, `lam` (rad); references `r_eps`,
`r_lam` (rad); estimates `eps_hat` ... `w_d_hat`. Sign convention (the paper's): `u = +K x_e`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import control as ct
import numpy as np

from ..model.linear import C_MEASURED, OBSERVER_STATES, SERVO_STATES
from .compensation import compensation_gain

if TYPE_CHECKING:
    from .design import Design
    from .interface import LinearController

PLANT_STATES = ("eps", "rho", "lam", "eps_dot", "rho_dot", "lam_dot")
MEASURED = ("eps", "rho", "lam")
INPUTS = ("u_f", "u_b")


@dataclass(frozen=True)
class Systems:
    """The design's linear systems (python-control `StateSpace`, named signals).

    - `plant`: inputs u_f, u_b (V about u0), w_d (N m); outputs eps, rho, lam (rad); states
      eps ... lam_dot.
    - `servo_loop`: the LQ servo closed around the plant with the true state (u = +K x_e):
      inputs r_eps, r_lam (rad), w_d (N m); outputs eps, rho, lam (rad), u_f, u_b (V).
    - `observer`: the disturbance observer (paper Eq. 13; discrete: the current estimator):
      inputs u_f, u_b (V), eps, rho, lam (rad); outputs eps_hat ... lam_dot_hat, w_d_hat.
    - `controller`: the LQ servo as a controller of the interface (`heli3dof.controller.interface`,
      what `heli3dof.run(..., controller=...)` takes): states g_eps, g_lam (its integrators);
      inputs r_eps, r_lam, eps, lam (rad), eps_hat ... lam_dot_hat; outputs u_f, u_b (V about u0,
      before the compensation). Discrete: `g[k+1] = g[k] + Ts (r[k] - y[k])` as the loop runs it.
    Continuous, or discrete with `dt` = the sample time (plant by zero-order hold).
    """

    plant: ct.StateSpace
    servo_loop: ct.StateSpace
    observer: ct.StateSpace
    controller: ct.StateSpace


@dataclass(frozen=True)
class Margin:
    """Stability margins of the loop broken at one plant input (python-control
    `stability_margins` of the loop transfer, negative-feedback convention)."""

    channel: str                # V_f or V_b: the input broken; the other stays closed
    gain_margin: float          # factor (inf: none); < 1 means a gain reduction destabilises
    phase_margin: float         # degrees (inf: |L| never crosses 1)
    gain_crossover: float       # rad/s, where |L| = 1 (nan: none)
    phase_crossover: float      # rad/s, where the phase is -180 deg (nan: none)

    @property
    def gain_margin_db(self) -> float:
        return 20.0 * math.log10(self.gain_margin) if 0.0 < self.gain_margin < math.inf else math.inf

    def to_dict(self) -> dict[str, float | str | None]:
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"channel": self.channel, "gain_margin": num(self.gain_margin),
                "gain_margin_db": num(self.gain_margin_db), "phase_margin_deg": num(self.phase_margin),
                "gain_crossover_rad_s": num(self.gain_crossover),
                "phase_crossover_rad_s": num(self.phase_crossover)}


def _hat(names: tuple[str, ...]) -> list[str]:
    return [f"{n}_hat" for n in names]


def systems(d: Design, discrete: bool = False) -> Systems:
    """The plant, the state-feedback servo loop and the observer of a design."""
    from .discrete import discretise

    m, s, o = d.model, d.servo, d.observer
    ts = s.sample_time
    B_all = np.hstack([m.B, m.B_w])
    plant_in = [*INPUTS, "w_d"]
    if discrete:
        Phi, Gam = discretise(m.A, B_all, ts)
        plant = ct.ss(Phi, Gam, C_MEASURED, np.zeros((3, 3)), ts, states=list(PLANT_STATES),
                      inputs=plant_in, outputs=list(MEASURED), name="plant")
        A_cl = s.Phi_e + s.Gamma_e @ s.K_d
        K = s.K_d
        B_r = np.vstack([ts * np.eye(2), np.zeros((6, 2))])
        B_w = np.vstack([np.zeros((2, 1)), Gam[:, 2:3]])
    else:
        plant = ct.ss(m.A, B_all, C_MEASURED, np.zeros((3, 3)), states=list(PLANT_STATES),
                      inputs=plant_in, outputs=list(MEASURED), name="plant")
        A_cl = s.A_e + s.B_e @ s.K
        K = s.K
        B_r = np.vstack([np.eye(2), np.zeros((6, 2))])
        B_w = np.vstack([np.zeros((2, 1)), m.B_w])
    C_y = np.hstack([np.zeros((3, 2)), C_MEASURED])
    servo_loop = ct.ss(A_cl, np.hstack([B_r, B_w]), np.vstack([C_y, K]), np.zeros((5, 3)),
                       *((ts,) if discrete else ()), states=list(SERVO_STATES),
                       inputs=["r_eps", "r_lam", "w_d"], outputs=[*MEASURED, *INPUTS], name="servo_loop")
    obs_in = [*INPUTS, *MEASURED]
    obs_out = _hat(OBSERVER_STATES)
    if discrete:
        IMC = np.eye(7) - o.M @ o.C_d  # state: the prediction xbar[k]; output: the estimate xhat[k]
        observer = ct.ss(o.Phi_d @ IMC, np.hstack([o.Gamma_d, o.Phi_d @ o.M]), IMC,
                         np.hstack([np.zeros((7, 2)), o.M]), ts,
                         states=[f"{n}_pred" for n in OBSERVER_STATES], inputs=obs_in, outputs=obs_out,
                         name="observer")
    else:
        observer = ct.ss(o.A_d - o.G @ o.C_d, np.hstack([o.B_d, o.G]), np.eye(7), np.zeros((7, 5)),
                         states=obs_out, inputs=obs_in, outputs=obs_out, name="observer")
    hats = _hat(PLANT_STATES)
    step = ts if discrete else 1.0
    B_c = np.hstack([step * np.eye(2), -step * np.eye(2), np.zeros((2, 6))])  # r, [eps, lam], hats
    D_c = np.hstack([np.zeros((2, 4)), K[:, 2:]])
    controller = ct.ss(np.eye(2) if discrete else np.zeros((2, 2)), B_c, K[:, :2], D_c,
                       *((ts,) if discrete else ()), states=["g_eps", "g_lam"],
                       inputs=["r_eps", "r_lam", "eps", "lam", *hats], outputs=list(INPUTS), name="lq_servo")
    return Systems(plant, servo_loop, observer, controller)


def open_loop(d: Design) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sampled-data loop cut at the plant input: A, B (input: the applied voltages about u0,
    2 columns), C (output: the controller's command, 2 rows); no feedthrough. States: plant (6),
    controller (observer prediction, 7, or derivative filter, 6), integrators (2)."""
    m, s, o = d.model, d.servo, d.observer
    ts = s.sample_time
    Phi_p, Gam_p = o.Phi_d[:6, :6], o.Gamma_d[:6, :]
    Cm = C_MEASURED
    Kg, Kx = s.K_d[:, :2], s.K_d[:, 2:]
    if d.observer_enabled:
        gain = compensation_gain(m, d.compensation)
        S = np.hstack([Kx, np.full((2, 1), gain)])       # command per unit of the estimate
        IMC = np.eye(7) - o.M @ o.C_d
        nc = 7
        A_cx, A_cc, B_c = o.Phi_d @ o.M @ Cm, o.Phi_d @ IMC, o.Gamma_d
        C_x, C_c = S @ o.M @ Cm, S @ IMC
    else:
        a = math.exp(-ts / d.derivative_time_constant)
        b = (1.0 - a) / ts
        nc = 6                                            # [v_prev, y_prev]
        A_cx = np.vstack([b * Cm, Cm])
        A_cc = np.block([[a * np.eye(3), -b * np.eye(3)], [np.zeros((3, 6))]])
        B_c = np.zeros((6, 2))
        Kv = Kx[:, 3:6]
        C_x = Kx[:, 0:3] @ Cm + Kv @ (b * Cm)
        C_c = np.hstack([a * Kv, -b * Kv])
    n = 6 + nc + 2
    A = np.zeros((n, n))
    B = np.zeros((n, 2))
    A[:6, :6], B[:6] = Phi_p, Gam_p
    A[6:6 + nc, :6], A[6:6 + nc, 6:6 + nc], B[6:6 + nc] = A_cx, A_cc, B_c
    A[6 + nc:, :6], A[6 + nc:, 6 + nc:] = -ts * m.C, np.eye(2)
    C = np.hstack([C_x, C_c, Kg])
    return A, B, C


def loop_margins(d: Design) -> list[Margin]:
    """Margins at u_f (V_f) and at u_b (V_b): the loop cut at that input, the other closed."""
    A, B, C = open_loop(d)
    ts = d.servo.sample_time
    # a dense frequency grid up to Nyquist: python-control's polynomial method is inaccurate for
    # a 15th-order discrete loop with poles near z = 1
    omega = np.logspace(-3.0, math.log10(math.pi / ts), 2000)
    out = []
    for i, name in enumerate(("V_f", "V_b")):
        j = 1 - i
        A_j = A + np.outer(B[:, j], C[j])                # the other channel closed (V_j = cmd_j)
        L = ct.ss(A_j, B[:, i:i + 1], -C[i:i + 1], 0.0, ts)  # V_i = cmd_i is positive feedback
        gm, pm, _, wpc, wgc, _ = ct.stability_margins(ct.frd(L, omega))
        out.append(Margin(name, float(gm), float(pm), float(wgc), float(wpc)))
    return out


def closed_loop(d: Design, controller: LinearController) -> ct.StateSpace:
    """The sampled-data loop of the design's linear model with a user's linear controller (the
    encoders and the amplifier limit left out): the discrete plant (ZOH), the observer when the
    design has it on, the controller, and the compensation `gain * w_d_hat` added to both motors.
    Inputs r_eps, r_lam (rad) and w_d (N m); outputs eps, rho, lam (rad). Its poles are the loop's."""
    ts = d.servo.sample_time
    s = systems(d, discrete=True)
    c = controller
    user = ct.ss(c.A, c.B, c.C, c.D, ts, inputs=list(c.inputs), outputs=["uc_f", "uc_b"], name="controller")
    parts = [s.plant, user]
    if d.observer_enabled:
        gain = compensation_gain(d.model, d.compensation)
        parts += [s.observer, ct.ss(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((2, 0)),
                                    np.array([[1.0, 0.0, gain], [0.0, 1.0, gain]]), ts,
                                    inputs=["uc_f", "uc_b", "w_d_hat"], outputs=list(INPUTS), name="sum")]
    else:
        parts.append(ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), np.eye(2), ts,
                           inputs=["uc_f", "uc_b"], outputs=list(INPUTS), name="sum"))
    return ct.interconnect(parts, inplist=["r_eps", "r_lam", "w_d"], outlist=list(MEASURED), name="loop",
                           check_unused=False)
