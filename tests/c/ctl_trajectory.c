/*
 * Scripted run through the FMI 2 C API of a controller FMU's binary (heli3dof export-controller),
 * portable C99: tests/test_controller_platforms.py builds it for Linux x86-64, Windows x86-64 (run
 * under Wine: LoadLibrary/GetProcAddress) and Linux ARM64 (run under qemu-user: dlopen) and
 * compares what each prints with the Linux x86-64 run.
 *
 *   ctl_trajectory <FMI 2 library> <GUID> <resource URI>
 *
 * It instantiates, initialises and runs 8 s of 1 ms samples with measured angles that change
 * every sample (a tilt, a staircase, an excursion) against the FMU's own signal table; at 3 s it
 * takes the FMU state, serialises and frees it; at 5 s it deserialises and restores it, runs 3 s ->
 * 5 s again and must land on bitwise the same outputs. Then it resets, runs 1 s again (bitwise the
 * first second) and frees. Output: one line per 100 samples, "<phase> <step> <outputs>", every
 * number as the 16 hex digits of its IEEE-754 bits. Phases: A the run, R the rerun after the
 * restore, Z after the reset. Any status other than OK, or a failed check, goes to stderr and the
 * exit status is 1.
 */
#if defined(_WIN32)
#include <windows.h>
#else
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#endif

#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"

enum { N_STEPS = 8000, EVERY = 100, SAVE_AT = 3000, RESTORE_AT = 5000, RESET_STEPS = 1000, N_OUT = 6 };
static const double H = 1e-3;
/* inputs: elevation, pitch, travel (value references 1, 2, 3 in every export) */
static const fmi2ValueReference INPUTS[3] = {1, 2, 3};
/* outputs: V_f, V_b, V_f_cmd, V_b_cmd (100 ... 103), the first estimate or torque (104), time (0) */
static const fmi2ValueReference OUTPUTS[N_OUT] = {100, 101, 102, 103, 104, 0};

static int failures = 0;

static void fail(const char *what, const char *detail) {
    fprintf(stderr, "ctl_trajectory: %s%s\n", what, detail);
    failures++;
}

/* The angles before sample k: exact binary fractions (no libm), rad. */
static void angles(int k, double y[3]) {
    const int ramp = k % 1600, steps = (k / 500) % 4;
    y[0] = -0.00390625 * (ramp < 800 ? ramp : 1600 - ramp) / 800.0;   /* elevation, a tilt */
    y[1] = 0.001953125 * (steps - 2);                                 /* pitch, a staircase */
    y[2] = k >= 6000 && k < 6100 ? 0.25 : 0.0009765625 * (k / 1000);  /* travel, an excursion */
}

static void print_bits(double x) {
    static const char digits[] = "0123456789abcdef";
    uint64_t bits;
    char text[17];
    memcpy(&bits, &x, sizeof bits);
    for (int i = 15; i >= 0; i--) {
        text[i] = digits[bits & 15u];
        bits >>= 4;
    }
    text[16] = '\0';
    printf(" %s", text);
}

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env;
    (void)name;
    (void)category;
    if (status != fmi2OK) fprintf(stderr, "[status %d] %s\n", (int)status, message ? message : "");
}

static void *allocate(size_t n, size_t size) { return calloc(n, size); }

typedef struct {
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInitializationMode;
    fmi2ExitInitializationModeTYPE *ExitInitializationMode;
    fmi2ResetTYPE *Reset;
    fmi2SetRealTYPE *SetReal;
    fmi2GetRealTYPE *GetReal;
    fmi2DoStepTYPE *DoStep;
    fmi2GetFMUstateTYPE *GetFMUstate;
    fmi2SetFMUstateTYPE *SetFMUstate;
    fmi2FreeFMUstateTYPE *FreeFMUstate;
    fmi2SerializedFMUstateSizeTYPE *SerializedFMUstateSize;
    fmi2SerializeFMUstateTYPE *SerializeFMUstate;
    fmi2DeSerializeFMUstateTYPE *DeSerializeFMUstate;
} Api;

static int resolve(void *lib, const char *name, void *target) {
#if defined(_WIN32)
    FARPROC symbol = GetProcAddress((HMODULE)lib, name);
#else
    void *symbol = dlsym(lib, name);
#endif
    if (!symbol) {
        fail("missing symbol ", name);
        return 0;
    }
    memcpy(target, &symbol, sizeof(void *));
    return 1;
}

#define CHECK(call)                                           \
    do {                                                      \
        if ((call) != fmi2OK) fail("not OK: ", #call);        \
    } while (0)

static double outputs[N_STEPS + 1][N_OUT];

static void run(const Api *api, fmi2Component c, int from, int to, char phase, double saved[][N_OUT]) {
    for (int k = from; k < to; k++) {
        double y[3];
        angles(k, y);
        CHECK(api->SetReal(c, INPUTS, 3, y));
        CHECK(api->DoStep(c, k * H, H, fmi2True));
        CHECK(api->GetReal(c, OUTPUTS, N_OUT, saved[k + 1]));
        if ((k + 1) % EVERY == 0) {
            printf("%c %d", phase, k + 1);
            for (int i = 0; i < N_OUT; i++) print_bits(saved[k + 1][i]);
            printf("\n");
        }
    }
}

int main(int argc, char **argv) {
    Api api;
    void *lib;
    int ok = 1;
    fmi2CallbackFunctions callbacks = {logger, allocate, free, NULL, NULL};
    fmi2Component c;
    fmi2FMUstate state = NULL, restored = NULL;
    size_t size = 0;
    unsigned char *bytes;
    static double rerun[N_STEPS + 1][N_OUT];
    if (argc != 4) {
        fprintf(stderr, "usage: ctl_trajectory <FMI 2 library> <GUID> <resource URI>\n");
        return 2;
    }
#if defined(_WIN32)
    lib = (void *)LoadLibraryA(argv[1]);
#else
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
#endif
    if (!lib) {
        fail("cannot load ", argv[1]);
        return 1;
    }
    ok &= resolve(lib, "fmi2Instantiate", &api.Instantiate);
    ok &= resolve(lib, "fmi2FreeInstance", &api.FreeInstance);
    ok &= resolve(lib, "fmi2SetupExperiment", &api.SetupExperiment);
    ok &= resolve(lib, "fmi2EnterInitializationMode", &api.EnterInitializationMode);
    ok &= resolve(lib, "fmi2ExitInitializationMode", &api.ExitInitializationMode);
    ok &= resolve(lib, "fmi2Reset", &api.Reset);
    ok &= resolve(lib, "fmi2SetReal", &api.SetReal);
    ok &= resolve(lib, "fmi2GetReal", &api.GetReal);
    ok &= resolve(lib, "fmi2DoStep", &api.DoStep);
    ok &= resolve(lib, "fmi2GetFMUstate", &api.GetFMUstate);
    ok &= resolve(lib, "fmi2SetFMUstate", &api.SetFMUstate);
    ok &= resolve(lib, "fmi2FreeFMUstate", &api.FreeFMUstate);
    ok &= resolve(lib, "fmi2SerializedFMUstateSize", &api.SerializedFMUstateSize);
    ok &= resolve(lib, "fmi2SerializeFMUstate", &api.SerializeFMUstate);
    ok &= resolve(lib, "fmi2DeSerializeFMUstate", &api.DeSerializeFMUstate);
    if (!ok) return 1;
    c = api.Instantiate("trajectory", fmi2CoSimulation, argv[2], argv[3], &callbacks, fmi2False, fmi2False);
    if (!c) {
        fail("fmi2Instantiate failed", "");
        return 1;
    }
    CHECK(api.SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK(api.EnterInitializationMode(c));
    CHECK(api.ExitInitializationMode(c));
    run(&api, c, 0, SAVE_AT, 'A', outputs);
    CHECK(api.GetFMUstate(c, &state));
    CHECK(api.SerializedFMUstateSize(c, state, &size));
    bytes = (unsigned char *)malloc(size);
    if (!bytes) return 1;
    CHECK(api.SerializeFMUstate(c, state, (fmi2Byte *)bytes, size));
    CHECK(api.FreeFMUstate(c, &state));
    run(&api, c, SAVE_AT, N_STEPS, 'A', outputs);
    CHECK(api.DeSerializeFMUstate(c, (const fmi2Byte *)bytes, size, &restored));
    CHECK(api.SetFMUstate(c, restored));
    CHECK(api.FreeFMUstate(c, &restored));
    free(bytes);
    run(&api, c, SAVE_AT, RESTORE_AT, 'R', rerun);
    if (memcmp(rerun[SAVE_AT + 1], outputs[SAVE_AT + 1], sizeof(double) * N_OUT * (RESTORE_AT - SAVE_AT)) != 0) {
        fail("the run after the restore differs from the first", "");
    }
    CHECK(api.Reset(c));
    CHECK(api.SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK(api.EnterInitializationMode(c));
    CHECK(api.ExitInitializationMode(c));
    run(&api, c, 0, RESET_STEPS, 'Z', rerun);
    if (memcmp(rerun[1], outputs[1], sizeof(double) * N_OUT * RESET_STEPS) != 0) {
        fail("the run after the reset differs from the first", "");
    }
    api.FreeInstance(c);
    return failures ? 1 : 0;
}
