"""The co-simulation master: the sampled-data loop, in one place.

At each controller sample `t_k = k Ts` (Gauss-Seidel, zero-order hold, no extrapolation):

1. read the plant outputs `y(t_k)` (angles and rates);
2. stop with status `diverged` if they are not finite or pass the limits (a rate limit; no angle limit
   by default: the plant's mechanical stops bound the angles);
3. sensor: measured angles (encoder quantisation, optional noise);
4. observer: estimate of the state and of the wind torque `w_d`, from the measured angles and
   the voltage deviations applied over the last sample;
5. servo: voltage deviations from hover; compensation: volts from the estimated torque;
6. motor voltages `u0 + u + compensation + excitation` (the scenario's added voltages, known in
   advance), clamped to the amplifier limit;
7. set the plant inputs (voltages, disturbance torques at `t_k`) and `doStep(t_k, Ts)`.

A voltage computed at `t_k` acts over `[t_k, t_k+1)`, so it shows in a measured angle one sample
later: the one-sample delay inherent to co-simulation, which a monolithic reference of the same
loop (`heli3dof.sim.monolithic`) shares, so the two differ only by the plant's integration.

With `Loop.delay_samples = 1` the plant gets in step 7 the voltages computed one sample before
(hover `u0` over the first sample): the voltage over `[t_k, t_k+1)` comes from the measurement
at `t_k-1`, as masters that step all components in parallel and then exchange values run the
loop (libcosim's fixed-step algorithm, fmpy's `simulate_ssp`). The controller does not know: its
observer takes its own last output as the voltage applied, and the recorded `V_f`, `V_b` are its
output at `t_k`.
"""

from __future__ import annotations

import math
import pickle
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from ..blocks.control import Compensator, DisturbanceObserver, LQServo, Saturation
from ..blocks.controllers import ControllerError, PythonController, StateSpaceController, TrackingServo
from ..blocks.signals import Reference, Sensor
from .compiled import PLAN_COLUMNS, CompiledLoop, compile_loop, input_columns, noise_block
from .loop import COLUMN, EXCITATION_INPUTS, PLANT_INPUTS, SIGNALS, Loop, Plant, PlantError, Result
from .metrics import FINAL_WINDOW, MetricsSpec, OnlineMetrics, metrics_spec, native_metrics
from .recorder import MemoryRecorder, Recorder


class _PythonStepper:
    """Steps plants that are not FMUs (the monolithic reference) one by one."""

    def __init__(self, plants: Sequence[Plant], inputs: np.ndarray, outputs: np.ndarray, h: float) -> None:
        self.plants, self.inputs, self.outputs, self.h = list(plants), inputs, outputs, h
        self.failures: dict[int, str] = {}

    def step(self, t: float) -> int:
        h = self.h
        first = -1
        for i, plant in enumerate(self.plants):
            if i in self.failures:
                continue
            try:
                plant.step(t, h, self.inputs[i])
                self.outputs[i] = plant.outputs()
            except PlantError as exc:
                self.failures[i] = str(exc)
                first = i if first < 0 else first
        return first


def _stepper(plants: Sequence[Plant], inputs: np.ndarray, outputs: np.ndarray, h: float) -> Any:
    if all(hasattr(p, "native_spec") for p in plants):
        from .native import NativeStepper

        return NativeStepper(plants, inputs, outputs, h)
    return _PythonStepper(plants, inputs, outputs, h)


#: Engines of `run_loops`: "auto" (the native kernel when it can run the loops, else Python),
#: "native" (the kernel, or ValueError saying why not), "python" (the reference).
ENGINES = ("auto", "native", "python")
CHUNK_BYTES = 32 << 20           # working rows per chunk, all runs together
CHUNK_MIN, CHUNK_MAX = 1024, 4096  # a single run's buffers stay small and warm (~1 MB)
NOISE_BLOCK = 4096               # noise samples drawn at a time (the sensor's stream)


def run_loop(plant: Plant, loop: Loop, recorder: Recorder | None = None, engine: str = "auto") -> Result:
    """Run the sampled-data loop from t = 0 to `loop.stop_time` (the plant is initialised)."""
    return run_loops([plant], [loop], recorders=None if recorder is None else [recorder], engine=engine)[0]


def run_loops(plants: Sequence[Plant], loops: Sequence[Loop], record_every: int = 1,
              recorders: Sequence[Recorder] | None = None, engine: str = "auto") -> list[Result]:
    """Run several loops in lockstep, one plant each; the control math of all runs is one affine
    map per sample. The loops must share the sample time, the stop time and the structure of
    their controllers (observer on or off, quantisation, noise).

    Samples go in chunks to the `recorders` (default: in memory, every `record_every`-th sample
    and the last) and to the metrics, computed on the fly (`Result.metrics`) from the samples
    `record_every` keeps (every sample by default).
    A run ends at its first sample out of range (`diverged`), after a step the plant refused
    (`error`) or when its Python controller fails (`failed`); the others go on. `engine`: see
    ENGINES; both give the same numbers bitwise.
    """
    if engine not in ENGINES:
        raise ValueError(f"run_loops: engine must be one of {ENGINES}, got {engine!r}")
    compiled = [compile_loop(loop) for loop in loops]
    first = loops[0]
    R, n, Ts = len(loops), first.n_samples, first.sample_time
    for loop, c in zip(loops, compiled, strict=True):
        if loop.n_samples != n or loop.sample_time != Ts or c.structure() != compiled[0].structure():
            raise ValueError("run_loops: all loops must share sample time, stop time and the controller "
                             "structure")
    if recorders is None:
        recorders = [MemoryRecorder(n, record_every) for _ in loops]
    L = compiled[0].layout
    state = _State(plants, loops, compiled)
    use_native = engine != "python" and not (why := _kernel_refusal(plants, loops, compiled)) and R > 0
    if engine == "native" and not use_native:
        raise ValueError(f"run_loops: the native kernel cannot run these loops: {why}")
    exo_source = _Exogenous(loops)
    noise = _Noise(compiled, state.q)
    specs = [metrics_spec(loop) for loop in loops]  # what the figures measure against
    if use_native:
        return _run_native(state, recorders, record_every, exo_source, noise, specs)
    step = _python_engine(state)
    metrics = [OnlineMetrics(n, Ts, record_every, spec) for spec in specs]
    chunk = int(min(CHUNK_MAX, max(CHUNK_MIN, CHUNK_BYTES // (8 * L.width * max(R, 1)))))
    chunk = min(chunk, n)
    rows = np.zeros((R, chunk, L.width))
    signals = np.empty((chunk, len(SIGNALS)))  # one run's chunk as SIGNALS, reused
    exo = np.zeros((chunk, R, L.nexo))
    ended = state.ended
    observer, zeros = compiled[0].observer if R else False, np.zeros(chunk)
    wants = [getattr(r, "wants_samples", True) for r in recorders]
    index = np.arange(n if record_every > 1 else 0)
    every_kept = (index % max(1, record_every) == 0) | (index == n - 1)
    for k0 in range(0, n, chunk):
        count = min(chunk, n - k0)
        exo_source.fill(exo, k0, count, Ts)
        offset, stride = noise.offsets(count)
        done = step(k0, count, exo, offset, stride, rows)
        times = np.arange(k0, k0 + count) * Ts
        for i in range(R):
            m = min(int(ended[i]), k0 + done) - k0
            if m > 0:
                w, t = rows[i, :m], times[:m]
                if record_every > 1:  # the metrics of the samples kept (the batch's record_interval)
                    keep = every_kept[k0:k0 + m]
                    w, t = w[keep], t[keep]
                metrics[i].add_parts(t, w[:, L.y:L.y + 3], w[:, L.r:L.r + 2], w[:, L.dist:L.dist + 3],
                                     w[:, L.xc + 6] if observer else zeros[:len(t)], w[:, L.cmd:L.cmd + 2],
                                     w[:, L.V:L.V + 2])
                w = rows[i, :m]
                if wants[i]:
                    place = getattr(recorders[i], "rows_for", None)  # a recorder's own rows to fill
                    target = place(k0, m) if place is not None else None
                    if target is not None:
                        _signals(w, times[:m], compiled[i], target)
                        recorders[i].commit(m)  # type: ignore[attr-defined]
                    else:
                        recorders[i].add(k0, _signals(w, times[:m], compiled[i], signals[:m]))
        if (ended < n).all():
            break

    return _finish(state, recorders, lambda i, status, message: metrics[i].finish(status, message))


def _finish(state: _State, recorders: Sequence[Recorder], metrics: Any) -> list[Result]:
    """The Results of the runs: each recorder's, with `metrics(i, status, message)`."""
    results = []
    for i in range(len(recorders)):
        status, message = state.outcome(i)
        result = recorders[i].finish(status, message)
        result.metrics = metrics(i, status, message)
        results.append(result)
    return results


#: The parts of `CompiledLoop` that kernel.c computes: a new one (a block that compiles to more
#: than the affine map, e.g. conditional integration) sends the loops to the Python path.
KERNEL_COMPILED_FIELDS = frozenset({"layout", "kind", "F", "q", "quantised", "v_max", "u0",
                                    "compensation_gain", "noise_std", "seed", "observer", "derivative_a",
                                    "x0"})


def _kernel_refusal(plants: Sequence[Plant], loops: Sequence[Loop],
                    compiled: Sequence[CompiledLoop] | None = None) -> str:
    """Why the native kernel cannot run these loops ("" if it can): it knows the shipped blocks
    exactly (a subclass may change a block's behaviour), the fields of Loop and CompiledLoop
    (a new one may), and the FMU plants. A change to a shipped block's behaviour that shows in
    none of them must add its own refusal here."""

    known = {"controller": (LQServo, StateSpaceController, TrackingServo),
             "observer": (DisturbanceObserver, type(None)),
             "compensator": (Compensator,), "saturation": (Saturation,), "sensor": (Sensor,),
             "reference": (Reference,)}
    fields = set(Loop.__dataclass_fields__)
    extra = fields - set(known) - {"sample_time", "stop_time", "u0", "disturbances", "excitation",
                                    "max_angle", "max_rate", "integrator_hold_below", "motors_off_at",
                                    "stops", "delay_samples"}
    for loop in loops:
        for name, types in known.items():
            block = getattr(loop, name)
            if type(block) not in types:
                return f"{name} is a {type(block).__name__}, the kernel knows {[t.__name__ for t in types]}"
        for name in extra:  # a loop field added after the kernel was written
            if getattr(loop, name) != Loop.__dataclass_fields__[name].default:
                return f"the kernel does not know the loop's {name}"
    unknown = set(CompiledLoop.__dataclass_fields__) - KERNEL_COMPILED_FIELDS
    if unknown:  # the compiled loop has grown a part the kernel does not compute
        return f"the kernel does not know the compiled loop's {', '.join(sorted(unknown))}"
    if not all(hasattr(p, "native_spec") for p in plants):
        return "a plant is not an FMU (no native_spec)"
    from .native import MAX_COLUMNS

    width = (compiled[0] if compiled else compile_loop(loops[0])).layout  # run_loops has compiled them
    if width.out - width.counts > MAX_COLUMNS:
        return f"the affine map has more than {MAX_COLUMNS} inputs"
    return ""


class _State:
    """What both engines share: the working rows, the compiled maps as arrays, the outcome."""

    def __init__(self, plants: Sequence[Plant], loops: Sequence[Loop],
                 compiled: Sequence[CompiledLoop]) -> None:
        self.plants, self.loops, self.compiled = list(plants), list(loops), list(compiled)
        R = len(loops)
        L = compiled[0].layout
        self.n, self.Ts = loops[0].n_samples, loops[0].sample_time
        self.W = np.zeros((R, L.width))
        W = self.W
        W[:, L.one] = 1.0
        for i, c in enumerate(compiled):
            W[i, L.V:L.V + 2] = c.u0  # "previous" voltage: hover
            W[i, L.xc:L.xc + L.nc + L.ng] = c.x0
            W[i, L.y:L.y + 6] = plants[i].outputs()
        self.q = np.array([c.q for c in compiled]).reshape(R, 3)
        self.quantised = compiled[0].quantised
        if compiled[0].kind == "lq-servo" and not compiled[0].observer:
            # the LQ servo's derivative filter starts at rest on the first measurement
            Y, q = W[:, L.y:L.y + 3], self.q
            # quantised as every later sample
            W[:, L.xc + 3:L.xc + 6] = q * np.floor((Y + q / 2.0) / q) if self.quantised else Y
        self.F = np.ascontiguousarray(np.stack([c.F for c in compiled])) if R else np.zeros((0, 0, 0))
        self.v_max = np.array([c.v_max for c in compiled], dtype=float)
        self.limits = np.array([[lp.max_angle, lp.max_angle, np.inf, lp.max_rate, lp.max_rate, lp.max_rate]
                                for lp in loops], dtype=float).reshape(R, 6)
        # the gates: integrators held at or below this measured elevation (rad; -inf: never), and
        # the first sample at which the motors get 0 V (n: never)
        self.hold_below = np.array([lp.integrator_hold_below for lp in loops], dtype=float)
        self.off_sample = np.array([self.n if not math.isfinite(lp.motors_off_at)
                                    else int(math.ceil(lp.motors_off_at / self.Ts - 1e-9)) for lp in loops],
                                   dtype=np.int64)
        # the computation delay: runs whose plant gets the voltages of the sample before, and those
        # voltages (hover before the first sample)
        self.delay = np.array([lp.delay_samples for lp in loops], dtype=np.int32)
        self.held = np.array([[c.u0, c.u0] for c in compiled], dtype=float).reshape(R, 2)
        self.ended = np.full(R, self.n, dtype=np.int64)
        # 0 going or done, 1 diverged, 2 plant error, 3 the Python controller failed
        self.status = np.zeros(R, dtype=np.int32)
        self.fmi_status = np.zeros(R, dtype=np.int32)
        self.y_end = np.zeros((R, 6))
        self.failure = [""] * R                         # a plant error's or a controller's message

    def outcome(self, i: int) -> tuple[str, str]:
        """Status and message of run i."""
        k = int(self.ended[i])
        if self.status[i] == 1:
            return "diverged", _diverged_message(k * self.Ts, self.y_end[i], self.loops[i])
        if self.status[i] == 2:
            messages = self.failure[i] or " | ".join(getattr(self.plants[i], "messages", [])[-3:])
            return "error", (f"plant error at t = {(k - 1) * self.Ts:.6g} s: "
                             f"{messages or 'the FMU returned an error status'}")
        if self.status[i] == 3:
            return "failed", f"controller failed at t = {k * self.Ts:.6g} s: {self.failure[i]}"
        return "ok", ""


Engine = Any  # (k0, count, exo, offset, offset_stride, rows) -> samples done


def _run_native(state: _State, recorders: Sequence[Recorder], record_every: int, exo_source: _Exogenous,
                noise: _Noise, specs: Sequence[MetricsSpec]) -> list[Result]:
    """run_loops on the native kernel: it writes each recorded run's samples as the columns of
    SIGNALS straight into the recorder's rows (or a scratch chunk the recorder copies from) and
    keeps the metrics itself (against `specs`, one per run); Python only samples the time signals
    and the noise per chunk."""
    from .native import N_SIGNALS, Kernel

    assert N_SIGNALS == len(SIGNALS)
    c, R, n, Ts = state.compiled[0], len(state.loops), state.n, state.Ts
    every = max(1, int(record_every))
    kernel = Kernel(state.plants, c.layout, state.W, state.F, state.q, state.v_max,
                    np.array([x.u0 for x in state.compiled], dtype=float),
                    np.array([x.compensation_gain for x in state.compiled], dtype=float), state.limits,
                    state.hold_below, state.off_sample, exo_source.index, c.quantised, c.observer, Ts, n,
                    every, int(FINAL_WINDOW / (Ts * every)) + 4, state.ended, state.status,
                    state.fmi_status, state.y_end, specs, state.delay, state.held)
    try:
        wants = [getattr(r, "wants_samples", True) for r in recorders]
        places = [getattr(r, "rows_for", None) if w else None for r, w in zip(recorders, wants, strict=True)]
        copied = [i for i in range(R) if wants[i]]  # runs that may need a scratch chunk
        chunk = int(min(CHUNK_MAX, max(CHUNK_MIN, CHUNK_BYTES // (8 * N_SIGNALS * max(1, len(copied))))))
        chunk = min(chunk, n)
        exo = np.zeros((len(exo_source.sources), chunk, c.layout.nexo))
        scratch: dict[int, np.ndarray] = {}
        ended, dest = state.ended, kernel.dest
        for k0 in range(0, n, chunk):
            count = min(chunk, n - k0)
            exo_source.fill_sources(exo, k0, count, Ts)
            offset, stride = noise.offsets(count)
            targets: dict[int, np.ndarray | None] = {}  # None: the recorder's own rows
            for i in copied:
                if ended[i] <= k0:
                    dest[i] = 0
                    continue
                place = places[i]
                target = place(k0, count) if place is not None else None
                if target is None:
                    target = scratch.get(i)
                    if target is None:
                        target = scratch[i] = np.empty((chunk, N_SIGNALS))
                    targets[i] = target
                else:
                    targets[i] = None
                dest[i] = target.ctypes.data
            kernel.run(k0, count, exo, offset, stride)
            for i, target in targets.items():
                m = min(int(ended[i]), k0 + count) - k0
                if target is None:
                    recorders[i].commit(m)  # type: ignore[attr-defined]
                elif m > 0:
                    recorders[i].add(k0, target[:m])
            if (ended < n).all():
                break
        return _finish(state, recorders, lambda i, status, message: native_metrics(
            kernel.metrics[i], kernel.tails[i], n, Ts, every, status, message, specs[i], kernel.steps[i]))
    finally:
        kernel.close()


def _python_engine(state: _State) -> Engine:
    """The reference: the same sample, numpy call by numpy call, as the kernel does it in C."""
    R, n, Ts, W = len(state.loops), state.n, state.Ts, state.W
    L = state.compiled[0].layout
    Y, INPUTS = W[:, L.y:L.y + 6], W[:, L.V:L.V + 5]
    # per-sample views; for a single run, 1-D ones (numpy's small-array overhead is per dimension)
    def per_run(a: np.ndarray) -> np.ndarray:
        return a[0] if R == 1 else a

    Y3, C, XG = per_run(W[:, L.y:L.y + 3]), per_run(W[:, L.counts:L.counts + 3]), per_run(W[:, L.xc:L.one])
    S, OUT = per_run(W[:, L.s]), per_run(W[:, L.out:L.width])
    XG_next, CMD = per_run(W[:, L.out:L.cmd]), per_run(W[:, L.cmd:L.cmd + 2])
    V, EXO = per_run(W[:, L.V:L.V + 2]), per_run(W[:, L.dist:L.dist + L.nexo])
    # F s as the elementwise products summed along each row (numpy's pairwise sum, which the
    # kernel reproduces; a BLAS product would round differently with the number of runs)
    F = per_run(state.F)
    S_b = S if R == 1 else S[:, None, :]
    P = np.zeros(F.shape)
    hi = per_run(np.repeat(state.v_max[:, None], 2, axis=1))
    lo = -hi
    q_k = per_run(state.q)
    quantised = state.quantised
    limits, ended, status, y_end = state.limits, state.ended, state.status, state.y_end
    stepper = _stepper(state.plants, INPUTS, Y, Ts)
    # the gates (Loop.integrator_hold_below, Loop.motors_off_at), each only where a run uses it
    hold_below, off_sample = per_run(state.hold_below), per_run(state.off_sample)
    holding, cutting = bool(np.isfinite(state.hold_below).any()), bool((state.off_sample < n).any())
    g_now, g_next = per_run(W[:, L.g:L.one]), per_run(W[:, L.out + L.nc:L.cmd])
    python = _PythonControllers(state)
    # the computation delay (Loop.delay_samples): the plant steps with the voltages held from the
    # sample before, the row gets this sample's back after the step
    delayed = np.nonzero(state.delay)[0]
    W_V, held = W[:, L.V:L.V + 2], state.held
    q_e = q_k[..., 0] if quantised else 1.0  # the measured elevation: counts q, or the angle itself
    step_all = stepper.step
    add, divide, floor, multiply, reduce = np.add, np.divide, np.floor, np.multiply, np.add.reduce
    maximum, minimum = np.maximum, np.minimum

    def run(k0: int, count: int, exo: np.ndarray, offset: np.ndarray, offset_stride: int,
            rows: np.ndarray) -> int:
        exo_k = exo[:, 0] if R == 1 else exo
        offsets = offset.reshape(-1, R, 3)
        offsets_k = offsets[:, 0] if R == 1 else offsets
        noise_row = offsets_k[0]
        for i in range(count):
            k = k0 + i
            for bad in np.nonzero(~(np.abs(Y) <= limits).all(axis=1))[0].tolist():
                if ended[bad] == n:
                    ended[bad], status[bad], y_end[bad] = k, 1, Y[bad]
            if (ended < n).all():
                return i
            # sensor
            if quantised:
                if offset_stride:
                    noise_row = offsets_k[i]
                add(Y3, noise_row, out=C)
                divide(C, q_k, out=C)  # (np.floor_divide is one call, but 5x slower on many runs)
                floor(C, out=C)
            else:
                C[...] = Y3
            # observer or derivative filter, servo, compensation: one map; then the amplifier limit
            EXO[...] = exo_k[i]
            multiply(F, S_b, out=P)
            reduce(P, axis=-1, out=OUT)
            if python.runs:
                python.add_outputs(k)
            if holding:  # the arm on its stop: the integrators keep their value
                on_stop = C[..., 0] * q_e <= hold_below
                g_next[...] = np.where(on_stop[..., None] if R > 1 else on_stop, g_now, g_next)
            XG[...] = XG_next
            minimum(maximum(CMD, lo, out=V), hi, out=V)  # np.clip's arithmetic, two ufunc calls
            if cutting:
                V[...] = np.where((k >= off_sample)[..., None] if R > 1 else k >= off_sample, 0.0, V)
            rows[:, i] = W
            if k == n - 1:
                return i + 1
            if len(delayed):
                now = W_V[delayed]
                W_V[delayed] = held[delayed]
                held[delayed] = now
            failed = step_all(k * Ts)
            if len(delayed):
                W_V[delayed] = held[delayed]
            if failed >= 0:
                for r in range(R):
                    if ended[r] == n and _failed(stepper, r):
                        ended[r], status[r] = k + 1, 2
                        state.failure[r] = _failure_text(stepper, r) or " | ".join(
                            getattr(state.plants[r], "messages", [])[-3:])
                if (ended < n).all():
                    return i + 1
        return count

    return run


class _PythonControllers:
    """The runs whose controller is a Python object: per sample, after F s, each one's step is
    called with its inputs from the working row and its output added to the command. A failure
    ends that run (`failed`, status 3) at this sample."""

    def __init__(self, state: _State) -> None:
        self.state = state
        self.runs = [i for i, lp in enumerate(state.loops) if isinstance(lp.controller, PythonController)]
        self.columns = {i: input_columns(state.compiled[i], _python(state.loops[i]).inputs)
                        for i in self.runs}
        self.cmd = state.compiled[0].layout.cmd if state.compiled else 0
        for i in self.runs:
            try:
                _python(state.loops[i]).reset()
            except ControllerError as exc:
                self._fail(i, 0, str(exc))

    def _fail(self, i: int, k: int, message: str) -> None:
        s = self.state
        s.ended[i], s.status[i], s.failure[i] = k, 3, message

    def add_outputs(self, k: int) -> None:
        s = self.state
        W, t, n = s.W, k * s.Ts, s.n
        for i in self.runs:
            if s.ended[i] < n:
                continue
            index, scale = self.columns[i]
            try:
                u = _python(s.loops[i]).step(t, W[i, index] * scale)
            except ControllerError as exc:
                self._fail(i, k, str(exc))
                continue
            W[i, self.cmd] += u[0]
            W[i, self.cmd + 1] += u[1]


def _python(loop: Loop) -> PythonController:
    assert isinstance(loop.controller, PythonController)
    return loop.controller


class _Exogenous:
    """The signals known in advance, per sample and run: [w_d, w_p, w_t, r_eps, r_lam, exc_f, exc_b]
    and the tracking servo's plan (`TrackingServo.plan_sampler`), sampled chunk by chunk
    (`Signal.sampler`), once per distinct set of signals (`index`: each run's; runs whose signals
    pickle alike share it)."""

    def __init__(self, loops: Sequence[Loop]) -> None:
        self.sources: list[list[tuple[int | slice, Any]]] = []
        self.index = np.zeros(len(loops), dtype=np.int64)
        seen: dict[object, int] = {}
        for r, loop in enumerate(loops):
            try:
                plan = loop.controller.trajectory if isinstance(loop.controller, TrackingServo) else None
                key: object = pickle.dumps((loop.disturbances, loop.reference, loop.excitation, plan))
            except Exception:  # a signal that does not pickle is its run's alone
                key = ("run", r)
            if key not in seen:
                seen[key] = len(self.sources)
                self.sources.append(self._samplers(loop))
            self.index[r] = seen[key]

    @staticmethod
    def _samplers(loop: Loop) -> list[tuple[int | slice, Any]]:
        run: list[tuple[int | slice, Any]] = []
        for name, signal in loop.disturbances.items():
            run.append((PLANT_INPUTS.index(name) - 2, signal.sampler()))
        run.append((slice(3, 5), loop.reference.sampler()))
        for name, signal in loop.excitation.items():
            run.append((5 + EXCITATION_INPUTS.index(name), signal.sampler()))
        if isinstance(loop.controller, TrackingServo):
            run.append((slice(7, 7 + len(PLAN_COLUMNS)), loop.controller.plan_sampler()))
        return run

    def fill_sources(self, exo: np.ndarray, k0: int, count: int, Ts: float) -> None:
        """exo (sources x capacity x nexo) <- samples k0 ... k0 + count - 1 of every source."""
        times = np.arange(k0, k0 + count) * Ts
        exo[:, :count] = 0.0
        for i, run in enumerate(self.sources):
            for column, sampler in run:
                exo[i, :count, column] = sampler(times)

    def fill(self, exo: np.ndarray, k0: int, count: int, Ts: float) -> None:
        """exo (capacity x runs x nexo) <- samples k0 ... k0 + count - 1 of every run."""
        sources = np.zeros((len(self.sources), count, exo.shape[2]))
        self.fill_sources(sources, k0, count, Ts)
        exo[:count] = sources[self.index].swapaxes(0, 1)


def exogenous_samples(loop: Loop, chunk: int = CHUNK_MAX) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """The loop's signals known in advance as the master samples them, chunk by chunk: (times,
    values) with values (count x nexo) the columns [w_d, w_p, w_t, r_eps, r_lam, V_f_exc, V_b_exc]
    and the tracking servo's plan (PLAN_COLUMNS) at the samples t_0 ... t_N (for the controller
    FMU's signal table)."""
    source = _Exogenous([loop])
    n, Ts = loop.n_samples, loop.sample_time
    block = np.zeros((1, chunk, compile_loop(loop).layout.nexo))
    for k0 in range(0, n, chunk):
        count = min(chunk, n - k0)
        source.fill_sources(block, k0, count, Ts)
        yield np.arange(k0, k0 + count) * Ts, block[0, :count].copy()


class _Noise:
    """The sensor's offsets per sample (half a count plus the noise), 3 per run: constant without
    noise (stride 0), else drawn in blocks of NOISE_BLOCK per run, as `Sensor.step` draws them."""

    def __init__(self, compiled: Sequence[CompiledLoop], q: np.ndarray) -> None:
        self.noisy = bool(compiled) and compiled[0].structure()[2]
        self.half = np.ascontiguousarray(q / 2.0)
        self.compiled = list(compiled)
        self.rngs = [np.random.default_rng(c.seed) for c in compiled]
        self.blocks = np.zeros((0, len(compiled), 3))
        self.position = 0

    def offsets(self, count: int) -> tuple[np.ndarray, int]:
        if not self.noisy:
            return self.half, 0
        R = len(self.compiled)
        parts = []
        need = count
        while need > 0:
            if self.position == len(self.blocks):
                self.blocks = np.stack([noise_block(self.rngs[i], c.noise_std, NOISE_BLOCK) + self.half[i]
                                        for i, c in enumerate(self.compiled)], axis=1)
                self.position = 0
            take = min(need, len(self.blocks) - self.position)
            parts.append(self.blocks[self.position:self.position + take])
            self.position += take
            need -= take
        return np.ascontiguousarray(np.concatenate(parts)).reshape(count, R, 3), 3 * R


def _diverged_message(t: float, y: np.ndarray, loop: Loop) -> str:
    return (f"diverged at t = {t:.6g} s: elevation {y[0]:.4g} rad, pitch {y[1]:.4g} rad "
            f"(limits |angle| <= {loop.max_angle:.4g} rad, |rate| <= {loop.max_rate:.4g} rad/s)")


def _failed(stepper: Any, i: int) -> bool:
    if isinstance(stepper, _PythonStepper):
        return i in stepper.failures
    return int(stepper.status(i)) > 1


def _failure_text(stepper: Any, i: int) -> str:
    """The Python stepper's message of plant i's failure ("" for FMUs: their log says it)."""
    return stepper.failures[i] if isinstance(stepper, _PythonStepper) else ""


def _signals(rows: np.ndarray, times: np.ndarray, c: CompiledLoop,
             out: np.ndarray | None = None) -> np.ndarray:
    """The recorded working rows as the columns of SIGNALS (one gather, then the derived ones),
    into `out` (len(rows) x len(SIGNALS)) when given."""
    L = c.layout
    est = list(range(L.xc, L.xc + 7)) if c.observer else [L.one] * 7
    # what the controller tracks: its plan [eps, rho, lam] and feedforward, or the reference
    plan = ([L.plan, L.plan + 1, L.plan + 2, L.plan + 6, L.plan + 7] if L.nplan
            else [L.r, L.one, L.r + 1, L.one, L.one])
    source = ([L.one, *range(L.y, L.y + 6), *range(L.counts, L.counts + 3), L.r, L.r + 1, *est,
               L.cmd, L.cmd + 1, L.one, L.cmd, L.cmd + 1, L.V, L.V + 1, L.dist, L.dist + 1, L.dist + 2,
               L.exc, L.exc + 1, *plan])
    out = rows[:, source] if out is None else np.take(rows, source, axis=1, out=out)
    out[:, COLUMN["time"]] = times
    meas = slice(COLUMN["elevation_meas"], COLUMN["elevation_meas"] + 3)
    out[:, meas] *= c.q
    if c.observer:
        comp = c.compensation_gain * out[:, COLUMN["w_d_est"]]
    else:
        out[:, COLUMN["elevation_est"]:COLUMN["w_d_est"] + 1] = 0.0
        comp = np.zeros(len(rows))
    if L.nplan:  # the estimates are of the deviations from the plan
        out[:, COLUMN["elevation_est"]:COLUMN["travel_rate_est"] + 1] += rows[:, L.plan:L.plan + 6]
    else:
        out[:, [COLUMN["pitch_plan"], COLUMN["u_ff_f"], COLUMN["u_ff_b"]]] = 0.0
    out[:, COLUMN["u_f"]] -= c.u0 + comp + out[:, COLUMN["V_f_exc"]]
    out[:, COLUMN["u_b"]] -= c.u0 + comp + out[:, COLUMN["V_b_exc"]]
    out[:, COLUMN["V_comp"]] = comp
    return out
