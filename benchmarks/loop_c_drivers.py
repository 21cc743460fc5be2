"""The C baselines of `benchmarks.bench_loop`: a C program compiled on the fly that dlopens the FMU
and calls fmi2DoStep per 1 ms (hover inputs held, or replaying our inputs), timed inside C."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import fmpy
import numpy as np

from heli3dof.sim.loop import COLUMN, PLANT_INPUTS

from .loop_harness import ANGLES, TS, Bench, Context, Sample

C_DRIVER = r"""
/* fmu_steps <library> <guid> <resource-uri> <steps> <h> <vr_in,...> <vr_out,...> <inputs.bin>
 *
 * dlopen the FMI 2 binary, set the initial inputs FMU_STEPS_HOLD (environment, comma-separated,
 * one per <vr_in>) and initialise; then per step k (t = k h): in replay mode set the inputs of
 * row k of <inputs.bin> (raw doubles, <steps> rows), then fmi2DoStep(t, h). With "-" instead of
 * a file the initial inputs are held (no setReal in the loop). Prints
 * {"seconds": ..., "outputs": [...]}: seconds of the stepping loop (CLOCK_MONOTONIC), and the
 * outputs <vr_out> at the end. */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

enum { MAX_VR = 16 };

typedef void *Component;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, int);
    void *componentEnvironment;
} Callbacks;
typedef Component (*InstantiateFn)(const char *, int, const char *, const char *, const Callbacks *,
                                   int, int);
typedef int (*SetupFn)(Component, int, double, double, int, double);
typedef int (*ComponentFn)(Component);
typedef int (*RealFn)(Component, const unsigned int *, size_t, double *);
typedef int (*DoStepFn)(Component, double, double, int);
typedef void (*FreeFn)(Component);

static void logger(void *env, const char *name, int status, const char *category, const char *message, ...) {
    (void)env;
    fprintf(stderr, "[%s %s status %d] %s\n", name ? name : "", category ? category : "", status,
            message ? message : "");
}

static void *sym(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "missing symbol %s\n", name);
        exit(2);
    }
    return f;
}

static void check(int status, const char *what) {
    if (status > 1) {
        fprintf(stderr, "%s returned status %d\n", what, status);
        exit(3);
    }
}

static size_t parse_list(const char *text, unsigned int *vr, double *value) {
    size_t n = 0;
    char *end;
    const char *p = text;
    while (*p && n < MAX_VR) {
        if (vr) vr[n] = (unsigned int)strtoul(p, &end, 10);
        else value[n] = strtod(p, &end);
        if (end == p) break;
        n++;
        p = *end == ',' ? end + 1 : end;
    }
    return n;
}

int main(int argc, char **argv) {
    if (argc != 9) {
        fprintf(stderr, "usage: fmu_steps lib guid uri steps h vr_in vr_out inputs.bin|-\n");
        return 1;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 2;
    }
    InstantiateFn instantiate;
    SetupFn setup;
    ComponentFn enter, exit_init, terminate;
    RealFn set_real, get_real;
    DoStepFn do_step;
    FreeFn free_instance;
    /* POSIX: a data pointer from dlsym converts to a function pointer through this idiom */
    *(void **)&instantiate = sym(lib, "fmi2Instantiate");
    *(void **)&setup = sym(lib, "fmi2SetupExperiment");
    *(void **)&enter = sym(lib, "fmi2EnterInitializationMode");
    *(void **)&exit_init = sym(lib, "fmi2ExitInitializationMode");
    *(void **)&terminate = sym(lib, "fmi2Terminate");
    *(void **)&set_real = sym(lib, "fmi2SetReal");
    *(void **)&get_real = sym(lib, "fmi2GetReal");
    *(void **)&do_step = sym(lib, "fmi2DoStep");
    *(void **)&free_instance = sym(lib, "fmi2FreeInstance");

    const long steps = atol(argv[4]);
    const double h = strtod(argv[5], NULL);
    unsigned int vr_in[MAX_VR], vr_out[MAX_VR];
    const size_t n_in = parse_list(argv[6], vr_in, NULL), n_out = parse_list(argv[7], vr_out, NULL);
    const int replay = strcmp(argv[8], "-") != 0;
    double hold[MAX_VR], out[MAX_VR];
    double *table = NULL;
    if (!getenv("FMU_STEPS_HOLD") || parse_list(getenv("FMU_STEPS_HOLD"), NULL, hold) != n_in) {
        fprintf(stderr, "FMU_STEPS_HOLD must give %zu comma-separated inputs\n", n_in);
        return 1;
    }
    if (replay) {
        FILE *f = fopen(argv[8], "rb");
        table = (double *)malloc(sizeof(double) * (size_t)steps * n_in);
        if (!f || !table || fread(table, sizeof(double) * n_in, (size_t)steps, f) != (size_t)steps) {
            fprintf(stderr, "cannot read %ld rows of %zu inputs from %s\n", steps, n_in, argv[8]);
            return 2;
        }
        fclose(f);
    }
    Callbacks callbacks = {logger, calloc, free, NULL, NULL};
    Component c = instantiate("c-driver", 1, argv[2], argv[3], &callbacks, 0, 0);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate failed\n");
        return 3;
    }
    check(setup(c, 0, 0.0, 0.0, 0, 0.0), "fmi2SetupExperiment");
    check(set_real(c, vr_in, n_in, hold), "fmi2SetReal");
    check(enter(c), "fmi2EnterInitializationMode");
    check(exit_init(c), "fmi2ExitInitializationMode");

    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (long k = 0; k < steps; k++) {
        if (replay && set_real(c, vr_in, n_in, table + (size_t)k * n_in) > 1) {
            fprintf(stderr, "fmi2SetReal failed at step %ld\n", k);
            return 3;
        }
        if (do_step(c, (double)k * h, h, 1) > 1) {
            fprintf(stderr, "fmi2DoStep failed at step %ld\n", k);
            return 3;
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    check(get_real(c, vr_out, n_out, out), "fmi2GetReal");
    printf("{\"seconds\": %.9f, \"outputs\": [",
           (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec));
    for (size_t i = 0; i < n_out; i++) printf("%s%.17g", i ? ", " : "", out[i]);
    printf("]}\n");
    terminate(c);
    free_instance(c);
    if (replay) free(table);
    dlclose(lib);
    return 0;
}
"""


def compile_c_driver(workdir: Path) -> tuple[Path | None, str]:
    """Compile C_DRIVER once with the system C compiler; (executable or None, command or why not)."""
    exe = workdir / "fmu_steps"
    if exe.exists():
        return exe, "compiled"
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None, "no C compiler (cc) on PATH"
    src = workdir / "fmu_steps.c"
    src.write_text(C_DRIVER)
    cmd = [cc, "-std=c99", "-O2", "-o", str(exe), str(src), "-ldl"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return None, f"compiling the C driver failed: {exc}"
    if proc.returncode != 0:
        return None, f"compiling the C driver failed: {proc.stderr.strip()[:500]}"
    return exe, " ".join(cmd[:4])


def _c_once(ctx: Context, exe: Path, inputs: Path | None) -> Sample:
    """One run of the C driver: replaying `inputs` (raw doubles), or holding hover if None."""
    library = Path(ctx.unzipdir) / "binaries" / fmpy.platform / (
        ctx.md.coSimulation.modelIdentifier + fmpy.sharedLibraryExtension)
    vr_in = ",".join(str(ctx.vr(n)) for n in PLANT_INPUTS)
    vr_out = ",".join(str(ctx.vr(n)) for n in ANGLES)
    args = [str(exe), str(library), ctx.md.guid, (Path(ctx.unzipdir) / "resources").as_uri(), str(ctx.steps),
            repr(TS), vr_in, vr_out, str(inputs) if inputs else "-"]
    env = {**os.environ, "FMU_STEPS_HOLD": ",".join(repr(v) for v in ctx.hover)}
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"C driver exit {proc.returncode}: {proc.stderr.strip()[:500]}")
    out = json.loads(proc.stdout)
    return Sample(float(out["seconds"]), 0.0, out["outputs"])


def _c_bench(ctx: Context, name: str, description: str, inputs: Path | None,
             check: Callable[[Any], dict[str, Any]]) -> Bench:
    exe, message = compile_c_driver(ctx.workdir)
    bench = Bench(name, description, "the stepping loop, timed inside C (CLOCK_MONOTONIC)", ctx.steps,
                  extra={"compile": message})
    if exe is None:
        bench.status, bench.message = "skipped", message
    else:
        bench.once, bench.check = (lambda: _c_once(ctx, exe, inputs)), check
    return bench


def c_driver(ctx: Context) -> Bench:
    """doStep 60,000 times from C (dlopen), 1 ms steps, constant hover inputs."""
    return _c_bench(ctx, "c_driver", f"a C program (dlopen, dlsym) calling fmi2DoStep {ctx.steps} times with "
                    "h = 1 ms, hover inputs held", None,
                    lambda y: {"what": "final angles at hover (rad)", "angles": list(y), "passed": None})


def _check_final(ctx: Context, angles: Sequence[float], what: str) -> dict[str, Any]:
    assert ctx.reference is not None
    data = np.asarray(angles, dtype=float)[None, :]
    last = ctx.reference.data[-1:]
    diff = float(np.max(np.abs(last[0, [COLUMN[n] for n in ANGLES]] - data[0])))
    return {"what": what, "angles": list(angles), "final_abs_diff_angles": diff, "passed": None}


def c_replay(ctx: Context) -> Bench:
    """Our experiment's inputs replayed from C: setReal + doStep per 1 ms step, no Python."""
    assert ctx.reference is not None
    inputs = ctx.workdir / "inputs.bin"
    np.ascontiguousarray(ctx.reference.data[:ctx.steps, [COLUMN[n] for n in PLANT_INPUTS]]).tofile(inputs)
    return _c_bench(ctx, "c_replay", f"the C program replaying our inputs: fmi2SetReal (5 inputs) + "
                    f"fmi2DoStep, {ctx.steps} times, h = 1 ms: the FMU's cost on the experiment's trajectory",
                    inputs, lambda y: _check_final(ctx, y, "C replay of our inputs: final angles vs ours"))
