"""Discrete time: the sample-time check, zero-order-hold discretisation (python-control `c2d`) and
the sampled extended system the servo is designed on (integrators as the controller runs them)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import DesignError
from ..model.linear import LinearModel

#: Default controller sample time, s.
DEFAULT_SAMPLE_TIME = 1e-3


def check_sample_time(sample_time: float) -> float:
    """The sample time as a float, or a DesignError if it is not a finite number > 0 s."""
    try:
        ts = float(sample_time)
    except (TypeError, ValueError):
        raise DesignError(f"sample_time must be a number of seconds > 0, got {sample_time!r}") from None
    if not (math.isfinite(ts) and ts > 0.0):
        raise DesignError(f"sample_time must be a finite number of seconds > 0, got {sample_time!r}")
    return ts


def python_control() -> Any:
    """python-control, imported when a design needs it (its import costs about a second)."""
    import control

    return control


def discretise(A: np.ndarray, B: np.ndarray, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation (python-control `c2d`): Phi, Gamma for `sample_time` s."""
    ts = check_sample_time(sample_time)
    ct = python_control()
    sysd = ct.c2d(ct.ss(A, B, np.eye(A.shape[0]), np.zeros((A.shape[0], B.shape[1]))), ts, method="zoh")
    return np.asarray(sysd.A), np.asarray(sysd.B)


def discrete_extended_system(model: LinearModel, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi_e, Gamma_e: ZOH plant with the controller's integrators `g[k+1] = g[k] - Ts C x[k]`."""
    ts = check_sample_time(sample_time)
    Phi, Gamma = discretise(model.A, model.B, ts)
    Phi_e = np.block([[np.eye(2), -ts * model.C], [np.zeros((6, 2)), Phi]])
    Gamma_e = np.vstack([np.zeros((2, 2)), Gamma])
    return Phi_e, Gamma_e
