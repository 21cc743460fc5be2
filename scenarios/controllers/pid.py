"""A cascaded PID for the 3DoF helicopter, as a user would write one for `heli3dof run`
(scenarios/controllers/pid.toml: `[controller] type = "python"`, `entry = "pid.py:PID"`).

It reads the references and the measured angles (rad), and gives the two motor voltages about
hover (V), the interface of `heli3dof.controller.interface`:

- elevation: PID on r_eps - eps -> the sum of the voltages;
- travel: PD on r_lam - lam -> a pitch reference (the travel accelerates at about
  -0.64 tan(pitch) rad/s^2 at hover), limited to +-`pitch_limit`;
- pitch: PD on that reference -> the difference of the voltages.

Derivatives are of the measured angles (not of the errors), through a first-order filter of
`tau` s; the integrator stops integrating while the elevation command is at +-`u_limit`.
The default gains place the elevation loop near 2 rad/s, pitch near 6 rad/s, travel near
0.6 rad/s on the nominal linear model (docs/api.md).
"""

from __future__ import annotations

import math


class PID:
    """Cascaded PID: `step(t, x)` with x = [r_eps, r_lam, eps, rho, lam] (rad) -> (u_f, u_b) (V)."""

    inputs = ["r_eps", "r_lam", "eps", "rho", "lam"]

    def __init__(self, kp_eps: float = 50.0, ki_eps: float = 8.0, kd_eps: float = 50.0,
                 kp_rho: float = 75.0, kd_rho: float = 20.0, kp_lam: float = 0.55, kd_lam: float = 1.9,
                 pitch_limit: float = 0.4, tau: float = 0.02, u_limit: float = 40.0) -> None:
        self.kp_eps, self.ki_eps, self.kd_eps = kp_eps, ki_eps, kd_eps
        self.kp_rho, self.kd_rho = kp_rho, kd_rho
        self.kp_lam, self.kd_lam = kp_lam, kd_lam
        self.pitch_limit, self.tau, self.u_limit = pitch_limit, tau, u_limit
        self.reset()

    def reset(self) -> None:
        """Back to rest: no integral, no derivative history."""
        self.integral = 0.0
        self.t_last: float | None = None
        self.last = [0.0, 0.0, 0.0]
        self.rates = [0.0, 0.0, 0.0]

    def _derivatives(self, t: float, angles: list[float]) -> float:
        """Update the filtered rates of eps, rho, lam; return the time step (0 at the first call)."""
        if self.t_last is None:
            dt = 0.0
        else:
            dt = t - self.t_last
            a = math.exp(-dt / self.tau)
            for i in range(3):
                self.rates[i] = a * self.rates[i] + (1.0 - a) * (angles[i] - self.last[i]) / dt
        self.t_last, self.last = t, angles
        return dt

    def step(self, t: float, x: list[float]) -> tuple[float, float]:
        r_eps, r_lam, eps, rho, lam = (float(v) for v in x)
        dt = self._derivatives(t, [eps, rho, lam])
        eps_dot, rho_dot, lam_dot = self.rates
        e = r_eps - eps
        total = self.kp_eps * e + self.ki_eps * self.integral - self.kd_eps * eps_dot
        if abs(total) < self.u_limit:  # conditional integration: no windup at the limit
            self.integral += e * dt
        total = max(-self.u_limit, min(self.u_limit, total))
        rho_ref = -(self.kp_lam * (r_lam - lam) - self.kd_lam * lam_dot)
        rho_ref = max(-self.pitch_limit, min(self.pitch_limit, rho_ref))
        difference = self.kp_rho * (rho_ref - rho) - self.kd_rho * rho_dot
        return 0.5 * (total + difference), 0.5 * (total - difference)
