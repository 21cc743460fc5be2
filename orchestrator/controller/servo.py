"""The LQ servo (paper Section 3.1-3.2): Riccati (python-control `lqr`, `dlqr`) or LMI (cvxpy),
continuous and discrete, in the paper's sign `u = +K x_e` (python-control writes `u = -K x`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import DesignError
from ..model.linear import LinearModel, extended_system
from .cache import cached
from .discrete import DEFAULT_SAMPLE_TIME, check_sample_time, discrete_extended_system, python_control

#: Default LQ weights (over SERVO_STATES) and input weight.
DEFAULT_Q = np.diag([10.0, 0.1, 200.0, 1.0, 20.0, 0.0, 0.0, 2.0])
DEFAULT_R = 0.05 * np.eye(2)
SERVO_METHODS = ("riccati", "lmi")


@dataclass(frozen=True)
class ServoDesign:
    """LQ servo gains, paper sign (`u = K x_e`, V per unit of SERVO_STATES), and their loops."""

    K: np.ndarray  #: 2x8 continuous-time gain
    K_d: np.ndarray  #: 2x8 discrete-time gain for `sample_time`
    Q: np.ndarray  #: 8x8 state weight
    R: np.ndarray  #: 2x2 input weight
    method: str  #: "riccati" or "lmi"
    sample_time: float  #: s
    A_e: np.ndarray  #: 8x8 extended system (paper Eq. 7)
    B_e: np.ndarray  #: 8x2
    Phi_e: np.ndarray  #: 8x8 discrete extended system (ZOH plant, Euler integrators)
    Gamma_e: np.ndarray  #: 8x2
    poles: np.ndarray  #: eig(A_e + B_e K), 1/s
    poles_d: np.ndarray  #: eig(Phi_e + Gamma_e K_d)


def _matrix(name: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    try:
        m = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise DesignError(f"{name} must be a {shape[0]}x{shape[1]} matrix of numbers, "
                          f"got {value!r}") from None
    if m.shape != shape:
        raise DesignError(f"{name} must be a {shape[0]}x{shape[1]} matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise DesignError(f"{name} must contain finite numbers only")
    return m


def _weights(Q: Any, R: Any) -> tuple[np.ndarray, np.ndarray]:
    Qm = _matrix("Q", DEFAULT_Q if Q is None else Q, (8, 8))
    Rm = _matrix("R", DEFAULT_R if R is None else R, (2, 2))
    if not np.allclose(Qm, Qm.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(Qm).max())):
        raise DesignError("Q must be symmetric")
    if not np.allclose(Rm, Rm.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(Rm).max())):
        raise DesignError("R must be symmetric")
    q_min = np.linalg.eigvalsh(Qm).min()
    if q_min < -1e-12 * max(1.0, np.abs(Qm).max()):
        raise DesignError(f"Q must be positive semi-definite (smallest eigenvalue {q_min:.3g})")
    r_min = np.linalg.eigvalsh(Rm).min()
    if not r_min > 0.0:
        raise DesignError(f"R must be positive definite (smallest eigenvalue {r_min:.3g})")
    return Qm, Rm


def lq_riccati(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Continuous LQ gain by Riccati (python-control `lqr`), paper sign: u = K x."""
    try:
        K, _, _ = python_control().lqr(A, B, Q, R)
    except Exception as exc:  # python-control raises several kinds for an impossible design
        raise DesignError(f"Riccati design failed for these Q, R ({exc}); is (A, Q) detectable?") from None
    return -np.asarray(K)


def dlq_riccati(Phi: np.ndarray, Gamma: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Discrete LQ gain by Riccati (python-control `dlqr`), paper sign: u[k] = K x[k]."""
    try:
        K, _, _ = python_control().dlqr(Phi, Gamma, Q, R)
    except Exception as exc:
        raise DesignError(f"discrete Riccati design failed for these Q, R ({exc})") from None
    return -np.asarray(K)


def _cvxpy() -> Any:
    try:
        import cvxpy as cp
    except ImportError:
        raise DesignError("the LMI design needs the optional extra 'lmi' (cvxpy and clarabel): "
                          "pip install 'heli3dof[lmi]', or use method='riccati'") from None
    if "CLARABEL" not in cp.installed_solvers():
        raise DesignError("the LMI design needs the Clarabel solver of the optional extra 'lmi': "
                          "pip install 'heli3dof[lmi]', or use method='riccati'")
    return cp


def _q_factor(Q: np.ndarray) -> np.ndarray:
    """Q_h with Q = Q_h^T Q_h (symmetric square root)."""
    w, V = np.linalg.eigh(Q)
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


def lq_lmi(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
           sample_time: float | None = None) -> np.ndarray:
    """LQ gain as an LMI (paper Section 3.2, signs corrected), paper sign: u = K x.

    Minimise trace(Z) over X = X^T, F, Z subject to X > 0, [[Z, I], [I, X]] >= 0 and

        [[He(M),  s M^T,  (Q_h X)^T,  F^T  ],
         [s M,    -X,     0,          0    ],
         [Q_h X,  0,      -I,         0    ],
         [F,      0,      0,          -R^-1]]  <= 0,      M = A X + B F,

    then K = F X^-1. Continuous (`sample_time=None`): s = 0, i.e. the Lyapunov LMI
    `He(AX + BF) + X Q X + F^T R F <= 0`. Discrete (`A, B` = Phi, Gamma of a sample time Ts):
    the same in delta form, M = ((Phi - I) X + Gamma F) / Ts and s = sqrt(Ts), which is the
    discrete Lyapunov LMI divided by Ts (well conditioned for small Ts). The optimum is
    X = P^-1 of the Riccati solution P, so K equals the Riccati gain.
    """
    cp = _cvxpy()
    n, m = B.shape
    if sample_time is None:
        A_, B_, s = A, B, 0.0
    else:
        ts = check_sample_time(sample_time)
        A_, B_, s = (A - np.eye(n)) / ts, B / ts, math.sqrt(ts)
    Qh = _q_factor(Q)
    X = cp.Variable((n, n), symmetric=True)
    F = cp.Variable((m, n))
    Z = cp.Variable((n, n), symmetric=True)
    Mx = A_ @ X + B_ @ F
    On, Onm = np.zeros((n, n)), np.zeros((n, m))
    lyap = cp.bmat([
        [Mx + Mx.T, s * Mx.T, (Qh @ X).T, F.T],
        [s * Mx, -X, On, Onm],
        [Qh @ X, On, -np.eye(n), Onm],
        [F, Onm.T, Onm.T, -np.linalg.inv(R)],
    ])
    constraints = [X >> 0, cp.bmat([[Z, np.eye(n)], [np.eye(n), X]]) >> 0, (lyap + lyap.T) / 2 << 0]
    problem = cp.Problem(cp.Minimize(cp.trace(Z)), constraints)
    try:
        problem.solve(solver="CLARABEL")
    except cp.error.SolverError as exc:
        raise DesignError(f"LMI design: the solver failed ({exc})") from None
    if problem.status != "optimal" or X.value is None or F.value is None:
        raise DesignError(f"LMI design: no solution (solver status '{problem.status}'); "
                          "check that Q, R give a stabilising LQ design")
    return np.asarray(F.value) @ np.linalg.inv(np.asarray(X.value))


def lq_servo(model: LinearModel, Q: Any = None, R: Any = None, sample_time: float = DEFAULT_SAMPLE_TIME,
             method: str = "riccati") -> ServoDesign:
    """LQ servo (paper Section 3.1-3.2) for the extended system, continuous and discrete.

    `Q` (8x8 over SERVO_STATES) and `R` (2x2) default to DEFAULT_Q and DEFAULT_R. The discrete
    gain minimises the same weights per sample on `discrete_extended_system`.
    """
    if method == "riccati":  # an LMI design depends on the solver's version too: not cached
        return _lq_servo_cached(model, Q, R, sample_time, method)
    return _lq_servo(model, Q, R, sample_time, method)


def _lq_servo(model: LinearModel, Q: Any, R: Any, sample_time: float, method: str) -> ServoDesign:
    """`lq_servo` itself."""
    if method not in SERVO_METHODS:
        raise DesignError(f"method must be one of {SERVO_METHODS}, got {method!r}")
    ts = check_sample_time(sample_time)
    Qm, Rm = _weights(Q, R)
    A_e, B_e = extended_system(model)
    Phi_e, Gamma_e = discrete_extended_system(model, ts)
    if method == "riccati":
        K, K_d = lq_riccati(A_e, B_e, Qm, Rm), dlq_riccati(Phi_e, Gamma_e, Qm, Rm)
    else:
        K, K_d = lq_lmi(A_e, B_e, Qm, Rm), lq_lmi(Phi_e, Gamma_e, Qm, Rm, sample_time=ts)
    return ServoDesign(
        K=K, K_d=K_d, Q=Qm, R=Rm, method=method, sample_time=ts, A_e=A_e, B_e=B_e,
        Phi_e=Phi_e, Gamma_e=Gamma_e, poles=np.linalg.eigvals(A_e + B_e @ K),
        poles_d=np.linalg.eigvals(Phi_e + Gamma_e @ K_d))


_lq_servo_cached = cached(_lq_servo)
