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

/* The stops' discrete changes at time t on x and contact (the instance's or a step's copies). */
static int apply_stops(Plant *plant, double t, int contact[HELI_NAXES], double x[HELI_NX], double tol) {
    HeliStopEvent events[HELI_NAXES];
    const int changed = heli_apply_stops(&plant->s.p, contact, x, plant->s.u, tol, events);
    for (int a = 0; a < HELI_NAXES; a++) {
        if (events[a].kind != HELI_NO_EVENT) log_stop_event(plant, t, a, &events[a]);
    }
    return changed;
}

static PlantStatus check_state(Plant *plant, const char *where, const PlantState *s);
static PlantStatus check_relations(Plant *plant, const char *where, const PlantState *s);
static void refresh_derived(PlantState *s);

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
    if (check_state(plant, "Instantiate (the default values)", &plant->s) != PLANT_OK) {
        free(plant);
        return NULL;
    }
    return plant;
}

void plant_free(Plant *plant) {
    if (!plant) return;
    for (size_t i = 0; i < plant->n_snapshots; i++) free(plant->snapshots[i]);
    free(plant->snapshots);
    free(plant);
}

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
    PlantState *s = &plant->s;
    if (check_state(plant, "ExitInitializationMode", s) != PLANT_OK ||
        check_relations(plant, "ExitInitializationMode", s) != PLANT_OK) {
        return PLANT_ERROR;
    }
    apply_initial_state(s);
    apply_stops(plant, s->time, s->contact, s->x, 0.0);  /* an axis starting on a stop rests there if pushed in */
    refresh_derived(s);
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

/* ---- validation: the one path for every value that enters an instance ---------------------- */
/* Set values (setReal/setFloat64, setInteger/setInt32 in every mode), the defaults at
 * instantiation, the state at the end of initialisation, and restored or deserialised snapshots
 * all go through check_value / check_derived / check_state. The ranges are the table's min/max
 * (variables.toml, generated into variables.h and both model descriptions). */

static int all_finite(const double *v, int n) {
    for (int i = 0; i < n; i++) {
        if (!isfinite(v[i])) return 0;
    }
    return 1;
}

/* "where: the state's " or "" in front of a message about a value. */
static const char *prefix(char *buffer, size_t size, const char *where) {
    if (!where) return "";
    snprintf(buffer, size, "%s: the state's ", where);
    return buffer;
}

/* OK when `value` may be variable vr: finite and in the table's range; tau_m also 0 or at least
 * PLANT_TAU_M_SMALLEST. Else `refusal`, after a message of that status. `where` is NULL for a
 * set value, else the function checking a state. */
static PlantStatus check_value(Plant *plant, const char *where, unsigned vr, double value, PlantStatus refusal) {
    double lo = -HUGE_VAL, hi = HUGE_VAL;
    char buffer[160];
    const int ranged = heli_variable_range(vr, &lo, &hi);
    const char *name, *kind;
    if (isfinite(value) && value >= lo && value <= hi &&
        !(vr == vr_tau_m && value > 0.0 && value < PLANT_TAU_M_SMALLEST)) {
        return PLANT_OK;
    }
    name = heli_variable_name(vr);
    kind = input_index(vr) >= 0 ? (where ? "input" : "Input") : (where ? "parameter" : "Parameter");
    if (vr == vr_model) {
        plant_log(plant, refusal, "logStatusError", "%s%s model = %.17g is refused: allowed is 0 (linear) or "
                  "1 (nonlinear).", prefix(buffer, sizeof(buffer), where), kind, value);
    } else if (vr == vr_tau_m) {
        plant_log(plant, refusal, "logStatusError",
                  "%s%s %s = %.17g is refused: allowed is 0 (no motor lag) or a number in [%g, %g].",
                  prefix(buffer, sizeof(buffer), where), kind, name, value, PLANT_TAU_M_SMALLEST, hi);
    } else if (ranged) {
        plant_log(plant, refusal, "logStatusError",
                  "%s%s %s = %.17g is refused: allowed is a finite number in [%g, %g].",
                  prefix(buffer, sizeof(buffer), where), kind, name, value, lo, hi);
    } else {
        plant_log(plant, refusal, "logStatusError", "%s%s %s = %.17g is refused: it must be finite.",
                  prefix(buffer, sizeof(buffer), where), kind, name, value);
    }
    return refusal;
}

/* OK when the quantities derived from the parameters are usable: J_e, J_p finite and > 0, u0
 * finite; else `refusal`, after a message. */
static PlantStatus check_derived(Plant *plant, const char *where, const HeliParams *p, PlantStatus refusal) {
    char buffer[160];
    const double J_e = heli_elevation_inertia(p), J_p = heli_pitch_inertia(p), u0 = heli_hover_voltage(p);
    const char *name = NULL, *from = NULL, *rule = "a finite number > 0";
    double value = 0.0;
    if (!(isfinite(J_e) && J_e > 0.0)) {
        name = "J_e", from = "M_f, M_b, L_a, M_w, L_w", value = J_e;
    } else if (!(isfinite(J_p) && J_p > 0.0)) {
        name = "J_p", from = "M_f, M_b, L_h", value = J_p;
    } else if (!isfinite(u0)) {
        name = "u0", from = "M_f, M_b, M_w, L_a, L_w, g, K_t", value = u0, rule = "finite";
    }
    if (!name) return PLANT_OK;
    plant_log(plant, refusal, "logStatusError",
              "%s%s = %.17g (computed from %s) is refused: it must be %s.",
              where ? prefix(buffer, sizeof(buffer), where) : "The derived quantity ", name, value, from, rule);
    return refusal;
}

/* The rules between parameters, which a single set value cannot be held to (the importer may set
 * them in any order): checked at the end of initialisation and in a state after it. The stops in
 * order, the initial angles within them (nonlinear model), then heli_check_params. */
static PlantStatus check_relations(Plant *plant, const char *where, const PlantState *s) {
    char buffer[160];
    const struct { const char *name, *lower, *upper; double value, lo, hi; int order; } rules[] = {
        {"eps_min", "eps_min", "eps_max", s->p.eps_min, -HUGE_VAL, s->p.eps_max, 1},
        {"rho_min", "rho_min", "rho_max", s->p.rho_min, -HUGE_VAL, s->p.rho_max, 1},
        {"eps0", "eps_min", "eps_max", s->x0[0], s->p.eps_min, s->p.eps_max, 0},
        {"rho0", "rho_min", "rho_max", s->x0[1], s->p.rho_min, s->p.rho_max, 0},
    };
    const char *rule = NULL, *bad;
    for (size_t i = 0; i < sizeof(rules) / sizeof(rules[0]); i++) {
        const double v = rules[i].value;
        if (rules[i].order && !(v < rules[i].hi)) {
            plant_log(plant, PLANT_ERROR, "logStatusError",
                      "%sparameter %s = %.17g is refused: allowed is a number below %s = %.17g.",
                      prefix(buffer, sizeof(buffer), where), rules[i].name, v, rules[i].upper,
                      rules[i].hi);
            return PLANT_ERROR;
        }
        if (!rules[i].order && s->p.model != HELI_LINEAR && !(v >= rules[i].lo && v <= rules[i].hi)) {
            plant_log(plant, PLANT_ERROR, "logStatusError",
                      "%sparameter %s = %.17g is refused: allowed is a number in [%s, %s] = [%.17g, %.17g] "
                      "(the angle must start within the stops).", prefix(buffer, sizeof(buffer), where),
                      rules[i].name, v, rules[i].lower, rules[i].upper, rules[i].lo, rules[i].hi);
            return PLANT_ERROR;
        }
    }
    bad = heli_check_params(&s->p, &rule);
    if (bad) { /* a backstop: the ranges and the rules above refuse first */
        double value = NAN;
        for (unsigned vr = 0; vr <= HELI_MAX_VR; vr++) {
            const double *slot = parameter_slot((PlantState *)s, vr);
            if (slot && heli_variable_name(vr) && strcmp(heli_variable_name(vr), bad) == 0) value = *slot;
        }
        plant_log(plant, PLANT_ERROR, "logStatusError", "%sparameter %s = %.17g is refused: allowed is %s.",
                  prefix(buffer, sizeof(buffer), where), bad, value, rule);
        return PLANT_ERROR;
    }
    return PLANT_OK;
}

/* The contact states: each HELI_FREE or on a stop of its axis; on a stop only for the nonlinear
 * model, after initialisation, and on a stop that exists (within the "no stop" bounds). */
static PlantStatus check_contact(Plant *plant, const char *where, const PlantState *s) {
    for (int a = 0; a < HELI_NAXES; a++) {
        const int c = s->contact[a];
        const double stop = a == 0 ? (c < 0 ? s->p.eps_min : s->p.eps_max) : (c < 0 ? s->p.rho_min : s->p.rho_max);
        if (c == HELI_FREE) continue;
        if ((c != HELI_ON_LOWER && c != HELI_ON_UPPER) || s->p.model == HELI_LINEAR ||
            (s->mode & (MODE_INSTANTIATED | MODE_INIT)) || !(fabs(stop) < HELI_NO_STOP)) {
            plant_log(plant, PLANT_ERROR, "logStatusError",
                      "%s: the state's %s contact state %d is refused: allowed is %d (free), or %d / %d (on the "
                      "lower / upper stop) for the nonlinear model after initialisation, on a stop within "
                      "+-%g rad.", where, axis_name(a), c, HELI_FREE, HELI_ON_LOWER, HELI_ON_UPPER, HELI_NO_STOP);
            return PLANT_ERROR;
        }
    }
    return PLANT_OK;
}

static const char *interface_name(PlantInterface interface) {
    return interface == PLANT_CO_SIMULATION ? "Co-Simulation" : "Model Exchange";
}

/* The whole state: mode (a whitelist, by interface), every input and parameter, the derived
 * quantities, the times and the continuous state. The cached matrices are not trusted: callers
 * recompute them (refresh_derived). */
static PlantStatus check_state(Plant *plant, const char *where, const PlantState *s) {
    const unsigned mode = (unsigned)s->mode;
    const unsigned allowed = MODE_INSTANTIATED | MODE_INIT | MODE_TERMINATED | MODE_ERROR |
                             (plant->interface == PLANT_CO_SIMULATION ? MODE_STEP : MODE_EVENT | MODE_CONTINUOUS);
    if (!(mode & allowed) || (mode & (mode - 1u))) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: the state's mode %u is not a mode of a %s instance.", where, mode,
                  interface_name(plant->interface));
        return PLANT_ERROR;
    }
    for (unsigned vr = 0; vr <= HELI_MAX_VR; vr++) {
        const double *slot = parameter_slot((PlantState *)s, vr);
        const int input = input_index(vr);
        if (slot && check_value(plant, where, vr, *slot, PLANT_ERROR) != PLANT_OK) return PLANT_ERROR;
        if (input >= 0 && check_value(plant, where, vr, s->u[input], PLANT_ERROR) != PLANT_OK) return PLANT_ERROR;
    }
    if (check_value(plant, where, vr_model, (double)s->p.model, PLANT_ERROR) != PLANT_OK) return PLANT_ERROR;
    if (!(mode & (MODE_INSTANTIATED | MODE_INIT)) && check_relations(plant, where, s) != PLANT_OK) {
        return PLANT_ERROR;
    }
    if (check_contact(plant, where, s) != PLANT_OK) return PLANT_ERROR;
    if (check_derived(plant, where, &s->p, PLANT_ERROR) != PLANT_OK) return PLANT_ERROR;
    if (!isfinite(s->time) || !isfinite(s->start_time) || (s->stop_time_defined != 0 && s->stop_time_defined != 1) ||
        (s->stop_time_defined && !(isfinite(s->stop_time) && s->stop_time >= s->start_time))) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: the state's times are invalid (time %.17g, start %.17g, stop %.17g, stop defined %d): "
                  "allowed are finite times with stop >= start.", where, s->time, s->start_time, s->stop_time,
                  s->stop_time_defined);
        return PLANT_ERROR;
    }
    if (!all_finite(s->x, HELI_NX)) {
        plant_log(plant, PLANT_ERROR, "logStatusError", "%s: the state's continuous states must be finite.", where);
        return PLANT_ERROR;
    }
    return PLANT_OK;
}

/* |K_t V_max| (N): the thrust a rotor's lag state tends to at the largest voltage. */
static double lag_limit(const HeliParams *p) { return fabs(p->K_t * p->V_max); }

/* The linear model's matrices and the bound of the fastest rate from the (validated)
 * parameters; the step cache emptied. */
static void refresh_derived(PlantState *s) {
    const double thrust = lag_limit(&s->p);
    heli_linear_system(&s->p, s->F, s->G);
    s->cached_h = 0.0;
    s->rate_bound = heli_fastest_rate_for(&s->p, thrust + thrust, 0.0);
}

/* The rate (1/s) that may shorten the RK4 substeps below step_size: heli_fastest_rate at the
 * state, or 0 when the parameter set's bound settles that it cannot (the bound and the angles'
 * rates allow step_size and the lag states are within |K_t V_max|: heli_fastest_rate is then
 * no larger, so the verdict is the same, and it is computed only when the plant may be stiff). */
static double limiting_rate(const PlantState *s) {
    const double limit = lag_limit(&s->p);
    const int calm = s->rate_bound * s->step_size <= HELI_RK4_STABLE &&
                     fmax(fabs(s->x[3]), fabs(s->x[4])) * s->step_size <= HELI_RK4_STABLE &&
                     (!(s->p.tau_m > 0.0) || (fabs(s->x[6]) <= limit && fabs(s->x[7]) <= limit));
    return calm ? 0.0 : heli_fastest_rate(&s->p, s->x, s->u);
}

/* Discard for Model Exchange (the importer may retry with a smaller step), else Error. */
static PlantStatus numerical_failure(const Plant *plant) {
    return plant->interface == PLANT_MODEL_EXCHANGE ? PLANT_DISCARD : PLANT_ERROR;
}

/* OK when the n values computed at the current state are finite, else numerical_failure after a
 * message naming the first non-finite one (what, index). */
static PlantStatus non_finite(Plant *plant, const char *function, const char *what, const double *v, int n) {
    for (int i = 0; i < n; i++) {
        if (!isfinite(v[i])) {
            plant_log(plant, numerical_failure(plant), "logStatusWarning",
                      "%s: the %s %d is %g at t = %.17g (the state is too large); a smaller integration step may "
                      "avoid it.", function, what, i, v[i], plant->s.time);
            return numerical_failure(plant);
        }
    }
    return PLANT_OK;
}

/* ---- variables -------------------------------------------------------------------------- */

static PlantStatus compute_real(const PlantState *s, unsigned vr, double *value) {
    const double *slot = parameter_slot((PlantState *)s, vr);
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
    return PLANT_ERROR;
}

PlantStatus plant_get_real(Plant *plant, unsigned vr, double *value) {
    double v = 0.0;
    if (compute_real(&plant->s, vr, &v) != PLANT_OK) {
        plant_log(plant, PLANT_ERROR, "logStatusError", "Unknown value reference %u for a real variable.", vr);
        return PLANT_ERROR;
    }
    if (!isfinite(v)) { /* only a computed quantity of a huge (but finite) state can get here */
        plant_log(plant, numerical_failure(plant), "logStatusError",
                  "%s = %g is not finite at the current state (t = %.17g).", heli_variable_name(vr), v,
                  plant->s.time);
        return numerical_failure(plant);
    }
    *value = v;
    return PLANT_OK;
}

static PlantStatus fixed_parameter(Plant *plant, const char *name) {
    return fail(plant, "Parameter %s is fixed: it can only be set before the end of initialization, not in %s.",
                name, mode_name(plant->s.mode));
}

/* What setting vr = value would give, changing nothing: OK; Discard for a value outside its
 * range or giving unusable derived quantities (FMI 3: "min/max violation"; the instance stays as
 * it was); Error for a variable that cannot be set now or at all. */
static PlantStatus check_set_real(Plant *plant, unsigned vr, double value) {
    PlantState *s = &plant->s;
    const char *name = heli_variable_name(vr);
    if (input_index(vr) >= 0) {
        if (check_value(plant, NULL, vr, value, PLANT_DISCARD) != PLANT_OK) return PLANT_DISCARD;
        if (s->mode & MODE_TERMINATED) return fail(plant, "Input %s cannot be set in %s.", name, "Terminated");
        return PLANT_OK;
    }
    if (parameter_slot(s, vr)) {
        PlantState candidate;
        if (!(s->mode & (MODE_INSTANTIATED | MODE_INIT))) return fixed_parameter(plant, name);
        if (check_value(plant, NULL, vr, value, PLANT_DISCARD) != PLANT_OK) return PLANT_DISCARD;
        candidate.p = s->p;
        *parameter_slot(&candidate, vr) = value;
        if (check_derived(plant, NULL, &candidate.p, PLANT_DISCARD) != PLANT_OK) return PLANT_DISCARD;
        return PLANT_OK;
    }
    if (name) return fail(plant, "Variable %s cannot be set: it is %s.", name, "computed by the FMU");
    plant_log(plant, PLANT_ERROR, "logStatusError", "Unknown value reference %u for a real variable.", vr);
    return PLANT_ERROR;
}

PlantStatus plant_set_reals(Plant *plant, const unsigned vr[], size_t n, const double value[]) {
    PlantState *s = &plant->s;
    for (size_t i = 0; i < n; i++) { /* all checked first: a refused call takes none of them */
        const PlantStatus status = check_set_real(plant, vr[i], value[i]);
        if (status != PLANT_OK) return status;
    }
    for (size_t i = 0; i < n; i++) {
        const int input = input_index(vr[i]);
        if (input >= 0) s->u[input] = value[i];
        else *parameter_slot(s, vr[i]) = value[i];
    }
    if (n && s->mode == MODE_INIT) apply_initial_state(s);
    return PLANT_OK;
}

PlantStatus plant_get_integer(Plant *plant, unsigned vr, int *value) {
    if (vr == vr_model) {
        *value = plant->s.p.model;
        return PLANT_OK;
    }
    plant_log(plant, PLANT_ERROR, "logStatusError", "Unknown value reference %u for an integer variable.", vr);
    return PLANT_ERROR;
}

PlantStatus plant_set_integers(Plant *plant, const unsigned vr[], size_t n, const int value[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != vr_model) {
            plant_log(plant, PLANT_ERROR, "logStatusError", "Unknown value reference %u for an integer variable.",
                      vr[i]);
            return PLANT_ERROR;
        }
        if (!(plant->s.mode & (MODE_INSTANTIATED | MODE_INIT))) return fixed_parameter(plant, "model");
        if (check_value(plant, NULL, vr_model, (double)value[i], PLANT_DISCARD) != PLANT_OK) return PLANT_DISCARD;
    }
    for (size_t i = 0; i < n; i++) plant->s.p.model = value[i];
    return PLANT_OK;
}

/* ---- co-simulation ---------------------------------------------------------------------- */

/* Whether the scaling and squaring of expm([F G; 0 0] h) stays in normal doubles: h times the
 * largest entry (times the size) well below the double range. Beyond, the scaled matrix would
 * underflow and the "exact" step return the state unchanged. */
static int linear_step_representable(const PlantState *s, double h) {
    double largest = 0.0;
    for (int i = 0; i < HELI_NX; i++) {
        for (int j = 0; j < HELI_NX; j++) largest = fmax(largest, fabs(s->F[i][j]));
        for (int j = 0; j < HELI_NZ; j++) largest = fmax(largest, fabs(s->G[i][j]));
    }
    return largest * h * (HELI_NX + HELI_NZ) < 1e300;
}

PlantStatus plant_do_step(Plant *plant, const char *function, double t, double h) {
    PlantState *s = &plant->s;
    const double tolerance = 1e-9 * (fabs(t) > 1.0 ? fabs(t) : 1.0);
    double end = t + h;
    double next[HELI_NX];  /* the step works on copies of x and the contact states, committed only */
    int contact[HELI_NAXES];  /* when the step succeeds with a finite state */
    plant->returned_early = 0;
    memcpy(next, s->x, sizeof(next));
    memcpy(contact, s->contact, sizeof(contact));
    if (!(isfinite(h) && h >= PLANT_SMALLEST_STEP)) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: communicationStepSize = %g must be a finite number > 0 and at least %g s (smaller steps "
                  "underflow the integration's weights).", function, h, PLANT_SMALLEST_STEP);
        return PLANT_ERROR;
    }
    if (!isfinite(t) || fabs(t - s->time) > tolerance) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: currentCommunicationPoint = %.17g does not match the FMU's time %.17g.",
                  function, t, s->time);
        return PLANT_ERROR;
    }
    if (!isfinite(end)) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: the step from %.17g by communicationStepSize = %.17g ends at %g, which is not a "
                  "representable time.", function, t, h, end);
        return PLANT_ERROR;
    }
    if (!(end > t && end > s->time)) { /* also when t is a little behind the FMU's time */
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: communicationStepSize = %.17g does not advance the time %.17g (t + h == t in double "
                  "precision, or t + h is not past the FMU's time %.17g).", function, h, t, s->time);
        return PLANT_ERROR;
    }
    if (s->stop_time_defined && end > s->stop_time + tolerance) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: the step to %.17g goes past the stop time %.17g.", function, end, s->stop_time);
        return PLANT_ERROR;
    }
    if (s->p.model == HELI_LINEAR) {
        double z[HELI_NZ];
        if (s->cached_h != h) {
            if (!linear_step_representable(s, h)) {
                plant_log(plant, PLANT_DISCARD, "logStatusWarning",
                          "%s: communicationStepSize = %.17g s is too long for the linear model's matrix "
                          "exponential (h times the largest rate overflows its scaling): take shorter steps. The "
                          "step was not taken.", function, h);
                return PLANT_DISCARD;
            }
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
    } else {
        /* the fewest equal substeps no longer than step_size and than RK4's stability limit for
         * the plant's fastest rate (stiff damping or motor lag), at most PLANT_MAX_SUBSTEPS */
        const double rate = limiting_rate(s);
        const int stiff = rate * s->step_size > HELI_RK4_STABLE;
        const double longest = stiff ? HELI_RK4_STABLE / rate : s->step_size;
        const double ratio = h / longest;
        const double steps = ceil(ratio - 1e-9 * ratio);
        long n;
        double dt, smallest, largest, done;
        if (!(steps <= (double)PLANT_MAX_SUBSTEPS)) {
            heli_variable_range(vr_step_size, &smallest, &largest);
            if (stiff) {
                plant_log(plant, PLANT_DISCARD, "logStatusWarning",
                          "%s: communicationStepSize = %.17g s would need %.6g RK4 substeps of at most %g s, more "
                          "than the limit of %d per step: the plant is stiff or fast here (fastest rate %g 1/s, from "
                          "the damping b/J, 1/tau_m, gravity, thrust and the angles' rates) and RK4 is stable and "
                          "accurate only with substeps up to %g / rate, below step_size = %g s. Take communication steps of at "
                          "most %.17g s. The step was not taken.", function, h, steps, longest, PLANT_MAX_SUBSTEPS, rate, HELI_RK4_STABLE,
                          s->step_size, longest * PLANT_MAX_SUBSTEPS);
            } else {
                plant_log(plant, PLANT_DISCARD, "logStatusWarning",
                          "%s: communicationStepSize = %.17g s would need %.6g RK4 substeps of at most step_size = "
                          "%g s, more than the limit of %d per step: set a larger step_size (parameter, at most %g "
                          "s), or take communication steps of at most %.17g s. The step was not taken.", function,
                          h, steps, s->step_size, PLANT_MAX_SUBSTEPS, largest, s->step_size * PLANT_MAX_SUBSTEPS);
            }
            return PLANT_DISCARD;
        }
        n = steps < 1.0 ? 1 : (long)steps;
        dt = h / (double)n;
        done = dt;
        apply_stops(plant, t, contact, next, 0.0);  /* new inputs may lift an axis off its stop */
        for (long k = 0; k < n; k++) {
            const int events = heli_rk4_step_events(&s->p, contact, next, s->u, t + (double)k * dt, dt,
                                                    log_stop_event, plant,
                                                    plant->early_return_allowed ? &done : NULL);
            if (events < 0) { /* chattering on a stop: refused like a too long step, without effect */
                plant_log(plant, PLANT_DISCARD, "logStatusWarning",
                          "%s: more than %d stop events within %.17g s after t = %.17g: set a smaller restitution "
                          "or take shorter steps. The step was not taken.", function, HELI_MAX_EVENTS_PER_STEP, dt,
                          t + (double)k * dt);
                return PLANT_DISCARD;
            }
            if (events > 0 && plant->early_return_allowed && (done < dt || k + 1 < n)) {
                /* FMI 3 early return: the step ends at the event. Its time counts from t, which may
                 * lie up to the tolerance behind the FMU's time: it must still move the time on. */
                const double at = fmax(t + (double)k * dt + done, nextafter(s->time, HUGE_VAL));
                plant->returned_early = at < end;
                end = fmin(at, end);
                break;
            }
        }
    }
    if (!all_finite(next, HELI_NX)) {
        plant->returned_early = 0;
        s->mode = MODE_ERROR;
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: the state is no longer finite at t = %.17g (the simulation diverged); the FMU keeps the "
                  "last finite state, at t = %.17g.", function, end, s->time);
        return PLANT_ERROR;
    }
    memcpy(s->x, next, sizeof(next));
    memcpy(s->contact, contact, sizeof(contact));
    s->time = end;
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
    double d[HELI_NX];
    if (check_count(plant, "GetDerivatives", n) != PLANT_OK) return PLANT_ERROR;
    heli_derivatives(&plant->s.p, plant->s.contact, plant->s.x, plant->s.u, d);
    if (non_finite(plant, "GetDerivatives", "the derivative of state", d, HELI_NX) != PLANT_OK) {
        return numerical_failure(plant);
    }
    memcpy(dx, d, sizeof(d));
    return PLANT_OK;
}

PlantStatus plant_get_event_indicators(Plant *plant, double z[], size_t n) {
    double e[HELI_NEVENTS];
    if (n != HELI_NEVENTS) {
        plant_log(plant, PLANT_ERROR, "logStatusError", "GetEventIndicators: expected %d event indicators, "
                  "got %zu.", HELI_NEVENTS, n);
        return PLANT_ERROR;
    }
    heli_event_indicators(&plant->s.p, plant->s.contact, plant->s.x, plant->s.u, e);
    if (non_finite(plant, "GetEventIndicators", "event indicator", e, HELI_NEVENTS) != PLANT_OK) {
        return numerical_failure(plant);
    }
    memcpy(z, e, sizeof(e));
    return PLANT_OK;
}

PlantStatus plant_update_discrete_states(Plant *plant, int *states_changed) {
    PlantState *s = &plant->s;
    double x[HELI_NX];
    int contact[HELI_NAXES];
    memcpy(x, s->x, sizeof(x));
    memcpy(contact, s->contact, sizeof(contact));
    /* an impact that leaves the axis resting may be followed at once by a lift-off: iterate */
    for (int i = 0; i < 4 && apply_stops(plant, s->time, contact, x, CONTACT_TOLERANCE) > 0; i++) {
    }
    if (!all_finite(x, HELI_NX)) {
        plant_log(plant, PLANT_ERROR, "logStatusError", "UpdateDiscreteStates: the stops' reset of the state at "
                  "t = %.17g is not finite; the state was not changed.", s->time);
        return PLANT_ERROR;
    }
    *states_changed = memcmp(x, s->x, sizeof(x)) != 0;
    memcpy(s->x, x, sizeof(x));
    memcpy(s->contact, contact, sizeof(contact));
    return PLANT_OK;
}

PlantStatus plant_get_nominals(Plant *plant, double nominals[], size_t n) {
    if (check_count(plant, "GetNominalsOfContinuousStates", n) != PLANT_OK) return PLANT_ERROR;
    for (int i = 0; i < HELI_NX; i++) nominals[i] = 1.0;
    return PLANT_OK;
}

/* ---- snapshots: a registry of the ones handed out --------------------------------------- */

static const unsigned char MAGIC[8] = {'H', 'E', 'L', 'I', '3', 'D', 'O', 'F'};
enum { HEADER = 16 };

static size_t serialized_size(void) { return HEADER + sizeof(PlantState); }

/* The index of a snapshot in the registry, or n_snapshots when it is not there. Compares the
 * pointer only: an unknown one is never read. */
static size_t find_snapshot(const Plant *plant, const void *snapshot) {
    size_t i = 0;
    while (i < plant->n_snapshots && (const void *)plant->snapshots[i] != snapshot) i++;
    return i;
}

/* The registered snapshot `snapshot` is, or NULL after an error message. */
static PlantState *known_snapshot(Plant *plant, const char *function, const void *snapshot) {
    const size_t i = find_snapshot(plant, snapshot);
    if (i < plant->n_snapshots) return plant->snapshots[i];
    plant_log(plant, PLANT_ERROR, "logStatusError",
              "%s: %p is not an FMU state of this instance (freed, from another instance or never handed "
              "out); it was not used.", function, snapshot);
    return NULL;
}

static PlantState *new_snapshot(Plant *plant, const char *function) {
    PlantState *snapshot;
    if (plant->n_snapshots == plant->snapshot_capacity) {
        const size_t capacity = plant->snapshot_capacity ? 2 * plant->snapshot_capacity : 4;
        PlantState **grown = (PlantState **)realloc(plant->snapshots, capacity * sizeof(*grown));
        if (!grown) {
            plant_log(plant, PLANT_ERROR, "logStatusError", "%s: out of memory.", function);
            return NULL;
        }
        plant->snapshots = grown;
        plant->snapshot_capacity = capacity;
    }
    snapshot = (PlantState *)calloc(1, sizeof(PlantState));
    if (!snapshot) {
        plant_log(plant, PLANT_ERROR, "logStatusError", "%s: out of memory.", function);
        return NULL;
    }
    plant->snapshots[plant->n_snapshots++] = snapshot;
    return snapshot;
}

/* The snapshot *snapshot names (when not NULL) or a new one; NULL after an error message. */
static PlantState *target_snapshot(Plant *plant, const char *function, void **snapshot) {
    PlantState *target = *snapshot ? known_snapshot(plant, function, *snapshot) : new_snapshot(plant, function);
    if (target) *snapshot = target;
    return target;
}

PlantStatus plant_snapshot_get(Plant *plant, const char *function, void **snapshot) {
    PlantState *target = target_snapshot(plant, function, snapshot);
    if (!target) return PLANT_ERROR;
    memcpy(target, &plant->s, sizeof(PlantState));
    return PLANT_OK;
}

PlantStatus plant_snapshot_set(Plant *plant, const char *function, const void *snapshot) {
    const PlantState *source = known_snapshot(plant, function, snapshot);
    if (!source || check_state(plant, function, source) != PLANT_OK) return PLANT_ERROR;
    memcpy(&plant->s, source, sizeof(PlantState));
    refresh_derived(&plant->s);
    return PLANT_OK;
}

PlantStatus plant_snapshot_free(Plant *plant, const char *function, void **snapshot) {
    size_t i;
    if (!snapshot || !*snapshot) return PLANT_OK;
    i = find_snapshot(plant, *snapshot);
    if (!known_snapshot(plant, function, *snapshot)) return PLANT_ERROR;
    free(plant->snapshots[i]);
    plant->snapshots[i] = plant->snapshots[--plant->n_snapshots];
    *snapshot = NULL;
    return PLANT_OK;
}

PlantStatus plant_snapshot_size(Plant *plant, const char *function, const void *snapshot, size_t *size) {
    if (!known_snapshot(plant, function, snapshot)) return PLANT_ERROR;
    *size = serialized_size();
    return PLANT_OK;
}

PlantStatus plant_snapshot_serialize(Plant *plant, const char *function, const void *snapshot,
                                     unsigned char *buffer, size_t size) {
    const unsigned int bytes = (unsigned int)sizeof(PlantState);
    const PlantState *source = known_snapshot(plant, function, snapshot);
    if (!source) return PLANT_ERROR;
    if (size < serialized_size()) {
        plant_log(plant, PLANT_ERROR, "logStatusError", "%s: buffer of %zu bytes is too small (%zu needed).",
                  function, size, serialized_size());
        return PLANT_ERROR;
    }
    memcpy(buffer, MAGIC, sizeof(MAGIC));
    memcpy(buffer + 8, HELI_TOKEN_HASH, 4);
    memcpy(buffer + 12, &bytes, sizeof(bytes));
    memcpy(buffer + HEADER, source, sizeof(PlantState));
    return PLANT_OK;
}

PlantStatus plant_snapshot_deserialize(Plant *plant, const char *function, const unsigned char *buffer,
                                       size_t size, void **snapshot) {
    unsigned int stored = 0;
    PlantState state, *target;
    if (*snapshot && !known_snapshot(plant, function, *snapshot)) return PLANT_ERROR;
    if (size != serialized_size()) {
        plant_log(plant, PLANT_ERROR, "logStatusError",
                  "%s: %zu bytes are not a state of this FMU (a state has %zu bytes).", function, size,
                  serialized_size());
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
    memcpy(&state, buffer + HEADER, sizeof(PlantState));
    if (check_state(plant, function, &state) != PLANT_OK) return PLANT_ERROR;
    target = target_snapshot(plant, function, snapshot);
    if (!target) return PLANT_ERROR;
    memcpy(target, &state, sizeof(PlantState));
    return PLANT_OK;
}
