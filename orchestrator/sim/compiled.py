"""The controller blocks of a `Loop` as one affine map per sample, for the master's fast path.

Between the sensor's quantiser and the amplifier limit, every block of the loop is linear:
the observer, the controller (the paper's LQ servo with its integrators, or its derivative
filter when the observer is off; or a user's discrete state space), the compensation and the
added voltage excitation. `compile_loop` composes their discrete matrices into one matrix `F`
so that a sample costs one matrix product, whatever the number of runs advanced together.

Per run the master keeps a working row `w` with these columns (see `Layout`)::

    y(6) | counts(3) | xc(nc) | g(ng) | one | V(2) | dist(3) | r(2) | exc(2) | plan(nplan) |
    \\_ plant outputs  \\______________________ s: input of F _____________________________/

        | xc'(nc) | g'(ng) | cmd(2)
          \\______ F s ________/

- `counts`: encoder readings `floor((y + noise + q/2) / q)` (or the angles themselves without
  quantisation, `q = 1`);
- `xc`: the observer estimate `[x, w_d]` (nc = 7); with the LQ servo and the observer off, the
  derivative filter `[v, y_last]` (nc = 6); nothing (nc = 0) for a user's controller without it;
- `g`: the controller's own state: the LQ servo's integrators of the tracking errors (ng = 2), a
  user's state-space state z (ng = its order), nothing for a Python controller (which keeps its
  own); `one`: a constant 1 (carries u0);
- `V`: the voltages applied (after the limit); `dist`: `[w_d, w_p, w_t]`; `r`: references;
- `exc`: the scenario's voltage excitation `[V_f, V_b]`, added to `cmd` as it is (identity
  columns of F; nothing else reads them);
- `plan`: the tracking servo's planned trajectory and feedforward (PLAN_COLUMNS; none for the
  other controllers). `dist`, `r`, `exc`, `plan` are the exogenous block, known in advance and
  copied in with one assignment per sample (`r` is the reference *command*: the tracking servo
  tracks its plan, the figures measure against the command);
- `xc'`, `g'`: the next state; `cmd`: motor voltages before the limit (for a Python controller:
  without its output, which the master adds after calling it).

A sample: counts, then `[xc', g', cmd] = F s`, then `V = clip(cmd)`, then `xc, g <- xc', g'`.
The same equations as the blocks' `step` methods (`heli3dof.blocks.control`,
`heli3dof.blocks.controllers`), composed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..blocks.control import LQServo
from ..blocks.controllers import PythonController, StateSpaceController, TrackingServo
from ..controller.interface import ESTIMATE_INPUTS, INPUTS

if TYPE_CHECKING:
    from .loop import Loop


@dataclass(frozen=True)
class Layout:
    """Column offsets of the working row for an observer (or filter) state of size `nc` and a
    controller state of size `ng`."""

    nc: int
    ng: int = 2
    nplan: int = 0  # the tracking servo's plan (PLAN_COLUMNS) after exc; 0 for every other controller

    y: int = 0
    counts: int = 6

    @property
    def xc(self) -> int:
        return 9

    @property
    def g(self) -> int:
        return 9 + self.nc

    @property
    def one(self) -> int:
        return self.g + self.ng

    @property
    def V(self) -> int:
        return self.one + 1

    @property
    def dist(self) -> int:
        return self.V + 2

    @property
    def r(self) -> int:
        return self.dist + 3

    @property
    def exc(self) -> int:
        return self.r + 2

    @property
    def plan(self) -> int:
        return self.exc + 2

    @property
    def nexo(self) -> int:
        """Width of the exogenous block [dist, r, exc, plan]."""
        return 7 + self.nplan

    @property
    def s(self) -> slice:
        """Input of F: counts through the exogenous block."""
        return slice(self.counts, self.plan + self.nplan)

    @property
    def out(self) -> int:
        """Start of F's output [xc', g', cmd]."""
        return self.plan + self.nplan

    @property
    def cmd(self) -> int:
        return self.out + self.nc + self.ng

    @property
    def width(self) -> int:
        return self.cmd + 2


@dataclass(frozen=True)
class CompiledLoop:
    """One run's controller as the matrix F and the elementwise parts around it."""

    layout: Layout
    kind: str              # "lq-servo", "state-space" or "python" (see KINDS)
    F: np.ndarray          # (nc + ng + 2) x (s width)
    q: np.ndarray          # encoder quantum per angle, rad (1.0 without quantisation)
    quantised: bool
    v_max: float           # V
    u0: float              # V
    compensation_gain: float  # V per N m (0 without observer)
    noise_std: np.ndarray  # rad per angle
    seed: int | None
    observer: bool
    derivative_a: float    # filter pole a = exp(-Ts / tau) (observer off)
    x0: np.ndarray         # initial [xc, g] (observer prior mapped back one sample; z0)

    def structure(self) -> tuple[int, int, str, bool, bool]:
        """What runs must share to be advanced together: (nc, ng, kind, quantised, noisy)."""
        return (self.layout.nc, self.layout.ng, self.kind, self.quantised, bool(np.any(self.noise_std > 0)))


#: What a loop's controller compiles to: the LQ servo, a state space and the tracking servo into F
#: entirely; a Python controller's F gives the observer and the command without its output.
KINDS = {LQServo: "lq-servo", StateSpaceController: "state-space", PythonController: "python",
         TrackingServo: "tracking"}
#: The tracking servo's plan in the exogenous block (`TrackingServo.plan_sampler`): the planned
#: state (rad, rad/s), the feedforward u_ff at t_k and at t_(k-1) (V about u0).
PLAN_COLUMNS = ("r_eps", "r_rho", "r_lam", "r_eps_dot", "r_rho_dot", "r_lam_dot", "u_ff_f", "u_ff_b",
                "u_ff_f_prev", "u_ff_b_prev")


def compile_loop(loop: Loop) -> CompiledLoop:
    """Compose the loop's blocks (controller, observer or derivative filter, compensator) into F."""
    if isinstance(loop.controller, LQServo):
        return _compile_lq_servo(loop)
    if isinstance(loop.controller, TrackingServo):
        return _compile_tracking(loop)
    return _compile_user(loop)


def _compile_tracking(loop: Loop) -> CompiledLoop:
    """F of the tracking servo: its own map (`tracking_servo.affine_map`, over MAP_INPUTS) placed
    in the working row, the measured angles as counts q, plus the excitation."""
    from ..controller.tracking_servo import MAP_INPUTS, affine_map

    ctrl = loop.controller
    assert isinstance(ctrl, TrackingServo) and loop.observer is not None
    sensor = loop.sensor
    quantised = all(q > 0 for q in sensor.q)
    q = np.array(sensor.q if quantised else (1.0, 1.0, 1.0))
    L = Layout(7, 2, len(PLAN_COLUMNS))
    s0 = L.counts
    M = affine_map(ctrl.design)
    F = np.zeros((M.shape[0], L.out - s0))
    where = {"y_eps": L.counts, "y_rho": L.counts + 1, "y_lam": L.counts + 2, "g_eps": L.g, "g_lam": L.g + 1,
             "V_f": L.V, "V_b": L.V + 1, "one": L.one,
             **{f"xc_{i}": L.xc + i for i in range(7)},
             **{name: L.plan + PLAN_COLUMNS.index(name) for name in PLAN_COLUMNS if name in MAP_INPUTS}}
    for j, name in enumerate(MAP_INPUTS):
        F[:, where[name] - s0] = M[:, j] * (q[j] if j < 3 else 1.0)  # measured angle = counts q
    F[9:11, L.exc - s0:L.exc - s0 + 2] += np.eye(2)  # + the excitation, before the limit
    prior = np.linalg.solve(ctrl.design.observer.Phi_d, loop.observer.state.copy())
    x0 = np.concatenate([prior, np.zeros(2)])
    return CompiledLoop(
        layout=L, kind="tracking", F=F, q=q, quantised=quantised, v_max=float(loop.saturation.v_max),
        u0=ctrl.design.u0, compensation_gain=ctrl.design.compensation_gain,
        noise_std=np.asarray(sensor.noise_std, dtype=float), seed=sensor.seed, observer=True,
        derivative_a=0.0, x0=x0)


def _compile_lq_servo(loop: Loop) -> CompiledLoop:
    """F of the paper's LQ servo with the observer, or with its derivative filter."""
    assert isinstance(loop.controller, LQServo)
    Ts = loop.sample_time
    sensor = loop.sensor
    quantised = all(q > 0 for q in sensor.q)
    q = np.array(sensor.q if quantised else (1.0, 1.0, 1.0))
    K = np.asarray(loop.controller.design.K_d)  # 2 x 8 over [g_eps, g_lam, eps, rho, lam, deps, drho, dlam]
    Kg, Kx = K[:, :2], K[:, 2:]
    u0 = loop.u0
    observer = loop.observer is not None
    nc = 7 if observer else 6
    L = Layout(nc)
    s0 = L.counts  # F's columns are working-row columns minus s0
    cols = L.out - s0
    F = np.zeros((nc + 4, cols))
    c = slice(L.counts - s0, L.counts - s0 + 3)
    xc = slice(L.xc - s0, L.xc - s0 + nc)
    g = slice(L.g - s0, L.g - s0 + 2)
    one, V, r = L.one - s0, slice(L.V - s0, L.V - s0 + 2), slice(L.r - s0, L.r - s0 + 2)
    exc = slice(L.exc - s0, L.exc - s0 + 2)
    Dq = np.diag(q)  # measured angles = Dq @ counts
    rows_x, rows_g, rows_cmd = slice(0, nc), slice(nc, nc + 2), slice(nc + 2, nc + 4)
    if observer:
        assert loop.observer is not None
        d = loop.observer.design
        IMC = np.eye(7) - d.M @ d.C_d
        A1, B1 = IMC @ d.Phi_d, IMC @ d.Gamma_d
        # x' = A1 xc + B1 (V - u0) + M y
        F[rows_x, c] = d.M @ Dq
        F[rows_x, xc] = A1
        F[rows_x, V] = B1
        F[rows_x, one] = -B1.sum(axis=1) * u0
        gain = float(loop.compensator.gain)
        x0 = np.linalg.solve(d.Phi_d, loop.observer.state.copy())
        a = 0.0
        # cmd = u0 + Kg g + Kx x'[:6] + gain * x'[6] (both motors)
        state_gain = np.hstack([Kx, np.full((2, 1), gain)])  # 2 x 7, acting on x'
    else:
        a = loop.controller.derivative_pole
        b = (1.0 - a) / Ts
        # v' = a v + b (y - y_last), y_last' = y; xc = [v (3), y_last (3)]
        F[0:3, c] = b * Dq
        F[0:3, xc.start:xc.start + 3] = a * np.eye(3)
        F[0:3, xc.start + 3:xc.stop] = -b * np.eye(3)
        F[3:6, c] = Dq
        gain = 0.0
        x0 = np.zeros(6)
        # cmd = u0 + Kg g + Ky y + Kv v'
        state_gain = np.zeros((2, 6))
        state_gain[:, 0:3] = Kx[:, 3:6]
        F[rows_cmd, c] += Kx[:, 0:3] @ Dq
    # g' = g + Ts (r - [y_eps, y_lam])
    F[rows_g, g] = np.eye(2)
    F[rows_g, r] = Ts * np.eye(2)
    F[rows_g, c] = -Ts * Dq[[0, 2], :]
    # cmd in terms of s: through the new controller state, plus the direct terms
    F[rows_cmd, :] += state_gain @ F[rows_x, :]
    F[rows_cmd, g] += Kg
    F[rows_cmd, one] += u0
    F[rows_cmd, exc] += np.eye(2)  # + the excitation, before the limit
    return CompiledLoop(
        layout=L, kind="lq-servo", F=F, q=q, quantised=quantised, v_max=float(loop.saturation.v_max), u0=u0,
        compensation_gain=gain, noise_std=np.asarray(sensor.noise_std, dtype=float), seed=sensor.seed,
        observer=observer, derivative_a=a, x0=np.concatenate([x0, np.zeros(2)]))


def _compile_user(loop: Loop) -> CompiledLoop:
    """F of a user's controller: the observer (when on), then `z' = A z + B v`, `cmd = u0 + C z
    + D v + compensation + excitation` with v the controller's inputs in terms of s (a Python
    controller: z and its output left out; the master adds its output to cmd)."""
    ctrl = loop.controller
    kind = KINDS[type(ctrl)]
    sensor = loop.sensor
    quantised = all(q > 0 for q in sensor.q)
    q = np.array(sensor.q if quantised else (1.0, 1.0, 1.0))
    u0 = loop.u0
    observer = loop.observer is not None
    linear = ctrl.controller if isinstance(ctrl, StateSpaceController) else None
    nc, nz = (7 if observer else 0), (linear.states if linear is not None else 0)
    L = Layout(nc, nz)
    s0 = L.counts
    F = np.zeros((nc + nz + 2, L.out - s0))
    rows_x, rows_z, rows_cmd = slice(0, nc), slice(nc, nc + nz), slice(nc + nz, nc + nz + 2)
    gain, x0 = 0.0, np.zeros(nc + nz)
    if observer:
        assert loop.observer is not None
        d = loop.observer.design
        IMC = np.eye(7) - d.M @ d.C_d
        B1 = IMC @ d.Gamma_d
        F[rows_x, L.counts - s0:L.counts - s0 + 3] = d.M @ np.diag(q)
        F[rows_x, L.xc - s0:L.xc - s0 + 7] = IMC @ d.Phi_d
        F[rows_x, L.V - s0:L.V - s0 + 2] = B1
        F[rows_x, L.one - s0] = -B1.sum(axis=1) * u0
        gain = float(loop.compensator.gain)
        x0[:7] = np.linalg.solve(d.Phi_d, loop.observer.state.copy())
    if linear is not None:
        v = np.vstack([_input_row(name, L, q, F[rows_x]) for name in linear.inputs]).reshape(-1, F.shape[1])
        g = slice(L.g - s0, L.g - s0 + nz)
        F[rows_z, :] = linear.B @ v
        F[rows_z, g] += linear.A
        F[rows_cmd, :] = linear.D @ v
        F[rows_cmd, g] += linear.C
        x0[nc:] = linear.x0
    if observer:
        F[rows_cmd, :] += gain * F[rows_x][ESTIMATE_INPUTS.index("w_d_hat")]  # compensation: new w_d_hat
    F[rows_cmd, L.one - s0] += u0
    F[rows_cmd, L.exc - s0:L.exc - s0 + 2] += np.eye(2)
    return CompiledLoop(
        layout=L, kind=kind, F=F, q=q, quantised=quantised, v_max=float(loop.saturation.v_max), u0=u0,
        compensation_gain=gain, noise_std=np.asarray(sensor.noise_std, dtype=float), seed=sensor.seed,
        observer=observer, derivative_a=0.0, x0=x0)


def _input_row(name: str, L: Layout, q: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    """A controller input as a row over s: a reference, a measured angle (counts q), or the new
    estimate (its row of F; `estimate` holds the observer's rows)."""
    row = np.zeros(L.out - L.counts)
    i = INPUTS.index(name)
    if i < 2:
        row[L.r - L.counts + i] = 1.0
    elif i < 5:
        row[i - 2] = q[i - 2]
    else:
        row[:] = estimate[ESTIMATE_INPUTS.index(name)]
    return row


def input_columns(c: CompiledLoop, inputs: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Where a Python controller's inputs are in the working row after F s, and the factor of
    each (q for a measured angle, whose column holds the counts): v = w[index] * scale."""
    L = c.layout
    index, scale = [], []
    for name in inputs:
        i = INPUTS.index(name)
        if i < 2:
            index.append(L.r + i)
            scale.append(1.0)
        elif i < 5:
            index.append(L.counts + i - 2)
            scale.append(float(c.q[i - 2]))
        else:
            index.append(L.out + ESTIMATE_INPUTS.index(name))
            scale.append(1.0)
    return np.array(index, dtype=np.intp), np.array(scale)


def noise_block(rng: np.random.Generator, std: np.ndarray, n: int = 4096) -> np.ndarray:
    """The sensor's next `n` noise samples (rad), the same stream as `Sensor.step` draws."""
    return rng.standard_normal((n, 3)) * std


def quantum(counts: int) -> float:
    """Encoder quantum, rad."""
    return 2.0 * math.pi / counts
