/*
 * Fuzzer of the Heli3DoF plant FMU's C API, run by tests/test_fmu_fuzz.py (natively, in batches of
 * cases, each batch a subprocess with a timeout) and by tests/test_fmu_memory.py (under valgrind
 * and against the ASan/UBSan build).
 *
 *   fmu_fuzz fmi2|fmi3 <shared library> <token> random <seed> <first case> <number of cases>
 *   fmu_fuzz fmi2|fmi3 <shared library> <token> corrupt
 *   fmu_fuzz fmi2|fmi3 <shared library> <token> pointers
 *
 * random: case k draws from its own generator, seeded with (seed, k), so any case re-runs alone
 * (first case k, one case). A case instantiates Co-Simulation or Model Exchange, in 7 of 8 cases runs a
 * legal start (set-up, parameters in range, initialisation), then 10 to 60 random calls: setters
 * with values from the whole double range (subnormals, huge, negative, NaN, infinities, random
 * bits, the range bounds and the next doubles beyond them), any call in any mode, steps of any
 * size from the FMU's time or elsewhere, snapshots got, set, freed, serialised, deserialised from
 * corrupted bytes, pointers that are freed, from another instance or random, and NULL arguments.
 * After every call it checks:
 *   - the status is OK, Warning, Discard or Error (never Fatal, never another number);
 *   - a refused call (Discard, Error) logged a message of its status, a refused setter's message
 *     about a value names the variable, and the instance's state is bitwise unchanged (after a
 *     divergence only the mode, which becomes Error, and the linear model's cached Phi, Gam);
 *   - an OK getter returned finite values; an OK initialisation has J_e, J_p > 0;
 *   - an OK doStep moved the time to exactly t + h, past the old time, left a finite state, and
 *     did not freeze it (unchanged bits although h times the derivative is not negligible), and,
 *     when it started with the nonlinear model's angles within their stops, ended so too (a free
 *     angle within the stops that exist, a resting one on its stop, to STOP_BAND);
 *   - a snapshot pointer this instance did not hand out is refused; a corrupted field outside its
 *     range is refused on deserialisation;
 *   - no call takes more than 10 s (FMU_FUZZ_HANG_SECONDS under the memory checkers).
 * corrupt: the regression cases of corrupted snapshot payloads (issue 10 item 5), each through
 *   deserialisation and through setFMUstate of a patched snapshot.
 * pointers: freed, foreign and random snapshot pointers (item 7), fmi2Instantiate with an unknown
 *   fmuType (item 6), and snapshots left to FreeInstance.
 * crash, hang: a segmentation fault and an endless wait, so that the harness shows it catches both.
 * Prints one line per refused regression case, a summary, and exits 1 on any deviation.
 *
 * It reads the FMU's own sources/ (-I): variables.h for value references and ranges, plant.h for
 * the layout of a snapshot.
 */
#define _POSIX_C_SOURCE 200809L

#include <float.h>
#include <math.h>
#include <signal.h>
#include <stddef.h>
#include <stdint.h>
#include <time.h>

#include "fmu_api.h"
#include "plant.h"
#include "variables.h"

enum { MAX_SNAPS = 6, MAX_FREED = 16 };
static double hang_seconds = 10.0; /* FMU_FUZZ_HANG_SECONDS overrides it (valgrind is ~50x slower) */

/* ---- failures and the log --------------------------------------------------------------------- */

static int failures = 0;
static long long current_case = -1;

static void fail(const char *what, const char *detail) {
    fprintf(stderr, "case %lld: %s%s%s\n", current_case, what, detail ? ": " : "", detail ? detail : "");
    if (++failures >= 25) {
        fprintf(stderr, "too many failures, giving up\n");
        exit(1);
    }
}

typedef struct {
    int count[5]; /* messages per status since the last clear */
    char last[1024];
    int verbose;
} Log;

static void on_message(void *environment, int status, const char *message) {
    Log *log = (Log *)environment;
    if (log->verbose) fprintf(stderr, "[status %d] %s\n", status, message ? message : "(null)");
    if (status >= 0 && status < 5) log->count[status]++;
    if (status >= S_DISCARD) snprintf(log->last, sizeof(log->last), "%s", message ? message : "");
}


static void clear(Log *log) {
    memset(log->count, 0, sizeof(log->count));
    log->last[0] = '\0';
}

/* ---- random numbers --------------------------------------------------------------------------- */

typedef struct {
    uint64_t s;
} Rng;

static uint64_t next(Rng *r) { /* splitmix64 */
    uint64_t z = (r->s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static double uniform(Rng *r) { return (double)(next(r) >> 11) * 0x1.0p-53; }
static int below(Rng *r, int n) { return (int)(next(r) % (uint64_t)n); }

/* Any double: special values, random bits, log-uniform over the whole range, or ordinary. */
static double any_double(Rng *r) {
    static const double special[] = {0.0, -0.0, NAN, INFINITY, -INFINITY, DBL_MAX, -DBL_MAX, DBL_MIN, 5e-324,
                                     -5e-324, 1e-310, 1e308, 1e17, 9.3e18, 1e20, -1.0, 1.0, 1e10, 1e-9};
    switch (below(r, 4)) {
        case 0: return special[below(r, (int)(sizeof(special) / sizeof(special[0])))];
        case 1: {
            const uint64_t bits = next(r);
            double d;
            memcpy(&d, &bits, sizeof(d));
            return d;
        }
        case 2: return (below(r, 2) ? -1.0 : 1.0) * pow(10.0, -324.0 + 632.0 * uniform(r));
        default: return -10.0 + 20.0 * uniform(r);
    }
}

/* A value for variable vr: half of the time in or just beyond its range (when it has one). */
static double value_for(Rng *r, unsigned vr) {
    double lo, hi;
    if (heli_variable_range(vr, &lo, &hi) && below(r, 2)) {
        switch (below(r, 6)) {
            case 0: return lo;
            case 1: return hi;
            case 2: return nextafter(lo, -INFINITY);
            case 3: return nextafter(hi, INFINITY);
            case 4: return lo + (hi - lo) * pow(uniform(r), 8.0);
            default: return lo + (hi - lo) * uniform(r);
        }
    }
    return any_double(r);
}

/* ---- the state behind the API (white box: the layout is plant.h's) ---------------------------- */

static int in_range(unsigned vr, double v) {
    double lo, hi;
    if (!heli_variable_range(vr, &lo, &hi)) return isfinite(v);
    if (vr == vr_tau_m && v > 0.0 && v < PLANT_TAU_M_SMALLEST) return 0;
    return isfinite(v) && v >= lo && v <= hi;
}

static double seconds(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* ---- one case ----------------------------------------------------------------------------------- */

typedef struct {
    Instance in, other;
    int have_other;
    void *probe;                 /* the driver's own snapshot, to look at the instance's state */
    void *snaps[MAX_SNAPS];      /* live snapshots of `in` */
    int n_snaps;
    void *freed[MAX_FREED];      /* pointers freed before */
    int n_freed;
    void *foreign;               /* a snapshot of `other` */
    unsigned char *buffer;       /* a valid serialised state */
    size_t size;
    Log *log;
    long calls, refused, ok, steps;
    long on_stop, early; /* OK steps ending with an axis on a stop, FMI 3 steps returning early */
    double slowest;
} Case;

static PlantState look(Case *k) {
    PlantState s;
    if (get_state(&k->in, &k->probe) != S_OK) fail("GetFMUstate of the probe failed", k->log->last);
    memcpy(&s, k->probe, sizeof(s));
    return s;
}

static int is_live(const Case *k, const void *p) {
    if (p && p == k->probe) return 1;
    for (int i = 0; i < k->n_snaps; i++) {
        if (k->snaps[i] == p) return 1;
    }
    return 0;
}

static void forget(Case *k, void *p) {
    for (int i = 0; i < k->n_snaps; i++) {
        if (k->snaps[i] == p) k->snaps[i] = k->snaps[--k->n_snaps];
    }
    if (k->n_freed < MAX_FREED) k->freed[k->n_freed++] = p;
}

/* A pointer that `in` did not hand out (or NULL when there is none to pick). */
static void *stranger(Case *k, Rng *r, unsigned char *stack) {
    switch (below(r, 4)) {
        case 0:
            if (k->n_freed) {
                void *p = k->freed[below(r, k->n_freed)];
                return is_live(k, p) ? NULL : p; /* the allocator may have reused it */
            }
            return stack;
        case 1: return k->have_other ? k->foreign : stack;
        case 2: return stack;
        default: {
            void *p = (void *)(uintptr_t)((next(r) | 1u) & ~(uint64_t)0 >> (below(r, 2) ? 16 : 40));
            return is_live(k, p) ? NULL : p;
        }
    }
}

/* The checks common to every call: status, message, time taken, unchanged state when refused. */
static void judge(Case *k, const char *call, int status, const PlantState *before, double started,
                  const char *variable) {
    const double took = seconds() - started;
    char detail[1200];
    k->calls++;
    if (took > k->slowest) k->slowest = took;
    if (took > hang_seconds) {
        snprintf(detail, sizeof(detail), "%s took %.1f s", call, took);
        fail("hang", detail);
    }
    if (status < S_OK || status > S_ERROR) {
        snprintf(detail, sizeof(detail), "%s returned status %d", call, status);
        fail("bad status", detail);
        return;
    }
    if (status == S_OK || status == S_WARNING) {
        k->ok++;
        return;
    }
    k->refused++;
    if (k->log->count[status] == 0) {
        snprintf(detail, sizeof(detail), "%s returned %d without a message of that status", call, status);
        fail("silent refusal", detail);
    }
    if (variable && !strstr(k->log->last, variable) && !strstr(k->log->last, "must not be called in")) {
        snprintf(detail, sizeof(detail), "%s: the message does not name %s: %s", call, variable, k->log->last);
        fail("vague message", detail);
    }
    if (before) {
        PlantState after = look(k), was = *before;
        if (strstr(k->log->last, "diverged")) { /* the mode, and the linear model's cache of Phi, Gam */
            if (after.mode != MODE_ERROR) fail("a diverged step did not enter the error mode", call);
            after.mode = was.mode;
            after.cached_h = was.cached_h;
            memcpy(after.Phi, was.Phi, sizeof(after.Phi));
            memcpy(after.Gam, was.Gam, sizeof(after.Gam));
        }
        if (memcmp(&after, &was, sizeof(after)) != 0) {
            snprintf(detail, sizeof(detail), "%s refused (status %d) but changed the instance: %s", call, status,
                     k->log->last);
            fail("refused call with an effect", detail);
        }
    }
}

static void check_finite(const char *what, const double *v, size_t n) {
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(v[i])) fail("OK with a non-finite value", what);
    }
}

static const unsigned REALS[] = {vr_time, vr_V_f, vr_V_b, vr_w_d, vr_w_p, vr_w_t, vr_elevation, vr_pitch, vr_travel,
                                 vr_elevation_rate, vr_pitch_rate, vr_travel_rate, vr_V_f_applied, vr_V_b_applied,
                                 vr_thrust_f, vr_thrust_b, vr_elevation_accel, vr_pitch_accel, vr_travel_accel,
                                 vr_der_thrust_f, vr_der_thrust_b, vr_J_e, vr_J_p, vr_u0};
enum { N_REALS = sizeof(REALS) / sizeof(REALS[0]) };

/* The derivative of the state [x, T_f, T_b] from the FMU's own locals; 0 when it cannot be read. */
static int derivative(Case *k, double dx[HELI_NX]) {
    static const unsigned vr[HELI_NX] = {vr_elevation_rate, vr_pitch_rate, vr_travel_rate, vr_elevation_accel,
                                         vr_pitch_accel, vr_travel_accel, vr_der_thrust_f, vr_der_thrust_b};
    if (get_reals(&k->in, vr, HELI_NX, dx) != S_OK) return 0;
    for (int i = 0; i < HELI_NX; i++) {
        if (!isfinite(dx[i])) return 0;
    }
    return 1;
}

/* How far (rad) an angle may lie from the band of its stops, or a resting one from its stop: an
 * axis resting on a stop creeps off it by up to about 1e-5 rad in long steps whose RK4 stages
 * see the free acceleration turn (the contact state holds over a substep, docs/plant-model.md),
 * far below a non-physical state such as the -6e10 rad of seed 4242 case 3318. */
#define STOP_BAND 1e-4

/* Whether the nonlinear model's angles keep to their stops in s: a free angle within the band
 * [lower, upper] of the stops that exist (within +-HELI_NO_STOP), an angle resting on a stop
 * within STOP_BAND of it. Else 0, with the axis in *axis. */
static int within_stops(const PlantState *s, int *axis) {
    const double lower[HELI_NAXES] = {s->p.eps_min, s->p.rho_min}, upper[HELI_NAXES] = {s->p.eps_max, s->p.rho_max};
    if (s->p.model != HELI_NONLINEAR) return 1;
    for (int a = 0; a < HELI_NAXES; a++) {
        const double angle = s->x[a];
        const int below_lower = lower[a] > -HELI_NO_STOP && angle < lower[a] - STOP_BAND;
        const int above_upper = upper[a] < HELI_NO_STOP && angle > upper[a] + STOP_BAND;
        const int off_its_stop = s->contact[a] != HELI_FREE &&
                                 fabs(angle - (s->contact[a] == HELI_ON_LOWER ? lower[a] : upper[a])) > STOP_BAND;
        *axis = a;
        if (below_lower || above_upper || off_its_stop) return 0;
    }
    return 1;
}

static void op_step(Case *k, Rng *r) {
    PlantState before = look(k), after;
    double dx[HELI_NX], t, h, started;
    int status, known, axis;
    const int kept_to_stops = within_stops(&before, &axis);
    known = before.mode == MODE_STEP && derivative(k, dx);
    switch (below(r, 5)) {
        case 0: h = any_double(r); break;
        case 1: h = pow(10.0, -7.0 + 8.0 * uniform(r)); break;
        default: h = 1e-4 + 0.05 * uniform(r); break;
    }
    switch (below(r, 8)) {
        case 0: t = any_double(r); break;
        case 1: t = before.time * (1.0 + (below(r, 2) ? 1e-10 : -1e-10)) + (below(r, 2) ? 1e-10 : -1e-10); break;
        default: t = before.time; break;
    }
    clear(k->log);
    started = seconds();
    status = do_step(&k->in, t, h);
    judge(k, "DoStep", status, &before, started, NULL);
    if (status != S_OK) return;
    k->steps++;
    after = look(k);
    if (after.contact[0] != HELI_FREE || after.contact[1] != HELI_FREE) k->on_stop++;
    if (k->in.api->version == 3 && k->in.early) { /* FMI 3 early return: at a stop event inside the step */
        if (after.time != k->in.last || !(after.time > before.time && after.time < t + h)) {
            char detail[200];
            snprintf(detail, sizeof(detail), "t = %.17g, h = %.17g, ended at %.17g, lastSuccessfulTime %.17g", t, h,
                     after.time, k->in.last);
            fail("an early return did not end at its lastSuccessfulTime inside the step", detail);
        }
        k->early++;
    } else if (after.time != t + h || !(after.time > before.time)) {
        fail("an OK step did not move the time to t + h", NULL);
    }
    check_finite("the state after an OK step", after.x, HELI_NX);
    if (kept_to_stops && !within_stops(&after, &axis)) { /* a step from angles within the stops keeps them */
        const double lower = axis ? after.p.rho_min : after.p.eps_min, upper = axis ? after.p.rho_max : after.p.eps_max;
        char detail[300];
        snprintf(detail, sizeof(detail), "%s = %.17g, contact %d, stops [%.17g, %.17g] after t = %.17g, h = %.17g",
                 axis ? "pitch" : "elevation", after.x[axis], after.contact[axis], lower, upper, t, h);
        fail("an OK step left the stops", detail);
    }
    if (known && memcmp(after.x, before.x, sizeof(after.x)) == 0) {
        for (int i = 0; i < HELI_NX; i++) {
            /* an angle resting on a stop is held there whatever its rate variable says (the
             * elevation_accel etc. the rates are compared with are the FMU's, zero on the stop) */
            if (i < HELI_NAXES && before.contact[i] != HELI_FREE) continue;
            if (fabs(h * dx[i]) > 1e-8 * fabs(before.x[i]) + 1e-300) {
                char detail[200];
                snprintf(detail, sizeof(detail), "state %d = %.17g, derivative %.17g, t = %.17g, h = %.17g", i,
                         before.x[i], dx[i], t, h);
                fail("an OK step froze the state", detail);
                break;
            }
        }
    }
}

/* A value reference: mostly an input, else any named variable, else any number near the table's. */
static unsigned any_vr(Rng *r) {
    static const unsigned inputs[] = {vr_V_f, vr_V_b, vr_w_d, vr_w_p, vr_w_t};
    unsigned vr;
    switch (below(r, 4)) {
        case 0: case 1: return inputs[below(r, 5)];
        case 2:
            do vr = (unsigned)below(r, HELI_MAX_VR + 1);
            while (!heli_variable_name(vr));
            return vr;
        default: return (unsigned)below(r, HELI_MAX_VR + 4);
    }
}

static void op_set_real(Case *k, Rng *r) {
    const unsigned vr = any_vr(r);
    const double value = value_for(r, vr);
    const PlantState before = look(k);
    const char *name = heli_variable_name(vr);
    double started;
    int status;
    clear(k->log);
    started = seconds();
    if (below(r, 4)) {
        status = set_real(&k->in, vr, value);
    } else { /* an input in range first, then vr: a refusal takes neither */
        const fmi2ValueReference r2[2] = {vr_w_d, vr};
        const fmi3ValueReference r3[2] = {vr_w_d, vr};
        const double v[2] = {0.5 * uniform(r), value};
        status = CALL(&k->in, SetReal(k->in.c, r2, 2, v), SetFloat64(k->in.c, r3, 2, v, 2));
    }
    judge(k, "SetReal", status, &before, started, name);
    if (status == S_OK && !in_range(vr, value)) fail("OK for a value outside the range", name);
    if (status == S_DISCARD && in_range(vr, value)) fail("Discard for a value in range", name);
}

static void op_get_reals(Case *k) {
    double values[N_REALS], started;
    int status;
    const PlantState before = look(k);
    clear(k->log);
    started = seconds();
    status = get_reals(&k->in, REALS, N_REALS, values);
    judge(k, "GetReal", status, &before, started, NULL);
    if (status == S_OK) check_finite("GetReal", values, N_REALS);
}

static void op_model_exchange(Case *k, Rng *r) {
    double x[HELI_NX], started;
    int status = S_OK, which = below(r, 6);
    const size_t n = below(r, 8) ? HELI_NX : (size_t)below(r, 12);
    const PlantState before = look(k);
    const char *call = "?";
    clear(k->log);
    started = seconds();
    switch (which) {
        case 0: call = "EnterContinuousTimeMode", status = enter_continuous(&k->in); break;
        case 1: call = "EnterEventMode", status = enter_event(&k->in); break;
        case 2: call = "SetTime", status = set_time(&k->in, below(r, 2) ? before.time + 1e-3 : any_double(r)); break;
        case 3:
            for (int i = 0; i < HELI_NX; i++) x[i] = below(r, 3) ? before.x[i] + 1e-3 * uniform(r) : any_double(r);
            call = "SetContinuousStates", status = set_states(&k->in, x, n);
            break;
        case 4: call = "GetContinuousStates", status = get_states(&k->in, x, n); break;
        default: call = "GetDerivatives", status = get_derivatives(&k->in, x, n); break;
    }
    judge(k, call, status, &before, started, NULL);
    if (status == S_OK && (which == 4 || which == 5)) check_finite(call, x, n < HELI_NX ? n : HELI_NX);
}

static void op_life_cycle(Case *k, Rng *r) {
    const PlantState before = look(k);
    const int which = below(r, 7);
    double started, out[3];
    int status = S_OK;
    const char *call = "?";
    static const unsigned derived[3] = {vr_J_e, vr_J_p, vr_u0};
    clear(k->log);
    started = seconds();
    switch (which) {
        case 0:
            call = "SetupExperiment";
            if (k->in.api->version == 2) {
                const double start = below(r, 2) ? 0.0 : any_double(r);
                status = k->in.api->f2.SetupExperiment(k->in.c, fmi2False, 0.0, start, below(r, 4) == 0,
                                                       below(r, 2) ? start + 10.0 : any_double(r));
            } else {
                k->in.start_time = below(r, 2) ? 0.0 : any_double(r);
            }
            break;
        case 1: call = "EnterInitializationMode", status = enter_init(&k->in); break;
        case 2: case 3: call = "ExitInitializationMode", status = exit_init(&k->in); break;
        case 4: call = "Terminate", status = terminate(&k->in); break;
        case 5: call = "Reset", status = reset(&k->in); break;
        default: {
            const fmi2Integer v = below(r, 3) ? below(r, 2) : (fmi2Integer)next(r);
            call = "SetInteger", status = set_int(&k->in, vr_model, v);
            judge(k, call, status, &before, started, "model");
            return;
        }
    }
    judge(k, call, status, which == 5 ? NULL : &before, started, NULL);
    if (status == S_OK && (which == 2 || which == 3)) {
        if (get_reals(&k->in, derived, 3, out) != S_OK || !(out[0] > 0.0 && out[1] > 0.0) || !isfinite(out[2])) {
            fail("an OK initialisation with J_e, J_p not > 0 or u0 not finite", NULL);
        }
    }
}

/* Set a field of a serialised state (its offset in PlantState) to a value; 1 when it must be refused. */
typedef struct {
    const char *name;
    size_t offset;
    int kind; /* 0: a ranged variable (vr), 1: a finite double, 2: the mode, 3: an int 0/1, 4: a contact state */
    unsigned vr;
} Field;

#define PARAM(member, vr) {#member, offsetof(PlantState, p.member), 0, vr}
static const Field FIELDS[] = {
    {"time", offsetof(PlantState, time), 1, 0}, {"start_time", offsetof(PlantState, start_time), 1, 0},
    {"x[0]", offsetof(PlantState, x), 1, 0}, {"x[4]", offsetof(PlantState, x) + 4 * sizeof(double), 1, 0},
    {"x[7]", offsetof(PlantState, x) + 7 * sizeof(double), 1, 0},
    {"V_f", offsetof(PlantState, u), 0, vr_V_f}, {"w_p", offsetof(PlantState, u) + 3 * sizeof(double), 0, vr_w_p},
    PARAM(g, vr_g), PARAM(K_t, vr_K_t), PARAM(M_f, vr_M_f), PARAM(M_b, vr_M_b), PARAM(M_w, vr_M_w),
    PARAM(L_a, vr_L_a), PARAM(L_h, vr_L_h), PARAM(L_w, vr_L_w), PARAM(V_max, vr_V_max), PARAM(tau_m, vr_tau_m),
    PARAM(b_e, vr_b_e), PARAM(b_p, vr_b_p), PARAM(b_t, vr_b_t),
    {"eps0", offsetof(PlantState, x0), 0, vr_eps0}, {"step_size", offsetof(PlantState, step_size), 0, vr_step_size},
    {"mode", offsetof(PlantState, mode), 2, 0}, {"model", offsetof(PlantState, p.model), 3, 0},
    {"stop_time_defined", offsetof(PlantState, stop_time_defined), 3, 0},
    PARAM(eps_min, vr_eps_min), PARAM(eps_max, vr_eps_max), PARAM(rho_min, vr_rho_min), PARAM(rho_max, vr_rho_max),
    PARAM(restitution, vr_restitution), {"rho0", offsetof(PlantState, x0) + sizeof(double), 0, vr_rho0},
    {"contact[0]", offsetof(PlantState, contact), 4, 0},
    {"contact[1]", offsetof(PlantState, contact) + sizeof(int), 4, 0},
};
enum { N_FIELDS = sizeof(FIELDS) / sizeof(FIELDS[0]) };

static int mode_allowed(int me, unsigned mode) {
    const unsigned allowed = MODE_INSTANTIATED | MODE_INIT | MODE_TERMINATED | MODE_ERROR |
                             (me ? MODE_EVENT | MODE_CONTINUOUS : MODE_STEP);
    return (mode & allowed) && !(mode & (mode - 1u));
}

static int patch(unsigned char *payload, const Field *f, int me, double value, int integer) {
    if (f->kind <= 1) {
        memcpy(payload + f->offset, &value, sizeof(value));
        return f->kind == 0 ? !in_range(f->vr, value) : !isfinite(value);
    }
    memcpy(payload + f->offset, &integer, sizeof(integer));
    if (f->kind == 4) return integer < HELI_ON_LOWER || integer > HELI_ON_UPPER; /* the contact states */
    return f->kind == 2 ? !mode_allowed(me, (unsigned)integer) : (integer != 0 && integer != 1);
}

static void op_snapshot(Case *k, Rng *r) {
    unsigned char stack[64];
    const PlantState before = look(k);
    double started;
    int status;
    void *p;
    char name[64];
    for (size_t i = 0; i < sizeof(stack); i++) stack[i] = (unsigned char)next(r);
    clear(k->log);
    switch (below(r, 7)) {
        case 0: /* get: new, or into a live one */
            p = (k->n_snaps && below(r, 2)) ? k->snaps[below(r, k->n_snaps)] : NULL;
            if (!p && k->n_snaps == MAX_SNAPS) return;
            started = seconds();
            status = get_state(&k->in, &p);
            judge(k, "GetFMUstate", status, &before, started, NULL);
            if (status == S_OK && !is_live(k, p)) k->snaps[k->n_snaps++] = p;
            return;
        case 1: /* set a live one */
            if (!k->n_snaps) return;
            started = seconds();
            status = set_state(&k->in, k->snaps[below(r, k->n_snaps)]);
            judge(k, "SetFMUstate", status, &before, started, NULL);
            if (status != S_OK) fail("a snapshot handed out was refused", k->log->last);
            return;
        case 2: { /* set, free, size or serialise a stranger */
            size_t size = 7;
            void *copy;
            const int which = below(r, 4);
            p = stranger(k, r, stack);
            if (!p) return;
            copy = p;
            started = seconds();
            if (which == 0) status = set_state(&k->in, p);
            else if (which == 1) status = free_state(&k->in, &copy);
            else if (which == 2) status = serialized_size(&k->in, p, &size);
            else status = serialize(&k->in, p, k->buffer, k->size);
            judge(k, "a snapshot call with a pointer not handed out", status, &before, started,
                  "not an FMU state of this instance");
            if (status != S_ERROR || copy != p || size != 7) fail("a stranger pointer was accepted", NULL);
            return;
        }
        case 3: /* free a live one */
            if (!k->n_snaps) return;
            p = k->snaps[below(r, k->n_snaps)];
            {
                void *q = p;
                started = seconds();
                status = free_state(&k->in, &q);
                judge(k, "FreeFMUstate", status, &before, started, NULL);
                if (status != S_OK || q) fail("FreeFMUstate of a live snapshot failed", k->log->last);
                forget(k, p);
            }
            return;
        case 4: /* serialise a live one (or the current state) as the buffer to corrupt later */
            p = k->n_snaps ? k->snaps[below(r, k->n_snaps)] : k->probe;
            started = seconds();
            status = serialize(&k->in, p, k->buffer, k->size);
            judge(k, "SerializeFMUstate", status, &before, started, NULL);
            if (status != S_OK) fail("serialising a live snapshot failed", k->log->last);
            return;
        default: { /* deserialise the buffer, corrupted */
            unsigned char *bytes = (unsigned char *)malloc(k->size);
            int must_refuse = 0;
            const char *field = NULL;
            if (!bytes) exit(2);
            memcpy(bytes, k->buffer, k->size);
            if (below(r, 2)) {
                const Field *f = &FIELDS[below(r, N_FIELDS)];
                const int integer = below(r, 2) ? (1 << below(r, 8)) : (int)next(r);
                must_refuse = patch(bytes + 16, f, !k->in.me ? 0 : 1, value_for(r, f->vr), integer);
                snprintf(name, sizeof(name), "%s", f->name);
                field = name;
            } else {
                const int flips = 1 + below(r, 8);
                for (int i = 0; i < flips; i++) bytes[below(r, (int)k->size)] ^= (unsigned char)(1u << below(r, 8));
            }
            p = (k->n_snaps && below(r, 3) == 0) ? k->snaps[below(r, k->n_snaps)] : NULL;
            if (!p && k->n_snaps == MAX_SNAPS) {
                free(bytes);
                return;
            }
            started = seconds();
            status = deserialize(&k->in, bytes, k->size, &p);
            judge(k, "DeSerializeFMUstate", status, &before, started, NULL);
            if (must_refuse && status == S_OK) fail("a corrupted field was accepted", field);
            if (status == S_OK) {
                if (!is_live(k, p)) k->snaps[k->n_snaps++] = p;
                if (below(r, 2)) { /* restore it: it passed the same checks */
                    const PlantState again = look(k);
                    clear(k->log);
                    started = seconds();
                    status = set_state(&k->in, p);
                    judge(k, "SetFMUstate (deserialised)", status, &again, started, NULL);
                    if (status != S_OK) fail("a deserialised snapshot was refused by SetFMUstate", k->log->last);
                }
            }
            free(bytes);
            return;
        }
    }
}

/* NULL where an array or a result pointer belongs (with a count > 0): refused, without effect. */
static void op_null(Case *k, Rng *r) {
    const PlantState before = look(k);
    const fmi2ValueReference vr2 = vr_V_f;
    const fmi3ValueReference vr3 = vr_V_f;
    double values[8] = {0};
    void *none = NULL;
    int status = S_OK;
    const char *call = "?";
    clear(k->log);
    switch (below(r, 6)) {
        case 0:
            call = "GetReal(NULL references)";
            status = CALL(&k->in, GetReal(k->in.c, NULL, 3, values), GetFloat64(k->in.c, NULL, 3, values, 3));
            break;
        case 1:
            call = "SetReal(NULL values)";
            status = CALL(&k->in, SetReal(k->in.c, &vr2, 1, NULL), SetFloat64(k->in.c, &vr3, 1, NULL, 1));
            break;
        case 2: call = "GetFMUstate(NULL)", status = get_state(&k->in, NULL); break;
        case 3: call = "SerializedFMUstateSize(NULL size)", status = serialized_size(&k->in, k->probe, NULL); break;
        case 4: call = "DeSerializeFMUstate(NULL bytes)", status = deserialize(&k->in, NULL, k->size, &none); break;
        default: call = "SetContinuousStates(NULL)", status = set_states(&k->in, NULL, HELI_NX); break;
    }
    judge(k, call, status, &before, seconds(), NULL);
    if (status != S_ERROR || none) fail("a NULL argument was not refused", call);
}

/* Random stops around the initial angles (0): each 0 to 1.5 rad away, sometimes exactly there (the
 * elevation or pitch starts on its lower stop) or out of reach (1000 rad), and a random restitution, so steps run into them. */
static void legal_stops(Case *k, Rng *r) {
    static const unsigned lower[2] = {vr_eps_min, vr_rho_min}, upper[2] = {vr_eps_max, vr_rho_max};
    for (int a = 0; a < 2; a++) {
        for (int side = 0; side < 2; side++) {
            const int kind = below(r, 8);
            const double away = kind == 0 && !side ? 0.0 : kind == 1 ? 1000.0 : 1.5 * pow(uniform(r), 2.0);
            clear(k->log);
            if (set_real(&k->in, side ? upper[a] : lower[a], side ? away : -away) != S_OK) {
                fail("a stop in range was refused", k->log->last);
            }
        }
    }
    if (set_real(&k->in, vr_restitution, 0.999 * uniform(r)) != S_OK) fail("a restitution in range was refused", k->log->last);
}

/* A legal start: set-up, parameters in range, initialisation (and continuous-time mode for ME). */
static void legal_start(Case *k, Rng *r) {
    static const unsigned params[] = {vr_M_f, vr_M_b, vr_M_w, vr_K_t, vr_L_a, vr_tau_m, vr_b_e, vr_step_size, vr_V_f,
                                      vr_V_b, vr_w_d};
    const int changes = below(r, 2) ? 0 : 1 + below(r, 4); /* half of them the nominal plant */
    if (setup(&k->in, 0.0) != S_OK) fail("SetupExperiment(0) failed", k->log->last);
    for (int i = 0; i < changes; i++) {
        const unsigned vr = params[below(r, (int)(sizeof(params) / sizeof(params[0])))];
        double lo = 0.0, hi = 1.0, v;
        heli_variable_range(vr, &lo, &hi);
        v = vr == vr_step_size ? 1e-4 + 1e-2 * uniform(r) : lo + (hi - lo) * pow(uniform(r), 6.0);
        if (vr == vr_tau_m && v < PLANT_TAU_M_SMALLEST) v = 0.0;
        clear(k->log);
        if (set_real(&k->in, vr, v) != S_OK) fail("a value in range was refused", k->log->last);
    }
    if (set_int(&k->in, vr_model, below(r, 2)) != S_OK) fail("model 0/1 refused", k->log->last);
    if (below(r, 2)) legal_stops(k, r);
    if (enter_init(&k->in) != S_OK) fail("EnterInitializationMode failed", k->log->last);
    if (!changes && (set_real(&k->in, vr_V_f, 4.0 + uniform(r)) != S_OK || set_real(&k->in, vr_V_b, 4.2) != S_OK)) {
        fail("a hover voltage was refused", k->log->last);
    }
    if (exit_init(&k->in) != S_OK) fail("a legal initialisation failed", k->log->last);
    if (k->in.me && enter_continuous(&k->in) != S_OK) fail("EnterContinuousTimeMode failed", k->log->last);
}

typedef struct {
    long long calls, refused, ok, steps, on_stop, early;
    double slowest;
} Stats;

static void run_case(const Api *api, Log *log, uint64_t seed, long long index, Stats *stats) {
    Case k;
    Rng r;
    char name[64];
    memset(&k, 0, sizeof(k));
    r.s = seed * 0x100000001B3ull ^ (uint64_t)index * 0x9E3779B97F4A7C15ull;
    next(&r);
    current_case = index;
    k.log = log;
    snprintf(name, sizeof(name), "fuzz-%lld", index);
    clear(log);
    if (!instantiate_early(&k.in, api, name, below(&r, 2), api->token, log, below(&r, 2))) {
        fail("instantiation failed", log->last);
        return;
    }
    if (below(&r, 4) == 0 && instantiate(&k.other, api, "other", k.in.me, api->token, log)) {
        k.have_other = 1;
        if (get_state(&k.other, &k.foreign) != S_OK) fail("GetFMUstate of the other instance failed", NULL);
    }
    if (get_state(&k.in, &k.probe) != S_OK || serialized_size(&k.in, k.probe, &k.size) != S_OK) {
        fail("the probe snapshot failed", log->last);
        return;
    }
    k.buffer = (unsigned char *)malloc(k.size);
    if (!k.buffer) exit(2);
    if (below(&r, 8)) legal_start(&k, &r);
    if (serialize(&k.in, k.probe, k.buffer, k.size) != S_OK) fail("serialising the probe failed", log->last);
    for (int n = 10 + below(&r, 51), i = 0; i < n; i++) {
        const int op = below(&r, 20); /* the interface's own calls 7 in 20, the other one's 1 in 20 */
        if (op < 7) k.in.me ? op_model_exchange(&k, &r) : op_step(&k, &r);
        else if (op < 8) k.in.me ? op_step(&k, &r) : op_model_exchange(&k, &r);
        else if (op < 12) op_set_real(&k, &r);
        else if (op < 13) op_get_reals(&k);
        else if (op < 14) op_life_cycle(&k, &r);
        else if (op < 19) op_snapshot(&k, &r);
        else if (below(&r, 4) == 0) op_null(&k, &r);
        else op_snapshot(&k, &r);
    }
    free(k.buffer);
    free_instance(&k.in); /* its remaining snapshots go with it */
    if (k.have_other) free_instance(&k.other);
    stats->calls += k.calls;
    stats->refused += k.refused;
    stats->ok += k.ok;
    stats->steps += k.steps;
    stats->on_stop += k.on_stop;
    stats->early += k.early;
    if (k.slowest > stats->slowest) stats->slowest = k.slowest;
}

/* ---- regression modes ---------------------------------------------------------------------------- */

typedef struct {
    const char *name, *word; /* what the message must name */
    size_t offset;
    int is_int;
    double value;
    int integer;
} Corruption;

#define CORRUPT_D(label, member, v, word) {label, word, offsetof(PlantState, member), 0, v, 0}
#define CORRUPT_I(label, member, v, word) {label, word, offsetof(PlantState, member), 1, 0.0, v}

static void corrupt_mode(const Api *api, Log *log) {
    const Corruption cases[] = {
        CORRUPT_I("model = 7", p.model, 7, "model"), CORRUPT_I("model = -1", p.model, -1, "model"),
        CORRUPT_D("step_size = 0", step_size, 0.0, "step_size"), CORRUPT_D("tau_m = -1", p.tau_m, -1.0, "tau_m"),
        CORRUPT_D("g = -1", p.g, -1.0, "g ="), CORRUPT_D("L_a = -1", p.L_a, -1.0, "L_a"),
        CORRUPT_D("V_max = -1", p.V_max, -1.0, "V_max"), CORRUPT_D("M_f = 0", p.M_f, 0.0, "M_f"),
        CORRUPT_D("K_t = 5e-324", p.K_t, 5e-324, "K_t"), CORRUPT_D("L_w = 1e300", p.L_w, 1e300, "L_w"),
        CORRUPT_D("w_p = 1e308", u[3], 1e308, "w_p"), CORRUPT_D("eps0 = nan", x0[0], NAN, "eps0"),
        CORRUPT_D("x[0] = nan", x[0], NAN, "continuous states"), CORRUPT_D("time = inf", time, INFINITY, "times"),
        CORRUPT_I("stop_time_defined = 2", stop_time_defined, 2, "times"), CORRUPT_I("mode = 0", mode, 0, "mode"),
        CORRUPT_I("mode = Step|Initialization", mode, MODE_STEP | MODE_INIT, "mode"),
        CORRUPT_I("mode = 1 << 20", mode, 1 << 20, "mode"),
    };
    for (int me = 0; me <= 1; me++) {
        for (size_t c = 0; c < sizeof(cases) / sizeof(cases[0]) + 1; c++) {
            const int last = c == sizeof(cases) / sizeof(cases[0]);
            const Corruption cross = {me ? "mode = Step (of Co-Simulation)" : "mode = Event (of Model Exchange)",
                                      "mode", offsetof(PlantState, mode), 1, 0.0, me ? MODE_STEP : MODE_EVENT};
            const Corruption *x = last ? &cross : &cases[c];
            Case k;
            void *snap = NULL, *copy = NULL;
            PlantState before;
            int s1, s2;
            memset(&k, 0, sizeof(k));
            k.log = log;
            current_case = (long long)c;
            if (!instantiate(&k.in, api, "corrupt", me, api->token, log)) {
                fail("instantiation failed", log->last);
                return;
            }
            if (setup(&k.in, 0.0) != S_OK || enter_init(&k.in) != S_OK || exit_init(&k.in) != S_OK) {
                fail("initialisation failed", log->last);
            }
            get_state(&k.in, &k.probe);
            serialized_size(&k.in, k.probe, &k.size);
            k.buffer = (unsigned char *)malloc(k.size);
            if (!k.buffer) exit(2);
            serialize(&k.in, k.probe, k.buffer, k.size);
            if (x->is_int) memcpy(k.buffer + 16 + x->offset, &x->integer, sizeof(int));
            else memcpy(k.buffer + 16 + x->offset, &x->value, sizeof(double));
            before = look(&k);
            clear(log);
            s1 = deserialize(&k.in, k.buffer, k.size, &copy);
            judge(&k, x->name, s1, &before, seconds(), x->word);
            /* the same bytes written into a snapshot in memory, then restored */
            get_state(&k.in, &snap);
            if (x->is_int) memcpy((unsigned char *)snap + x->offset, &x->integer, sizeof(int));
            else memcpy((unsigned char *)snap + x->offset, &x->value, sizeof(double));
            clear(log);
            s2 = set_state(&k.in, snap);
            judge(&k, x->name, s2, &before, seconds(), x->word);
            if (s1 != S_ERROR || s2 != S_ERROR || copy) fail("a corrupted snapshot was accepted", x->name);
            else printf("%s: refused %s (deserialize and set): %s\n", me ? "ME" : "CS", x->name, log->last);
            clear(log);
            if (reset(&k.in) != S_OK || setup(&k.in, 0.0) != S_OK || enter_init(&k.in) != S_OK ||
                exit_init(&k.in) != S_OK) {
                fail("the instance was not usable after the refusal", log->last);
            }
            free(k.buffer);
            free_instance(&k.in);
        }
    }
}

static void pointers_mode(const Api *api, Log *log) {
    Case k;
    void *state = NULL, *kept = NULL, *dangling, *foreign = NULL, *copy, *left[3] = {NULL, NULL, NULL};
    unsigned char stack[64];
    size_t size = 0;
    memset(&k, 0, sizeof(k));
    memset(stack, 0xAB, sizeof(stack));
    k.log = log;
    for (int me = 0; me <= 1; me++) {
        void *strangers[5];
        const char *what[5] = {"a freed pointer", "a pointer of another instance", "a pointer to other memory",
                               "the pointer 0x1", "a random address"};
        k.probe = state = kept = foreign = NULL;
        if (!instantiate(&k.in, api, "pointers", me, api->token, log) ||
            !instantiate(&k.other, api, "other", me, api->token, log)) {
            fail("instantiation failed", log->last);
            return;
        }
        get_state(&k.in, &state);
        get_state(&k.in, &kept);
        get_state(&k.other, &foreign);
        serialized_size(&k.in, kept, &k.size);
        k.buffer = (unsigned char *)malloc(k.size);
        if (!k.buffer) exit(2);
        serialize(&k.in, kept, k.buffer, k.size);
        look(&k); /* the probe first: a later allocation could reuse the freed address */
        dangling = state;
        free_state(&k.in, &state);
        strangers[0] = dangling;
        strangers[1] = foreign;
        strangers[2] = stack;
        strangers[3] = (void *)(uintptr_t)1;
        strangers[4] = (void *)(uintptr_t)0x7f3a5c1d2e40ull;
        for (int i = 0; i < 5; i++) {
            const PlantState before = look(&k);
            const int set = (clear(log), set_state(&k.in, strangers[i]));
            int freed, sized, serialised, got, restored;
            judge(&k, "SetFMUstate", set, &before, seconds(), "not an FMU state of this instance");
            copy = strangers[i];
            freed = (clear(log), free_state(&k.in, &copy));
            judge(&k, "FreeFMUstate", freed, &before, seconds(), "not an FMU state of this instance");
            sized = (clear(log), serialized_size(&k.in, strangers[i], &size));
            judge(&k, "SerializedFMUstateSize", sized, &before, seconds(), "not an FMU state of this instance");
            serialised = (clear(log), serialize(&k.in, strangers[i], k.buffer, k.size));
            judge(&k, "SerializeFMUstate", serialised, &before, seconds(), "not an FMU state of this instance");
            got = (clear(log), get_state(&k.in, &copy));
            judge(&k, "GetFMUstate", got, &before, seconds(), "not an FMU state of this instance");
            restored = (clear(log), deserialize(&k.in, k.buffer, k.size, &copy));
            judge(&k, "DeSerializeFMUstate", restored, &before, seconds(), "not an FMU state of this instance");
            if (set != S_ERROR || freed != S_ERROR || sized != S_ERROR || serialised != S_ERROR || got != S_ERROR ||
                restored != S_ERROR || copy != strangers[i]) {
                fail("a pointer not handed out was accepted", what[i]);
            } else {
                printf("%s: refused %s (set, free, size, serialize, get into, deserialize into)\n", me ? "ME" : "CS",
                       what[i]);
            }
        }
        /* the instance still works with its own snapshot */
        if (set_state(&k.in, kept) != S_OK) fail("its own snapshot was refused", log->last);
        /* snapshots left over go with FreeInstance (valgrind / LeakSanitizer check that) */
        for (int i = 0; i < 3; i++) get_state(&k.in, &left[i]);
        free(k.buffer);
        free_state(&k.other, &foreign);
        free_instance(&k.other);
        free_instance(&k.in);
        kept = NULL;
        left[0] = left[1] = left[2] = NULL;
        printf("%s: snapshots left to FreeInstance\n", me ? "ME" : "CS");
    }
    if (api->version == 2) { /* fmi2Instantiate with an fmuType that is neither ME nor CS */
        const int types[2] = {2, -1};
        for (int i = 0; i < 2; i++) {
            fmi2CallbackFunctions callbacks;
            fmi2Component c;
            memset(&callbacks, 0, sizeof(callbacks));
            callbacks.logger = logger2;
            callbacks.allocateMemory = allocate;
            callbacks.freeMemory = free;
            callbacks.componentEnvironment = log;
            clear(log);
            c = api->f2.Instantiate("bad-type", (fmi2Type)types[i], api->token, "", &callbacks, fmi2False, fmi2False);
            if (c || log->count[S_ERROR] == 0 || !strstr(log->last, "fmuType")) {
                fail("fmi2Instantiate accepted an unknown fmuType", log->last);
                if (c) api->f2.FreeInstance(c);
            } else {
                printf("refused fmuType = %d: %s\n", types[i], log->last);
            }
        }
    }
}

int main(int argc, char **argv) {
    Api api;
    Log log;
    const char *mode = argc > 4 ? argv[4] : "";
    memset(&api, 0, sizeof(api));
    memset(&log, 0, sizeof(log));
    log.verbose = getenv("FMU_FUZZ_VERBOSE") != NULL;
    if (getenv("FMU_FUZZ_HANG_SECONDS")) hang_seconds = atof(getenv("FMU_FUZZ_HANG_SECONDS"));
    if (argc < 5 || (strcmp(argv[1], "fmi2") != 0 && strcmp(argv[1], "fmi3") != 0) ||
        (strcmp(mode, "random") == 0 && argc != 8)) {
        fprintf(stderr, "usage: %s fmi2|fmi3 <shared library> <token> random <seed> <first case> <cases>\n"
                        "       %s fmi2|fmi3 <shared library> <token> corrupt|pointers|crash|hang\n", argv[0], argv[0]);
        return 2;
    }
    api.version = argv[1][3] - '0';
    api.token = argv[3];
    if (strcmp(api.token, HELI_INSTANTIATION_TOKEN) != 0) fail("the token is not the one of sources/variables.h", NULL);
    if (!load(&api, argv[2])) return 1;
    if (strcmp(mode, "random") == 0) {
        const uint64_t seed = strtoull(argv[5], NULL, 10);
        const long long first = atoll(argv[6]), n = atoll(argv[7]);
        Stats stats = {0, 0, 0, 0, 0, 0, 0.0};
        for (long long i = first; i < first + n; i++) run_case(&api, &log, seed, i, &stats);
        printf("fmu_fuzz %s: %lld cases from %lld (seed %llu): %lld calls, %lld OK (%lld steps, %lld on a "
               "stop, %lld early), %lld refused, slowest call %.3f s, %d failure(s)\n", argv[1], n, first,
               (unsigned long long)seed, stats.calls, stats.ok, stats.steps, stats.on_stop, stats.early,
               stats.refused, stats.slowest, failures);
    } else if (strcmp(mode, "corrupt") == 0) {
        corrupt_mode(&api, &log);
    } else if (strcmp(mode, "pointers") == 0) {
        pointers_mode(&api, &log);
    } else if (strcmp(mode, "crash") == 0) { /* self-tests of the harness that runs this driver */
        raise(SIGSEGV);
    } else if (strcmp(mode, "hang") == 0) {
        for (;;) {
            const struct timespec second = {1, 0};
            nanosleep(&second, NULL);
        }
    } else {
        fprintf(stderr, "unknown mode %s\n", mode);
        return 2;
    }
    if (failures) {
        fprintf(stderr, "%d failure(s)\n", failures);
        return 1;
    }
    return 0;
}
