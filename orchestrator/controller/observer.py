"""The full-order disturbance observer (paper Eq. 11-13) of `[x, w_d]` from the three angles:
pole placement or steady-state Kalman, continuous and discrete (current-estimator form)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import DesignError
from ..model.linear import LinearModel, augmented_system
from .cache import cached
from .discrete import DEFAULT_SAMPLE_TIME, check_sample_time, discretise, python_control

#: Default continuous observer poles, 1/s.
DEFAULT_OBSERVER_POLES = (-8.0, -9.0, -10.0, -11.0, -12.0, -13.0, -14.0)
#: Default Kalman process noise: spectral densities of white accelerations on eps, rho, lam
#: ((rad/s^2)^2 s) and of the random walk of w_d ((N m)^2/s).
#: (With the default measurement noise they give nominal Kalman poles of modulus 15 to 22 1/s.)
DEFAULT_PROCESS_NOISE = (1e-5, 1e-5, 1e-5, 0.01)
#: Default Kalman measurement noise: variance per sample of the three angles, rad^2: the
#: quantisation noise q^2/12 of encoders with 4096, 4096 and 8192 counts per revolution.
DEFAULT_MEASUREMENT_NOISE = tuple((2.0 * math.pi / n) ** 2 / 12.0 for n in (4096, 4096, 8192))
OBSERVER_METHODS = ("place", "kalman")


@dataclass(frozen=True)
class ObserverDesign:
    """Disturbance observer (paper Eq. 13) on `x_d = [x, w_d]`, continuous and discrete.

    Continuous (paper Eq. 13): `xd_hat' = A_d xd_hat + B_d u - G (C_d xd_hat - y)`.

    Discrete, *current estimator* form (the estimate at `t_k` already uses `y[k]`, so the
    controller acts on it in the same sample)::

        prediction  xbar[k] = Phi_d xhat[k-1] + Gamma_d u[k-1]
        correction  xhat[k] = xbar[k] + M (y[k] - C_d xbar[k])

    The estimation error obeys `e[k+1] = (I - M C_d) Phi_d e[k]`, whose eigenvalues are those of
    the predictor `Phi_d - L C_d` with `L = Phi_d M`: for pole placement, `exp(p Ts)`.
    """

    G: np.ndarray  #: 7x3 continuous gain
    M: np.ndarray  #: 7x3 discrete (current-estimator) gain
    method: str  #: "place" or "kalman"
    sample_time: float  #: s
    A_d: np.ndarray  #: 7x7 augmented system (paper Eq. 11)
    B_d: np.ndarray  #: 7x2
    C_d: np.ndarray  #: 3x7
    Phi_d: np.ndarray  #: 7x7 ZOH discretisation of A_d
    Gamma_d: np.ndarray  #: 7x2
    poles: np.ndarray  #: eig(A_d - G C_d), 1/s
    poles_d: np.ndarray  #: eig(Phi_d - Phi_d M C_d)


def _poles(poles: Any) -> np.ndarray:
    try:
        p = np.atleast_1d(np.array(poles, dtype=complex))
    except (TypeError, ValueError):
        raise DesignError(f"observer poles must be 7 numbers, got {poles!r}") from None
    if p.shape != (7,):
        raise DesignError(f"observer poles must be 7 numbers (one per state of [x, w_d]), got {p.size}")
    if not np.all(np.isfinite(p)):
        raise DesignError("observer poles must be finite")
    if np.any(p.real >= 0.0):
        raise DesignError(f"observer poles must all have a negative real part (a stable observer), "
                          f"got {format_poles(p)}")
    if not np.allclose(np.sort_complex(p), np.sort_complex(p.conj())):
        raise DesignError(f"observer poles must come in complex-conjugate pairs, got {format_poles(p)}")
    return p


def format_poles(p: np.ndarray) -> str:
    return "[" + ", ".join(format_complex(z) for z in p) + "]"


def format_complex(z: complex) -> str:
    if abs(z.imag) < 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.6g}"
    return f"{z.real:.6g}{z.imag:+.6g}j"


def _noise(name: str, value: Any, default: tuple[float, ...], allow_zero: bool) -> np.ndarray:
    try:
        v = np.array(default if value is None else value, dtype=float)
    except (TypeError, ValueError):
        raise DesignError(f"{name} must be {len(default)} numbers, got {value!r}") from None
    if v.shape != (len(default),):
        raise DesignError(f"{name} must be {len(default)} numbers, got shape {v.shape}")
    if not np.all(np.isfinite(v)) or np.any(v < 0.0) or (not allow_zero and np.any(v == 0.0)):
        bound = ">= 0" if allow_zero else "> 0"
        raise DesignError(f"{name} must be finite numbers {bound}, got {v.tolist()}")
    return v


@cached
def disturbance_observer(model: LinearModel, sample_time: float = DEFAULT_SAMPLE_TIME,
                         method: str = "place", poles: Sequence[complex] | None = None,
                         process_noise: Sequence[float] | None = None,
                         measurement_noise: Sequence[float] | None = None) -> ObserverDesign:
    """Full-order observer of `[x, w_d]` from the three angles (paper Eq. 11-13).

    `method="place"`: continuous poles `poles` (1/s, default DEFAULT_OBSERVER_POLES) by
    python-control `place`; the discrete gain places `exp(poles * Ts)`.
    `method="kalman"`: steady-state Kalman gains (`lqe`, `dlqe`) for white accelerations and a
    random-walk w_d of spectral densities `process_noise` (DEFAULT_PROCESS_NOISE) and angle noise
    of variance `measurement_noise` rad^2 per sample (DEFAULT_MEASUREMENT_NOISE); the continuous
    design uses the equivalent density `variance * Ts`, the discrete one the process covariance
    `Gn W Gn^T Ts` (first order in Ts).
    """
    if method not in OBSERVER_METHODS:
        raise DesignError(f"observer method must be one of {OBSERVER_METHODS}, got {method!r}")
    ts = check_sample_time(sample_time)
    A_d, B_d, C_d = augmented_system(model)
    Phi_d, Gamma_d = discretise(A_d, B_d, ts)
    if method == "place":
        p = _poles(DEFAULT_OBSERVER_POLES if poles is None else poles)
        G = _place(A_d, C_d, p, "continuous")
        L = _place(Phi_d, C_d, np.exp(p * ts), "discrete")
    else:
        W = _noise("process_noise", process_noise, DEFAULT_PROCESS_NOISE, allow_zero=True)
        V = _noise("measurement_noise", measurement_noise, DEFAULT_MEASUREMENT_NOISE, allow_zero=False)
        Gn = np.zeros((7, 4))
        Gn[3:7, 0:4] = np.eye(4)
        ct = python_control()
        try:
            G = np.asarray(ct.lqe(A_d, Gn, C_d, np.diag(W), np.diag(V) * ts)[0])
            L = np.asarray(ct.dlqe(Phi_d, np.eye(7), C_d, Gn @ np.diag(W) @ Gn.T * ts, np.diag(V))[0])
        except Exception as exc:
            raise DesignError(f"Kalman observer design failed for these noise levels ({exc})") from None
    M = np.linalg.solve(Phi_d, L)  # current-estimator gain, L = Phi_d M
    return ObserverDesign(
        G=G, M=M, method=method, sample_time=ts, A_d=A_d, B_d=B_d, C_d=C_d, Phi_d=Phi_d,
        Gamma_d=Gamma_d, poles=np.linalg.eigvals(A_d - G @ C_d),
        poles_d=np.linalg.eigvals(Phi_d - Phi_d @ M @ C_d))


def _place(A: np.ndarray, C: np.ndarray, poles: np.ndarray, which: str) -> np.ndarray:
    """Observer gain L with eig(A - L C) = poles (python-control `place` on the dual).

    scipy's robust (YT) algorithm warns when it stops improving the conditioning of the
    eigenvectors; the poles are still placed, which is checked here instead.
    """
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Convergence was not reached", category=UserWarning)
            L = np.asarray(python_control().place(A.T, C.T, poles)).T
    except Exception as exc:  # scipy's place_poles raises ValueError with the reason
        raise DesignError(f"observer poles: {which} pole placement failed ({exc})") from None
    achieved = np.linalg.eigvals(A - L @ C)
    miss = max(float(np.min(np.abs(achieved - p))) for p in poles)
    if miss > 1e-6 * max(1.0, float(np.max(np.abs(poles)))):
        raise DesignError(f"observer poles: {which} pole placement missed a pole by {miss:.3g} "
                          f"(asked {format_poles(poles)}, got {format_poles(achieved)})")
    return L
