"""Control design: the LQ servo (Riccati or LMI) and the disturbance observer, continuous and discrete.

Sign convention (paper Section 3): the servo's control law is `u = K x_e` with
`x_e = [g_eps, g_lam, eps, rho, lam, eps_dot, rho_dot, lam_dot]`, `g` the integral of `r - y`,
so `K = -K_lqr` of python-control (which returns `u = -K x`). `u` is the voltage deviation from
the hover voltage: the motor voltage is `u0 + u + compensation`.

Discrete designs are for the controller's sample time `Ts`: the plant by zero-order-hold
(python-control `c2d`), the integrators as the controller implements them,
`g[k+1] = g[k] + Ts (r[k] - y[k])` (forward Euler), so the discrete design is exact for the
sampled-data loop the blocks run.

The LMI design needs the optional extra `heli3dof[lmi]` (cvxpy and the Clarabel solver).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..model.linear import OBSERVER_STATES, SERVO_STATES, LinearModel, linear_model
from ..model.params import load_parameter_set
from .discrete import DEFAULT_SAMPLE_TIME
from .observer import ObserverDesign, disturbance_observer, format_complex
from .servo import ServoDesign, lq_servo

if TYPE_CHECKING:
    from .interface import LinearController
    from .systems import Margin, Systems


@dataclass(frozen=True)
class Design:
    """A complete design from one parameter set: model, servo and observer.

    Sign convention (the paper's): `u = +K x_e`; python-control and MATLAB write `u = -K x`,
    so their gain is `-K`. `compensation`, `observer_enabled` and `derivative_time_constant`
    describe the controller the loop runs (for `to_ss` and `margins`)."""

    model: LinearModel
    servo: ServoDesign
    observer: ObserverDesign
    compensation: str = "exact"            #: exact | paper-eq14 | off
    observer_enabled: bool = True
    derivative_time_constant: float = 0.01  #: s, the derivative filter without the observer
    source: str = ""                       #: the scenario or parameter set it comes from

    @property
    def K(self) -> np.ndarray:
        """2x8 continuous servo gain, V per unit of SERVO_STATES, paper sign `u = +K x_e`."""
        return self.servo.K

    @property
    def K_d(self) -> np.ndarray:
        """2x8 discrete servo gain for the sample time, paper sign `u[k] = +K_d x_e[k]`."""
        return self.servo.K_d

    @property
    def G(self) -> np.ndarray:
        """7x3 continuous observer gain (paper Eq. 13)."""
        return self.observer.G

    @property
    def u0(self) -> float:
        """Hover voltage per motor, V."""
        return self.model.u0

    @property
    def poles(self) -> dict[str, np.ndarray]:
        """Closed-loop poles: `servo` and `observer` (1/s), `servo_d` and `observer_d` (z)."""
        return {"servo": self.servo.poles, "servo_d": self.servo.poles_d,
                "observer": self.observer.poles, "observer_d": self.observer.poles_d}

    def to_ss(self, discrete: bool = False) -> Systems:
        """python-control StateSpace objects with named signals (see `Systems`)."""
        from .systems import systems

        return systems(self, discrete)

    def margins(self) -> list[Margin]:
        """Gain and phase margins at the plant input, one channel broken at a time (the other
        closed), for the sampled-data loop as it runs: discrete plant (ZOH), the controller with
        its observer (or derivative filter), integrators and compensation."""
        from .systems import loop_margins

        return loop_margins(self)


# --- checks ---------------------------------------------------------------------------------


# --- discretisation -------------------------------------------------------------------------


# --- LQ servo -------------------------------------------------------------------------------


# --- disturbance observer -------------------------------------------------------------------


# --- everything at once, and the report -----------------------------------------------------

def design(params_name: str = "nominal", method: str = "riccati", sample_time: float = DEFAULT_SAMPLE_TIME,
           Q: Any = None, R: Any = None, observer_method: str = "place",
           observer_poles: Sequence[complex] | None = None, allow_negative_hover: bool = False) -> Design:
    """Model, LQ servo and disturbance observer of a parameter set (name or .toml path)."""
    model = linear_model(load_parameter_set(params_name), allow_negative_hover=allow_negative_hover)
    servo = lq_servo(model, Q=Q, R=R, sample_time=sample_time, method=method)
    observer = disturbance_observer(model, sample_time=sample_time, method=observer_method,
                                    poles=observer_poles)
    return Design(model, servo, observer, source="")


def _sorted_poles(p: np.ndarray, sample_time: float | None = None) -> np.ndarray:
    """Poles from the slowest (continuous equivalent `log(z)/Ts` for discrete ones)."""
    s = np.log(p.astype(complex)) / sample_time if sample_time else p.astype(complex)
    return p[np.lexsort((s.imag, -s.real))]


def _pole_pairs(p: np.ndarray, sample_time: float | None = None) -> list[list[float]]:
    return [[float(z.real), float(z.imag)] for z in _sorted_poles(p, sample_time)]


def design_report(params_name: str = "nominal", method: str = "riccati",
                  sample_time: float = DEFAULT_SAMPLE_TIME, as_json: bool = False,
                  allow_negative_hover: bool = False) -> str:
    """`report` of the design of a parameter set with the default weights."""
    d = design(params_name, method=method, sample_time=sample_time, allow_negative_hover=allow_negative_hover)
    return report(d, as_json).rstrip("\n") + ("\n" if not as_json else "")


SIGN_CONVENTION = "u = +K x_e (the paper's sign; python-control and MATLAB write u = -K x, their gain is -K)"


def report(d: Design, as_json: bool = False,
           controller: tuple[str, LinearController | None] | None = None) -> str:
    """Text of `heli3dof design`: K (paper sign), G, u0, the closed-loop poles and the margins at
    the plant input; or JSON (ending in a newline). `controller`: the scenario's own controller
    when it is not the LQ servo, (its description, its LinearController or None for a Python
    object); the report then gives the closed-loop poles of the linear model with it (JSON field
    `controller`: type, closed_loop_poles_d as [re, im] pairs, null for a Python object).

    JSON fields: source, params, method, sample_time (s), u0 (V), sign_convention, servo_states,
    observer_states, measured ("eps", "rho", "lam"), K, K_d (2x8, V per state unit), G, M (7x3),
    poles as [re, im] pairs: servo_poles (1/s), servo_poles_d, observer_poles (1/s),
    observer_poles_d; observer_enabled, compensation, margins (per broken channel: gain_margin
    factor and dB, phase_margin_deg, crossover frequencies in rad/s; null: none).
    """
    s, o = d.servo, d.observer
    margins = d.margins()
    fields = {
        "source": d.source or d.model.name, "params": d.model.name, "method": s.method,
        "sample_time": s.sample_time, "u0": d.model.u0, "sign_convention": SIGN_CONVENTION,
        "servo_states": list(SERVO_STATES), "observer_states": list(OBSERVER_STATES),
        "measured": ["eps", "rho", "lam"],
        "K": s.K.tolist(), "K_d": s.K_d.tolist(), "G": o.G.tolist(), "M": o.M.tolist(),
        "servo_poles": _pole_pairs(s.poles), "servo_poles_d": _pole_pairs(s.poles_d, s.sample_time),
        "observer_poles": _pole_pairs(o.poles),
        "observer_poles_d": _pole_pairs(o.poles_d, o.sample_time),
        "observer_enabled": d.observer_enabled, "compensation": d.compensation,
        "margins": [m.to_dict() for m in margins],
    }
    user = None if controller is None else _user_poles(d, controller[1])
    if controller is not None:
        fields["controller"] = {"type": controller[0], "closed_loop_poles_d": None if user is None else
                                _pole_pairs(user, s.sample_time)}
    if as_json:
        return json.dumps(fields, indent=2) + "\n"
    text = _text_report(d, margins)
    if controller is None:
        return text
    return _user_lines(d, controller[0], user) + "\n" + text


def _user_poles(d: Design, linear: LinearController | None) -> np.ndarray | None:
    from .systems import closed_loop

    return None if linear is None else np.asarray(closed_loop(d, linear).poles())


def _user_lines(d: Design, name: str, poles: np.ndarray | None) -> str:
    """The scenario's own controller: its closed-loop poles on the linear design model."""
    ts = d.servo.sample_time
    if poles is None:
        return (f"controller: {name} (a Python object: no closed-loop poles; the LQ servo below is not "
                "in the loop, the observer, u0 and the compensation are)\n")
    worst = float(np.abs(poles).max())
    verdict = "stable" if worst < 1.0 else "UNSTABLE"
    lines = [f"controller: {name}, in the loop instead of the LQ servo below (the observer, u0 and the "
             "compensation are the design's)",
             f"closed-loop poles of the linear model with it ({len(poles)}; largest |z| = {worst:.8f}: "
             f"{verdict}):", f"{'discrete z':>30}{'|z|':>12}{'log(z)/Ts (1/s)':>26}"]
    for z in _sorted_poles(poles, ts):
        lines.append(f"{format_complex(z):>30}{abs(z):>12.8f}{format_complex(complex(np.log(z)) / ts):>26}")
    return "\n".join(lines) + "\n"


def _gain_table(title: str, K: np.ndarray, cols: Sequence[str], rows: Sequence[str]) -> list[str]:
    width = max(12, *(len(c) + 2 for c in cols))
    lines = [title, " " * 8 + "".join(f"{c:>{width}}" for c in cols)]
    for name, row in zip(rows, K, strict=True):
        lines.append(f"{name:<8}" + "".join(f"{v:>{width}.5g}" for v in row))
    return lines


def _pole_table(title: str, pc: np.ndarray, pd: np.ndarray, ts: float) -> list[str]:
    lines = [title, f"{'continuous (1/s)':>26}{'discrete z':>30}{'|z|':>12}{'log(z)/Ts (1/s)':>26}"]
    for zc, zd in zip(_sorted_poles(pc), _sorted_poles(pd, ts), strict=True):
        lines.append(f"{format_complex(zc):>26}{format_complex(zd):>30}{abs(zd):>12.8f}"
                     f"{format_complex(complex(np.log(zd)) / ts):>26}")
    return lines


def _margin_lines(margins: Sequence[Margin], d: Design) -> list[str]:
    def num(v: float, fmt: str) -> str:
        return "none" if not math.isfinite(v) else f"{v:{fmt}}"

    inner = "observer" if d.observer_enabled else "derivative filter"
    lines = [f"margins at the plant input (sampled-data loop with the {inner}, integrators and "
             f"compensation '{d.compensation}'; cut at one motor, the other closed):",
             f"{'channel':<10}{'gain margin':>14}{'(dB)':>10}{'at (rad/s)':>12}{'phase margin':>15}"
             f"{'at (rad/s)':>12}"]
    for g in margins:
        lines.append(f"{g.channel:<10}{num(g.gain_margin, '.4g'):>14}{num(g.gain_margin_db, '.3g'):>10}"
                     f"{num(g.phase_crossover, '.4g'):>12}{num(g.phase_margin, '.4g') + ' deg':>15}"
                     f"{num(g.gain_crossover, '.4g'):>12}")
    lines.append("(a gain margin < 1 is the factor by which a lower gain destabilises the loop)")
    return lines


def _text_report(d: Design, margins: Sequence[Margin]) -> str:
    s, o, m = d.servo, d.observer, d.model
    source = f"scenario {d.source}, design set '{m.name}'" if d.source else f"parameter set '{m.name}'"
    lines = [
        f"design of {source}: LQ servo by {s.method}, observer by {o.method}"
        f"{'' if d.observer_enabled else ' (disabled in the loop)'}, sample time {s.sample_time:g} s",
        f"sign convention: {SIGN_CONVENTION}",
        f"hover voltage u0 = {m.u0:.6g} V per motor (motor voltage = u0 + u + compensation)",
        "Q = diag(" + ", ".join(f"{v:g}" for v in np.diag(s.Q)) + "),  R = diag("
        + ", ".join(f"{v:g}" for v in np.diag(s.R)) + ")",
        "",
        *_gain_table("servo gain K (continuous; u = K x_e, V):", s.K, SERVO_STATES, ("V_f", "V_b")),
        "",
        *_gain_table(f"servo gain K_d (discrete, Ts = {s.sample_time:g} s):", s.K_d, SERVO_STATES,
                     ("V_f", "V_b")),
        "",
        *_gain_table("observer gain G (continuous, paper Eq. 13; columns: measured angle):", o.G,
                     ("eps", "rho", "lam"), OBSERVER_STATES),
        "",
        *_gain_table("observer gain M (discrete current estimator):", o.M, ("eps", "rho", "lam"),
                     OBSERVER_STATES),
        "",
        *_pole_table("servo closed-loop poles:", s.poles, s.poles_d, s.sample_time),
        "",
        *_pole_table("observer poles:", o.poles, o.poles_d, o.sample_time),
        "",
        *_margin_lines(margins, d),
    ]
    return "\n".join(lines) + "\n"
