/*
 * One plant instance, independent of the FMI version (see plant.h).
 * Value references and start values come from variables.h, generated from variables.toml.
 */
#include "plant.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "variables.h"

/* the variable table and the model agree on the number of event indicators */
typedef char heli_event_indicator_count_check[HELI_N_EVENT_INDICATORS == HELI_NEVENTS ? 1 : -1];

static const char *mode_name(PlantMode mode) {
    switch (mode) {
        case MODE_INSTANTIATED: return "Instantiated";
        case MODE_INIT: return "Initialization Mode";
        case MODE_STEP: return "Step Mode";
        case MODE_EVENT: return "Event Mode";
        case MODE_CONTINUOUS: return "Continuous-Time Mode";
        case MODE_TERMINATED: return "Terminated";
        case MODE_ERROR: return "Error";
    }
    return "?";
}

void plant_log(const Plant *plant, PlantStatus status, const char *category, const char *format, ...) {
    char message[512];
    va_list args;
    if (!plant || !plant->log) return;
    if (status == PLANT_OK && !plant->debug_logging) return;
    va_start(args, format);
    vsnprintf(message, sizeof(message), format, args);
    va_end(args);
    plant->log(plant->environment, plant->name, status, category, message);
}

static PlantStatus fail(Plant *plant, const char *format, const char *a, const char *b) {
    plant_log(plant, PLANT_ERROR, "logStatusError", format, a, b);
    return PLANT_ERROR;
}

PlantStatus plant_check_mode(Plant *plant, const char *function, unsigned allowed) {
    if (plant->s.mode & allowed) return PLANT_OK;
    return fail(plant, "%s must not be called in %s.", function, mode_name(plant->s.mode));
}

PlantStatus plant_check_array(Plant *plant, const char *function, const char *argument,
                              const void *array, size_t n) {
    if (n == 0 || array) return PLANT_OK;
    return fail(plant, "%s: argument %s must not be NULL.", function, argument);
}

/* ---- defaults, reset, initial state ----------------------------------------------------- */

static void set_defaults(PlantState *s) {
    memset(s, 0, sizeof(*s));
    s->mode = MODE_INSTANTIATED;
    s->u[0] = HELI_START_V_f;
    s->u[1] = HELI_START_V_b;
    s->u[2] = HELI_START_w_d;
    s->u[3] = HELI_START_w_p;
    s->u[4] = HELI_START_w_t;
    s->p.g = HELI_START_g;
    s->p.K_t = HELI_START_K_t;
    s->p.M_f = HELI_START_M_f;
    s->p.M_b = HELI_START_M_b;
    s->p.M_w = HELI_START_M_w;
    s->p.L_a = HELI_START_L_a;
    s->p.L_h = HELI_START_L_h;
    s->p.L_w = HELI_START_L_w;
    s->p.V_max = HELI_START_V_max;
    s->p.tau_m = HELI_START_tau_m;
    s->p.b_e = HELI_START_b_e;
    s->p.b_p = HELI_START_b_p;
    s->p.b_t = HELI_START_b_t;
    s->p.eps_min = HELI_START_eps_min;
    s->p.eps_max = HELI_START_eps_max;
    s->p.rho_min = HELI_START_rho_min;
    s->p.rho_max = HELI_START_rho_max;
    s->p.restitution = HELI_START_restitution;
    s->p.model = HELI_START_model;
    s->x0[0] = HELI_START_eps0;
    s->x0[1] = HELI_START_rho0;
    s->x0[2] = HELI_START_lambda0;
    s->x0[3] = HELI_START_eps_dot0;
    s->x0[4] = HELI_START_rho_dot0;
    s->x0[5] = HELI_START_lambda_dot0;
    s->step_size = HELI_START_step_size;
}

/* x from the initial-state parameters; thrust states at steady state for the current inputs. */
static void apply_initial_state(PlantState *s) {
    for (int i = 0; i < 6; i++) s->x[i] = s->x0[i];
    s->x[6] = s->p.K_t * heli_saturate(s->u[0], s->p.V_max);
    s->x[7] = s->p.K_t * heli_saturate(s->u[1], s->p.V_max);
    s->contact[0] = s->contact[1] = HELI_FREE;
}

/* How close above a stop (rad) an axis counts as on it when an importer's event brings it there. */
#define CONTACT_TOLERANCE 1e-9

static const char *axis_name(int axis) { return axis == 0 ? "elevation" : "pitch"; }

static void log_stop_event(void *context, double t, int axis, const HeliStopEvent *e) {
    static const char *kinds[] = {"none", "bounce", "rest", "lift-off"};
    plant_log((const Plant *)context, PLANT_OK, "logEvents",
              "stop event at t = %.17g s: %s %s stop, %s, rate %.17g -> %.17g rad/s", t, axis_name(axis),
              e->stop < 0 ? "lower" : "upper", kinds[e->kind], e->rate_before, e->rate_after);
}

static int apply_stops(Plant *plant, double tol) {
    HeliStopEvent events[HELI_NAXES];
    PlantState *s = &plant->s;
    const int changed = heli_apply_stops(&s->p, s->contact, s->x, s->u, tol, events);
    for (int a = 0; a < HELI_NAXES; a++) {
        if (events[a].kind != HELI_NO_EVENT) log_stop_event(plant, s->time, a, &events[a]);
    }
    return changed;
}

/* The initial angles must lie within the stops; an axis starting on a stop rests there if pushed in. */
static PlantStatus check_initial_contact(Plant *plant) {
    PlantState *s = &plant->s;
    const struct { const char *name, *stop; double value, bound; int below; } checks[] = {
        {"eps0", "eps_min", s->x[0], s->p.eps_min, 1}, {"eps0", "eps_max", s->x[0], s->p.eps_max, 0},
        {"rho0", "rho_min", s->x[1], s->p.rho_min, 1}, {"rho0", "rho_max", s->x[1], s->p.rho_max, 0},
    };
    if (s->p.model == HELI_LINEAR) return PLANT_OK;
    for (size_t i = 0; i < sizeof(checks) / sizeof(checks[0]); i++) {
        const double past = checks[i].below ? checks[i].bound - checks[i].value : checks[i].value - checks[i].bound;
        if (past > 0.0) {
            plant_log(plant, PLANT_ERROR, "logStatusError",
                      "Parameter %s = %.17g is past the %s stop %s = %.17g: the angle must start within "
                      "the stops.", checks[i].name, checks[i].value, checks[i].below ? "lower" : "upper",
                      checks[i].stop, checks[i].bound);
            return PLANT_ERROR;
        }
    }
    apply_stops(plant, 0.0);
    return PLANT_OK;
}

Plant *plant_new(const char *instance_name, PlantInterface interface, PlantLogFunction *log,
                 void *environment, int debug_logging) {
    Plant *plant = (Plant *)calloc(1, sizeof(Plant));
    if (!plant) return NULL;
    snprintf(plant->name, sizeof(plant->name), "%s", instance_name ? instance_name : "");
    plant->interface = interface;
    plant->log = log;
    plant->environment = environment;
    plant->debug_logging = debug_logging;
    set_defaults(&plant->s);
    return plant;
}

void plant_free(Plant *plant) { free(plant); }

void plant_reset(Plant *plant) { set_defaults(&plant->s); }

PlantStatus plant_setup(Plant *plant, double start_time, int stop_time_defined, double stop_time) {
    if (!isfinite(start_time) || (stop_time_defined && !(isfinite(stop_time) && stop_time >= start_time))) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "Experiment set-up: startTime %.17g and stopTime %.17g must be finite, with "
                  "stopTime >= startTime.", start_time, stop_time);
        return PLANT_ERROR;
    }
    plant->s.start_time = start_time;
    plant->s.time = start_time;
    plant->s.stop_time_defined = stop_time_defined;
    plant->s.stop_time = stop_time;
    return PLANT_OK;
}

PlantStatus plant_enter_initialization(Plant *plant) {
    plant->s.mode = MODE_INIT;
    plant->s.time = plant->s.start_time;
    apply_initial_state(&plant->s);
    return PLANT_OK;
}

PlantStatus plant_exit_initialization(Plant *plant) {
    const char *rule = NULL;
    const char *bad = heli_check_params(&plant->s.p, &rule);
    PlantState *s = &plant->s;
    if (bad) return fail(plant, "Parameter %s is invalid: allowed is %s.", bad, rule);
    if (!(isfinite(s->step_size) && s->step_size > 0.0)) {
        return fail(plant, "Parameter %s is invalid: allowed is %s.", "step_size", "a finite number > 0");
    }
    apply_initial_state(s);
    if (check_initial_contact(plant) != PLANT_OK) return PLANT_ERROR;
    heli_linear_system(&s->p, s->F, s->G);
    s->cached_h = 0.0;
    s->mode = plant->interface == PLANT_CO_SIMULATION ? MODE_STEP : MODE_EVENT;
    return PLANT_OK;
}

/* ---- variables -------------------------------------------------------------------------- */

static double *parameter_slot(PlantState *s, unsigned vr) {
    switch (vr) {
        case vr_g: return &s->p.g;
        case vr_K_t: return &s->p.K_t;
        case vr_M_f: return &s->p.M_f;
        case vr_M_b: return &s->p.M_b;
        case vr_M_w: return &s->p.M_w;
        case vr_L_a: return &s->p.L_a;
        case vr_L_h: return &s->p.L_h;
        case vr_L_w: return &s->p.L_w;
        case vr_V_max: return &s->p.V_max;
        case vr_tau_m: return &s->p.tau_m;
        case vr_b_e: return &s->p.b_e;
        case vr_b_p: return &s->p.b_p;
        case vr_b_t: return &s->p.b_t;
        case vr_eps_min: return &s->p.eps_min;
        case vr_eps_max: return &s->p.eps_max;
        case vr_rho_min: return &s->p.rho_min;
        case vr_rho_max: return &s->p.rho_max;
        case vr_restitution: return &s->p.restitution;
        case vr_eps0: return &s->x0[0];
        case vr_rho0: return &s->x0[1];
        case vr_lambda0: return &s->x0[2];
        case vr_eps_dot0: return &s->x0[3];
        case vr_rho_dot0: return &s->x0[4];
        case vr_lambda_dot0: return &s->x0[5];
        case vr_step_size: return &s->step_size;
        default: return NULL;
    }
}

static int input_index(unsigned vr) {
    switch (vr) {
        case vr_V_f: return 0;
        case vr_V_b: return 1;
        case vr_w_d: return 2;
        case vr_w_p: return 3;
        case vr_w_t: return 4;
        default: return -1;
    }
}

PlantStatus plant_get_real(Plant *plant, unsigned vr, double *value) {
    PlantState *s = &plant->s;
    const double *slot = parameter_slot(s, vr);
    const int input = input_index(vr);
    double dx[HELI_NX], T_f, T_b;
    if (slot) {
        *value = *slot;
        return PLANT_OK;
    }
    if (input >= 0) {
        *value = s->u[input];
        return PLANT_OK;
    }
    switch (vr) {
        case vr_time: *value = s->time; return PLANT_OK;
        case vr_elevation: *value = s->x[0]; return PLANT_OK;
        case vr_pitch: *value = s->x[1]; return PLANT_OK;
        case vr_travel: *value = s->x[2]; return PLANT_OK;
        case vr_elevation_rate: *value = s->x[3]; return PLANT_OK;
        case vr_pitch_rate: *value = s->x[4]; return PLANT_OK;
        case vr_travel_rate: *value = s->x[5]; return PLANT_OK;
        case vr_V_f_applied: *value = heli_saturate(s->u[0], s->p.V_max); return PLANT_OK;
        case vr_V_b_applied: *value = heli_saturate(s->u[1], s->p.V_max); return PLANT_OK;
        case vr_thrust_f:
        case vr_thrust_b:
            heli_thrusts(&s->p, s->x, s->u, &T_f, &T_b);
            *value = vr == vr_thrust_f ? T_f : T_b;
            return PLANT_OK;
        case vr_elevation_accel:
        case vr_pitch_accel:
        case vr_travel_accel:
        case vr_der_thrust_f:
        case vr_der_thrust_b:
            heli_derivatives(&s->p, s->contact, s->x, s->u, dx);
            *value = dx[3 + (int)(vr - vr_elevation_accel)];
            return PLANT_OK;
        case vr_indicator_eps_min: case vr_indicator_eps_max: case vr_indicator_rho_min:
        case vr_indicator_rho_max: case vr_indicator_V_f_max: case vr_indicator_V_f_min:
        case vr_indicator_V_b_max: case vr_indicator_V_b_min: {
            double z[HELI_NEVENTS];
            heli_event_indicators(&s->p, s->contact, s->x, s->u, z);
            *value = z[vr - vr_indicator_eps_min];
            return PLANT_OK;
        }
        case vr_J_e: *value = heli_elevation_inertia(&s->p); return PLANT_OK;
        case vr_J_p: *value = heli_pitch_inertia(&s->p); return PLANT_OK;
        case vr_u0: *value = heli_hover_voltage(&s->p); return PLANT_OK;
        default: break;
    }
    plant_log(plant, PLANT_ERROR, "logStatusError", "Unknown value reference %u for a real variable.", vr);
    return PLANT_ERROR;
}

/* What a real parameter may be; NULL when any finite value is allowed. */
static const char *parameter_rule(unsigned vr, double value) {
    switch (vr) {
        case vr_K_t: case vr_M_f: case vr_M_b: case vr_M_w: case vr_L_a: case vr_L_h:
        case vr_L_w: case vr_V_max: case vr_step_size:
            return value > 0.0 ? NULL : "a finite number > 0";
        case vr_g: case vr_tau_m: case vr_b_e: case vr_b_p: case vr_b_t:
            return value >= 0.0 ? NULL : "a finite number >= 0";
        default:
            return NULL;
    }
}

PlantStatus plant_set_real(Plant *plant, unsigned vr, double value) {
    PlantState *s = &plant->s;
    double *slot = parameter_slot(s, vr);
    const int input = input_index(vr);
    const char *name = heli_variable_name(vr);
    if (input >= 0) {
        if (!isfinite(value)) {
            plant_log(plant, PLANT_ERROR, "logStatusError",
                      "Input %s = %g rejected: it must be a finite number.", name, value);
            return PLANT_ERROR;
        }
        if (s->mode & MODE_TERMINATED) return fail(plant, "Input %s cannot be set in %s.", name, "Terminated");
        s->u[input] = value;
        if (s->mode == MODE_INIT) apply_initial_state(s);
        return PLANT_OK;
    }
    if (slot) {
        const char *rule = isfinite(value) ? parameter_rule(vr, value) : "a finite number";
        if (!(s->mode & (MODE_INSTANTIATED | MODE_INIT))) {
            return fail(plant, "Parameter %s is fixed: it can only be set before the end of "
                        "initialization, not in %s.", name, mode_name(s->mode));
        }
        if (rule) {
            plant_log(plant, PLANT_ERROR, "logStatusError",
                      "Parameter %s = %g rejected: allowed is %s.", name, value, rule);
            return PLANT_ERROR;
        }
        *slot = value;
        if (s->mode == MODE_INIT) apply_initial_state(s);
        return PLANT_OK;
    }
    if (name) return fail(plant, "Variable %s cannot be set: it is %s.", name, "computed by the FMU");
    plant_log(plant, PLANT_ERROR, "logStatusError", "Unknown value reference %u for a real variable.", vr);
    return PLANT_ERROR;
}

PlantStatus plant_get_integer(Plant *plant, unsigned vr, int *value) {
    if (vr == vr_model) {
        *value = plant->s.p.model;
        return PLANT_OK;
    }
    plant_log(plant, PLANT_ERROR, "logStatusError", "Unknown value reference %u for an integer variable.", vr);
    return PLANT_ERROR;
}

PlantStatus plant_set_integer(Plant *plant, unsigned vr, int value) {
    if (vr != vr_model) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "Unknown value reference %u for an integer variable.", vr);
        return PLANT_ERROR;
    }
    if (!(plant->s.mode & (MODE_INSTANTIATED | MODE_INIT))) {
        return fail(plant, "Parameter %s is fixed: it can only be set before the end of "
                    "initialization, not in %s.", "model", mode_name(plant->s.mode));
    }
    if (value != HELI_LINEAR && value != HELI_NONLINEAR) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "Parameter model = %d rejected: allowed is 0 (linear) or 1 (nonlinear).", value);
        return PLANT_ERROR;
    }
    plant->s.p.model = value;
    return PLANT_OK;
}

/* ---- co-simulation ---------------------------------------------------------------------- */

static int all_finite(const double *v, int n) {
    for (int i = 0; i < n; i++) {
        if (!isfinite(v[i])) return 0;
    }
    return 1;
}

PlantStatus plant_do_step(Plant *plant, const char *function, double t, double h) {
    PlantState *s = &plant->s;
    const double tolerance = 1e-9 * (fabs(t) > 1.0 ? fabs(t) : 1.0);
    if (!(isfinite(h) && h > 0.0)) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: communicationStepSize = %g must be a finite number > 0.", function, h);
        return PLANT_ERROR;
    }
    if (!isfinite(t) || fabs(t - s->time) > tolerance) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: currentCommunicationPoint = %.17g does not match the FMU's time %.17g.",
                  function, t, s->time);
        return PLANT_ERROR;
    }
    plant->returned_early = 0;
    if (s->stop_time_defined && t + h > s->stop_time + tolerance) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: the step to %.17g goes past the stop time %.17g.", function, t + h, s->stop_time);
        return PLANT_ERROR;
    }
    if (s->p.model == HELI_LINEAR) {
        double z[HELI_NZ], next[HELI_NX];
        if (s->cached_h != h) {
            heli_linear_discretise(s->F, s->G, h, s->Phi, s->Gam);
            s->cached_h = h;
        }
        heli_linear_inputs(&s->p, s->u, z);
        for (int i = 0; i < HELI_NX; i++) {
            double sum = 0.0;
            for (int j = 0; j < HELI_NX; j++) sum += s->Phi[i][j] * s->x[j];
            for (int j = 0; j < HELI_NZ; j++) sum += s->Gam[i][j] * z[j];
            next[i] = sum;
        }
        memcpy(s->x, next, sizeof(next));
    } else {
        /* the fewest equal substeps no longer than step_size */
        const double ratio = h / s->step_size;
        const double steps = ceil(ratio - 1e-9 * ratio);
        const long n = steps < 1.0 ? 1 : (long)steps;
        const double dt = h / (double)n;
        double done = dt;
        apply_stops(plant, 0.0);  /* new inputs may lift an axis off its stop */
        for (long k = 0; k < n; k++) {
            const int events = heli_rk4_step_events(&s->p, s->contact, s->x, s->u, t + (double)k * dt, dt,
                                                    log_stop_event, plant,
                                                    plant->early_return_allowed ? &done : NULL);
            if (events < 0) {
                s->mode = MODE_ERROR;
                plant_log(plant, PLANT_ERROR, "logStatusError",
                          "%s: more than %d stop events within %.17g s after t = %.17g.", function,
                          HELI_MAX_EVENTS_PER_STEP, dt, t + (double)k * dt);
                return PLANT_ERROR;
            }
            if (events > 0 && plant->early_return_allowed && (done < dt || k + 1 < n)) {
                /* FMI 3 early return: the step ends at the event */
                s->time = t + (double)k * dt + done;
                plant->returned_early = 1;
                return PLANT_OK;
            }
        }
    }
    if (!all_finite(s->x, HELI_NX)) {
        s->mode = MODE_ERROR;
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: the state is no longer finite at t = %.17g (the simulation diverged).",
                  function, t + h);
        return PLANT_ERROR;
    }
    s->time = t + h;
    return PLANT_OK;
}

/* ---- model exchange --------------------------------------------------------------------- */

PlantStatus plant_set_time(Plant *plant, double t) {
    if (!isfinite(t)) {
        plant_log(plant, PLANT_ERROR, "logStatusError", "SetTime: time = %g must be finite.", t);
        return PLANT_ERROR;
    }
    plant->s.time = t;
    return PLANT_OK;
}

static PlantStatus check_count(Plant *plant, const char *what, size_t n) {
    if (n == HELI_NX) return PLANT_OK;
    plant_log(plant, PLANT_ERROR, "logStatusError", "%s: expected %d continuous states, got %zu.",
              what, HELI_NX, n);
    return PLANT_ERROR;
}

PlantStatus plant_set_states(Plant *plant, const double x[], size_t n) {
    if (check_count(plant, "SetContinuousStates", n) != PLANT_OK) return PLANT_ERROR;
    if (!all_finite(x, HELI_NX)) {
        plant_log(plant, PLANT_ERROR, "logStatusError", "SetContinuousStates: states must be finite.");
        return PLANT_ERROR;
    }
    memcpy(plant->s.x, x, sizeof(plant->s.x));
    return PLANT_OK;
}

PlantStatus plant_get_states(Plant *plant, double x[], size_t n) {
    if (check_count(plant, "GetContinuousStates", n) != PLANT_OK) return PLANT_ERROR;
    memcpy(x, plant->s.x, sizeof(plant->s.x));
    return PLANT_OK;
}

PlantStatus plant_get_derivatives(Plant *plant, double dx[], size_t n) {
    if (check_count(plant, "GetDerivatives", n) != PLANT_OK) return PLANT_ERROR;
    heli_derivatives(&plant->s.p, plant->s.contact, plant->s.x, plant->s.u, dx);
    return PLANT_OK;
}

PlantStatus plant_get_event_indicators(Plant *plant, double z[], size_t n) {
    if (n != HELI_NEVENTS) {
        plant_log(plant, PLANT_ERROR, "logStatusError", "GetEventIndicators: expected %d event indicators, "
                  "got %zu.", HELI_NEVENTS, n);
        return PLANT_ERROR;
    }
    heli_event_indicators(&plant->s.p, plant->s.contact, plant->s.x, plant->s.u, z);
    return PLANT_OK;
}

PlantStatus plant_update_discrete_states(Plant *plant, int *states_changed) {
    double before[HELI_NX];
    memcpy(before, plant->s.x, sizeof(before));
    /* an impact that leaves the axis resting may be followed at once by a lift-off: iterate */
    for (int i = 0; i < 4 && apply_stops(plant, CONTACT_TOLERANCE) > 0; i++) {
    }
    *states_changed = memcmp(before, plant->s.x, sizeof(before)) != 0;
    return PLANT_OK;
}

PlantStatus plant_get_nominals(Plant *plant, double nominals[], size_t n) {
    if (check_count(plant, "GetNominalsOfContinuousStates", n) != PLANT_OK) return PLANT_ERROR;
    for (int i = 0; i < HELI_NX; i++) nominals[i] = 1.0;
    return PLANT_OK;
}

/* ---- snapshots -------------------------------------------------------------------------- */

static const unsigned char MAGIC[8] = {'H', 'E', 'L', 'I', '3', 'D', 'O', 'F'};
enum { HEADER = 16 };

size_t plant_serialized_size(void) { return HEADER + sizeof(PlantState); }

void plant_serialize(const PlantState *state, unsigned char *buffer) {
    const unsigned int size = (unsigned int)sizeof(PlantState);
    memcpy(buffer, MAGIC, sizeof(MAGIC));
    memcpy(buffer + 8, HELI_TOKEN_HASH, 4);
    memcpy(buffer + 12, &size, sizeof(size));
    memcpy(buffer + HEADER, state, sizeof(PlantState));
}

PlantStatus plant_deserialize(Plant *plant, const char *function, const unsigned char *buffer, size_t size,
                              PlantState *state) {
    unsigned int stored = 0;
    if (size != plant_serialized_size()) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: %zu bytes are not a state of this FMU (a state has %zu bytes).", function, size,
                  plant_serialized_size());
        return PLANT_ERROR;
    }
    memcpy(&stored, buffer + 12, sizeof(stored));
    if (memcmp(buffer, MAGIC, sizeof(MAGIC)) != 0 || memcmp(buffer + 8, HELI_TOKEN_HASH, 4) != 0 ||
        stored != sizeof(PlantState)) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: the bytes are not a state of this FMU (not a Heli3DoF state, or one from another "
                  "version of its model).", function);
        return PLANT_ERROR;
    }
    memcpy(state, buffer + HEADER, sizeof(PlantState));
    return PLANT_OK;
}
