"""The orchestrator's discrete-time blocks at the controller sample time Ts.

One small interface: `step(...)` once per sample, `reset()`, and `state` (an array). The outputs
of `step` are reused arrays (no allocation per step): copy them to keep them. Per sample the
master runs, in this order::

    y     = sensor.step(angles)                     # measured [eps, rho, lam], rad
    xhat  = observer.step(y, u_applied)             # [x, w_d] estimate; u_applied of the last sample
    u     = servo.step(reference.step(t), y, xhat)  # V, deviation from hover
    v     = saturation.step(u0 + u + compensator.step(xhat[6]) + excitation)  # motor volts
                                                    # (excitation: the scenario's added voltages)
    u_applied = v - u0                              # what the plant really gets, for the observer

References, disturbances, voltage excitations and the sensor are in `blocks_signals` (re-exported
here).
"""

from __future__ import annotations

import math

import numpy as np

from ..controller.compensation import compensation_gain
from ..controller.observer import ObserverDesign
from ..controller.servo import ServoDesign
from ..errors import DesignError
from ..model.linear import LinearModel


class DisturbanceObserver:
    """The discrete disturbance observer, current-estimator form (see `ObserverDesign`).

    One step: `xhat[k] = (I - M C)(Phi xhat[k-1] + Gamma u[k-1]) + M y[k]`, done as a single
    product of a precomputed 7x12 matrix with `[xhat[k-1], u[k-1], y[k]]`.
    """

    def __init__(self, design: ObserverDesign, x0: np.ndarray | None = None) -> None:
        self.design = design
        IMC = np.eye(7) - design.M @ design.C_d
        self._W = np.ascontiguousarray(np.hstack([IMC @ design.Phi_d, IMC @ design.Gamma_d, design.M]))
        self._z = np.zeros(12)
        self._xhat = np.zeros(7)
        self.reset(x0)

    def reset(self, x0: np.ndarray | None = None) -> None:
        """Start from the prior estimate `x0` of [x, w_d] at t0 (default 0: hover, no wind).

        The first `step` corrects this prior with y[0]; its `u_prev` is taken as the input over
        the sample before t0 (normally zero).
        """
        prior = np.zeros(7) if x0 is None else np.asarray(x0, dtype=float)
        if prior.shape != (7,):
            raise DesignError(f"observer x0 must have 7 entries [x, w_d], got shape {prior.shape}")
        self._z[:] = 0.0
        self._z[:7] = np.linalg.solve(self.design.Phi_d, prior)  # so that Phi z[:7] = prior
        self._xhat[:] = prior

    @property
    def state(self) -> np.ndarray:
        """The estimate [eps, rho, lam, eps_dot, rho_dot, lam_dot, w_d] (rad, rad/s, N m)."""
        return self._xhat

    @property
    def w_d(self) -> float:
        """Estimated disturbance torque, N m (positive pushes down)."""
        return float(self._xhat[6])

    def step(self, y: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """Estimate at t_k from the measured angles y[k] (rad) and the voltage deviations u[k-1]
        (V, as applied over the last sample: after compensation and saturation, minus u0)."""
        z = self._z
        z[7:9] = u_prev
        z[9:12] = y
        np.dot(self._W, z, out=self._xhat)
        z[:7] = self._xhat
        return self._xhat


class LQServo:
    """The LQ servo `u[k] = K_d [g[k], x[k]]` with integrators `g[k+1] = g[k] + Ts (r[k] - y[k])`.

    `x[k]` is the observer's estimate when given, else the measured angles with filtered
    derivatives `v[k] = a v[k-1] + (1 - a)(y[k] - y[k-1]) / Ts`, `a = exp(-Ts / tau)`
    (`derivative_time_constant` tau, s; zero derivative at the first sample). `u` is the voltage
    deviation from hover per motor, V; `y` the measured [eps, rho, lam]; the integrators track
    eps and lam (deviation `r - y`, paper Eq. 7). No anti-windup.
    """

    def __init__(self, design: ServoDesign, derivative_time_constant: float = 0.01) -> None:
        tau = float(derivative_time_constant)
        if not (math.isfinite(tau) and tau > 0.0):
            raise DesignError(f"derivative_time_constant must be > 0 s, got {derivative_time_constant!r}")
        self.design = design
        self.Ts = design.sample_time
        self._K = np.ascontiguousarray(design.K_d)
        self._a = math.exp(-self.Ts / tau)
        self._z = np.zeros(8)  # [g_eps, g_lam, x]
        self._u = np.zeros(2)
        self._y_last = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self.reset()

    def reset(self) -> None:
        """Integrators and derivative filter to zero."""
        self._z[:] = 0.0
        self._v = [0.0, 0.0, 0.0]
        self._first = True

    @property
    def state(self) -> np.ndarray:
        """Integrators [g_eps, g_lam] (rad s)."""
        return self._z[:2]

    @property
    def derivative_pole(self) -> float:
        """Pole a = exp(-Ts / tau) of the derivative filter (used when the observer is off)."""
        return self._a

    def step(self, r: np.ndarray, y: np.ndarray, x_hat: np.ndarray | None = None) -> np.ndarray:
        """Voltage deviations [u_f, u_b] (V) from references r = [r_eps, r_lam] and angles y (rad)."""
        z = self._z
        if x_hat is not None:
            z[2:8] = x_hat[:6]
        else:
            self._derivatives(y)
        np.dot(self._K, z, out=self._u)
        z[0] += self.Ts * (float(r[0]) - float(y[0]))
        z[1] += self.Ts * (float(r[1]) - float(y[2]))
        return self._u

    def _derivatives(self, y: np.ndarray) -> None:
        y0, y1, y2 = float(y[0]), float(y[1]), float(y[2])
        if self._first:
            self._first = False
            self._y_last = [y0, y1, y2]
        a, b = self._a, (1.0 - self._a) / self.Ts
        v, yl = self._v, self._y_last
        v[0] = a * v[0] + b * (y0 - yl[0])
        v[1] = a * v[1] + b * (y1 - yl[1])
        v[2] = a * v[2] + b * (y2 - yl[2])
        yl[0], yl[1], yl[2] = y0, y1, y2
        z = self._z
        z[2], z[3], z[4], z[5], z[6], z[7] = y0, y1, y2, v[0], v[1], v[2]


class Compensator:
    """Disturbance compensation (paper Eq. 14): volts per motor from the estimated w_d (N m).

    `exact` (default): `w_d / (2 K_t L_a)`, the voltage whose thrust cancels the torque.
    `paper-eq14`: `w_d / e1` with e1 = J_e, the paper literally (units 1/s^2, kept to compare).
    `off`: 0. The same voltage is added to both motors.
    """

    def __init__(self, model: LinearModel, mode: str = "exact") -> None:
        self.mode = mode
        self.gain = compensation_gain(model, mode)

    def reset(self) -> None:
        """Stateless."""

    @property
    def state(self) -> np.ndarray:
        return np.zeros(0)

    def step(self, w_d: float) -> float:
        """Voltage added to each motor, V."""
        return self.gain * w_d


class Saturation:
    """Clamp the two motor voltages to [-V_max, V_max] (V), as the amplifier does."""

    def __init__(self, v_max: float = 24.0) -> None:
        if not (math.isfinite(v_max) and v_max > 0.0):
            raise DesignError(f"V_max must be > 0 V, got {v_max!r}")
        self.v_max = float(v_max)
        self._v = np.zeros(2)

    def reset(self) -> None:
        """Stateless."""

    @property
    def state(self) -> np.ndarray:
        return np.zeros(0)

    def step(self, v: np.ndarray) -> np.ndarray:
        """Clamped [V_f, V_b], V, in a reused 2-array."""
        vm = self.v_max
        out = self._v
        out[0] = min(max(float(v[0]), -vm), vm)
        out[1] = min(max(float(v[1]), -vm), vm)
        return out
