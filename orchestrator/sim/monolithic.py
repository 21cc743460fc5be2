"""The monolithic reference plant: the contract's equations integrated by scipy between samples.

`ScipyPlant` offers the same interface as `FMUPlant`, so the master runs the very same
sampled-data loop (same blocks, same zero-order hold) against it; the difference between the
two runs is the co-simulation error of the FMU (its internal RK4 against DOP853 at tight
tolerances). The mechanical stops are located by scipy's event location (`solve_ivp` events
on the stop indicators, terminal), and the integration restarts after each reset. Slow (about
1 ms per sample): for tests and checks, not for studies.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from ..model.equations import FREE, Contact, apply_stops, derivatives, initial_state, stop_indicators

#: How close above a stop (rad) the located event leaves an axis: it counts as on the stop.
EVENT_TOLERANCE = 1e-9


@dataclass(frozen=True)
class StopEvent:
    """One stop event: time (s), axis (0 elevation, 1 pitch), kind (bounce, rest, lift-off) and
    the axis rate before and after it (rad/s)."""

    time: float
    axis: int
    kind: str
    rate_before: float
    rate_after: float


def integrate(p: Mapping[str, float], x: np.ndarray, contact: Contact, u: np.ndarray, t0: float,
              t1: float, rtol: float = 1e-12, atol: float = 1e-14,
              max_events: int = 1000) -> tuple[np.ndarray, Contact, list[StopEvent]]:
    """Hold `u` over [t0, t1]: DOP853 from event to event; the state, the contact and the events."""
    events: list[StopEvent] = []
    t = t0
    x, contact, first = apply_stops(x, u, p, contact)
    events += [StopEvent(t, *e) for e in first]
    for _ in range(max_events):
        if t >= t1:
            break
        functions = []
        for axis, side, _z in stop_indicators(x, u, p, contact):
            def z(_t: float, y: np.ndarray, axis: int = axis, side: int = side,
                  c: Contact = contact) -> float:
                return next(v for a, s, v in stop_indicators(y, u, p, c) if (a, s) == (axis, side))
            z.terminal, z.direction = True, -1  # type: ignore[attr-defined]
            functions.append(z)
        sol = solve_ivp(lambda _t, y, c=contact: derivatives(y, u, p, c), (t, t1), x, method="DOP853",
                        rtol=rtol, atol=atol, events=functions or None, first_step=min(t1 - t, 1e-3))
        hit = [i for i, te in enumerate(sol.t_events or []) if len(te)] if functions else []
        if not hit or sol.status != 1:
            x = sol.y[:, -1]
            break
        i = min(hit, key=lambda i: sol.t_events[i][0])
        t, x = float(sol.t_events[i][0]), sol.y_events[i][0]
        x, contact, happened = apply_stops(x, u, p, contact, EVENT_TOLERANCE)
        events += [StopEvent(t, *e) for e in happened]
    else:
        raise RuntimeError(f"more than {max_events} stop events in [{t0}, {t1}] s")
    return x, contact, events


class ScipyPlant:
    """The plant equations of `heli3dof.model.equations`, DOP853 from sample to sample, with
    the stops located by event detection."""

    def __init__(self, parameters: Mapping[str, float], initial_inputs: np.ndarray | None = None,
                 rtol: float = 1e-12, atol: float = 1e-14) -> None:
        self.p = dict(parameters)
        self.rtol, self.atol = rtol, atol
        u = np.zeros(5) if initial_inputs is None else np.asarray(initial_inputs, dtype=float)
        self.x = initial_state(self.p, u)
        self.contact: Contact = (FREE, FREE)
        self.x, self.contact, first = apply_stops(self.x, u, self.p, self.contact)
        self.events: list[StopEvent] = [StopEvent(0.0, *e) for e in first]
        self._out = self.x[:6].copy()

    def outputs(self) -> np.ndarray:
        """[elevation, pitch, travel, and their rates] now (rad, rad/s)."""
        return self._out

    def step(self, t: float, h: float, inputs: np.ndarray) -> None:
        """Hold `inputs` over [t, t + h] and integrate."""
        u = np.array(inputs, dtype=float)
        self.x, self.contact, events = integrate(self.p, self.x, self.contact, u, t, t + h,
                                                 self.rtol, self.atol)
        self.events += events
        self._out[:] = self.x[:6]
