"""Disturbance compensation (paper Eq. 14): the voltage added to each motor per N m of estimated w_d."""

from __future__ import annotations

from ..errors import DesignError
from ..model.linear import LinearModel

#: `exact`: the voltage whose thrust cancels the torque; `paper-eq14`: the paper literally; `off`.
COMPENSATION_MODES = ("exact", "paper-eq14", "off")


def compensation_gain(model: LinearModel, mode: str = "exact") -> float:
    """V per N m of estimated w_d, the same on both motors.

    `exact`: `1 / (2 K_t L_a)`, the voltage whose thrust cancels the torque. `paper-eq14`:
    `1 / e1` with e1 = J_e, the paper literally (units 1/s^2, kept to compare). `off`: 0."""
    if mode not in COMPENSATION_MODES:
        raise DesignError(f"compensation mode must be one of {COMPENSATION_MODES}, got {mode!r}")
    if mode == "exact":
        return 1.0 / (2.0 * model.K_t * model.L_a)
    if mode == "paper-eq14":
        return 1.0 / model.J_e
    return 0.0
