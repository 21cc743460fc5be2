/*
 * One controller instance, independent of the FMI version (see ctl.h). The variables, their
 * ranges and start values come from the generated ctl_data.h.
 */
#include "ctl.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const CtlVariable VARIABLES[CTL_NVARIABLES] = CTL_VARIABLE_TABLE;
static const char *const EXO_NAMES[CTL_NEXO] = CTL_EXO_NAMES;
#if CTL_NEXO_IN > 0
static const int EXO_OF_INPUT[CTL_NEXO_IN] = CTL_EXO_OF_INPUT;
#endif

static const char *mode_name(CtlMode mode) {
    switch (mode) {
        case CTL_MODE_INSTANTIATED: return "Instantiated";
        case CTL_MODE_INIT: return "Initialization Mode";
        case CTL_MODE_STEP: return "Step Mode";
        case CTL_MODE_TERMINATED: return "Terminated";
        case CTL_MODE_ERROR: return "Error";
    }
    return "?";
}

void ctl_log(const Ctl *c, CtlStatus status, const char *category, const char *format, ...) {
    char message[512];
    va_list args;
    if (!c || !c->log) return;
    if (status == CTL_OK && !c->debug_logging) return;
    va_start(args, format);
    vsnprintf(message, sizeof(message), format, args);
    va_end(args);
    c->log(c->environment, c->name, status, category, message);
}

CtlStatus ctl_check_mode(Ctl *c, const char *function, unsigned allowed) {
    if (c->s.mode & allowed) return CTL_OK;
    ctl_log(c, CTL_ERROR, "logStatusError", "%s must not be called in %s.", function, mode_name(c->s.mode));
    return CTL_ERROR;
}

CtlStatus ctl_check_array(Ctl *c, const char *function, const char *argument, const void *array, size_t n) {
    if (n == 0 || array) return CTL_OK;
    ctl_log(c, CTL_ERROR, "logStatusError", "%s: argument %s must not be NULL.", function, argument);
    return CTL_ERROR;
}

/* ---- the variables ------------------------------------------------------------------------ */

static const CtlVariable *variable(unsigned vr) {
    for (size_t i = 0; i < CTL_NVARIABLES; i++) {
        if (VARIABLES[i].vr == vr) return &VARIABLES[i];
    }
    return NULL;
}

static void set_defaults(CtlState *s) {
    memset(s, 0, sizeof(*s));
    s->mode = CTL_MODE_INSTANTIATED;
    for (size_t i = 0; i < CTL_NVARIABLES; i++) {
        const CtlVariable *v = &VARIABLES[i];
        if (v->role == CTL_INPUT) s->in[v->index] = v->start;
        if (v->role == CTL_REAL_PARAMETER) s->p[v->index] = v->start;
        if (v->role == CTL_INTEGER_PARAMETER) s->flags[v->index] = (int)v->start;
    }
}

/* The state before the first sample: x0, and the hover voltage as the last output. */
static void apply_initial_state(CtlState *s) {
    memcpy(s->xg, s->p + CTL_P_X0, sizeof(s->xg));
    s->V[0] = s->V[1] = s->p[CTL_P_U0];
    s->cmd[0] = s->cmd[1] = s->p[CTL_P_U0];
    s->started = 0;
}

/* The value a settable variable has in state s. */
static double slot_value(const CtlState *s, const CtlVariable *v) {
    switch (v->role) {
        case CTL_INPUT: return s->in[v->index];
        case CTL_REAL_PARAMETER: return s->p[v->index];
        case CTL_INTEGER_PARAMETER: return (double)s->flags[v->index];
        default: return 0.0;
    }
}

static int in_range(const CtlVariable *v, double value) {
    return isfinite(value) && value >= v->min && value <= v->max;
}

/* OK when `value` may be variable v, else `refusal` after a message (where: NULL for a set value,
 * else the function checking a state). */
static CtlStatus check_value(Ctl *c, const char *where, const CtlVariable *v, double value, CtlStatus refusal) {
    const char *kind = v->role == CTL_INPUT ? "input" : "parameter";
    if (in_range(v, value)) return CTL_OK;
    if (where) {
        ctl_log(c, refusal, "logStatusError", "%s: the state's %s %s = %.17g is refused: allowed is a finite "
                "number in [%g, %g].", where, kind, v->name, value, v->min, v->max);
    } else {
        ctl_log(c, refusal, "logStatusError", "%c%s %s = %.17g is refused: allowed is %s in [%g, %g].",
                kind[0] - 'a' + 'A', kind + 1, v->name, value,
                v->role == CTL_INTEGER_PARAMETER ? "an integer" : "a finite number", v->min, v->max);
    }
    return refusal;
}

static int all_finite(const double *x, size_t n) {
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(x[i])) return 0;
    }
    return 1;
}

/* The whole state, as a restored or deserialised snapshot must be: one mode, every input and
 * parameter in its range, finite times and controller state. */
static CtlStatus check_state(Ctl *c, const char *where, const CtlState *s) {
    const unsigned mode = (unsigned)s->mode;
    if (!(mode & CTL_MODES_ANY) || (mode & (mode - 1u))) {
        ctl_log(c, CTL_ERROR, "logStatusError", "%s: the state's mode %u is not a mode of this FMU.", where, mode);
        return CTL_ERROR;
    }
    for (size_t i = 0; i < CTL_NVARIABLES; i++) {
        const CtlVariable *v = &VARIABLES[i];
        if (v->role == CTL_INPUT || v->role == CTL_REAL_PARAMETER || v->role == CTL_INTEGER_PARAMETER) {
            if (check_value(c, where, v, slot_value(s, v), CTL_ERROR) != CTL_OK) return CTL_ERROR;
        }
    }
    if (!isfinite(s->time) || !isfinite(s->start_time) || (s->stop_time_defined != 0 && s->stop_time_defined != 1) ||
        (s->stop_time_defined && !(isfinite(s->stop_time) && s->stop_time >= s->start_time)) ||
        (s->started != 0 && s->started != 1)) {
        ctl_log(c, CTL_ERROR, "logStatusError", "%s: the state's times or flags are invalid (time %.17g, start "
                "%.17g, stop %.17g, stop defined %d, started %d).", where, s->time, s->start_time, s->stop_time,
                s->stop_time_defined, s->started);
        return CTL_ERROR;
    }
    if (!all_finite(s->xg, CTL_NXG) || !all_finite(s->V, 2) || !all_finite(s->cmd, 2)) {
        ctl_log(c, CTL_ERROR, "logStatusError", "%s: the state's controller state and voltages must be finite.",
                where);
        return CTL_ERROR;
    }
    return CTL_OK;
}

/* ---- the signal table --------------------------------------------------------------------- */

static void table_free(CtlTable *t) {
    free(t->time);
    free(t->values);
    t->time = t->values = NULL;
    t->rows = 0;
}

/* The row in force at time t (zero-order hold; times within 1e-9 s of a row's count as it). */
static const double *table_row(const CtlTable *t, double time) {
    const double tol = 1e-9 * (fabs(time) > 1.0 ? fabs(time) : 1.0);
    size_t lo = 0, hi = t->rows;  /* the answer is the last row with time[row] <= time + tol */
    while (hi - lo > 1) {
        const size_t mid = lo + (hi - lo) / 2;
        if (t->time[mid] <= time + tol) lo = mid;
        else hi = mid;
    }
    return t->values + lo * CTL_NEXO;
}

static char *read_file(const char *path, size_t *size) {
    FILE *f = fopen(path, "rb");
    char *text = NULL;
    long length;
    if (!f) return NULL;
    if (fseek(f, 0, SEEK_END) == 0 && (length = ftell(f)) >= 0 && fseek(f, 0, SEEK_SET) == 0) {
        text = (char *)malloc((size_t)length + 1);
        if (text && fread(text, 1, (size_t)length, f) == (size_t)length) {
            text[length] = '\0';
            *size = (size_t)length;
        } else {
            free(text);
            text = NULL;
        }
    }
    fclose(f);
    return text;
}

/* The next line of `text` from *pos (without its \r\n), NUL-terminated in place; NULL at the end. */
static char *next_line(char *text, size_t size, size_t *pos) {
    char *line;
    if (*pos >= size) return NULL;
    line = text + *pos;
    while (*pos < size && text[*pos] != '\n') (*pos)++;
    if (*pos < size) text[(*pos)++] = '\0';
    if (line[0] && line[strlen(line) - 1] == '\r') line[strlen(line) - 1] = '\0';
    return line;
}

/* Reads resources/signals.csv: a header `time,<the exogenous columns>`, then rows of numbers. */
static int table_read(Ctl *c, const char *resources) {
    char path[4096], header[1024];
    size_t size = 0, pos = 0, capacity = 0, row = 0;
    char *text, *line;
    int ok = 1;
    if (!resources || snprintf(path, sizeof(path), "%s/signals.csv", resources) >= (int)sizeof(path)) {
        ctl_log(c, CTL_ERROR, "logStatusError", "Instantiate: no resource folder was given (the signal table "
                "resources/signals.csv is part of this FMU).");
        return 0;
    }
    text = read_file(path, &size);
    if (!text) {
        ctl_log(c, CTL_ERROR, "logStatusError", "Instantiate: cannot read the signal table %s.", path);
        return 0;
    }
    snprintf(header, sizeof(header), "time");
    for (int j = 0; j < CTL_NEXO; j++) {
        const size_t used = strlen(header);
        snprintf(header + used, sizeof(header) - used, ",%s", EXO_NAMES[j]);
    }
    line = next_line(text, size, &pos);
    if (!line || strcmp(line, header) != 0) {
        ctl_log(c, CTL_ERROR, "logStatusError", "Instantiate: %s must start with the line '%s'.", path, header);
        ok = 0;
    }
    while (ok && (line = next_line(text, size, &pos)) != NULL) {
        char *p = line, *end;
        if (!line[0]) continue;
        if (row == capacity) {
            const size_t grown = capacity ? 2 * capacity : 1024;
            double *time = (double *)realloc(c->table.time, grown * sizeof(double));
            double *values;
            if (time) c->table.time = time;
            values = (double *)realloc(c->table.values, grown * CTL_NEXO * sizeof(double));
            if (values) c->table.values = values;
            if (!time || !values) {
                ctl_log(c, CTL_ERROR, "logStatusError", "Instantiate: out of memory reading %s.", path);
                ok = 0;
                break;
            }
            capacity = grown;
        }
        for (int j = 0; ok && j <= CTL_NEXO; j++) {
            const double v = strtod(p, &end);
            if (end == p || !isfinite(v) || (j < CTL_NEXO ? *end != ',' : *end != '\0')) {
                ctl_log(c, CTL_ERROR, "logStatusError", "Instantiate: %s, data row %zu: expected %d finite "
                        "numbers separated by commas.", path, row + 1, CTL_NEXO + 1);
                ok = 0;
                break;
            }
            if (j == 0) c->table.time[row] = v;
            else c->table.values[row * CTL_NEXO + (size_t)(j - 1)] = v;
            p = end + 1;
        }
        if (ok && row > 0 && !(c->table.time[row] > c->table.time[row - 1])) {
            ctl_log(c, CTL_ERROR, "logStatusError", "Instantiate: %s, data row %zu: the times must increase "
                    "strictly.", path, row + 1);
            ok = 0;
        }
        row++;
    }
    free(text);
    c->table.rows = row;
    if (ok && row == 0) {
        ctl_log(c, CTL_ERROR, "logStatusError", "Instantiate: %s has no data rows.", path);
        ok = 0;
    }
    if (!ok) table_free(&c->table);
    return ok;
}

int ctl_uri_to_path(const char *uri, char *out, size_t size) {
    const char *p;
    size_t n = 0;
    if (!uri || strncmp(uri, "file:", 5) != 0) return 0;
    p = uri + 5;
    if (strncmp(p, "//", 2) == 0) {
        p += 2;
        if (strncmp(p, "localhost", 9) == 0) p += 9;
        if (*p != '/') return 0;  /* another host */
    }
    /* file:///C:/... names a Windows drive */
    if (p[0] == '/' && p[1] && p[2] == ':') p++;
    for (; *p; p++) {
        char c = *p;
        if (c == '%' && p[1] && p[2]) {
            char hex[3] = {p[1], p[2], '\0'};
            char *end;
            const long v = strtol(hex, &end, 16);
            if (*end != '\0' || v <= 0) return 0;
            c = (char)v;
            p += 2;
        }
        if (n + 1 >= size) return 0;
        out[n++] = c;
    }
    out[n] = '\0';
    while (n > 1 && out[n - 1] == '/') out[--n] = '\0';
    return 1;
}

/* ---- life cycle --------------------------------------------------------------------------- */

Ctl *ctl_new(const char *instance_name, const char *resources, CtlLogFunction *log, void *environment,
             int debug_logging) {
    Ctl *c = (Ctl *)calloc(1, sizeof(Ctl));
    if (!c) return NULL;
    snprintf(c->name, sizeof(c->name), "%s", instance_name ? instance_name : "");
    c->log = log;
    c->environment = environment;
    c->debug_logging = debug_logging;
    set_defaults(&c->s);
    if (check_state(c, "Instantiate (the default values)", &c->s) != CTL_OK || !table_read(c, resources)) {
        ctl_free(c);
        return NULL;
    }
    apply_initial_state(&c->s);
    return c;
}

void ctl_free(Ctl *c) {
    if (!c) return;
    for (size_t i = 0; i < c->n_snapshots; i++) free(c->snapshots[i]);
    free(c->snapshots);
    table_free(&c->table);
    free(c);
}

void ctl_reset(Ctl *c) {
    set_defaults(&c->s);
    apply_initial_state(&c->s);
}

CtlStatus ctl_setup(Ctl *c, double start_time, int stop_time_defined, double stop_time) {
    if (!isfinite(start_time) || (stop_time_defined && !(isfinite(stop_time) && stop_time >= start_time))) {
        ctl_log(c, CTL_ERROR, "logStatusError", "Experiment set-up: startTime %.17g and stopTime %.17g must be "
                "finite, with stopTime >= startTime.", start_time, stop_time);
        return CTL_ERROR;
    }
    c->s.start_time = c->s.time = start_time;
    c->s.stop_time_defined = stop_time_defined;
    c->s.stop_time = stop_time;
    return CTL_OK;
}

CtlStatus ctl_enter_initialization(Ctl *c) {
    c->s.mode = CTL_MODE_INIT;
    c->s.time = c->s.start_time;
    apply_initial_state(&c->s);
    return CTL_OK;
}

CtlStatus ctl_exit_initialization(Ctl *c) {
    if (check_state(c, "ExitInitializationMode", &c->s) != CTL_OK) return CTL_ERROR;
    apply_initial_state(&c->s);
    c->s.mode = CTL_MODE_STEP;
    return CTL_OK;
}

/* ---- get and set -------------------------------------------------------------------------- */

static double output_value(const Ctl *c, int index) {
    const CtlState *s = &c->s;
    if (index < 2) return s->V[index];
    if (index < 4) return s->cmd[index - 2];
    if (index < 4 + CTL_NEST) return s->xg[index - 4];
    return s->flags[CTL_F_TABLE] ? table_row(&c->table, s->time)[index - 4 - CTL_NEST] : 0.0;
}

CtlStatus ctl_get_real(Ctl *c, unsigned vr, double *value) {
    const CtlVariable *v = variable(vr);
    if (!v || v->role == CTL_INTEGER_PARAMETER) {
        ctl_log(c, CTL_ERROR, "logStatusError", "Unknown value reference %u for a real variable.", vr);
        return CTL_ERROR;
    }
    *value = v->role == CTL_TIME ? c->s.time : v->role == CTL_OUTPUT ? output_value(c, v->index)
                                                                     : slot_value(&c->s, v);
    return CTL_OK;
}

/* What setting v = value would give, changing nothing. */
static CtlStatus check_set(Ctl *c, const CtlVariable *v, unsigned vr, double value, int integer) {
    if (!v || (v->role == CTL_INTEGER_PARAMETER) != integer) {
        ctl_log(c, CTL_ERROR, "logStatusError", "Unknown value reference %u for %s variable.", vr,
                integer ? "an integer" : "a real");
        return CTL_ERROR;
    }
    if (v->role == CTL_TIME || v->role == CTL_OUTPUT) {
        ctl_log(c, CTL_ERROR, "logStatusError", "Variable %s cannot be set: it is computed by the FMU.", v->name);
        return CTL_ERROR;
    }
    if (v->role == CTL_INPUT && (c->s.mode & (CTL_MODE_TERMINATED | CTL_MODE_ERROR))) {
        ctl_log(c, CTL_ERROR, "logStatusError", "Input %s cannot be set in %s.", v->name, mode_name(c->s.mode));
        return CTL_ERROR;
    }
    if (v->role != CTL_INPUT && !(c->s.mode & (CTL_MODE_INSTANTIATED | CTL_MODE_INIT))) {
        ctl_log(c, CTL_ERROR, "logStatusError", "Parameter %s is fixed: it can only be set before the end of "
                "initialization, not in %s.", v->name, mode_name(c->s.mode));
        return CTL_ERROR;
    }
    return check_value(c, NULL, v, value, CTL_DISCARD);
}

static void take(CtlState *s, const CtlVariable *v, double value) {
    if (v->role == CTL_INPUT) s->in[v->index] = value;
    else if (v->role == CTL_REAL_PARAMETER) s->p[v->index] = value;
    else s->flags[v->index] = (int)value;
}

CtlStatus ctl_set_reals(Ctl *c, const unsigned vr[], size_t n, const double value[]) {
    for (size_t i = 0; i < n; i++) {  /* all checked first: a refused call takes none of them */
        const CtlStatus status = check_set(c, variable(vr[i]), vr[i], value[i], 0);
        if (status != CTL_OK) return status;
    }
    for (size_t i = 0; i < n; i++) take(&c->s, variable(vr[i]), value[i]);
    if (n && c->s.mode == CTL_MODE_INIT) apply_initial_state(&c->s);
    return CTL_OK;
}

CtlStatus ctl_get_integer(Ctl *c, unsigned vr, int *value) {
    const CtlVariable *v = variable(vr);
    if (!v || v->role != CTL_INTEGER_PARAMETER) {
        ctl_log(c, CTL_ERROR, "logStatusError", "Unknown value reference %u for an integer variable.", vr);
        return CTL_ERROR;
    }
    *value = c->s.flags[v->index];
    return CTL_OK;
}

CtlStatus ctl_set_integers(Ctl *c, const unsigned vr[], size_t n, const int value[]) {
    for (size_t i = 0; i < n; i++) {
        const CtlStatus status = check_set(c, variable(vr[i]), vr[i], (double)value[i], 1);
        if (status != CTL_OK) return status;
    }
    for (size_t i = 0; i < n; i++) take(&c->s, variable(vr[i]), (double)value[i]);
    if (n && c->s.mode == CTL_MODE_INIT) apply_initial_state(&c->s);
    return CTL_OK;
}

/* ---- the sample ----------------------------------------------------------------------------- */

/* sum(f * s) as numpy's add.reduce sums the contiguous products (pairwise, eight accumulators),
 * as orchestrator/sim/native/kernel.c does; built with -ffp-contract=off. */
static double pairwise_dot(const double *f, const double *s, size_t n) {
    double r[8], res;
    size_t i;
    if (n < 8) {
        res = 0.0;
        for (i = 0; i < n; i++) res += f[i] * s[i];
        return res;
    }
    for (int j = 0; j < 8; j++) r[j] = f[j] * s[j];
    for (i = 8; i < n - (n % 8); i += 8) {
        for (int j = 0; j < 8; j++) r[j] += f[i + (size_t)j] * s[i + (size_t)j];
    }
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for (; i < n; i++) res += f[i] * s[i];
    return res;
}

/* numpy's clip: max with lo, then min with hi. */
static double clip(double x, double lo, double hi) {
    x = x > lo ? x : lo;
    return x < hi ? x : hi;
}

/* The sample at time t on state s (the exogenous row from the table or the inputs). */
static void sample(const Ctl *c, CtlState *s, double t) {
    const double *q = s->p + CTL_P_Q, Ts = s->p[CTL_P_TS], v_max = s->p[CTL_P_V_MAX];
    const int quantised = s->flags[CTL_F_QUANTISED];
    double w[CTL_NS], out[CTL_NROWS];
    if (!s->started && s->flags[CTL_F_FILTER_START]) {  /* the derivative filter starts at rest */
        for (int i = 0; i < 3; i++) {
            const double y = s->in[i];
            s->xg[3 + i] = quantised ? q[i] * floor((y + q[i] / 2.0) / q[i]) : y;
        }
    }
    s->started = 1;
    for (int i = 0; i < 3; i++) w[i] = quantised ? floor((s->in[i] + q[i] / 2.0) / q[i]) : s->in[i];
    memcpy(w + 3, s->xg, sizeof(s->xg));
    w[3 + CTL_NXG] = 1.0;
    w[4 + CTL_NXG] = s->V[0];
    w[5 + CTL_NXG] = s->V[1];
    if (s->flags[CTL_F_TABLE]) {
        memcpy(w + 6 + CTL_NXG, table_row(&c->table, t), CTL_NEXO * sizeof(double));
    } else {
        for (int j = 0; j < CTL_NEXO; j++) w[6 + CTL_NXG + j] = 0.0;
#if CTL_NEXO_IN > 0
        for (int j = 0; j < CTL_NEXO_IN; j++) w[6 + CTL_NXG + EXO_OF_INPUT[j]] = s->in[3 + j];
#endif
    }
    for (int m = 0; m < CTL_NROWS; m++) out[m] = pairwise_dot(s->p + CTL_P_F + m * CTL_NS, w, CTL_NS);
    {
        const double measured = quantised ? w[0] * q[0] : w[0];
        if (s->flags[CTL_F_HOLD] && measured <= s->p[CTL_P_HOLD_BELOW]) {  /* the integrators hold */
            for (int i = CTL_NC; i < CTL_NXG; i++) out[i] = s->xg[i];
        }
    }
    memcpy(s->xg, out, sizeof(s->xg));
    s->cmd[0] = out[CTL_NXG];
    s->cmd[1] = out[CTL_NXG + 1];
    s->V[0] = clip(s->cmd[0], -v_max, v_max);
    s->V[1] = clip(s->cmd[1], -v_max, v_max);
    if (s->flags[CTL_F_OFF]) {  /* the orchestrator's off sample: ceil(motors_off_at / Ts - 1e-9) */
        const double off = ceil(s->p[CTL_P_OFF_AT] / Ts - 1e-9);
        if (floor(t / Ts + 0.5) >= off) s->V[0] = s->V[1] = 0.0;
    }
}

CtlStatus ctl_do_step(Ctl *c, const char *function, double t, double h) {
    CtlState next = c->s;
    const double Ts = c->s.p[CTL_P_TS];
    const double tolerance = 1e-9 * (fabs(t) > 1.0 ? fabs(t) : 1.0);
    const double end = t + h, ratio = h / Ts;
    double samples;
    if (!(isfinite(h) && h > 0.0)) {
        ctl_log(c, CTL_ERROR, "logStatusError", "%s: communicationStepSize = %g must be a finite number > 0.",
                function, h);
        return CTL_ERROR;
    }
    if (!isfinite(t) || fabs(t - c->s.time) > tolerance) {
        ctl_log(c, CTL_ERROR, "logStatusError", "%s: currentCommunicationPoint = %.17g does not match the FMU's "
                "time %.17g.", function, t, c->s.time);
        return CTL_ERROR;
    }
    if (!(isfinite(end) && end > c->s.time)) {
        ctl_log(c, CTL_ERROR, "logStatusError", "%s: communicationStepSize = %.17g does not advance the time "
                "%.17g.", function, h, c->s.time);
        return CTL_ERROR;
    }
    if (c->s.stop_time_defined && end > c->s.stop_time + tolerance) {
        ctl_log(c, CTL_ERROR, "logStatusError", "%s: the step to %.17g goes past the stop time %.17g.", function,
                end, c->s.stop_time);
        return CTL_ERROR;
    }
    samples = floor(ratio + 0.5);
    if (!(samples >= 1.0 && fabs(samples * Ts - h) <= 1e-9 * h)) {
        ctl_log(c, CTL_DISCARD, "logStatusWarning", "%s: communicationStepSize = %.17g s is not a multiple of "
                "the controller's sample time %.17g s (%.17g samples): take steps of n * sample_time. The step "
                "was not taken.", function, h, Ts, ratio);
        return CTL_DISCARD;
    }
    if (samples > (double)CTL_MAX_SAMPLES_PER_STEP) {
        ctl_log(c, CTL_DISCARD, "logStatusWarning", "%s: communicationStepSize = %.17g s is %.17g samples, more "
                "than the limit of %ld per step. The step was not taken.", function, h, samples,
                CTL_MAX_SAMPLES_PER_STEP);
        return CTL_DISCARD;
    }
    for (long j = 0; j < (long)samples; j++) sample(c, &next, t + (double)j * Ts);
    if (!all_finite(next.xg, CTL_NXG) || !all_finite(next.cmd, 2)) {
        c->s.mode = CTL_MODE_ERROR;
        ctl_log(c, CTL_ERROR, "logStatusError", "%s: the controller state is no longer finite at t = %.17g (the "
                "loop diverged, or F is too large); the FMU keeps the last finite state, at t = %.17g.", function,
                end, c->s.time);
        return CTL_ERROR;
    }
    next.time = end;
    c->s = next;
    return CTL_OK;
}

/* ---- snapshots: a registry of the ones handed out ----------------------------------------- */

static const unsigned char MAGIC[8] = {'H', 'E', 'L', 'I', 'C', 'T', 'R', 'L'};
enum { HEADER = 16 };

static size_t serialized_size(void) { return HEADER + sizeof(CtlState); }

static size_t find_snapshot(const Ctl *c, const void *snapshot) {
    size_t i = 0;
    while (i < c->n_snapshots && (const void *)c->snapshots[i] != snapshot) i++;
    return i;
}

static CtlState *known_snapshot(Ctl *c, const char *function, const void *snapshot) {
    const size_t i = find_snapshot(c, snapshot);
    if (i < c->n_snapshots) return c->snapshots[i];
    ctl_log(c, CTL_ERROR, "logStatusError", "%s: %p is not an FMU state of this instance (freed, from another "
            "instance or never handed out); it was not used.", function, snapshot);
    return NULL;
}

static CtlState *new_snapshot(Ctl *c, const char *function) {
    CtlState *snapshot;
    if (c->n_snapshots == c->snapshot_capacity) {
        const size_t capacity = c->snapshot_capacity ? 2 * c->snapshot_capacity : 4;
        CtlState **grown = (CtlState **)realloc(c->snapshots, capacity * sizeof(*grown));
        if (!grown) {
            ctl_log(c, CTL_ERROR, "logStatusError", "%s: out of memory.", function);
            return NULL;
        }
        c->snapshots = grown;
        c->snapshot_capacity = capacity;
    }
    snapshot = (CtlState *)calloc(1, sizeof(CtlState));
    if (!snapshot) {
        ctl_log(c, CTL_ERROR, "logStatusError", "%s: out of memory.", function);
        return NULL;
    }
    c->snapshots[c->n_snapshots++] = snapshot;
    return snapshot;
}

static CtlState *target_snapshot(Ctl *c, const char *function, void **snapshot) {
    CtlState *target = *snapshot ? known_snapshot(c, function, *snapshot) : new_snapshot(c, function);
    if (target) *snapshot = target;
    return target;
}

CtlStatus ctl_snapshot_get(Ctl *c, const char *function, void **snapshot) {
    CtlState *target = target_snapshot(c, function, snapshot);
    if (!target) return CTL_ERROR;
    *target = c->s;
    return CTL_OK;
}

CtlStatus ctl_snapshot_set(Ctl *c, const char *function, const void *snapshot) {
    const CtlState *source = known_snapshot(c, function, snapshot);
    if (!source || check_state(c, function, source) != CTL_OK) return CTL_ERROR;
    c->s = *source;
    return CTL_OK;
}

CtlStatus ctl_snapshot_free(Ctl *c, const char *function, void **snapshot) {
    size_t i;
    if (!snapshot || !*snapshot) return CTL_OK;
    i = find_snapshot(c, *snapshot);
    if (!known_snapshot(c, function, *snapshot)) return CTL_ERROR;
    free(c->snapshots[i]);
    c->snapshots[i] = c->snapshots[--c->n_snapshots];
    *snapshot = NULL;
    return CTL_OK;
}

CtlStatus ctl_snapshot_size(Ctl *c, const char *function, const void *snapshot, size_t *size) {
    if (!known_snapshot(c, function, snapshot)) return CTL_ERROR;
    *size = serialized_size();
    return CTL_OK;
}

CtlStatus ctl_snapshot_serialize(Ctl *c, const char *function, const void *snapshot, unsigned char *buffer,
                                 size_t size) {
    const unsigned int bytes = (unsigned int)sizeof(CtlState);
    const CtlState *source = known_snapshot(c, function, snapshot);
    if (!source) return CTL_ERROR;
    if (size < serialized_size()) {
        ctl_log(c, CTL_ERROR, "logStatusError", "%s: buffer of %zu bytes is too small (%zu needed).", function,
                size, serialized_size());
        return CTL_ERROR;
    }
    memcpy(buffer, MAGIC, sizeof(MAGIC));
    memcpy(buffer + 8, CTL_TOKEN_HASH, 4);
    memcpy(buffer + 12, &bytes, sizeof(bytes));
    memcpy(buffer + HEADER, source, sizeof(CtlState));
    return CTL_OK;
}

CtlStatus ctl_snapshot_deserialize(Ctl *c, const char *function, const unsigned char *buffer, size_t size,
                                   void **snapshot) {
    unsigned int stored = 0;
    CtlState state, *target;
    if (*snapshot && !known_snapshot(c, function, *snapshot)) return CTL_ERROR;
    if (size != serialized_size()) {
        ctl_log(c, CTL_ERROR, "logStatusError", "%s: %zu bytes are not a state of this FMU (a state has %zu "
                "bytes).", function, size, serialized_size());
        return CTL_ERROR;
    }
    memcpy(&stored, buffer + 12, sizeof(stored));
    if (memcmp(buffer, MAGIC, sizeof(MAGIC)) != 0 || memcmp(buffer + 8, CTL_TOKEN_HASH, 4) != 0 ||
        stored != sizeof(CtlState)) {
        ctl_log(c, CTL_ERROR, "logStatusError", "%s: the bytes are not a state of this FMU (not a controller "
                "state of this export).", function);
        return CTL_ERROR;
    }
    memcpy(&state, buffer + HEADER, sizeof(CtlState));
    if (check_state(c, function, &state) != CTL_OK) return CTL_ERROR;
    target = target_snapshot(c, function, snapshot);
    if (!target) return CTL_ERROR;
    *target = state;
    return CTL_OK;
}
