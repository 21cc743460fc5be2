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
 * token. Each call must return exactly the expected status (Discard for a value out of range,
 * Error for the other bad ones, OK for the rest), each refusal must be logged (naming the
 * variable where there is one) and no OK call may log a refusal. Any deviation is printed and the
 * exit status is 1.
 *
 * With the extra argument `leak` it deliberately loses one instance and its FMU state at the end:
 * the negative control that shows the leak checkers really look.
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

#include "fmu_api.h"
#include "variables.h"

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

/* ---- log: counts refusal messages (Discard, Error), keeps the last one ---------------------- */

typedef struct {
    int expecting_error; /* a refusal's message is wanted now */
    int errors;          /* refusal messages since the last clear */
    char last[1024];
    int verbose;
} Log;

static void on_message(void *environment, int status, const char *message) {
    Log *log = (Log *)environment;
    if (log->verbose) fprintf(stderr, "[status %d] %s\n", status, message ? message : "(null)");
    if (status < S_DISCARD) return;
    log->errors++;
    snprintf(log->last, sizeof(log->last), "%s", message ? message : "");
    if (!log->expecting_error) fail(__LINE__, "unexpected error message: %s%s", log->last, "");
}


/* fmi3DoStep must report no event, no termination, no early return and the step's end time. */
static int step(Instance *in, double t, double h) {
    const int status = do_step(in, t, h);
    if (in->api->version == 3 && status == S_OK &&
        (in->event || in->terminate_now || in->early || in->last != t + h)) {
        fail(__LINE__, "fmi3DoStep: unexpected event/terminate/earlyReturn/lastSuccessfulTime%s%s", "", "");
    }
    return status;
}

/* ---- expectations ---------------------------------------------------------------------------- */

static Log *current_log;

static void expect_ok(int status, const char *call, int line) {
    if (status != S_OK) fail(line, "%s returned status %s, expected OK", call, status == S_ERROR ? "Error" : "other");
}

/* The status `wanted` (Error, or Discard for a value out of range), at least one message of a
 * refusal, and the message names `word` (when not NULL). */
static void expect_refusal(int status, int wanted, const char *call, const char *word, int line) {
    if (status != wanted) {
        fail(line, "%s returned %s, expected another refusal", call, status == S_OK ? "OK" : "another status");
    }
    if (current_log->errors == 0) fail(line, "%s gave no error message%s", call, "");
    else if (word && !strstr(current_log->last, word)) fail(line, "the message does not name %s: %s", word, current_log->last);
    current_log->expecting_error = 0;
}

#define OK(call) expect_ok((call), #call, __LINE__)
#define REFUSED(call, wanted, word) (current_log->expecting_error = 1, current_log->errors = 0, \
                                    expect_refusal((call), (wanted), #call, (word), __LINE__))
#define ERR(call, word) REFUSED(call, S_ERROR, word)
#define DISCARDED(call, word) REFUSED(call, S_DISCARD, word)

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
        OK(step(in, t, h));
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
    for (int k = 0; k < N_SNAP; k++, t += 1e-3) OK(step(in, t, 1e-3));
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
    DISCARDED(set_real(&in, vr_V_f, NAN), "V_f");
    DISCARDED(set_real(&in, vr_V_b, INFINITY), "V_b");
    ERR(set_real(&in, vr_M_f, HELI_START_M_f), "M_f");
    ERR(set_int(&in, vr_model, 0), "model");
    ERR(step(&in, t + 1.0, 1e-3), "currentCommunicationPoint");
    ERR(step(&in, t, -1e-3), "communicationStepSize");
    ERR(enter_init(&in), "Initialization");
    OK(step(&in, t, 1e-3)); /* still usable after rejected calls */

    /* reset: a second run equals the first bitwise */
    OK(terminate(&in));
    ERR(step(&in, t + 1e-3, 1e-3), "Terminated");
    OK(reset(&in));
    run(&in, cycle, again);
    if (!same_bits(out, again, N_OUT)) fail(__LINE__, "the run after reset differs from the first%s%s", "", "");

    /* bad parameters and out-of-order calls before initialisation */
    OK(reset(&in));
    DISCARDED(set_real(&in, vr_M_f, -1.0), "M_f");
    DISCARDED(set_real(&in, vr_tau_m, -1.0), "tau_m");
    DISCARDED(set_real(&in, vr_L_a, NAN), "L_a");
    DISCARDED(set_int(&in, vr_model, 7), "model");
    ERR(step(&in, 0.0, 1e-3), "DoStep");
    ERR(exit_init(&in), "ExitInitializationMode");
    OK(setup(&in, 0.0));
    OK(enter_init(&in));
    ERR(step(&in, 0.0, 1e-3), "DoStep");
    OK(exit_init(&in));
    OK(step(&in, 0.0, 1e-3));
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
    ERR(step(&in, 0.0, 1e-3), "DoStep");
    OK(enter_continuous(&in));
    ERR(step(&in, 0.0, 1e-3), "DoStep");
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

/* The negative control: an instance with a snapshot, both dropped, so that nothing refers to them
 * (FreeInstance frees the snapshots an instance still has, so a lost snapshot alone is no leak). */
static void lose_a_state(const Api *api, Log *log) {
    Instance in;
    void *state = NULL;
    if (!instantiate(&in, api, "leaky", 0, api->token, log)) return;
    OK(get_state(&in, &state));
    state = NULL;
    in.c = NULL;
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
