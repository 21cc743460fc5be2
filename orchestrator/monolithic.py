"""The monolithic reference plant: the contract's equations integrated by scipy between samples.

`ScipyPlant` offers the same interface as `FMUPlant`, so the master runs the very same
sampled-data loop (same blocks, same zero-order hold) against it; the difference between the
two runs is the co-simulation error of the FMU (its internal RK4 against DOP853 at tight
tolerances). Slow (about 1 ms per sample): for tests and checks, not for studies.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.integrate import solve_ivp

from .plant_equations import derivatives, initial_state


class ScipyPlant:
    """The plant equations of `orchestrator.plant_equations`, DOP853 from sample to sample."""

    def __init__(self, parameters: Mapping[str, float], initial_inputs: np.ndarray | None = None,
                 rtol: float = 1e-12, atol: float = 1e-14) -> None:
        self.p = dict(parameters)
        self.rtol, self.atol = rtol, atol
        u = np.zeros(5) if initial_inputs is None else np.asarray(initial_inputs, dtype=float)
        self.x = initial_state(self.p, u)
        self._out = self.x[:6].copy()

    def outputs(self) -> np.ndarray:
        """[elevation, pitch, travel, and their rates] now (rad, rad/s)."""
        return self._out

    def step(self, t: float, h: float, inputs: np.ndarray) -> None:
        """Hold `inputs` over [t, t + h] and integrate."""
        u = np.array(inputs, dtype=float)
        sol = solve_ivp(lambda _t, x: derivatives(x, u, self.p), (t, t + h), self.x, method="DOP853",
                        rtol=self.rtol, atol=self.atol, first_step=(t + h) - t)
        self.x = sol.y[:, -1]
        self._out[:] = self.x[:6]
