"""The feedback of the tracking servo: LQ servo, integrators and disturbance observer, all on the
deviation from the planned trajectory (`heli3dof.controller.tracking`).

Per sample t_k, with x_ref, u_ff and r = x_ref[eps, lam] the trajectory's time signals::

    xhat[k] = observer(y[k] - x_ref[:3](t_k), du[k-1])      # [dx, w_d], current estimator
    cmd[k]  = u0 + u_ff(t_k) + K_g g[k] + K_x xhat[k][:6] + k_c xhat[k][6]
    du[k]   = clip(cmd[k]) - u0 - u_ff(t_k)                   # what the deviation model got
    g[k+1]  = g[k] + Ts (r(t_k) - y[k][eps, lam])

Everything is affine in [measured angles, controller state, integrators, applied voltages, 1,
time signals]; `du[k-1]` needs u_ff(t_{k-1}), a time signal too (or two more states).
`affine_map` gives that map as one matrix (columns `MAP_INPUTS`, rows `MAP_OUTPUTS`).

Why deviations: the observer's linear model about hover is wrong along the trajectory itself
(tan(rho) against rho in the travel equation, the thrust 1/cos(rho) times hover's); on the
deviation it sees only what the plan did not foresee. Nominal, a 1 rad travel move then keeps
the elevation within 0.04 mrad of the plan (1.0 mrad with the observer on absolute values) at
6.7 V peak (10 V). Why these weights: see docs/scenarios.md (the tracking servo).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..model.linear import LinearModel
from .compensation import compensation_gain
from .discrete import DEFAULT_SAMPLE_TIME
from .observer import DEFAULT_OBSERVER_POLES, ObserverDesign, disturbance_observer
from .servo import DEFAULT_Q, DEFAULT_R, ServoDesign, lq_servo

#: Bryson's rule: the deviations from the trajectory worth 1 V of motor voltage, over
#: [g_eps, g_lam, eps, rho, lam, eps_dot, rho_dot, lam_dot] (rad s, rad, rad/s).
TRACKING_DEVIATIONS = (2e-3, 6e-3, 1e-3, 1e-2, 2e-3, 1e-2, 5e-2, 5e-3)
#: LQ weights of the deviation servo: Q = diag(1 / deviation^2), R = 1 / (1 V)^2.
TRACKING_Q = np.diag([1.0 / d ** 2 for d in TRACKING_DEVIATIONS])
TRACKING_R = np.eye(2)
#: Observer poles, 1/s: twice the paper's, so that the compensated estimate of w_d acts fast.
TRACKING_OBSERVER_POLES = tuple(2.0 * p for p in DEFAULT_OBSERVER_POLES)


@dataclass(frozen=True)
class TrackingServoDesign:
    """Gains of the deviation servo (paper sign, u = K x_e), its observer and compensation."""

    servo: ServoDesign
    observer: ObserverDesign
    compensation_gain: float  #: V per N m of estimated w_d
    u0: float                 #: V, design hover voltage
    v_max: float              #: V


def tracking_servo(model: LinearModel, sample_time: float = DEFAULT_SAMPLE_TIME, Q: Any = None, R: Any = None,
                   observer_poles: Sequence[complex] | None = None, compensation: str = "exact",
                   paper: bool = False, observer_method: str = "place",
                   process_noise: Sequence[float] | None = None) -> TrackingServoDesign:
    """The deviation servo's design on the linear model about hover: LQ gains for `Q`, `R`
    (default TRACKING_Q, TRACKING_R), the observer by `observer_method` ("place": poles,
    default TRACKING_OBSERVER_POLES, 1/s; "kalman": `process_noise` as `disturbance_observer`
    takes it), the compensation mode. `paper=True`: the paper's weights and observer poles, to
    compare."""
    if paper:
        Q, R, observer_poles = DEFAULT_Q, DEFAULT_R, DEFAULT_OBSERVER_POLES
    servo = lq_servo(model, Q=TRACKING_Q if Q is None else Q, R=TRACKING_R if R is None else R,
                     sample_time=sample_time)
    poles = TRACKING_OBSERVER_POLES if observer_poles is None else observer_poles
    observer = disturbance_observer(model, sample_time=sample_time, method=observer_method,
                                    poles=poles if observer_method == "place" else None,
                                    process_noise=process_noise)
    return TrackingServoDesign(servo, observer, compensation_gain(model, compensation), model.u0, model.V_max)


#: Columns of `affine_map`: measured angles (rad), the observer state [dx, w_d] of the last
#: sample, integrators (rad s), the voltages applied over the last sample (V), a constant 1,
#: the planned angles at t_k (rad), u_ff at t_k and at t_{k-1} (V).
MAP_INPUTS = ("y_eps", "y_rho", "y_lam", *(f"xc_{i}" for i in range(7)), "g_eps", "g_lam", "V_f", "V_b",
              "one", "r_eps", "r_rho", "r_lam", "u_ff_f", "u_ff_b", "u_ff_f_prev", "u_ff_b_prev")
#: Rows of `affine_map`: the new observer state, the new integrators, the motor commands (V,
#: before the amplifier limit).
MAP_OUTPUTS = (*(f"xc_{i}" for i in range(7)), "g_eps", "g_lam", "cmd_f", "cmd_b")


def affine_map(d: TrackingServoDesign) -> np.ndarray:
    """The controller's sample as one matrix F (11 x 22): [xc', g', cmd] = F s, s over MAP_INPUTS."""
    o = d.observer
    ts = d.servo.sample_time
    IMC = np.eye(7) - o.M @ o.C_d
    A1, B1 = IMC @ o.Phi_d, IMC @ o.Gamma_d
    col = {name: i for i, name in enumerate(MAP_INPUTS)}
    y, xc, g, V = slice(0, 3), slice(3, 10), slice(10, 12), slice(12, 14)
    one, r, uff, uprev = col["one"], slice(15, 18), slice(18, 20), slice(20, 22)
    F = np.zeros((len(MAP_OUTPUTS), len(MAP_INPUTS)))
    x_rows, g_rows, cmd_rows = slice(0, 7), slice(7, 9), slice(9, 11)
    # observer: xc' = A1 xc + B1 (V - u0 - u_ff_prev) + M (y - r)
    F[x_rows, xc] = A1
    F[x_rows, V] = B1
    F[x_rows, uprev] = -B1
    F[x_rows, one] = -B1.sum(axis=1) * d.u0
    F[x_rows, y] = o.M
    F[x_rows, r] = -o.M
    # integrators: g' = g + Ts (r - y) on eps and lam
    F[g_rows, g] = np.eye(2)
    F[g_rows, [r.start, r.start + 2]] = ts * np.eye(2)
    F[g_rows, [y.start, y.start + 2]] = -ts * np.eye(2)
    # command: u0 + u_ff + K_g g + K_x xc'[:6] + k_c xc'[6]
    K = d.servo.K_d
    state_gain = np.hstack([K[:, 2:], np.full((2, 1), d.compensation_gain)])
    F[cmd_rows, :] = state_gain @ F[x_rows, :]
    F[cmd_rows, g] += K[:, :2]
    F[cmd_rows, one] += d.u0
    F[cmd_rows, uff] += np.eye(2)
    return F
