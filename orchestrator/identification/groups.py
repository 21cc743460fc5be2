"""Estimation of the plant's identifiable parameter groups from logged runs (simulation error).

The plant equations of the contract (`docs/plant-model.md`) do not depend on the masses, lengths
and thrust factor one by one, only on a few ratios of torques to inertias. These *groups* are
what a log of voltages and angles can determine; they are the unknowns of the fit
(`heli3dof.identification.fit`):

| group | formula | unit | axis |
| --- | --- | --- | --- |
| `thrust_e` | K_t L_a / J_e | rad/s^2/V | elevation and travel |
| `gravity_e` | g ((M_f+M_b) L_a - M_w L_w) / J_e | rad/s^2 | elevation (and travel, linear model) |
| `friction_e` | b_e / J_e | 1/s | elevation |
| `thrust_p` | K_t L_h / J_p | rad/s^2/V | pitch |
| `gravity_p` | g (M_f - M_b) L_h / J_p | rad/s^2 | pitch (nonlinear model only) |
| `friction_p` | b_p / J_p | 1/s | pitch |
| `friction_t` | b_t / J_e | 1/s | travel |
| `tau_m` | tau_m | s | motor lag (fixed unless asked for) |

In these groups the nonlinear equations read (S = V_f + V_b, D = V_f - V_b, clamped to V_max,
through the motor lag when tau_m > 0)::

    eps'' = thrust_e S cos(rho) - gravity_e cos(eps) - friction_e eps'
    rho'' = thrust_p D - gravity_p (cos(rho) + (L_a / g) eps'') - friction_p rho'
    lam'' = -thrust_e S sin(rho) cos(eps) - friction_t lam'

and the linear ones (model = 0) ``eps'' = thrust_e S - gravity_e - friction_e eps'``,
``rho'' = thrust_p D - friction_p rho'``, ``lam'' = -gravity_e rho - friction_t lam'``.
(`L_a / g` is the only geometric factor left; it is taken from the prior set.)"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..errors import Heli3DoFError
from ..model.params import elevation_inertia, pitch_inertia

GROUP_NAMES = ("thrust_e", "gravity_e", "friction_e", "thrust_p", "gravity_p", "friction_p", "friction_t",
               "tau_m")
MODELS = ("nonlinear", "linear")
ANGLES = ("elevation", "pitch", "travel")


@dataclass(frozen=True)
class Group:
    """One identifiable group of plant parameters."""

    name: str
    formula: str
    unit: str
    meaning: str
    physical: str | None = None  # the parameter that alone sets the group (given the prior), if any


GROUPS: dict[str, Group] = {g.name: g for g in (
    Group("thrust_e", "K_t L_a / J_e", "rad/s^2/V",
          "elevation (and travel) acceleration per volt of V_f + V_b"),
    Group("gravity_e", "g ((M_f+M_b) L_a - M_w L_w) / J_e", "rad/s^2", "net gravity acceleration of the "
          "elevation axis"),
    Group("friction_e", "b_e / J_e", "1/s", "elevation viscous friction", "b_e"),
    Group("thrust_p", "K_t L_h / J_p", "rad/s^2/V", "pitch acceleration per volt of V_f - V_b"),
    Group("gravity_p", "g (M_f - M_b) L_h / J_p", "rad/s^2", "pitch gravity of unequal motor masses"),
    Group("friction_p", "b_p / J_p", "1/s", "pitch viscous friction", "b_p"),
    Group("friction_t", "b_t / J_e", "1/s", "travel viscous friction", "b_t"),
    Group("tau_m", "tau_m", "s", "motor lag time constant", "tau_m"),
)}
#: Groups of each model structure (the linear model has no pitch gravity).
MODEL_GROUPS = {"nonlinear": GROUP_NAMES, "linear": tuple(g for g in GROUP_NAMES if g != "gravity_p")}
#: Groups estimated unless fixed (tau_m only on request: its effect is small and 0 is a boundary).
DEFAULT_FREE = tuple(g for g in GROUP_NAMES if g != "tau_m")


class IdentificationError(Heli3DoFError):
    """A log that cannot identify what was asked (bad data, too little excitation)."""


def groups_of(p: Mapping[str, float]) -> dict[str, float]:
    """The groups of a parameter set (SI)."""
    J_e, J_p = elevation_inertia(p), pitch_inertia(p)
    M = p["M_f"] + p["M_b"]
    return {
        "thrust_e": p["K_t"] * p["L_a"] / J_e,
        "gravity_e": p["g"] * (M * p["L_a"] - p["M_w"] * p["L_w"]) / J_e,
        "friction_e": p["b_e"] / J_e,
        "thrust_p": p["K_t"] * p["L_h"] / J_p,
        "gravity_p": p["g"] * (p["M_f"] - p["M_b"]) * p["L_h"] / J_p,
        "friction_p": p["b_p"] / J_p,
        "friction_t": p["b_t"] / J_e,
        "tau_m": p["tau_m"],
    }


def group_scales(prior_groups: Mapping[str, float]) -> dict[str, float]:
    """Typical sizes of the groups: what 'well determined' is measured against.

    The prior's magnitude for the gains and the gravity of the elevation axis; for groups that
    may well be zero, a physically meaningful size: 1 1/s of friction (b_e = 1 N m s/rad is
    at the top of the published range), the pitch gravity of 1 V of voltage difference, 50 ms
    of motor lag.
    """
    te, tp = abs(prior_groups["thrust_e"]), abs(prior_groups["thrust_p"])
    return {
        "thrust_e": te, "gravity_e": max(abs(prior_groups["gravity_e"]), te),
        "friction_e": max(abs(prior_groups["friction_e"]), 1.0),
        "thrust_p": tp, "gravity_p": max(abs(prior_groups["gravity_p"]), tp),
        "friction_p": max(abs(prior_groups["friction_p"]), 1.0),
        "friction_t": max(abs(prior_groups["friction_t"]), 1.0),
        "tau_m": max(abs(prior_groups["tau_m"]), 0.05),
    }


@dataclass(frozen=True)
class LogData:
    """One log: uniformly sampled times, the applied voltages and the measured angles.

    Row k: the angles measured at `time[k]` and the voltages applied from `time[k]` to
    `time[k+1]` (the master's convention, and a digital controller's).
    """

    name: str
    time: np.ndarray  # (n,) s
    V: np.ndarray     # (n, 2) V: V_f, V_b
    y: np.ndarray     # (n, 3) rad: elevation, pitch, travel

    @property
    def dt(self) -> float:
        return float((self.time[-1] - self.time[0]) / (len(self.time) - 1))
