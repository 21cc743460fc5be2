"""The closed loop as an fmpy user writes it, and the fastest we can write with fmpy's public API.

Both run the controller of `heli3dof.sim.compiled` (the composed matrix F: observer, servo and
compensation in one map; encoder quantisation; the amplifier limit) in the same arithmetic as
ours (the products of F and s summed along each row, as numpy's `sum` does), so they must give
our numbers. This module imports numpy only: the plain end-to-end script of
`benchmarks.bench_process` uses it as it is, without the orchestrator.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Any

import numpy as np

N_SIGNALS = 31  # the first 31 of heli3dof.sim.loop.SIGNALS, in its order (not the tracking servo's plan)


@dataclass(frozen=True)
class Controller:
    """The composed controller (heli3dof.sim.compiled.CompiledLoop as plain arrays)."""

    F: np.ndarray       # (nc + 4) x ns
    q: np.ndarray       # rad per count
    x0: np.ndarray      # initial controller state
    u0: float           # V
    v_max: float        # V
    gain: float         # V per N m of estimated w_d
    nc: int             # controller states (7 with the observer)
    onset: float        # s, wind step time
    torque: float       # N m, wind step

    @classmethod
    def load(cls, path: str) -> Controller:
        z = np.load(path)
        return cls(z["F"], z["q"], z["x0"], float(z["u0"]), float(z["v_max"]), float(z["gain"]), int(z["nc"]),
                   float(z["onset"]), float(z["torque"]))

    def save(self, path: str) -> None:
        np.savez(path, **{k: getattr(self, k) for k in self.__dataclass_fields__})


def user_loop(fmu: Any, c: Controller, n_steps: int, ts: float, vr_in: list[int],
              vr_out: list[int]) -> np.ndarray:
    """What an fmpy user writes: `getReal`, the numpy controller, `setReal`, `doStep` per step;
    each sample a row of a preallocated numpy record (the 31 signals of ours)."""
    nc, half = c.nc, c.q / 2.0
    xc, g, V, r, exc = c.x0.copy(), np.zeros(2), np.full(2, c.u0), np.zeros(2), np.zeros(2)
    record = np.empty((n_steps + 1, N_SIGNALS))
    for k in range(n_steps + 1):
        t = k * ts
        y = fmu.getReal(vr_out)
        counts = np.floor((np.array(y[:3]) + half) / c.q)
        w_d = c.torque if t >= c.onset else 0.0
        s = np.concatenate([counts, xc, g, [1.0], V, [w_d, 0.0, 0.0], r, exc])
        out = (c.F * s).sum(axis=1)
        xc, g, cmd = out[:nc], out[nc:nc + 2], out[nc + 2:]
        V = np.clip(cmd, -c.v_max, c.v_max)
        comp = c.gain * xc[6]
        u = cmd - (c.u0 + comp)
        record[k] = (t, *y, *(counts * c.q), *r, *xc, *u, comp, *cmd, *V, w_d, 0.0, 0.0, *exc)
        if k < n_steps:
            fmu.setReal(vr_in, [V[0], V[1], w_d, 0.0, 0.0])
            fmu.doStep(t, ts)
    return record


def fast_loop(fmu: Any, c: Controller, n_steps: int, ts: float, vr_in: list[int],
              vr_out: list[int]) -> np.ndarray:
    """The fastest loop we can write with fmpy's public API: FMU2Slave's own `fmi2GetReal`,
    `fmi2SetReal` and `fmi2DoStep` on ctypes arrays made once, numpy views on them, every
    array preallocated and written in place."""
    nc = c.nc
    vr_o, vr_i = (ctypes.c_uint * 6)(*vr_out), (ctypes.c_uint * 5)(*vr_in)
    y_c, u_c = (ctypes.c_double * 6)(), (ctypes.c_double * 5)()
    y, u_in = np.ctypeslib.as_array(y_c), np.ctypeslib.as_array(u_c)
    get, put, step, comp_ = fmu.fmi2GetReal, fmu.fmi2SetReal, fmu.fmi2DoStep, fmu.component
    ns = c.F.shape[1]
    s = np.zeros(ns)  # [counts 3, xc nc, g 2, 1, V 2, w 3, r 2, exc 2]
    s[3:3 + nc] = c.x0
    s[3 + nc + 2] = 1.0
    V = s[3 + nc + 3:3 + nc + 5]
    V[:] = c.u0
    P, out = np.empty_like(c.F), np.empty(c.F.shape[0])
    counts, xg, w = s[0:3], s[3:3 + nc + 2], s[3 + nc + 5:3 + nc + 8]
    half, q, F, lo, hi = c.q / 2.0, c.q, c.F, -c.v_max, c.v_max
    record = np.empty((n_steps + 1, N_SIGNALS))
    add, divide, floor, multiply = np.add, np.divide, np.floor, np.multiply
    reduce, clip = np.add.reduce, np.clip
    for k in range(n_steps + 1):
        t = k * ts
        get(comp_, vr_o, 6, y_c)
        add(y[:3], half, out=counts)
        divide(counts, q, out=counts)
        floor(counts, out=counts)
        w[0] = c.torque if t >= c.onset else 0.0
        multiply(F, s, out=P)
        reduce(P, axis=1, out=out)
        xg[:] = out[:nc + 2]
        clip(out[nc + 2:], lo, hi, out=V)
        row = record[k]
        row[0], row[1:7], row[7:10], row[12:19] = t, y, counts * q, out[:7]
        row[22:24], row[24:26], row[26] = out[nc + 2:], V, w[0]
        if k < n_steps:
            u_in[0], u_in[1], u_in[2] = V[0], V[1], w[0]
            put(comp_, vr_i, 5, u_c)
            step(comp_, t, ts, 1)
    comp = c.gain * record[:, 18]  # the derived columns, as ours derives them
    record[:, 10:12] = 0.0
    record[:, 19] = record[:, 22] - (c.u0 + comp)
    record[:, 20] = record[:, 23] - (c.u0 + comp)
    record[:, 21] = comp
    record[:, 27:31] = 0.0
    return record
