"""Estimation of the plant's identifiable parameter groups (`heli3dof.identification.groups`) from
logged runs, by simulation error.

Method: the log is cut into windows (default 1 s). In each window the plant equations are
integrated by classic RK4 at the log's sample time with the logged voltages held over each
sample (the zero-order hold of the master and of a digital controller), from an initial state
that is itself unknown (six numbers per window: the angles and rates at its start). The open
loop is unstable (double integrators), so short windows restarted from their own initial state
keep the simulation near the data (a form of multiple shooting without continuity constraints).
The initial states are eliminated by variable projection: for given groups they are the
Gauss-Newton solution of each window's small problem, and the outer problem over the groups
(scipy.optimize.least_squares, trust region) sees the residual with the initial states
projected out. Jacobians are forward differences, all perturbed trajectories of all windows
integrated at once as one vectorised numpy RK4.

Confidence intervals: a sandwich (Newey-West, Bartlett kernel) covariance of the groups from the
projected Jacobian at the optimum and the residuals, so the time correlation of the residuals
(quantisation, model error) widens the intervals instead of being ignored; the bandwidth comes
from the residuals' own autocorrelation. Channels are weighted by the inverse of their residual
RMS (a second pass after an unweighted first one).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares

from .groups import (
    DEFAULT_FREE,
    GROUP_NAMES,
    GROUPS,
    MODEL_GROUPS,
    MODELS,
    IdentificationError,
    LogData,
    group_scales,
    groups_of,
)
from .simulate import Simulator, Windows


@dataclass
class FitOptions:
    """What to estimate and how."""

    model: str = "nonlinear"
    free: tuple[str, ...] = DEFAULT_FREE
    window: float = 1.0                 # s
    max_nfev: int = 60
    check: bool = True                  # refuse a fit whose groups the data do not determine
    max_relative_se: float = 0.25       # se / typical size beyond which a group is unidentifiable
    max_condition: float = 1e6          # of the column-normalised projected Jacobian


@dataclass
class FitResult:
    """The estimate and what it is worth."""

    model: str
    groups: dict[str, float]            # every group of the model, free and fixed
    free: tuple[str, ...]
    std: dict[str, float]               # standard errors of the free groups
    ci95: dict[str, tuple[float, float]]
    covariance: np.ndarray              # over `free`
    correlation: np.ndarray
    prior_groups: dict[str, float]
    scales: dict[str, float]
    rms: dict[str, list[float]]         # per log: residual RMS of elevation, pitch, travel (rad)
    n_windows: int
    window: float                       # s
    samples: int                        # residual samples used (per angle)
    seconds_used: float                 # s of log covered by windows
    bandwidth: int                      # Newey-West lag (samples)
    variance_factor: float              # sandwich variance / white-noise variance (geometric mean)
    condition: float                    # of the column-normalised projected Jacobian
    nfev: int
    wall_time: float                    # s
    fitted: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # per log (t, y_fit), NaN gaps
    initial_states: np.ndarray | None = None  # (windows, 6)
    notes: list[str] = field(default_factory=list)

    def relative_se(self) -> dict[str, float]:
        return {g: self.std[g] / self.scales[g] for g in self.free}


# --- the batched simulator ------------------------------------------------------------------


# --- the projected problem ------------------------------------------------------------------

class _Problem:
    """Variable projection: the outer unknowns are the free groups, the initial states inner."""

    X_STEP = np.array([1e-6, 1e-6, 1e-6, 1e-5, 1e-5, 1e-5])  # rad, rad/s

    def __init__(self, win: Windows, model: str, groups: Mapping[str, float], free: Sequence[str],
                 scales: Mapping[str, float], k_la: float) -> None:
        self.win, self.model = win, model
        self.base = np.array([groups[g] for g in GROUP_NAMES], dtype=float)
        self.free = list(free)
        self.free_idx = [GROUP_NAMES.index(g) for g in free]
        self.steps = np.array([1e-6 * scales[g] for g in free])
        self.sim = Simulator(win, model, k_la)
        self.weights = 1.0 / noise_levels(win.Y)
        self.x0 = win.initial_guess()  # (W, 6), warm start
        self.nfev = 0
        self._cache: tuple[bytes, np.ndarray, np.ndarray] | None = None
        self.lagged = bool(groups["tau_m"] > 0.0 or "tau_m" in free)

    def full(self, theta: np.ndarray) -> np.ndarray:
        th = self.base.copy()
        th[self.free_idx] = theta
        return th

    def _batch(self, theta: np.ndarray, x0: np.ndarray, with_groups: bool) -> tuple[np.ndarray, np.ndarray]:
        """Simulate base, the 6 initial-state perturbations and (optionally) the group ones."""
        W = self.win.W
        th = self.full(theta)
        nx = 6
        ng = len(self.free) if with_groups else 0
        K = 1 + nx + ng
        TH = np.repeat(th[:, None], K * W, axis=1)
        X0 = np.tile(x0.T, (1, K))
        for j in range(nx):
            X0[j, (1 + j) * W:(2 + j) * W] += self.X_STEP[j]
        for j in range(ng):
            TH[self.free_idx[j], (1 + nx + j) * W:(2 + nx + j) * W] += self.steps[j]
        Z0 = None
        if self.lagged:
            Z0 = np.tile(self.win.lag_start(th[7]), (1, K))
            if "tau_m" in self.free and with_groups:
                j = self.free.index("tau_m")
                sl = slice((1 + nx + j) * W, (2 + nx + j) * W)
                Z0[:, sl] = self.win.lag_start(th[7] + self.steps[j])
        y = self.sim.run(TH, X0, Z0, K)  # (K, W, L, 3)
        self.nfev += 1
        return y, np.concatenate([self.X_STEP, self.steps[:ng]])

    def solve(self, theta: np.ndarray, exact: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (W, L, 3), weighted, and the projected Jacobian (W, L, 3, p) of the predicted
        angles with respect to the free groups, with the initial states at their optimum.

        Inside the optimisation (`exact` false) a last small Gauss-Newton step of the initial
        states is applied to the residuals linearly (its effect on the cost below 1 %: the
        error is of second order in it), which saves a simulation per evaluation."""
        key = np.asarray(theta, dtype=float).tobytes()
        if not exact and self._cache is not None and self._cache[0] == key:
            return self._cache[1], self._cache[2]
        x0 = self.x0.copy()
        w = self.weights
        Ymeas = self.win.Y
        for it in range(6):
            y, steps = self._batch(theta, x0, with_groups=True)
            r = (Ymeas - y[0]) * w                        # (W, L, 3)
            J = (y[1:] - y[0]) / steps[:, None, None, None] * w  # (K-1, W, L, 3)
            Jn = J[:6].reshape(6, self.win.W, -1)         # (6, W, 3L)
            A = np.einsum("iwn,jwn->wij", Jn, Jn)
            g = np.einsum("iwn,wn->wi", Jn, r.reshape(self.win.W, -1))
            A = A + np.eye(6) * (1e-12 * np.trace(A, axis1=1, axis2=2)[:, None, None] + 1e-300)
            dx = np.linalg.solve(A, g[..., None])[..., 0]
            gain = float(np.einsum("wi,wi->", g, dx))
            cost = float(np.sum(r * r))
            if gain <= 1e-10 * cost + 1e-300 or it == 5:
                break
            if not exact and gain <= 1e-2 * cost:
                W = self.win.W
                r = (r.reshape(W, -1) - np.einsum("iwn,wi->wn", Jn, dx)).reshape(r.shape)
                x0 = x0 + dx
                break
            x0 = x0 + dx
        self.x0 = x0
        Jg = J[6:].reshape(len(self.free), self.win.W, -1)  # (p, W, 3L)
        # project out the initial states window by window: Jg - Jn (Jn^T Jn)^-1 Jn^T Jg
        B = np.einsum("iwn,pwn->wip", Jn, Jg)
        coef = np.linalg.solve(A, B)                      # (W, 6, p)
        Jp = Jg - np.einsum("iwn,wip->pwn", Jn, coef)
        Jp = Jp.reshape(len(self.free), self.win.W, self.win.L, 3).transpose(1, 2, 3, 0)
        self._cache = (key, r, Jp)
        return r, Jp

    def fun(self, theta: np.ndarray) -> np.ndarray:
        return self.solve(theta)[0].ravel()

    def jac(self, theta: np.ndarray) -> np.ndarray:
        return -self.solve(theta)[1].reshape(-1, len(self.free))

    def trajectories(self, theta: np.ndarray) -> np.ndarray:
        """Fitted angles (W, L, 3) at the current initial states."""
        th = self.full(theta)
        W = self.win.W
        Z0 = self.win.lag_start(th[7]) if self.lagged else None
        return self.sim.run(np.repeat(th[:, None], W, axis=1), self.x0.T.copy(), Z0, 1)[0]


def noise_levels(Y: np.ndarray) -> np.ndarray:
    """Measurement noise per angle (rad) of the windows (W, L, 3): the larger of the white-noise
    level of second differences, std(y[k+1] - 2 y[k] + y[k-1]) / sqrt(6), and the quantisation
    noise q / sqrt(12) of the smallest step seen (an angle that never moves gets the coarsest
    step of the others). Floored at 1e-3 of the largest (an unquantised, noise-free log has
    almost none); all ones for a log that does not move at all."""
    d2 = Y[:, 2:] - 2.0 * Y[:, 1:-1] + Y[:, :-2]
    sigma = np.sqrt(np.mean(d2 ** 2, axis=(0, 1)) / 6.0)
    d1 = np.abs(np.diff(Y, axis=1)).reshape(-1, 3)
    q = np.array([float(col[col > 0].min()) if (col > 0).any() else math.nan for col in d1.T])
    q = np.where(np.isfinite(q), q, np.nanmax(q) if np.isfinite(q).any() else 0.0)
    sigma = np.maximum(sigma, q / math.sqrt(12.0))
    top = float(sigma.max())
    if not top > 0.0:
        return np.ones(3)
    return np.maximum(sigma, 1e-3 * top)


def _predicted_se(Jp: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Standard errors (in units of the typical sizes) that white noise of the estimated level
    would give: the Jacobian is weighted by 1/noise, so (J^T J)^-1 is the covariance. Directions
    the data do not see get a huge variance (pinv would give them zero)."""
    J = Jp.reshape(-1, Jp.shape[-1]) * scales
    lam, vec = np.linalg.eigh(J.T @ J)
    floor = max(float(lam.max()), 1e-300) * 1e-14   # directions below: seen not at all
    return np.sqrt((vec ** 2 / np.maximum(lam, floor)).sum(axis=1))


# --- covariance and identifiability ---------------------------------------------------------

def _bandwidth(r: np.ndarray, L: int) -> int:
    """Newey-West lag: twice the lag at which the residuals' autocorrelation falls below 0.05."""
    W = r.shape[0]
    rr = r - r.mean(axis=1, keepdims=True)
    n = min(L // 2, 400)
    spec = np.fft.rfft(rr, n=2 * L, axis=1)
    acf = np.fft.irfft(spec * np.conj(spec), axis=1)[:, :n, :].sum(axis=(0, 2))
    if acf[0] <= 0.0:
        return 1
    rho = acf / acf[0]
    below = np.nonzero(rho < 0.05)[0]
    lag = int(below[0]) if below.size else n
    del W
    return int(min(max(2 * lag, 4), L // 2))


def _sandwich(r: np.ndarray, Jp: np.ndarray, lags: int, n_nuisance: int) -> tuple[np.ndarray, np.ndarray]:
    """Newey-West covariance of the free groups, and the white-noise one (for comparison)."""
    W, L, _, p = Jp.shape
    H = np.einsum("wlcp,wlcq->pq", Jp, Jp)
    Hinv = np.linalg.pinv(H)
    s = np.einsum("wlcp,wlc->wlp", Jp, r)   # scores per sample
    omega = np.einsum("wlp,wlq->pq", s, s)
    for lag in range(1, lags + 1):
        g = np.einsum("wlp,wlq->pq", s[:, :-lag], s[:, lag:])
        omega += (1.0 - lag / (lags + 1.0)) * (g + g.T)
    N = r.size
    dof = max(N - n_nuisance - p, 1)
    cov = Hinv @ omega @ Hinv * (N / dof)
    white = Hinv * float(np.sum(r * r)) / dof
    return cov, white


def _normalised_condition(Jp: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    J = Jp.reshape(-1, Jp.shape[-1])
    norms = np.linalg.norm(J, axis=0)
    safe = np.where(norms > 0.0, norms, 1.0)
    _, sv, vt = np.linalg.svd(J / safe, full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0.0 else math.inf
    return cond, sv, vt


def _identifiability_message(free: Sequence[str], rel_se: np.ndarray, cond: float, vt: np.ndarray,
                             options: FitOptions, logs: Sequence[LogData]) -> str | None:
    bad = [i for i, g in enumerate(free) if not (rel_se[i] <= options.max_relative_se)]
    if not bad and cond <= options.max_condition:
        return None
    names = [lg.name for lg in logs]
    subject = f"the log {names[0]} does" if len(names) == 1 else f"the logs {', '.join(names)} do"
    lines = [f"{subject} not excite the plant enough to identify every group asked for:"]
    for i in bad:
        g = GROUPS[free[i]]
        why = ("the fit hardly depends on it (standard error over 1000 x its typical size)"
               if not rel_se[i] <= 1e3 else f"its standard error would be {rel_se[i]:.3g} x its typical "
               f"size (allowed: {options.max_relative_se:g})")
        lines.append(f"  - {g.name} ({g.formula}, {g.meaning}): {why}")
    if cond > options.max_condition:
        weakest = vt[-1]
        parts = [free[i] for i in np.argsort(-np.abs(weakest)) if abs(weakest[i]) > 0.2]
        lines.append(f"  - the fit's Jacobian is nearly rank deficient (condition {cond:.3g} of the "
                     f"column-normalised matrix, allowed: {options.max_condition:.3g}): only a combination "
                     f"of {', '.join(parts)} is determined")
    first = GROUPS[free[bad[0]] if bad else free[int(np.argmax(np.abs(vt[-1])))]]
    hint = f"--fix {first.name}=VALUE" + (f" or --fix {first.physical}=VALUE" if first.physical else "")
    lines.append(f"  Fix what the logs cannot show ({hint}), or add logs that excite it "
                 "(scenarios/identify-steps.toml: elevation and travel steps; identify-release.toml).")
    return "\n".join(lines)


# --- the fit --------------------------------------------------------------------------------

def fit(logs: Sequence[LogData], prior: Mapping[str, float], options: FitOptions | None = None,
        fixed: Mapping[str, float] | None = None) -> FitResult:
    """Estimate the free groups from the logs; the other groups are the prior's (or `fixed`)."""
    options = options or FitOptions()
    start = time.perf_counter()
    if options.model not in MODELS:
        raise IdentificationError(f"model {options.model!r}; allowed: {', '.join(MODELS)}")
    prior_groups = groups_of(prior)
    groups = dict(prior_groups)
    groups.update(fixed or {})
    if options.model == "linear":
        groups["gravity_p"] = 0.0
    free = [g for g in options.free if g in MODEL_GROUPS[options.model]]
    if not free:
        raise IdentificationError("nothing to estimate: every group is fixed")
    scales = group_scales(prior_groups)
    win = Windows(logs, options.window, float(prior["V_max"]))
    if "tau_m" in free and groups["tau_m"] < win.h:
        groups["tau_m"] = max(0.02, 2.0 * win.h)  # start off the boundary
    k_la = float(prior["L_a"]) / float(prior["g"]) if prior["g"] > 0 else 0.0
    problem = _Problem(win, options.model, groups, free, scales, k_la)
    theta0 = np.array([groups[g] for g in free])
    lower = np.full(len(free), -np.inf)
    if "tau_m" in free:
        lower[free.index("tau_m")] = win.h / 2.0
    x_scale = np.array([scales[g] for g in free])

    _, J0 = problem.solve(theta0)
    if options.check:  # before fitting: what the data could show at best (noise only, prior model)
        cond0, sv0, vt0 = _normalised_condition(J0)
        pred0 = _predicted_se(J0, x_scale)
        loose = replace(options, max_relative_se=4.0 * options.max_relative_se,
                        max_condition=1e2 * options.max_condition)
        msg = _identifiability_message(free, pred0, cond0, vt0, loose, logs)
        if msg:
            raise IdentificationError(msg)

    sol = least_squares(problem.fun, theta0, jac=problem.jac, bounds=(lower, np.inf), x_scale=x_scale,
                        method="trf", ftol=1e-8, xtol=1e-8, gtol=1e-8, max_nfev=options.max_nfev)
    theta, nfev = sol.x, sol.nfev
    r, Jp = problem.solve(theta, exact=True)
    lags = _bandwidth(r, win.L)
    cov, white = _sandwich(r, Jp, lags, 6 * win.W)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    d = np.where(std > 0, std, 1.0)
    corr = cov / np.outer(d, d)
    ratio = np.maximum(np.diag(cov), 1e-300) / np.maximum(np.diag(white), 1e-300)
    factor = float(np.exp(np.mean(np.log(ratio))))
    cond, _, vt = _normalised_condition(Jp)
    rel_se = np.maximum(std / x_scale, _predicted_se(Jp, x_scale))
    estimate = dict(groups)
    for g, v in zip(free, theta, strict=True):
        estimate[g] = float(v)
    result = FitResult(
        model=options.model, groups={g: estimate[g] for g in MODEL_GROUPS[options.model]}, free=tuple(free),
        std={g: float(s) for g, s in zip(free, std, strict=True)},
        ci95={g: (float(v - 1.96 * s), float(v + 1.96 * s))
              for g, v, s in zip(free, theta, std, strict=True)},
        covariance=cov, correlation=corr, prior_groups=prior_groups, scales=scales, rms={},
        n_windows=win.W, window=win.L * win.h, samples=win.W * win.L, seconds_used=win.W * win.L * win.h,
        bandwidth=lags, variance_factor=factor, condition=cond, nfev=nfev, wall_time=0.0,
        initial_states=problem.x0.copy())
    _attach_trajectories(result, problem, theta, win)
    result.wall_time = time.perf_counter() - start
    if options.check:
        msg = _identifiability_message(free, rel_se, cond, vt, options, logs)
        if msg:
            raise IdentificationError(msg)
    return result


def _attach_trajectories(result: FitResult, problem: _Problem, theta: np.ndarray, win: Windows) -> None:
    y = problem.trajectories(theta)  # (W, L, 3)
    for i, lg in enumerate(win.logs):
        fitted = np.full((len(lg.time), 3), np.nan)
        for w in win.log_windows[i]:
            s = win.starts[w]
            fitted[s:s + win.L] = y[w]
        res = lg.y - fitted
        used = np.isfinite(res[:, 0])
        result.rms[lg.name] = [float(np.sqrt(np.mean(res[used, c] ** 2))) if used.any() else math.nan
                               for c in range(3)]
        # a NaN between windows breaks the line in a figure
        t = lg.time.astype(float).copy()
        result.fitted.append((t, fitted))
