/*
 * Scripted trajectory through the raw FMI C API of the Heli3DoF plant binaries, portable C99 for
 * every platform the FMU carries: tests/test_fmu_platforms.py cross-builds it for Windows x86-64
 * (run under Wine: LoadLibrary/GetProcAddress) and Linux ARM64 (run under qemu-user: dlopen/dlsym)
 * and compares what it prints with the Linux x86-64 build of it on the Linux x86-64 binary.
 *
 *   fmu_trajectory <FMI 2 library> <GUID> <FMI 3 library> <instantiationToken>
 *
 * For FMI 2 and FMI 3, Co-Simulation and Model Exchange, it instantiates, sets parameters,
 * initialises and runs 10 s in 1 ms steps with inputs that change every step (ramps, steps, an
 * amplifier-saturating spike, a wind torque from 5 s). Model Exchange is integrated here, with
 * classic RK4 on the FMU's derivatives. At 4 s it takes the FMU state, serialises and frees it;
 * at 6 s it deserialises and restores it, runs 4 s -> 6 s again and must land on bitwise the same
 * outputs. Then it resets, runs 1 s again (bitwise equal to the first 1 s) and frees.
 *
 * Output: one line per 100 steps, "<case> <phase> <step> <t> <8 outputs>", every number as the
 * 16 hex digits of its IEEE-754 bits (exact, and no printf differences between C runtimes).
 * Phases: A the 10 s run, R the rerun after the restore, Z the run after the reset. Any status
 * other than OK, or a check that fails, is reported on stderr and the exit status is 1.
 *
 * Value references come from the FMU's own sources/variables.h (-I).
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
#include "fmi3FunctionTypes.h"
#include "variables.h"

enum { N_STEPS = 10000, EVERY = 100, SAVE_AT = 4000, RESTORE_AT = 6000, RESET_STEPS = 1000 };
enum { N_OUT = 8, N_IN = 5, N_PAR = 11, NX = HELI_N_STATES };
static const double H = 1e-3; /* s, communication and integration step */

static const unsigned OUTPUTS[N_OUT] = {vr_elevation, vr_pitch, vr_travel, vr_elevation_rate,
                                        vr_pitch_rate, vr_travel_rate, vr_V_f_applied, vr_V_b_applied};
static const unsigned INPUTS[N_IN] = {vr_V_f, vr_V_b, vr_w_d, vr_w_p, vr_w_t};
/* The mechanical stops are moved out of reach (the "no stop" values, 1000 rad): the ME loop below is a
 * plain RK4 without event handling, so CS and ME agree only where no stop is touched. */
static const unsigned PARAMETERS[N_PAR] = {vr_M_f, vr_tau_m, vr_b_e, vr_b_p, vr_b_t, vr_V_max, vr_step_size,
                                           vr_eps_min, vr_eps_max, vr_rho_min, vr_rho_max};
static const double PARAMETER_VALUES[N_PAR] = {0.75, 0.05, 0.02, 0.01, 0.03, 10.0, 2.5e-4,
                                               -1000.0, 1000.0, -1000.0, 1000.0};

static int failures = 0;

static void fail(const char *what, const char *detail) {
    fprintf(stderr, "fmu_trajectory: %s%s\n", what, detail);
    failures++;
}

/* The inputs before step k: exact binary fractions of k, so that every platform's driver computes
 * the same doubles (no libm in the driver). */
static void inputs(int k, double u[N_IN]) {
    const int ramp = k % 2000, steps = (k / 700) % 3;
    u[0] = 4.3 + 0.5 * (ramp < 1000 ? ramp : 2000 - ramp) / 1000.0;   /* V_f, triangle */
    u[1] = 4.1 - 0.25 * steps;                                         /* V_b, staircase */
    if (k >= 2950 && k < 3000) u[0] = 12.5;                            /* above V_max = 10 */
    u[2] = k >= 5000 ? 0.647 : 0.0;                                    /* w_d, N.m */
    u[3] = 0.01 * (steps - 1);                                         /* w_p */
    u[4] = k >= 8000 ? -0.02 : 0.0;                                    /* w_t */
}

static void print_bits(double x) {
    static const char digits[] = "0123456789abcdef";
    uint64_t bits;
    char text[17];
    int i;
    memcpy(&bits, &x, sizeof bits);
    for (i = 15; i >= 0; i--) {
        text[i] = digits[bits & 15u];
        bits >>= 4;
    }
    text[16] = '\0';
    printf(" %s", text);
}

/* ---- loading a library through the platform's own loader ------------------------------------ */

typedef void (*Function)(void);

#if defined(_WIN32)
static void *open_library(const char *path) { return (void *)LoadLibraryA(path); }
static Function find(void *library, const char *name) {
    return (Function)GetProcAddress((HMODULE)library, name);
}
static const char *load_error(void) { return "LoadLibraryA failed"; }
#else
static void *open_library(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static Function find(void *library, const char *name) {
    void *symbol = dlsym(library, name);
    Function f;
    memcpy(&f, &symbol, sizeof f); /* object pointer to function pointer, without a cast warning */
    return f;
}
static const char *load_error(void) { return dlerror(); }
#endif

#define FMI2_FUNCTIONS(X)                                                                           \
    X(fmi2, Instantiate) X(fmi2, FreeInstance) X(fmi2, SetupExperiment) X(fmi2, Reset)              \
    X(fmi2, EnterInitializationMode) X(fmi2, ExitInitializationMode) X(fmi2, GetReal)               \
    X(fmi2, SetReal) X(fmi2, DoStep) X(fmi2, GetFMUstate) X(fmi2, SetFMUstate) X(fmi2, FreeFMUstate) \
    X(fmi2, SerializedFMUstateSize) X(fmi2, SerializeFMUstate) X(fmi2, DeSerializeFMUstate)          \
    X(fmi2, NewDiscreteStates) X(fmi2, EnterContinuousTimeMode) X(fmi2, SetTime)                     \
    X(fmi2, GetContinuousStates) X(fmi2, SetContinuousStates) X(fmi2, GetDerivatives)                \
    X(fmi2, CompletedIntegratorStep)

#define FMI3_FUNCTIONS(X)                                                                            \
    X(fmi3, InstantiateCoSimulation) X(fmi3, InstantiateModelExchange) X(fmi3, FreeInstance)         \
    X(fmi3, Reset) X(fmi3, EnterInitializationMode) X(fmi3, ExitInitializationMode)                  \
    X(fmi3, GetFloat64) X(fmi3, SetFloat64) X(fmi3, DoStep) X(fmi3, GetFMUState) X(fmi3, SetFMUState) \
    X(fmi3, FreeFMUState) X(fmi3, SerializedFMUStateSize) X(fmi3, SerializeFMUState)                 \
    X(fmi3, DeserializeFMUState) X(fmi3, UpdateDiscreteStates) X(fmi3, EnterContinuousTimeMode)      \
    X(fmi3, SetTime) X(fmi3, GetContinuousStates) X(fmi3, SetContinuousStates)                       \
    X(fmi3, GetContinuousStateDerivatives) X(fmi3, CompletedIntegratorStep)

#define MEMBER(prefix, name) prefix##name##TYPE *name;
typedef struct { FMI2_FUNCTIONS(MEMBER) } Fmi2Api;
typedef struct { FMI3_FUNCTIONS(MEMBER) } Fmi3Api;

#define RESOLVE(prefix, name)                                                                     \
    if ((f = find(library, #prefix #name)) == NULL) fail("missing function ", #prefix #name);     \
    else memcpy(&api->name, &f, sizeof f);

static void *load(const char *path) {
    void *library = open_library(path);
    if (!library) fail("cannot load ", load_error());
    return library;
}

static void resolve2(Fmi2Api *api, void *library) { Function f; FMI2_FUNCTIONS(RESOLVE) }
static void resolve3(Fmi3Api *api, void *library) { Function f; FMI3_FUNCTIONS(RESOLVE) }

/* ---- one FMU instance behind a version-neutral interface ------------------------------------- */

typedef struct Fmu Fmu;
struct Fmu {
    const char *name;  /* e.g. "fmi2-cs" */
    int me;            /* Model Exchange (else Co-Simulation) */
    int version;
    const char *token;
    const Fmi2Api *f2;
    const Fmi3Api *f3;
    void *instance;
};

#define CHECK(call, what) do { if ((int)(call) != 0) { fail(fmu->name, ": " what " failed"); return 0; } } while (0)

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...) {
    (void)env;
    (void)category;
    fprintf(stderr, "[%s status %d] %s\n", name, (int)status, message);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env;
    (void)category;
    fprintf(stderr, "[status %d] %s\n", (int)status, message);
}

static void *alloc2(size_t n, size_t size) { return calloc(n, size); }
static void free2(void *p) { free(p); }

static const fmi2CallbackFunctions CALLBACKS2 = {logger2, alloc2, free2, NULL, NULL};

static int instantiate(Fmu *fmu) {
    if (fmu->version == 2) {
        fmu->instance = fmu->f2->Instantiate(fmu->name, fmu->me ? fmi2ModelExchange : fmi2CoSimulation,
                                             fmu->token, "", &CALLBACKS2, fmi2False, fmi2False);
    } else if (fmu->me) {
        fmu->instance = fmu->f3->InstantiateModelExchange(fmu->name, fmu->token, NULL, fmi3False, fmi3False,
                                                          NULL, logger3);
    } else {
        fmu->instance = fmu->f3->InstantiateCoSimulation(fmu->name, fmu->token, NULL, fmi3False, fmi3False,
                                                         fmi3False, fmi3False, NULL, 0, NULL, logger3, NULL);
    }
    if (!fmu->instance) fail(fmu->name, ": instantiate failed");
    return fmu->instance != NULL;
}

static int set_reals(Fmu *fmu, const unsigned *vrs, size_t n, const double *values) {
    if (fmu->version == 2) CHECK(fmu->f2->SetReal(fmu->instance, vrs, n, values), "set real");
    else CHECK(fmu->f3->SetFloat64(fmu->instance, vrs, n, values, n), "set float64");
    return 1;
}

static int get_reals(Fmu *fmu, const unsigned *vrs, size_t n, double *values) {
    if (fmu->version == 2) CHECK(fmu->f2->GetReal(fmu->instance, vrs, n, values), "get real");
    else CHECK(fmu->f3->GetFloat64(fmu->instance, vrs, n, values, n), "get float64");
    return 1;
}

/* Parameters, initialisation with the first inputs, and for Model Exchange the way out of the
 * initial event mode into continuous-time mode. */
static int initialize(Fmu *fmu) {
    double u[N_IN];
    inputs(0, u);
    if (!set_reals(fmu, PARAMETERS, N_PAR, PARAMETER_VALUES)) return 0;
    if (fmu->version == 2) {
        CHECK(fmu->f2->SetupExperiment(fmu->instance, fmi2False, 0.0, 0.0, fmi2False, 0.0), "setup");
        CHECK(fmu->f2->EnterInitializationMode(fmu->instance), "enter initialisation");
    } else {
        CHECK(fmu->f3->EnterInitializationMode(fmu->instance, fmi3False, 0.0, 0.0, fmi3False, 0.0),
              "enter initialisation");
    }
    if (!set_reals(fmu, INPUTS, N_IN, u)) return 0;
    if (fmu->version == 2) CHECK(fmu->f2->ExitInitializationMode(fmu->instance), "exit initialisation");
    else CHECK(fmu->f3->ExitInitializationMode(fmu->instance), "exit initialisation");
    if (!fmu->me) return 1;
    if (fmu->version == 2) {
        fmi2EventInfo info;
        info.newDiscreteStatesNeeded = fmi2True;
        while (info.newDiscreteStatesNeeded) CHECK(fmu->f2->NewDiscreteStates(fmu->instance, &info), "new discrete states");
        CHECK(fmu->f2->EnterContinuousTimeMode(fmu->instance), "enter continuous-time mode");
    } else {
        fmi3Boolean again = fmi3True, terminate, nominals, values, next_defined;
        fmi3Float64 next;
        while (again) {
            CHECK(fmu->f3->UpdateDiscreteStates(fmu->instance, &again, &terminate, &nominals, &values,
                                                &next_defined, &next), "update discrete states");
        }
        CHECK(fmu->f3->EnterContinuousTimeMode(fmu->instance), "enter continuous-time mode");
    }
    return 1;
}

static int me_time(Fmu *fmu, double t) {
    if (fmu->version == 2) CHECK(fmu->f2->SetTime(fmu->instance, t), "set time");
    else CHECK(fmu->f3->SetTime(fmu->instance, t), "set time");
    return 1;
}

static int me_states(Fmu *fmu, const double *x) {
    if (fmu->version == 2) CHECK(fmu->f2->SetContinuousStates(fmu->instance, x, NX), "set states");
    else CHECK(fmu->f3->SetContinuousStates(fmu->instance, x, NX), "set states");
    return 1;
}

static int me_get_states(Fmu *fmu, double *x) {
    if (fmu->version == 2) CHECK(fmu->f2->GetContinuousStates(fmu->instance, x, NX), "get states");
    else CHECK(fmu->f3->GetContinuousStates(fmu->instance, x, NX), "get states");
    return 1;
}

static int me_derivatives(Fmu *fmu, double t, const double *x, double *dx) {
    if (!me_time(fmu, t) || !me_states(fmu, x)) return 0;
    if (fmu->version == 2) CHECK(fmu->f2->GetDerivatives(fmu->instance, dx, NX), "get derivatives");
    else CHECK(fmu->f3->GetContinuousStateDerivatives(fmu->instance, dx, NX), "get derivatives");
    return 1;
}

/* One step from t: the FMU's own doStep, or one RK4 step on its derivatives. */
static int step(Fmu *fmu, double t) {
    double x[NX], k1[NX], k2[NX], k3[NX], k4[NX], y[NX];
    int i;
    if (!fmu->me) {
        if (fmu->version == 2) {
            CHECK(fmu->f2->DoStep(fmu->instance, t, H, fmi2True), "doStep");
        } else {
            fmi3Boolean event, terminate, early;
            fmi3Float64 last;
            CHECK(fmu->f3->DoStep(fmu->instance, t, H, fmi3True, &event, &terminate, &early, &last), "doStep");
        }
        return 1;
    }
    if (!me_get_states(fmu, x) || !me_derivatives(fmu, t, x, k1)) return 0;
    for (i = 0; i < NX; i++) y[i] = x[i] + 0.5 * H * k1[i];
    if (!me_derivatives(fmu, t + 0.5 * H, y, k2)) return 0;
    for (i = 0; i < NX; i++) y[i] = x[i] + 0.5 * H * k2[i];
    if (!me_derivatives(fmu, t + 0.5 * H, y, k3)) return 0;
    for (i = 0; i < NX; i++) y[i] = x[i] + H * k3[i];
    if (!me_derivatives(fmu, t + H, y, k4)) return 0;
    for (i = 0; i < NX; i++) y[i] = x[i] + H / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    if (!me_time(fmu, t + H) || !me_states(fmu, y)) return 0;
    if (fmu->version == 2) {
        fmi2Boolean event, terminate;
        CHECK(fmu->f2->CompletedIntegratorStep(fmu->instance, fmi2True, &event, &terminate), "completed step");
    } else {
        fmi3Boolean event, terminate;
        CHECK(fmu->f3->CompletedIntegratorStep(fmu->instance, fmi3True, &event, &terminate), "completed step");
    }
    return 1;
}

/* Steps k = from .. to-1 (inputs set before each), a line every EVERY steps; the outputs after the
 * last step into `last`. */
static int run(Fmu *fmu, char phase, int from, int to, double last[N_OUT]) {
    double u[N_IN], y[N_OUT];
    int k, i;
    for (k = from; k < to; k++) {
        const double t = k * H;
        inputs(k, u);
        if (!set_reals(fmu, INPUTS, N_IN, u) || !step(fmu, t)) return 0;
        if ((k + 1) % EVERY == 0) {
            if (!get_reals(fmu, OUTPUTS, N_OUT, y)) return 0;
            printf("%s %c %d", fmu->name, phase, k + 1);
            print_bits((k + 1) * H);
            for (i = 0; i < N_OUT; i++) print_bits(y[i]);
            printf("\n");
        }
    }
    return get_reals(fmu, OUTPUTS, N_OUT, last);
}

/* The FMU state as bytes (taken, serialised, freed). */
static unsigned char *save_state(Fmu *fmu, size_t *size) {
    unsigned char *bytes = NULL;
    int status;
    if (fmu->version == 2) {
        fmi2FMUstate state = NULL;
        status = fmu->f2->GetFMUstate(fmu->instance, &state);
        if (status == 0) status = fmu->f2->SerializedFMUstateSize(fmu->instance, state, size);
        if (status == 0 && (bytes = malloc(*size)) != NULL)
            status = fmu->f2->SerializeFMUstate(fmu->instance, state, (fmi2Byte *)bytes, *size);
        if (state) status |= fmu->f2->FreeFMUstate(fmu->instance, &state);
    } else {
        fmi3FMUState state = NULL;
        status = fmu->f3->GetFMUState(fmu->instance, &state);
        if (status == 0) status = fmu->f3->SerializedFMUStateSize(fmu->instance, state, size);
        if (status == 0 && (bytes = malloc(*size)) != NULL)
            status = fmu->f3->SerializeFMUState(fmu->instance, state, bytes, *size);
        if (state) status |= fmu->f3->FreeFMUState(fmu->instance, &state);
    }
    if (status != 0 || !bytes) {
        fail(fmu->name, ": saving the FMU state failed");
        free(bytes);
        return NULL;
    }
    return bytes;
}

static int restore_state(Fmu *fmu, const unsigned char *bytes, size_t size) {
    int status;
    if (fmu->version == 2) {
        fmi2FMUstate state = NULL;
        status = fmu->f2->DeSerializeFMUstate(fmu->instance, (const fmi2Byte *)bytes, size, &state);
        if (status == 0) status = fmu->f2->SetFMUstate(fmu->instance, state);
        if (state) status |= fmu->f2->FreeFMUstate(fmu->instance, &state);
    } else {
        fmi3FMUState state = NULL;
        status = fmu->f3->DeserializeFMUState(fmu->instance, bytes, size, &state);
        if (status == 0) status = fmu->f3->SetFMUState(fmu->instance, state);
        if (state) status |= fmu->f3->FreeFMUState(fmu->instance, &state);
    }
    if (status != 0) fail(fmu->name, ": restoring the FMU state failed");
    return status == 0;
}

static int reset(Fmu *fmu) {
    if (fmu->version == 2) CHECK(fmu->f2->Reset(fmu->instance), "reset");
    else CHECK(fmu->f3->Reset(fmu->instance), "reset");
    return initialize(fmu);
}

static void free_instance(Fmu *fmu) {
    if (!fmu->instance) return;
    if (fmu->version == 2) fmu->f2->FreeInstance(fmu->instance);
    else fmu->f3->FreeInstance(fmu->instance);
    fmu->instance = NULL;
}

/* The whole script on one instance. */
static int trajectory(Fmu *fmu) {
    double at_1s[N_OUT], at_restore[N_OUT], again[N_OUT], end[N_OUT];
    unsigned char *saved;
    size_t size = 0;
    int ok;
    if (!instantiate(fmu)) return 0;
    ok = initialize(fmu) && run(fmu, 'A', 0, RESET_STEPS, at_1s) && run(fmu, 'A', RESET_STEPS, SAVE_AT, end);
    saved = ok ? save_state(fmu, &size) : NULL;
    ok = saved && run(fmu, 'A', SAVE_AT, RESTORE_AT, at_restore) && restore_state(fmu, saved, size)
         && run(fmu, 'R', SAVE_AT, RESTORE_AT, again) && run(fmu, 'A', RESTORE_AT, N_STEPS, end);
    free(saved);
    if (ok && memcmp(at_restore, again, sizeof again) != 0) {
        fail(fmu->name, ": the run after restoring the state differs from the first");
        ok = 0;
    }
    ok = ok && reset(fmu) && run(fmu, 'Z', 0, RESET_STEPS, again);
    if (ok && memcmp(at_1s, again, sizeof again) != 0) {
        fail(fmu->name, ": the run after the reset differs from the first");
        ok = 0;
    }
    free_instance(fmu);
    return ok;
}

int main(int argc, char **argv) {
    static Fmi2Api f2;
    static Fmi3Api f3;
    Fmu cases[4];
    void *library2, *library3;
    int i;
    if (argc != 5) {
        fprintf(stderr, "usage: fmu_trajectory <FMI 2 library> <GUID> <FMI 3 library> <instantiationToken>\n");
        return 2;
    }
    if ((library2 = load(argv[1])) != NULL) resolve2(&f2, library2);
    if ((library3 = load(argv[3])) != NULL) resolve3(&f3, library3);
    if (failures) return 1;
    memset(cases, 0, sizeof cases);
    for (i = 0; i < 4; i++) {
        cases[i].version = i < 2 ? 2 : 3;
        cases[i].me = i % 2;
        cases[i].token = i < 2 ? argv[2] : argv[4];
        cases[i].f2 = &f2;
        cases[i].f3 = &f3;
    }
    cases[0].name = "fmi2-cs";
    cases[1].name = "fmi2-me";
    cases[2].name = "fmi3-cs";
    cases[3].name = "fmi3-me";
    for (i = 0; i < 4; i++) trajectory(&cases[i]);
    fflush(stdout);
    return failures ? 1 : 0;
}
