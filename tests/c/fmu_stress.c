/*
 * Stress and error-path driver for the Heli3DoF plant FMU, run under valgrind and AddressSanitizer
 * by tests/test_fmu_memory.py.
 *
 *   fmu_stress fmi2|fmi3 <path of the FMU's shared library> <GUID / instantiationToken> [cycles [leak]]
 *
 * It dlopen()s the binary, resolves the FMI functions with dlsym and runs `cycles` (default 200)
 * complete life cycles: instantiate, set up, set parameters, enter and exit initialisation,
 * 100 steps of varying size, read the outputs, snapshot (get, serialise, deserialise, set, free),
 * reset and run again (bitwise equal), and every error path of the brief: NaN input, M_f = -1,
 * tau_m = -1, model = 7, doStep before initialisation, a fixed parameter set after
 * initialisation, garbage bytes to deserialise, doStep on a Model Exchange instance, a wrong
 * token. Each call must return exactly the expected status (Error for the bad ones, OK for the
 * rest), each error must be logged (naming the variable where there is one) and no OK call may
 * log an error. Any deviation is printed and the exit status is 1.
 *
 * With the extra argument `leak` it deliberately loses one FMU state at the end: the negative
 * control that shows the leak checkers really look.
 *
 * Value references and start values come from the FMU's own sources/variables.h (-I), so the
 * driver follows the variable table.
 */
#define _POSIX_C_SOURCE 200809L

#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"
#include "variables.h"

enum { S_OK = 0, S_ERROR = 3 }; /* the same numbers in fmi2Status and fmi3Status */
enum { N_STEPS = 100, N_OUT = 6, N_SNAP = 10 };

static int failures = 0;

static void fail(int line, const char *format, const char *a, const char *b) {
    fprintf(stderr, "fmu_stress.c:%d: ", line);
    fprintf(stderr, format, a, b);
    fputc('\n', stderr);
    if (++failures >= 25) {
        fprintf(stderr, "too many failures, giving up\n");
        exit(1);
    }
}

/* ---- log: counts error messages, keeps the last one ------------------------------------------ */

typedef struct {
    int expecting_error; /* an error message is wanted now */
    int errors;          /* error messages since the last clear */
    char last[1024];
    int verbose;
} Log;

static void log_message(Log *log, int status, const char *message) {
    if (log->verbose) fprintf(stderr, "[status %d] %s\n", status, message ? message : "(null)");
    if (status < S_ERROR) return;
    log->errors++;
    snprintf(log->last, sizeof(log->last), "%s", message ? message : "");
    if (!log->expecting_error) fail(__LINE__, "unexpected error message: %s%s", log->last, "");
}

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...) {
    (void)name;
    (void)category;
    log_message((Log *)env, (int)status, message);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)category;
    log_message((Log *)env, (int)status, message);
}

/* ---- the API of one FMI version, resolved with dlsym ----------------------------------------- */

#define FMI2_FUNCTIONS(X)                                                                         \
    X(fmi2, Instantiate) X(fmi2, FreeInstance) X(fmi2, SetupExperiment)                           \
    X(fmi2, EnterInitializationMode) X(fmi2, ExitInitializationMode) X(fmi2, Terminate)           \
    X(fmi2, Reset) X(fmi2, GetReal) X(fmi2, SetReal) X(fmi2, SetInteger) X(fmi2, DoStep)          \
    X(fmi2, GetFMUstate) X(fmi2, SetFMUstate) X(fmi2, FreeFMUstate) X(fmi2, SerializedFMUstateSize) \
    X(fmi2, SerializeFMUstate) X(fmi2, DeSerializeFMUstate) X(fmi2, EnterContinuousTimeMode)      \
    X(fmi2, SetTime) X(fmi2, GetContinuousStates) X(fmi2, SetContinuousStates)                    \
    X(fmi2, GetDerivatives)

#define FMI3_FUNCTIONS(X)                                                                         \
    X(fmi3, InstantiateCoSimulation) X(fmi3, InstantiateModelExchange) X(fmi3, FreeInstance)      \
    X(fmi3, EnterInitializationMode) X(fmi3, ExitInitializationMode) X(fmi3, Terminate)           \
    X(fmi3, Reset) X(fmi3, GetFloat64) X(fmi3, SetFloat64) X(fmi3, SetInt32) X(fmi3, DoStep)      \
    X(fmi3, GetFMUState) X(fmi3, SetFMUState) X(fmi3, FreeFMUState) X(fmi3, SerializedFMUStateSize) \
    X(fmi3, SerializeFMUState) X(fmi3, DeserializeFMUState) X(fmi3, EnterContinuousTimeMode)      \
    X(fmi3, SetTime) X(fmi3, GetContinuousStates) X(fmi3, SetContinuousStates)                    \
    X(fmi3, GetContinuousStateDerivatives)

#define MEMBER(prefix, name) prefix##name##TYPE *name;

typedef struct {
    FMI2_FUNCTIONS(MEMBER)
} Fmi2Api;

typedef struct {
    FMI3_FUNCTIONS(MEMBER)
} Fmi3Api;

typedef struct {
    int version;
    const char *token;
    Fmi2Api f2;
    Fmi3Api f3;
} Api;

static int resolve(void *lib, const char *name, void *target, size_t size) {
    void *symbol = dlsym(lib, name);
    if (!symbol) {
        fail(__LINE__, "symbol %s not found in the FMU binary%s", name, "");
        return 0;
    }
    memcpy(target, &symbol, size); /* object pointer to function pointer, without a cast warning */
    return 1;
}

#define RESOLVE2(prefix, name) ok &= resolve(lib, #prefix #name, &api->f2.name, sizeof(void *));
#define RESOLVE3(prefix, name) ok &= resolve(lib, #prefix #name, &api->f3.name, sizeof(void *));

static int load(Api *api, const char *path) {
    int ok = 1;
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fail(__LINE__, "dlopen failed: %s%s", dlerror(), "");
        return 0;
    }
    /* The library is never dlclose()d: valgrind and LeakSanitizer need it mapped to name the
     * frames of a leak they report at exit. */
    if (api->version == 2) {
        FMI2_FUNCTIONS(RESOLVE2)
    } else {
        FMI3_FUNCTIONS(RESOLVE3)
    }
    return ok;
}

/* ---- one instance, either version ------------------------------------------------------------ */

typedef struct {
    const Api *api;
    void *c;
    int me;
    double start_time;
    Log *log;
    fmi2CallbackFunctions callbacks;
} Instance;

static void *allocate(size_t n, size_t size) { return calloc(n, size); }

static int instantiate(Instance *in, const Api *api, const char *name, int me, const char *token, Log *log) {
    memset(in, 0, sizeof(*in));
    in->api = api;
    in->me = me;
    in->log = log;
    if (api->version == 2) {
        in->callbacks.logger = logger2;
        in->callbacks.allocateMemory = allocate;
        in->callbacks.freeMemory = free;
        in->callbacks.componentEnvironment = log;
        in->c = api->f2.Instantiate(name, me ? fmi2ModelExchange : fmi2CoSimulation, token, "", &in->callbacks,
                                    fmi2False, fmi2False);
    } else if (me) {
        in->c = api->f3.InstantiateModelExchange(name, token, NULL, fmi3False, fmi3False, log, logger3);
    } else {
        in->c = api->f3.InstantiateCoSimulation(name, token, NULL, fmi3False, fmi3False, fmi3False, fmi3False,
                                                NULL, 0, log, logger3, NULL);
    }
    return in->c != NULL;
}

static void free_instance(Instance *in) {
    if (in->api->version == 2) in->api->f2.FreeInstance(in->c);
    else in->api->f3.FreeInstance(in->c);
    in->c = NULL;
}

#define CALL(in, f2call, f3call) ((in)->api->version == 2 ? (int)(in)->api->f2.f2call : (int)(in)->api->f3.f3call)

static int setup(Instance *in, double start) {
    in->start_time = start;
    if (in->api->version == 2) return (int)in->api->f2.SetupExperiment(in->c, fmi2False, 0.0, start, fmi2False, 0.0);
    return S_OK; /* FMI 3 passes the start time to EnterInitializationMode */
}

static int enter_init(Instance *in) {
    return CALL(in, EnterInitializationMode(in->c),
                EnterInitializationMode(in->c, fmi3False, 0.0, in->start_time, fmi3False, 0.0));
}

static int exit_init(Instance *in) { return CALL(in, ExitInitializationMode(in->c), ExitInitializationMode(in->c)); }
static int terminate(Instance *in) { return CALL(in, Terminate(in->c), Terminate(in->c)); }
static int reset(Instance *in) { return CALL(in, Reset(in->c), Reset(in->c)); }

static int set_real(Instance *in, unsigned vr, double value) {
    const fmi2ValueReference r2 = vr;
    const fmi3ValueReference r3 = vr;
    return CALL(in, SetReal(in->c, &r2, 1, &value), SetFloat64(in->c, &r3, 1, &value, 1));
}

static int set_int(Instance *in, unsigned vr, int value) {
    const fmi2ValueReference r2 = vr;
    const fmi3ValueReference r3 = vr;
    const fmi2Integer v2 = value;
    const fmi3Int32 v3 = value;
    return CALL(in, SetInteger(in->c, &r2, 1, &v2), SetInt32(in->c, &r3, 1, &v3, 1));
}

static int get_reals(Instance *in, const unsigned *vr, size_t n, double *values) {
    fmi2ValueReference r2[16];
    fmi3ValueReference r3[16];
    for (size_t i = 0; i < n; i++) r2[i] = r3[i] = vr[i];
    return CALL(in, GetReal(in->c, r2, n, values), GetFloat64(in->c, r3, n, values, n));
}

static int do_step(Instance *in, double t, double h) {
    fmi3Boolean event = fmi3True, terminate_now = fmi3True, early = fmi3True;
    fmi3Float64 last = -1.0;
    int status = CALL(in, DoStep(in->c, t, h, fmi2False), DoStep(in->c, t, h, fmi3False, &event, &terminate_now, &early, &last));
    if (in->api->version == 3 && status == S_OK && (event || terminate_now || early || last != t + h)) {
        fail(__LINE__, "fmi3DoStep: unexpected event/terminate/earlyReturn/lastSuccessfulTime%s%s", "", "");
    }
    return status;
}

static int get_state(Instance *in, void **state) { return CALL(in, GetFMUstate(in->c, state), GetFMUState(in->c, state)); }
static int set_state(Instance *in, void *state) { return CALL(in, SetFMUstate(in->c, state), SetFMUState(in->c, state)); }
static int free_state(Instance *in, void **state) { return CALL(in, FreeFMUstate(in->c, state), FreeFMUState(in->c, state)); }

static int serialized_size(Instance *in, void *state, size_t *size) {
    return CALL(in, SerializedFMUstateSize(in->c, state, size), SerializedFMUStateSize(in->c, state, size));
}

static int serialize(Instance *in, void *state, unsigned char *buffer, size_t size) {
    return CALL(in, SerializeFMUstate(in->c, state, (fmi2Byte *)buffer, size),
                SerializeFMUState(in->c, state, (fmi3Byte *)buffer, size));
}

static int deserialize(Instance *in, const unsigned char *buffer, size_t size, void **state) {
    return CALL(in, DeSerializeFMUstate(in->c, (const fmi2Byte *)buffer, size, state),
                DeserializeFMUState(in->c, (const fmi3Byte *)buffer, size, state));
}

static int enter_continuous(Instance *in) {
    return CALL(in, EnterContinuousTimeMode(in->c), EnterContinuousTimeMode(in->c));
}

static int set_time(Instance *in, double t) { return CALL(in, SetTime(in->c, t), SetTime(in->c, t)); }

static int get_states(Instance *in, double *x, size_t n) {
    return CALL(in, GetContinuousStates(in->c, x, n), GetContinuousStates(in->c, x, n));
}

static int set_states(Instance *in, const double *x, size_t n) {
    return CALL(in, SetContinuousStates(in->c, x, n), SetContinuousStates(in->c, x, n));
}

static int get_derivatives(Instance *in, double *dx, size_t n) {
    return CALL(in, GetDerivatives(in->c, dx, n), GetContinuousStateDerivatives(in->c, dx, n));
}

/* ---- expectations ---------------------------------------------------------------------------- */

static Log *current_log;

static void expect_ok(int status, const char *call, int line) {
    if (status != S_OK) fail(line, "%s returned status %s, expected OK", call, status == S_ERROR ? "Error" : "other");
}

/* Error status, at least one error message, and the message names `word` (when not NULL). */
static void expect_error(int status, const char *call, const char *word, int line) {
    if (status != S_ERROR) fail(line, "%s returned %s, expected Error", call, status == S_OK ? "OK" : "another status");
    if (current_log->errors == 0) fail(line, "%s gave no error message%s", call, "");
    else if (word && !strstr(current_log->last, word)) fail(line, "the message does not name %s: %s", word, current_log->last);
    current_log->expecting_error = 0;
}

#define OK(call) expect_ok((call), #call, __LINE__)
#define ERR(call, word) (current_log->expecting_error = 1, current_log->errors = 0, \
                         expect_error((call), #call, (word), __LINE__))

static int same_bits(const double *a, const double *b, size_t n) { return memcmp(a, b, n * sizeof(double)) == 0; }

/* ---- one run: set up, parameters, initialisation, 100 steps of varying size ------------------ */

static const unsigned OUTPUTS[N_OUT] = {vr_elevation, vr_pitch, vr_travel,
                                        vr_elevation_rate, vr_pitch_rate, vr_travel_rate};
static const double STEPS[4] = {1e-3, 2.5e-3, 4e-3, 7e-4};

static double run(Instance *in, int cycle, double out[N_OUT]) {
    double u0 = 0.0, t = 0.0;
    const double delta = 0.05 + 0.01 * (cycle % 7);
    OK(setup(in, 0.0));
    OK(set_real(in, vr_M_f, HELI_START_M_f * (1.0 + 0.01 * (cycle % 5))));
    OK(set_real(in, vr_b_e, 0.05 * (cycle % 3)));
    OK(set_real(in, vr_tau_m, cycle % 3 == 0 ? 0.05 : 0.0));
    OK(set_real(in, vr_step_size, HELI_START_step_size));
    OK(set_int(in, vr_model, cycle % 2 == 0 ? 1 : 0));
    OK(enter_init(in));
    { const unsigned vr = vr_u0; OK(get_reals(in, &vr, 1, &u0)); }
    OK(set_real(in, vr_V_f, u0 + delta));
    OK(set_real(in, vr_V_b, u0 - delta));
    OK(exit_init(in));
    for (int k = 0; k < N_STEPS; k++) {
        const double h = STEPS[(k + cycle) % 4];
        if (k == N_STEPS / 2) OK(set_real(in, vr_w_d, 0.1 * (cycle % 4)));
        OK(do_step(in, t, h));
        t += h;
    }
    OK(get_reals(in, OUTPUTS, N_OUT, out));
    for (int i = 0; i < N_OUT; i++) {
        if (!isfinite(out[i])) fail(__LINE__, "output %s is not finite%s", heli_variable_name(OUTPUTS[i]), "");
    }
    return t;
}

/* N_SNAP steps of 1 ms from t; the outputs afterwards. */
static void advance(Instance *in, double t, double out[N_OUT]) {
    for (int k = 0; k < N_SNAP; k++, t += 1e-3) OK(do_step(in, t, 1e-3));
    OK(get_reals(in, OUTPUTS, N_OUT, out));
}

/* get, serialise, deserialise, set: the continuation from the restored state is bitwise the same. */
static void snapshots(Instance *in, double t, int cycle) {
    void *state = NULL, *copy = NULL, *bad = NULL;
    size_t size = 0;
    unsigned char *buffer, *garbage;
    double first[N_OUT], again[N_OUT];
    OK(get_state(in, &state));
    OK(serialized_size(in, state, &size));
    buffer = (unsigned char *)malloc(size);
    garbage = (unsigned char *)malloc(size);
    if (!buffer || !garbage) exit(2);
    OK(serialize(in, state, buffer, size));
    OK(deserialize(in, buffer, size, &copy));
    advance(in, t, first);
    OK(set_state(in, copy));
    advance(in, t, again);
    if (!same_bits(first, again, N_OUT)) fail(__LINE__, "restored state does not continue bitwise%s%s", "", "");
    OK(set_state(in, state)); /* the unserialised snapshot too */
    advance(in, t, again);
    if (!same_bits(first, again, N_OUT)) fail(__LINE__, "GetFMUstate/SetFMUstate not bitwise%s%s", "", "");
    /* reuse of an existing snapshot: Get into it again */
    OK(get_state(in, &state));

    /* garbage bytes, a truncated buffer, a too small serialisation buffer */
    for (size_t i = 0; i < size; i++) garbage[i] = (unsigned char)((i * 131u + (unsigned)cycle * 17u) & 0xFFu);
    ERR(deserialize(in, garbage, size, &bad), "erialize");
    ERR(deserialize(in, buffer, size - 1, &bad), "erialize");
    memcpy(garbage, buffer, size);
    garbage[9] ^= 0x5A; /* right size and magic, wrong model */
    ERR(deserialize(in, garbage, size, &bad), "erialize");
    if (bad) fail(__LINE__, "a failed deserialisation returned a state%s%s", "", "");
    ERR(serialize(in, state, buffer, size / 2), "small");

    OK(free_state(in, &state));
    OK(free_state(in, &copy));
    if (state || copy) fail(__LINE__, "FreeFMUstate did not clear the pointer%s%s", "", "");
    free(buffer);
    free(garbage);
}

static void co_simulation_cycle(const Api *api, Log *log, int cycle) {
    Instance in;
    char name[64];
    double out[N_OUT], again[N_OUT], t;
    snprintf(name, sizeof(name), "stress-%d", cycle);
    if (!instantiate(&in, api, name, 0, api->token, log)) {
        fail(__LINE__, "instantiation of %s failed%s", name, "");
        return;
    }
    t = run(&in, cycle, out);
    snapshots(&in, t, cycle);
    { /* the time after the snapshot test, from the FMU */
        const unsigned vr = vr_time;
        OK(get_reals(&in, &vr, 1, &t));
    }

    /* error paths in Step Mode */
    ERR(set_real(&in, vr_V_f, NAN), "V_f");
    ERR(set_real(&in, vr_V_b, INFINITY), "V_b");
    ERR(set_real(&in, vr_M_f, HELI_START_M_f), "M_f");
    ERR(set_int(&in, vr_model, 0), "model");
    ERR(do_step(&in, t + 1.0, 1e-3), "currentCommunicationPoint");
    ERR(do_step(&in, t, -1e-3), "communicationStepSize");
    ERR(enter_init(&in), "Initialization");
    OK(do_step(&in, t, 1e-3)); /* still usable after rejected calls */

    /* reset: a second run equals the first bitwise */
    OK(terminate(&in));
    ERR(do_step(&in, t + 1e-3, 1e-3), "Terminated");
    OK(reset(&in));
    run(&in, cycle, again);
    if (!same_bits(out, again, N_OUT)) fail(__LINE__, "the run after reset differs from the first%s%s", "", "");

    /* bad parameters and out-of-order calls before initialisation */
    OK(reset(&in));
    ERR(set_real(&in, vr_M_f, -1.0), "M_f");
    ERR(set_real(&in, vr_tau_m, -1.0), "tau_m");
    ERR(set_real(&in, vr_L_a, NAN), "L_a");
    ERR(set_int(&in, vr_model, 7), "model");
    ERR(do_step(&in, 0.0, 1e-3), "DoStep");
    ERR(exit_init(&in), "ExitInitializationMode");
    OK(setup(&in, 0.0));
    OK(enter_init(&in));
    ERR(do_step(&in, 0.0, 1e-3), "DoStep");
    OK(exit_init(&in));
    OK(do_step(&in, 0.0, 1e-3));
    free_instance(&in);
}

static void model_exchange_cycle(const Api *api, Log *log, int cycle) {
    Instance in;
    double x[HELI_N_STATES], dx[HELI_N_STATES];
    char name[64];
    snprintf(name, sizeof(name), "me-%d", cycle);
    if (!instantiate(&in, api, name, 1, api->token, log)) {
        fail(__LINE__, "instantiation of %s failed%s", name, "");
        return;
    }
    OK(setup(&in, 0.0));
    OK(set_real(&in, vr_tau_m, cycle % 2 ? 0.05 : 0.0));
    OK(enter_init(&in));
    OK(set_real(&in, vr_V_f, 5.0));
    OK(exit_init(&in));
    ERR(do_step(&in, 0.0, 1e-3), "DoStep");
    OK(enter_continuous(&in));
    ERR(do_step(&in, 0.0, 1e-3), "DoStep");
    for (int k = 1; k <= 5; k++) { /* explicit Euler, just to drive the calls */
        OK(get_states(&in, x, HELI_N_STATES));
        OK(get_derivatives(&in, dx, HELI_N_STATES));
        for (int i = 0; i < HELI_N_STATES; i++) x[i] += 1e-3 * dx[i];
        OK(set_time(&in, k * 1e-3));
        OK(set_states(&in, x, HELI_N_STATES));
    }
    ERR(get_states(&in, x, HELI_N_STATES - 1), "continuous states");
    x[0] = NAN;
    ERR(set_states(&in, x, HELI_N_STATES), "finite");
    OK(terminate(&in));
    free_instance(&in);
}

/* The negative control: a snapshot whose pointer is dropped, so that nothing refers to it. */
static void lose_a_state(const Api *api, Log *log) {
    Instance in;
    void *state = NULL;
    if (!instantiate(&in, api, "leaky", 0, api->token, log)) return;
    OK(get_state(&in, &state));
    state = NULL;
    free_instance(&in);
}

int main(int argc, char **argv) {
    Api api;
    Log log;
    Instance in;
    int cycles = 200;
    memset(&api, 0, sizeof(api));
    memset(&log, 0, sizeof(log));
    current_log = &log;
    log.verbose = getenv("FMU_STRESS_VERBOSE") != NULL;
    if (argc < 4 || (strcmp(argv[1], "fmi2") != 0 && strcmp(argv[1], "fmi3") != 0)) {
        fprintf(stderr, "usage: %s fmi2|fmi3 <shared library> <GUID or instantiationToken> [cycles [leak]]\n",
                argv[0]);
        return 2;
    }
    api.version = argv[1][3] - '0';
    api.token = argv[3];
    if (argc > 4) cycles = atoi(argv[4]);
    if (strcmp(api.token, HELI_INSTANTIATION_TOKEN) != 0) {
        fail(__LINE__, "the model description's token %s is not the one of sources/variables.h (%s)", api.token,
             HELI_INSTANTIATION_TOKEN);
    }
    if (!load(&api, argv[2])) return 1;

    /* a wrong token and an empty name are refused, with a message */
    log.expecting_error = 1;
    log.errors = 0;
    if (instantiate(&in, &api, "wrong", 0, "{00000000-0000-0000-0000-000000000000}", &log)) {
        fail(__LINE__, "instantiation with a wrong token succeeded%s%s", "", "");
        free_instance(&in);
    }
    if (instantiate(&in, &api, "", 1, api.token, &log)) {
        fail(__LINE__, "instantiation with an empty name succeeded%s%s", "", "");
        free_instance(&in);
    }
    if (log.errors != 2) fail(__LINE__, "refused instantiations were not both logged%s%s", "", "");
    log.expecting_error = 0;

    for (int cycle = 0; cycle < cycles; cycle++) {
        co_simulation_cycle(&api, &log, cycle);
        model_exchange_cycle(&api, &log, cycle);
    }
    if (argc > 5 && strcmp(argv[5], "leak") == 0) lose_a_state(&api, &log);
    if (failures) {
        fprintf(stderr, "%d failure(s)\n", failures);
        return 1;
    }
    printf("fmu_stress %s: %d cycles OK\n", argv[1], cycles);
    return 0;
}
