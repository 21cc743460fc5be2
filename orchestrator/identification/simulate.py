"""The batched simulator of the fit: the log cut into windows, and the plant equations in groups
integrated by classic RK4 at the log's sample time with the logged voltages held over each
sample, every perturbed trajectory of every window at once as one vectorised numpy RK4
(`heli3dof.identification.fit` explains the method)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.signal import lfilter

from .groups import IdentificationError, LogData


class Windows:
    """All windows of all logs, stacked: measured angles, inputs, starting lag states."""

    def __init__(self, logs: Sequence[LogData], window: float, v_max: float) -> None:
        dts = [lg.dt for lg in logs]
        h = dts[0]
        if any(abs(d - h) > 1e-9 * h for d in dts):
            raise IdentificationError(
                "logs with different sample times cannot be fitted together: "
                + ", ".join(f"{lg.name}: {d:g} s" for lg, d in zip(logs, dts, strict=True)))
        self.h = h
        L = int(round(window / h))
        if L < 20:
            raise IdentificationError(f"window {window:g} s holds only {L} samples at the log's sample time "
                                      f"{h:g} s; allowed: a window of at least 20 samples")
        self.L = L
        starts: list[int] = []
        owner: list[int] = []
        Y: list[np.ndarray] = []
        S: list[np.ndarray] = []
        D: list[np.ndarray] = []
        self.log_windows: list[list[int]] = []
        self.logs = list(logs)
        self.V = [np.clip(lg.V, -v_max, v_max) for lg in logs]
        short = [lg for lg in logs if len(lg.time) < L]
        if short:  # a log that gives no window is refused, not silently dropped
            raise IdentificationError(
                f"log too short for one window of {L * h:g} s: "
                + ", ".join(f"{lg.name} ({len(lg.time)} samples, {(len(lg.time) - 1) * h:g} s)"
                            for lg in short)
                + "; allowed: logs of at least one window each (leave the short log out, or give a "
                "shorter --window)")
        for i, lg in enumerate(logs):
            n = len(lg.time)
            count = n // L
            ids = []
            for k in range(count):
                s = k * L
                ids.append(len(starts))
                starts.append(s)
                owner.append(i)
                Y.append(lg.y[s:s + L])
                v = self.V[i][s:s + L - 1]
                S.append(v[:, 0] + v[:, 1])
                D.append(v[:, 0] - v[:, 1])
            self.log_windows.append(ids)
        self.starts = np.array(starts, dtype=int)
        self.owner = np.array(owner, dtype=int)
        self.W = len(starts)
        self.Y = np.array(Y)            # (W, L, 3)
        self.S = np.array(S).T.copy()   # (L-1, W)
        self.D = np.array(D).T.copy()

    def lag_start(self, tau: float) -> np.ndarray:
        """Lag states (volts, (2, W)) at each window's start: the RK4-discretised lag run over the
        log from rest at the first voltage (as the FMU starts with its thrusts in steady state)."""
        h = self.h
        r = h / tau
        a = 1.0 - r + r * r / 2.0 - r ** 3 / 6.0 + r ** 4 / 24.0  # RK4 of z' = (v - z) / tau
        out = np.zeros((2, self.W))
        for i, v in enumerate(self.V):
            # z[k+1] = a z[k] + (1 - a) v[k], z[0] = v[0]
            later, _ = lfilter([1.0 - a], [1.0, -a], v[:-1], axis=0, zi=(a * v[0])[None, :])
            zs = np.vstack([v[:1], later])
            for w in self.log_windows[i]:
                out[:, w] = zs[self.starts[w]]
        return out

    def initial_guess(self) -> np.ndarray:
        """Per window (W, 6): the first measured angles and rates from a local quadratic fit."""
        n = min(self.L, max(10, int(round(0.05 / self.h))))
        t = np.arange(n) * self.h
        V = np.vander(t, 3, increasing=True)  # 1, t, t^2
        coef, *_ = np.linalg.lstsq(V, self.Y[:, :n, :].transpose(1, 0, 2).reshape(n, -1), rcond=None)
        c = coef.reshape(3, self.W, 3)
        return np.concatenate([c[0], c[1]], axis=1)


class Simulator:
    """Vectorised RK4 of the group equations for a batch of trajectories (variants x windows)."""

    def __init__(self, win: Windows, model: str, k_la: float) -> None:
        self.win, self.model, self.k_la = win, model, k_la

    def run(self, th: np.ndarray, x0: np.ndarray, z0: np.ndarray | None, K: int) -> np.ndarray:
        """th (8, K*W) groups, x0 (6, K*W), z0 (2, K*W) lag states or None -> angles (K, W, L, 3)."""
        win = self.win
        W, L, h = win.W, win.L, win.h
        te, ge, fe, tp, gp, fp, ft, tau = th
        lag = z0 is not None
        itau = 1.0 / tau if lag else None
        x = np.vstack([x0, z0]) if z0 is not None else x0.copy()
        out = np.empty((L, 3, K * W))
        out[0] = x[:3]
        S_all = np.tile(win.S, (1, K))  # (L-1, K*W)
        D_all = np.tile(win.D, (1, K))
        linear = self.model == "linear"
        k_la = self.k_la
        cos, sin = np.cos, np.sin

        def f(x: np.ndarray, s: np.ndarray, d: np.ndarray) -> np.ndarray:
            eps, rho, _lam, de, dr, dl = x[0], x[1], x[2], x[3], x[4], x[5]
            if lag:
                zs, zd = x[6] + x[7], x[6] - x[7]
            else:
                zs, zd = s, d
            dx = np.empty_like(x)
            dx[0], dx[1], dx[2] = de, dr, dl
            if linear:
                dx[3] = te * zs - ge - fe * de
                dx[4] = tp * zd - fp * dr
                dx[5] = -ge * rho - ft * dl
            else:
                cr, ce = cos(rho), cos(eps)
                tsz = te * zs
                dde = tsz * cr - ge * ce - fe * de
                dx[3] = dde
                dx[4] = tp * zd - gp * (cr + k_la * dde) - fp * dr
                dx[5] = -tsz * sin(rho) * ce - ft * dl
            if lag:
                dx[6] = (0.5 * (s + d) - x[6]) * itau
                dx[7] = (0.5 * (s - d) - x[7]) * itau
            return dx

        h2, h6 = 0.5 * h, h / 6.0
        with np.errstate(all="ignore"):
            for k in range(L - 1):
                s, d = S_all[k], D_all[k]
                k1 = f(x, s, d)
                k2 = f(x + h2 * k1, s, d)
                k3 = f(x + h2 * k2, s, d)
                k4 = f(x + h * k3, s, d)
                x = x + h6 * (k1 + 2.0 * (k2 + k3) + k4)
                out[k + 1] = x[:3]
        y = out.reshape(L, 3, K, W).transpose(2, 3, 0, 1)
        bad = ~np.isfinite(y)
        if bad.any():
            y[bad] = 1e3  # a diverged trajectory: a large residual the optimiser backs away from
        return y
