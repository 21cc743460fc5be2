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
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import DesignError
from ..model.linear import LinearModel, augmented_system, extended_system, linear_model
from ..model.params import load_parameter_set
from .cache import cached

if TYPE_CHECKING:
    from .systems import Margin, Systems

#: Servo state names, in the order of `x_e` (paper Eq. 7).
SERVO_STATES = ("g_eps", "g_lam", "eps", "rho", "lam", "eps_dot", "rho_dot", "lam_dot")
#: Observer state names, in the order of `x_d` (paper Eq. 11).
OBSERVER_STATES = ("eps", "rho", "lam", "eps_dot", "rho_dot", "lam_dot", "w_d")
#: Default LQ weights (over SERVO_STATES) and input weight.
DEFAULT_Q = np.diag([10.0, 0.1, 200.0, 1.0, 20.0, 0.0, 0.0, 2.0])
DEFAULT_R = 0.05 * np.eye(2)
#: Default continuous observer poles, 1/s.
DEFAULT_OBSERVER_POLES = (-8.0, -9.0, -10.0, -11.0, -12.0, -13.0, -14.0)
#: Default controller sample time, s.
DEFAULT_SAMPLE_TIME = 1e-3
#: Default Kalman process noise: spectral densities of white accelerations on eps, rho, lam
#: ((rad/s^2)^2 s) and of the random walk of w_d ((N m)^2/s).
#: (With the default measurement noise they give nominal Kalman poles of modulus 15 to 22 1/s.)
DEFAULT_PROCESS_NOISE = (1e-5, 1e-5, 1e-5, 0.01)
#: Default Kalman measurement noise: variance per sample of the three angles, rad^2: the
#: quantisation noise q^2/12 of encoders with 4096, 4096 and 8192 counts per revolution.
DEFAULT_MEASUREMENT_NOISE = tuple((2.0 * math.pi / n) ** 2 / 12.0 for n in (4096, 4096, 8192))

SERVO_METHODS = ("riccati", "lmi")
OBSERVER_METHODS = ("place", "kalman")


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

def check_sample_time(sample_time: float) -> float:
    """The sample time as a float, or a DesignError if it is not a finite number > 0 s."""
    try:
        ts = float(sample_time)
    except (TypeError, ValueError):
        raise DesignError(f"sample_time must be a number of seconds > 0, got {sample_time!r}") from None
    if not (math.isfinite(ts) and ts > 0.0):
        raise DesignError(f"sample_time must be a finite number of seconds > 0, got {sample_time!r}")
    return ts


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
                          f"got {_fmt_poles(p)}")
    if not np.allclose(np.sort_complex(p), np.sort_complex(p.conj())):
        raise DesignError(f"observer poles must come in complex-conjugate pairs, got {_fmt_poles(p)}")
    return p


def _fmt_poles(p: np.ndarray) -> str:
    return "[" + ", ".join(_fmt_complex(z) for z in p) + "]"


def _fmt_complex(z: complex) -> str:
    if abs(z.imag) < 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.6g}"
    return f"{z.real:.6g}{z.imag:+.6g}j"


# --- discretisation -------------------------------------------------------------------------

def _ct() -> Any:
    """python-control, imported when a design needs it (its import costs about a second)."""
    import control

    return control


def discretise(A: np.ndarray, B: np.ndarray, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation (python-control `c2d`): Phi, Gamma for `sample_time` s."""
    ts = check_sample_time(sample_time)
    ct = _ct()
    sysd = ct.c2d(ct.ss(A, B, np.eye(A.shape[0]), np.zeros((A.shape[0], B.shape[1]))), ts, method="zoh")
    return np.asarray(sysd.A), np.asarray(sysd.B)


def discrete_extended_system(model: LinearModel, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi_e, Gamma_e: ZOH plant with the controller's integrators `g[k+1] = g[k] - Ts C x[k]`."""
    ts = check_sample_time(sample_time)
    Phi, Gamma = discretise(model.A, model.B, ts)
    Phi_e = np.block([[np.eye(2), -ts * model.C], [np.zeros((6, 2)), Phi]])
    Gamma_e = np.vstack([np.zeros((2, 2)), Gamma])
    return Phi_e, Gamma_e


# --- LQ servo -------------------------------------------------------------------------------

def lq_riccati(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Continuous LQ gain by Riccati (python-control `lqr`), paper sign: u = K x."""
    try:
        K, _, _ = _ct().lqr(A, B, Q, R)
    except Exception as exc:  # python-control raises several kinds for an impossible design
        raise DesignError(f"Riccati design failed for these Q, R ({exc}); is (A, Q) detectable?") from None
    return -np.asarray(K)


def dlq_riccati(Phi: np.ndarray, Gamma: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Discrete LQ gain by Riccati (python-control `dlqr`), paper sign: u[k] = K x[k]."""
    try:
        K, _, _ = _ct().dlqr(Phi, Gamma, Q, R)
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


# --- disturbance observer -------------------------------------------------------------------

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
        try:
            G = np.asarray(_ct().lqe(A_d, Gn, C_d, np.diag(W), np.diag(V) * ts)[0])
            L = np.asarray(_ct().dlqe(Phi_d, np.eye(7), C_d, Gn @ np.diag(W) @ Gn.T * ts, np.diag(V))[0])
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
            L = np.asarray(_ct().place(A.T, C.T, poles)).T
    except Exception as exc:  # scipy's place_poles raises ValueError with the reason
        raise DesignError(f"observer poles: {which} pole placement failed ({exc})") from None
    achieved = np.linalg.eigvals(A - L @ C)
    miss = max(float(np.min(np.abs(achieved - p))) for p in poles)
    if miss > 1e-6 * max(1.0, float(np.max(np.abs(poles)))):
        raise DesignError(f"observer poles: {which} pole placement missed a pole by {miss:.3g} "
                          f"(asked {_fmt_poles(poles)}, got {_fmt_poles(achieved)})")
    return L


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


def report(d: Design, as_json: bool = False) -> str:
    """Text of `heli3dof design`: K (paper sign), G, u0, the closed-loop poles and the margins at
    the plant input; or JSON (ending in a newline).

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
    if as_json:
        return json.dumps(fields, indent=2) + "\n"
    return _text_report(d, margins)


def _gain_table(title: str, K: np.ndarray, cols: Sequence[str], rows: Sequence[str]) -> list[str]:
    width = max(12, *(len(c) + 2 for c in cols))
    lines = [title, " " * 8 + "".join(f"{c:>{width}}" for c in cols)]
    for name, row in zip(rows, K, strict=True):
        lines.append(f"{name:<8}" + "".join(f"{v:>{width}.5g}" for v in row))
    return lines


def _pole_table(title: str, pc: np.ndarray, pd: np.ndarray, ts: float) -> list[str]:
    lines = [title, f"{'continuous (1/s)':>26}{'discrete z':>30}{'|z|':>12}{'log(z)/Ts (1/s)':>26}"]
    for zc, zd in zip(_sorted_poles(pc), _sorted_poles(pd, ts), strict=True):
        lines.append(f"{_fmt_complex(zc):>26}{_fmt_complex(zd):>30}{abs(zd):>12.8f}"
                     f"{_fmt_complex(complex(np.log(zd)) / ts):>26}")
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
