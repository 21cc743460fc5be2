/*
 * Fuzzer of the controller FMU's C API (heli3dof export-controller), FMI 2.0 or 3.0, run by
 * tests/test_controller_fuzz.py in batches of cases, each batch a subprocess with a timeout:
 *
 *   ctl_fuzz fmi2|fmi3 <shared library> <token> <resource URI> random <seed> <first case> <number of cases>
 *
 * Case k draws from its own generator, seeded with (seed, k), so it re-runs alone (<k> 1). A case
 * instantiates, in 7 of 8 cases runs a legal start (set-up, parameters in range, initialisation),
 * then 10 to 60 random calls: setters of any variable with values from the whole double range (the
 * bounds and the next doubles beyond them, subnormals, huge, NaN, infinities, random bits), any
 * call in any mode, steps of any size from the FMU's time or elsewhere, snapshots got, set, freed,
 * serialised and deserialised from corrupted bytes, pointers it never handed out. After every call:
 *   - the status is OK, Warning, Discard or Error (never Fatal, never another number);
 *   - a refused call logged a message of its status and left the instance's state bitwise
 *     unchanged (after a divergence only the mode, which becomes Error);
 *   - an OK getter returned finite values; an OK setter took its values;
 *   - an OK doStep moved the time to exactly t + h, past the old time (no frozen state), and left
 *     a finite controller state, finite voltages within [-V_max, V_max];
 *   - no call takes more than 10 s.
 * It reads the FMU's own sources/ (-I): ctl.h and ctl_data.h give the variables, their ranges and
 * the layout of the state. Prints a summary and exits 1 on any deviation.
 */
#define _POSIX_C_SOURCE 200809L

#include <dlfcn.h>
#include <math.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "ctl.h"
#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

static const CtlVariable VARIABLES[CTL_NVARIABLES] = CTL_VARIABLE_TABLE;

/* the instance behind a component: ctl_fmi2.c's Fmi2Instance and ctl_fmi3.c's Fmi3Instance start
 * with the Ctl pointer */
typedef struct {
    Ctl *ctl;
} Peek;

#define FUNCTIONS2(X)                                                                                     \
    X(fmi2, Instantiate) X(fmi2, FreeInstance) X(fmi2, SetupExperiment) X(fmi2, EnterInitializationMode)  \
    X(fmi2, ExitInitializationMode) X(fmi2, Terminate) X(fmi2, Reset) X(fmi2, GetReal) X(fmi2, SetReal)   \
    X(fmi2, GetInteger) X(fmi2, SetInteger) X(fmi2, DoStep) X(fmi2, GetFMUstate) X(fmi2, SetFMUstate)     \
    X(fmi2, FreeFMUstate) X(fmi2, SerializedFMUstateSize) X(fmi2, SerializeFMUstate)                     \
    X(fmi2, DeSerializeFMUstate)
#define FUNCTIONS3(X)                                                                                     \
    X(fmi3, InstantiateCoSimulation) X(fmi3, FreeInstance) X(fmi3, EnterInitializationMode)              \
    X(fmi3, ExitInitializationMode) X(fmi3, Terminate) X(fmi3, Reset) X(fmi3, GetFloat64)                \
    X(fmi3, SetFloat64) X(fmi3, GetInt32) X(fmi3, SetInt32) X(fmi3, DoStep) X(fmi3, GetFMUState)          \
    X(fmi3, SetFMUState) X(fmi3, FreeFMUState) X(fmi3, SerializedFMUStateSize) X(fmi3, SerializeFMUState) \
    X(fmi3, DeserializeFMUState)
#define MEMBER(prefix, name) prefix##name##TYPE *prefix##name;
typedef struct {
    FUNCTIONS2(MEMBER)
    FUNCTIONS3(MEMBER)
} Api;

static Api api;
static int version = 2;
static int failures = 0, messages[5];
static long long current_case = -1;
static long calls = 0, ok_calls = 0, steps = 0, refused = 0;
static double slowest = 0.0;

static void fail(const char *what, const char *detail) {
    fprintf(stderr, "case %lld: %s%s%s\n", current_case, what, detail ? ": " : "", detail ? detail : "");
    if (++failures >= 25) {
        fprintf(stderr, "too many failures, giving up\n");
        exit(1);
    }
}

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env;
    (void)name;
    (void)category;
    (void)message;
    if ((int)status >= 0 && (int)status < 5) messages[status]++;
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env;
    (void)category;
    (void)message;
    if ((int)status >= 0 && (int)status < 5) messages[status]++;
}

static void *allocate(size_t n, size_t size) { return calloc(n, size); }

/* ---- one set of calls for both versions ----------------------------------------------------------- */

typedef void *Component;
typedef void *State;

static int set_reals_(Component c, const unsigned *vr, size_t n, const double *v) {
    return version == 2 ? (int)api.fmi2SetReal(c, vr, n, v) : (int)api.fmi3SetFloat64(c, vr, n, v, n);
}
static int get_reals_(Component c, const unsigned *vr, size_t n, double *v) {
    return version == 2 ? (int)api.fmi2GetReal(c, vr, n, v) : (int)api.fmi3GetFloat64(c, vr, n, v, n);
}
static int set_ints_(Component c, const unsigned *vr, size_t n, const int *v) {
    return version == 2 ? (int)api.fmi2SetInteger(c, vr, n, v) : (int)api.fmi3SetInt32(c, vr, n, v, n);
}
static int get_ints_(Component c, const unsigned *vr, size_t n, int *v) {
    return version == 2 ? (int)api.fmi2GetInteger(c, vr, n, v) : (int)api.fmi3GetInt32(c, vr, n, v, n);
}
static int do_step_(Component c, double t, double h) {
    fmi3Boolean event, terminate, early;
    fmi3Float64 last;
    return version == 2 ? (int)api.fmi2DoStep(c, t, h, fmi2True)
                        : (int)api.fmi3DoStep(c, t, h, fmi3True, &event, &terminate, &early, &last);
}
static int get_state_(Component c, State *s) {
    return version == 2 ? (int)api.fmi2GetFMUstate(c, s) : (int)api.fmi3GetFMUState(c, s);
}
static int set_state_(Component c, State s) {
    return version == 2 ? (int)api.fmi2SetFMUstate(c, s) : (int)api.fmi3SetFMUState(c, s);
}
static int free_state_(Component c, State *s) {
    return version == 2 ? (int)api.fmi2FreeFMUstate(c, s) : (int)api.fmi3FreeFMUState(c, s);
}
static int state_size_(Component c, State s, size_t *n) {
    return version == 2 ? (int)api.fmi2SerializedFMUstateSize(c, s, n) : (int)api.fmi3SerializedFMUStateSize(c, s, n);
}
static int serialize_(Component c, State s, unsigned char *b, size_t n) {
    return version == 2 ? (int)api.fmi2SerializeFMUstate(c, s, (fmi2Byte *)b, n)
                        : (int)api.fmi3SerializeFMUState(c, s, (fmi3Byte *)b, n);
}
static int deserialize_(Component c, const unsigned char *b, size_t n, State *s) {
    return version == 2 ? (int)api.fmi2DeSerializeFMUstate(c, (const fmi2Byte *)b, n, s)
                        : (int)api.fmi3DeserializeFMUState(c, (const fmi3Byte *)b, n, s);
}
/* FMI 2: SetupExperiment then EnterInitializationMode; FMI 3 gives the times to EnterInitializationMode */
static int setup_(Component c, int tolerance_defined, double start, int stop_defined, double stop) {
    if (version == 2) return (int)api.fmi2SetupExperiment(c, tolerance_defined, 1e-6, start, stop_defined, stop);
    return (int)api.fmi3EnterInitializationMode(c, tolerance_defined, 1e-6, start, stop_defined, stop);
}
static int enter_init_(Component c) {
    return version == 2 ? (int)api.fmi2EnterInitializationMode(c)
                        : (int)api.fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0);
}
static int exit_init_(Component c) {
    return version == 2 ? (int)api.fmi2ExitInitializationMode(c) : (int)api.fmi3ExitInitializationMode(c);
}
static int terminate_(Component c) { return version == 2 ? (int)api.fmi2Terminate(c) : (int)api.fmi3Terminate(c); }
static void reset_(Component c) {
    if (version == 2) api.fmi2Reset(c);
    else api.fmi3Reset(c);
}
static void free_instance_(Component c) {
    if (version == 2) api.fmi2FreeInstance(c);
    else api.fmi3FreeInstance(c);
}

static void on_alarm(int signal_number) {
    (void)signal_number;
    static const char text[] = "a call took more than 10 s (hang)\n";
    if (write(2, text, sizeof(text) - 1) < 0) _exit(3);
    _exit(3);
}

/* ---- random numbers ------------------------------------------------------------------------- */

static uint64_t rng_state;

static uint64_t next_u64(void) {
    uint64_t z = (rng_state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static int below(int n) { return (int)(next_u64() % (uint64_t)n); }
static double uniform(double lo, double hi) { return lo + (hi - lo) * ((double)(next_u64() >> 11) / 9007199254740992.0); }

/* A value for variable v from the whole double range, near its range, or inside it. */
static double any_value(const CtlVariable *v) {
    double x;
    uint64_t bits;
    switch (below(14)) {
        case 0: return v->min;
        case 1: return v->max;
        case 2: return nextafter(v->min, -INFINITY);
        case 3: return nextafter(v->max, INFINITY);
        case 4: return NAN;
        case 5: return below(2) ? INFINITY : -INFINITY;
        case 6: return below(2) ? 5e-324 : -2.2250738585072014e-308;
        case 7: return below(2) ? 1.7976931348623157e308 : -1e300;
        case 8:
            bits = next_u64();
            memcpy(&x, &bits, sizeof(x));
            return x;
        case 9: return 0.0;
        case 10: return v->start;
        default: return uniform(fmax(v->min, -1e3), fmin(v->max, 1e3));
    }
}

static const CtlVariable *any_variable(void) { return &VARIABLES[below(CTL_NVARIABLES)]; }

/* ---- the checks ------------------------------------------------------------------------------ */

static CtlState *state_of(Component c) { return &((Peek *)c)->ctl->s; }

typedef struct {
    CtlState before;
    struct timespec start;
} Call;

static void begin(Call *call, Component c) {
    memcpy(&call->before, state_of(c), sizeof(CtlState));
    memset(messages, 0, sizeof(messages));
    clock_gettime(CLOCK_MONOTONIC, &call->start);
    alarm(10);
}

/* Checks common to every call; returns the status. `diverged_ok`: a refused doStep may set the mode. */
static int end(Call *call, Component c, int status, const char *name, int diverged_ok) {
    struct timespec stop;
    char detail[256];
    double seconds;
    alarm(0);
    clock_gettime(CLOCK_MONOTONIC, &stop);
    seconds = (double)(stop.tv_sec - call->start.tv_sec) + 1e-9 * (double)(stop.tv_nsec - call->start.tv_nsec);
    if (seconds > slowest) slowest = seconds;
    calls++;
    if (status < 0 || status > 3) {
        snprintf(detail, sizeof(detail), "%s returned status %d", name, status);
        fail("bad status", detail);
        return status;
    }
    if (status == 0 || status == 1) {
        ok_calls++;
        return status;
    }
    refused++;
    if (messages[status] == 0) {
        snprintf(detail, sizeof(detail), "%s returned %d without a message of that status", name, status);
        fail("silent refusal", detail);
    }
    {
        CtlState after = *state_of(c);
        if (diverged_ok && after.mode == CTL_MODE_ERROR) after.mode = call->before.mode;
        if (memcmp(&after, &call->before, sizeof(CtlState)) != 0) {
            snprintf(detail, sizeof(detail), "%s returned %d but changed the instance's state", name, status);
            fail("refused call with an effect", detail);
        }
    }
    return status;
}

static int all_finite(const double *x, int n) {
    for (int i = 0; i < n; i++) {
        if (!isfinite(x[i])) return 0;
    }
    return 1;
}

/* ---- the calls --------------------------------------------------------------------------------- */

enum { MAX_SNAPS = 6 };

typedef struct {
    Component c;
    State snaps[MAX_SNAPS];
    unsigned char bytes[sizeof(CtlState) + 64];
    size_t nbytes;
    Component other;
} Fuzz;

static void set_reals(Fuzz *f) {
    unsigned vr[4];
    double values[4];
    const CtlVariable *vs[4];
    const size_t n = 1 + (size_t)below(4);
    Call call;
    int status;
    for (size_t i = 0; i < n; i++) {
        vs[i] = any_variable();
        vr[i] = below(40) ? vs[i]->vr : (unsigned)next_u64();
        values[i] = any_value(vs[i]);
    }
    begin(&call, f->c);
    status = end(&call, f->c, (int)set_reals_(f->c, vr, n, values), "SetReal", 0);
    if (status == 0) {
        for (size_t i = 0; i < n; i++) {
            double back = NAN;
            if (vs[i]->vr != vr[i] || vs[i]->role == CTL_INTEGER_PARAMETER) continue;
            if (get_reals_(f->c, &vr[i], 1, &back) == 0 && back != values[i] &&
                !(isnan(back) && isnan(values[i]))) {
                /* a later entry of the same call may have set it again */
                int again = 0;
                for (size_t j = i + 1; j < n; j++) again |= vr[j] == vr[i];
                if (!again) fail("an OK setter did not take its value", vs[i]->name);
            }
        }
    }
}

static void set_integers(Fuzz *f) {
    const CtlVariable *v = any_variable();
    unsigned vr = v->vr;
    const int values[] = {0, 1, -1, 2, 2147483647, (int)(-2147483647 - 1)};
    int value = values[below(6)];
    Call call;
    begin(&call, f->c);
    end(&call, f->c, (int)set_ints_(f->c, &vr, 1, &value), "SetInteger", 0);
}

static void get_reals(Fuzz *f) {
    unsigned vr[8];
    double values[8];
    const size_t n = 1 + (size_t)below(8);
    Call call;
    for (size_t i = 0; i < n; i++) vr[i] = below(30) ? any_variable()->vr : (unsigned)next_u64();
    begin(&call, f->c);
    if (end(&call, f->c, (int)get_reals_(f->c, vr, n, values), "GetReal", 0) == 0 && !all_finite(values, (int)n)) {
        fail("an OK getter returned a non-finite value", NULL);
    }
}

static void do_step(Fuzz *f) {
    const CtlState *s = state_of(f->c);
    const double Ts = s->p[CTL_P_TS], before = s->time;
    double t = below(10) ? s->time : any_value(&VARIABLES[0]);
    double h;
    Call call;
    switch (below(8)) {
        case 0: h = any_value(&VARIABLES[0]); break;
        case 1: h = Ts * uniform(0.0, 5.0); break;
        case 2: h = Ts * (double)(1 + below(10000)); break;
        default: h = Ts * (double)(1 + below(5)); break;
    }
    begin(&call, f->c);
    if (end(&call, f->c, (int)do_step_(f->c, t, h), "DoStep", 1) == 0) {
        char detail[200];
        steps++;
        if (!(s->time == t + h && s->time > before)) {
            snprintf(detail, sizeof(detail), "time %.17g after a step of %.17g from %.17g (was %.17g)", s->time, h,
                     t, before);
            fail("an OK doStep did not move the time to t + h", detail);
        }
        if (!all_finite(s->xg, CTL_NXG) || !all_finite(s->cmd, 2) || !all_finite(s->V, 2) ||
            fabs(s->V[0]) > s->p[CTL_P_V_MAX] || fabs(s->V[1]) > s->p[CTL_P_V_MAX]) {
            fail("an OK doStep left a non-finite state or a voltage beyond V_max", NULL);
        }
    }
}

static void snapshots(Fuzz *f) {
    const int i = below(MAX_SNAPS);
    Call call;
    size_t size = 0;
    switch (below(7)) {
        case 0:
            begin(&call, f->c);
            end(&call, f->c, (int)get_state_(f->c, &f->snaps[i]), "GetFMUstate", 0);
            break;
        case 1:
            begin(&call, f->c);
            end(&call, f->c, (int)set_state_(f->c, f->snaps[i]), "SetFMUstate", 0);
            break;
        case 2:
            begin(&call, f->c);
            end(&call, f->c, (int)free_state_(f->c, &f->snaps[i]), "FreeFMUstate", 0);
            break;
        case 3:  /* serialise */
            begin(&call, f->c);
            if (end(&call, f->c, (int)state_size_(f->c, f->snaps[i], &size), "size", 0) == 0 &&
                size <= sizeof(f->bytes)) {
                begin(&call, f->c);
                if (end(&call, f->c, (int)serialize_(f->c, f->snaps[i], f->bytes, size),
                        "SerializeFMUstate", 0) == 0) {
                    f->nbytes = size;
                }
            }
            break;
        case 4:  /* deserialise, corrupted or not */
            if (f->nbytes) {
                unsigned char copy[sizeof(f->bytes)];
                State target = below(2) ? NULL : f->snaps[i];
                memcpy(copy, f->bytes, f->nbytes);
                for (int k = below(3); k > 0; k--) {  /* a flipped bit, or a double of any value */
                    const size_t at = (size_t)below((int)f->nbytes);
                    if (below(2)) {
                        copy[at] ^= (unsigned char)(1u << below(8));
                    } else if (at + 8 <= f->nbytes) {
                        const double value = any_value(any_variable());
                        memcpy(copy + at, &value, sizeof(value));
                    }
                }
                size = below(8) ? f->nbytes : f->nbytes - 1;
                begin(&call, f->c);
                if (end(&call, f->c, (int)deserialize_(f->c, copy, size, &target),
                        "DeserializeFMUstate", 0) == 0) {
                    if (target != f->snaps[i]) {
                        if (f->snaps[i]) free_state_(f->c, &f->snaps[i]);
                        f->snaps[i] = target;
                    }
                }
            }
            break;
        case 5: {  /* a pointer this instance did not hand out */
            State foreign = NULL;
            if (get_state_(f->other, &foreign) == 0) {
                begin(&call, f->c);
                if (end(&call, f->c, (int)set_state_(f->c, foreign), "SetFMUstate(foreign)", 0) == 0) {
                    fail("a snapshot of another instance was accepted", NULL);
                }
                free_state_(f->other, &foreign);
            }
            break;
        }
        default: {
            State random_pointer = (State)(uintptr_t)(next_u64() | 1u);
            begin(&call, f->c);
            if (end(&call, f->c, (int)set_state_(f->c, random_pointer), "SetFMUstate(random)", 0) == 0) {
                fail("a random snapshot pointer was accepted", NULL);
            }
        }
    }
}

static void life_cycle(Fuzz *f) {
    Call call;
    begin(&call, f->c);
    switch (below(6)) {
        case 0:
            end(&call, f->c, setup_(f->c, below(2), below(4) ? 0.0 : any_value(&VARIABLES[0]), below(2),
                                    any_value(&VARIABLES[0])), "SetupExperiment", 0);
            break;
        case 1: end(&call, f->c, (int)enter_init_(f->c), "EnterInitializationMode", 0); break;
        case 2: end(&call, f->c, (int)exit_init_(f->c), "ExitInitializationMode", 0); break;
        case 3: end(&call, f->c, (int)terminate_(f->c), "Terminate", 0); break;
        case 4: alarm(0); reset_(f->c); break;  /* changes the state: no refusal check */
        default: {
            unsigned vr = any_variable()->vr;
            int value = 0;
            end(&call, f->c, (int)get_ints_(f->c, &vr, 1, &value), "GetInteger", 0);
        }
    }
}

static void legal_start(Fuzz *f) {
    if (version == 2) setup_(f->c, 0, 0.0, 0, 0.0);
    enter_init_(f->c);
    for (int k = below(4); k > 0; k--) {  /* parameters and inputs in range */
        const CtlVariable *v = any_variable();
        unsigned vr = v->vr;
        if (v->role == CTL_INTEGER_PARAMETER) {
            int value = below(2);
            set_ints_(f->c, &vr, 1, &value);
        } else if (v->role == CTL_INPUT || v->role == CTL_REAL_PARAMETER) {
            double value = v->role == CTL_REAL_PARAMETER && v->index == CTL_P_TS ? uniform(1e-4, 0.02)
                                                                                  : uniform(fmax(v->min, -10.0), fmin(v->max, 10.0));
            set_reals_(f->c, &vr, 1, &value);
        }
    }
    exit_init_(f->c);
}

static void one_case(const char *token, const char *resources, uint64_t seed, long long k) {
    fmi2CallbackFunctions callbacks = {logger, allocate, free, NULL, NULL};
    Fuzz f;
    current_case = k;
    rng_state = seed * 0x100000001B3ull ^ (uint64_t)k;
    memset(&f, 0, sizeof(f));
    if (version == 2) {
        f.c = api.fmi2Instantiate("fuzz", fmi2CoSimulation, token, resources, &callbacks, fmi2False, fmi2False);
        f.other = api.fmi2Instantiate("other", fmi2CoSimulation, token, resources, &callbacks, fmi2False, fmi2False);
    } else {  /* FMI 3 takes the folder as a path */
        const char *path = strncmp(resources, "file://", 7) == 0 ? resources + 7 : resources;
        f.c = api.fmi3InstantiateCoSimulation("fuzz", token, path, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0,
                                              NULL, logger3, NULL);
        f.other = api.fmi3InstantiateCoSimulation("other", token, path, fmi3False, fmi3False, fmi3False, fmi3False,
                                                  NULL, 0, NULL, logger3, NULL);
    }
    if (!f.c || !f.other) {
        fail("instantiation failed", NULL);
        return;
    }
    if (below(8)) legal_start(&f);
    for (int n = 10 + below(51); n > 0; n--) {
        switch (below(10)) {
            case 0: case 1: case 2: set_reals(&f); break;
            case 3: set_integers(&f); break;
            case 4: get_reals(&f); break;
            case 5: case 6: case 7: do_step(&f); break;
            case 8: snapshots(&f); break;
            default: life_cycle(&f);
        }
    }
    if (below(2)) {
        for (int i = 0; i < MAX_SNAPS; i++) free_state_(f.c, &f.snaps[i]);
    }
    free_instance_(f.c);  /* frees any snapshot left */
    free_instance_(f.other);
}

static int resolve(void *lib, const char *name, void *target) {
    void *symbol = dlsym(lib, name);
    if (!symbol) {
        fprintf(stderr, "no symbol %s\n", name);
        return 0;
    }
    memcpy(target, &symbol, sizeof(symbol));
    return 1;
}

#define RESOLVE(prefix, name) ok &= resolve(lib, #prefix #name, &api.prefix##name);

int main(int argc, char **argv) {
    void *lib;
    int ok = 1;
    if (argc != 9 || strcmp(argv[5], "random") != 0 || (strcmp(argv[1], "fmi2") != 0 && strcmp(argv[1], "fmi3") != 0)) {
        fprintf(stderr, "usage: ctl_fuzz fmi2|fmi3 <library> <token> <resource URI> random <seed> <first> <count>\n");
        return 2;
    }
    version = argv[1][3] - '0';
    lib = dlopen(argv[2], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen failed: %s\n", dlerror());
        return 2;
    }
    if (version == 2) {
        FUNCTIONS2(RESOLVE)
    } else {
        FUNCTIONS3(RESOLVE)
    }
    if (!ok) return 2;
    signal(SIGALRM, on_alarm);
    {
        const uint64_t seed = strtoull(argv[6], NULL, 10);
        const long long first = strtoll(argv[7], NULL, 10), count = strtoll(argv[8], NULL, 10);
        for (long long k = first; k < first + count; k++) one_case(argv[3], argv[4], seed, k);
    }
    printf("%ld calls, %ld OK (%ld steps), %ld refused, slowest call %.6f s\n", calls, ok_calls, steps, refused,
           slowest);
    return failures ? 1 : 0;
}
