/*
 * The FMI 2 and FMI 3 C API of the Heli3DoF plant FMU for the test drivers (fmu_stress.c,
 * fmu_fuzz.c): the functions resolved with dlsym from the FMU's binary, and one instance of either
 * version behind one set of calls. The driver defines on_message, which gets every message.
 */
#ifndef HELI_FMU_API_H
#define HELI_FMU_API_H

#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

/* the same numbers in fmi2Status and fmi3Status */
enum { S_OK = 0, S_WARNING = 1, S_DISCARD = 2, S_ERROR = 3, S_FATAL = 4 };

/* ---- the API of one FMI version, resolved with dlsym ----------------------------------------- */

#define FMI2_FUNCTIONS(X)                                                                         \
    X(fmi2, Instantiate) X(fmi2, FreeInstance) X(fmi2, SetupExperiment)                           \
    X(fmi2, EnterInitializationMode) X(fmi2, ExitInitializationMode) X(fmi2, Terminate)           \
    X(fmi2, Reset) X(fmi2, GetReal) X(fmi2, SetReal) X(fmi2, SetInteger) X(fmi2, DoStep)          \
    X(fmi2, GetFMUstate) X(fmi2, SetFMUstate) X(fmi2, FreeFMUstate) X(fmi2, SerializedFMUstateSize) \
    X(fmi2, SerializeFMUstate) X(fmi2, DeSerializeFMUstate) X(fmi2, EnterContinuousTimeMode)      \
    X(fmi2, SetTime) X(fmi2, GetContinuousStates) X(fmi2, SetContinuousStates)                    \
    X(fmi2, GetDerivatives) X(fmi2, EnterEventMode)

#define FMI3_FUNCTIONS(X)                                                                         \
    X(fmi3, InstantiateCoSimulation) X(fmi3, InstantiateModelExchange) X(fmi3, FreeInstance)      \
    X(fmi3, EnterInitializationMode) X(fmi3, ExitInitializationMode) X(fmi3, Terminate)           \
    X(fmi3, Reset) X(fmi3, GetFloat64) X(fmi3, SetFloat64) X(fmi3, SetInt32) X(fmi3, DoStep)      \
    X(fmi3, GetFMUState) X(fmi3, SetFMUState) X(fmi3, FreeFMUState) X(fmi3, SerializedFMUStateSize) \
    X(fmi3, SerializeFMUState) X(fmi3, DeserializeFMUState) X(fmi3, EnterContinuousTimeMode)      \
    X(fmi3, SetTime) X(fmi3, GetContinuousStates) X(fmi3, SetContinuousStates)                    \
    X(fmi3, GetContinuousStateDerivatives) X(fmi3, EnterEventMode)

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

/* Every message of the FMU goes to the driver's on_message, with the instance's `log` pointer. */
static void on_message(void *log, int status, const char *message);

static inline void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                           fmi2String message, ...) {
    (void)name;
    (void)category;
    on_message(env, (int)status, message);
}

static inline void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                           fmi3String message) {
    (void)category;
    on_message(env, (int)status, message);
}

static inline int resolve(void *lib, const char *name, void *target, size_t size) {
    void *symbol = dlsym(lib, name);
    if (!symbol) {
        fprintf(stderr, "fmu_api.h: symbol %s not found in the FMU binary\n", name);
        return 0;
    }
    memcpy(target, &symbol, size); /* object pointer to function pointer, without a cast warning */
    return 1;
}

#define RESOLVE2(prefix, name) ok &= resolve(lib, #prefix #name, &api->f2.name, sizeof(void *));
#define RESOLVE3(prefix, name) ok &= resolve(lib, #prefix #name, &api->f3.name, sizeof(void *));

static inline int load(Api *api, const char *path) {
    int ok = 1;
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "fmu_api.h: dlopen failed: %s\n", dlerror());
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
    void *log;
    fmi2CallbackFunctions callbacks;
    /* what the last fmi3DoStep returned through its pointers */
    fmi3Boolean event, terminate_now, early;
    fmi3Float64 last;
} Instance;

static inline void *allocate(size_t n, size_t size) { return calloc(n, size); }

/* early: FMI 3 Co-Simulation with earlyReturnAllowed (ignored otherwise). */
static inline int instantiate_early(Instance *in, const Api *api, const char *name, int me, const char *token,
                                    void *log, int early) {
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
        in->c = api->f3.InstantiateCoSimulation(name, token, NULL, fmi3False, fmi3False, fmi3False,
                                                early ? fmi3True : fmi3False, NULL, 0, log, logger3, NULL);
    }
    return in->c != NULL;
}

static inline int instantiate(Instance *in, const Api *api, const char *name, int me, const char *token, void *log) {
    return instantiate_early(in, api, name, me, token, log, 0);
}

static inline void free_instance(Instance *in) {
    if (in->api->version == 2) in->api->f2.FreeInstance(in->c);
    else in->api->f3.FreeInstance(in->c);
    in->c = NULL;
}

#define CALL(in, f2call, f3call) ((in)->api->version == 2 ? (int)(in)->api->f2.f2call : (int)(in)->api->f3.f3call)

static inline int setup(Instance *in, double start) {
    in->start_time = start;
    if (in->api->version == 2) return (int)in->api->f2.SetupExperiment(in->c, fmi2False, 0.0, start, fmi2False, 0.0);
    return S_OK; /* FMI 3 passes the start time to EnterInitializationMode */
}

static inline int enter_init(Instance *in) {
    return CALL(in, EnterInitializationMode(in->c),
                EnterInitializationMode(in->c, fmi3False, 0.0, in->start_time, fmi3False, 0.0));
}

static inline int exit_init(Instance *in) { return CALL(in, ExitInitializationMode(in->c), ExitInitializationMode(in->c)); }
static inline int terminate(Instance *in) { return CALL(in, Terminate(in->c), Terminate(in->c)); }
static inline int reset(Instance *in) { return CALL(in, Reset(in->c), Reset(in->c)); }

static inline int set_real(Instance *in, unsigned vr, double value) {
    const fmi2ValueReference r2 = vr;
    const fmi3ValueReference r3 = vr;
    return CALL(in, SetReal(in->c, &r2, 1, &value), SetFloat64(in->c, &r3, 1, &value, 1));
}

static inline int set_int(Instance *in, unsigned vr, int value) {
    const fmi2ValueReference r2 = vr;
    const fmi3ValueReference r3 = vr;
    const fmi2Integer v2 = value;
    const fmi3Int32 v3 = value;
    return CALL(in, SetInteger(in->c, &r2, 1, &v2), SetInt32(in->c, &r3, 1, &v3, 1));
}

static inline int get_reals(Instance *in, const unsigned *vr, size_t n, double *values) {
    fmi2ValueReference r2[32];
    fmi3ValueReference r3[32];
    for (size_t i = 0; i < n; i++) r2[i] = r3[i] = vr[i];
    return CALL(in, GetReal(in->c, r2, n, values), GetFloat64(in->c, r3, n, values, n));
}

static inline int do_step(Instance *in, double t, double h) {
    in->event = in->terminate_now = in->early = fmi3True;
    in->last = -1.0;
    return CALL(in, DoStep(in->c, t, h, fmi2False),
                DoStep(in->c, t, h, fmi3False, &in->event, &in->terminate_now, &in->early, &in->last));
}

static inline int get_state(Instance *in, void **state) { return CALL(in, GetFMUstate(in->c, state), GetFMUState(in->c, state)); }
static inline int set_state(Instance *in, void *state) { return CALL(in, SetFMUstate(in->c, state), SetFMUState(in->c, state)); }
static inline int free_state(Instance *in, void **state) { return CALL(in, FreeFMUstate(in->c, state), FreeFMUState(in->c, state)); }

static inline int serialized_size(Instance *in, void *state, size_t *size) {
    return CALL(in, SerializedFMUstateSize(in->c, state, size), SerializedFMUStateSize(in->c, state, size));
}

static inline int serialize(Instance *in, void *state, unsigned char *buffer, size_t size) {
    return CALL(in, SerializeFMUstate(in->c, state, (fmi2Byte *)buffer, size),
                SerializeFMUState(in->c, state, (fmi3Byte *)buffer, size));
}

static inline int deserialize(Instance *in, const unsigned char *buffer, size_t size, void **state) {
    return CALL(in, DeSerializeFMUstate(in->c, (const fmi2Byte *)buffer, size, state),
                DeserializeFMUState(in->c, (const fmi3Byte *)buffer, size, state));
}

static inline int enter_continuous(Instance *in) {
    return CALL(in, EnterContinuousTimeMode(in->c), EnterContinuousTimeMode(in->c));
}

static inline int enter_event(Instance *in) { return CALL(in, EnterEventMode(in->c), EnterEventMode(in->c)); }

static inline int set_time(Instance *in, double t) { return CALL(in, SetTime(in->c, t), SetTime(in->c, t)); }

static inline int get_states(Instance *in, double *x, size_t n) {
    return CALL(in, GetContinuousStates(in->c, x, n), GetContinuousStates(in->c, x, n));
}

static inline int set_states(Instance *in, const double *x, size_t n) {
    return CALL(in, SetContinuousStates(in->c, x, n), SetContinuousStates(in->c, x, n));
}

static inline int get_derivatives(Instance *in, double *dx, size_t n) {
    return CALL(in, GetDerivatives(in->c, dx, n), GetContinuousStateDerivatives(in->c, dx, n));
}

#endif
