/*
 * The controller FMU (heli3dof export-controller): the controller side of a scenario's loop as
 * one instance, independent of the FMI version. Per sample it does what the orchestrator's
 * native kernel does (orchestrator/sim/native/kernel.c, sample()), with the same arithmetic:
 *
 *   counts = floor((y + q/2) / q)         (the encoders; the angles themselves without quantisation)
 *   s = [counts, xc, g, 1, V, exo]        (exo: this sample's row of the signal table, or the inputs)
 *   [xc', g', cmd] = F s                  (the compiled affine map, summed as numpy sums a row)
 *   g' <- g while the measured elevation is at or below hold_below (conditional integration)
 *   V = clip(cmd, -V_max, V_max), or 0 from the sample of motors_off_at on
 *
 * The sizes and the start values come from the generated ctl_data.h (one scenario's export). The
 * FMI 2.0 layer (ctl_fmi2.c) and the FMI 3.0 layer (ctl_fmi3.c) translate the standards' calls
 * into these functions. No globals: every instance is separate.
 */
#ifndef HELI_CTL_H
#define HELI_CTL_H

#include <stddef.h>

#include "ctl_data.h"

typedef enum { CTL_OK = 0, CTL_WARNING, CTL_DISCARD, CTL_ERROR, CTL_FATAL } CtlStatus;

typedef enum {
    CTL_MODE_INSTANTIATED = 1 << 0,
    CTL_MODE_INIT = 1 << 1,
    CTL_MODE_STEP = 1 << 2,
    CTL_MODE_TERMINATED = 1 << 3,
    CTL_MODE_ERROR = 1 << 4
} CtlMode;

#define CTL_MODES_ANY (CTL_MODE_INSTANTIATED | CTL_MODE_INIT | CTL_MODE_STEP | CTL_MODE_TERMINATED | CTL_MODE_ERROR)

/* What a variable of the table (CTL_VARIABLE_TABLE) is, and which slot `index` names. */
typedef enum {
    CTL_TIME = 0,
    CTL_INPUT,              /* in[index]: the measured angles, then the exogenous inputs */
    CTL_OUTPUT,             /* V (0, 1), cmd (2, 3), the estimates, the disturbance torques */
    CTL_REAL_PARAMETER,     /* p[index]: F, x0, q, and the scalars below */
    CTL_INTEGER_PARAMETER   /* flags[index], 0 or 1 */
} CtlRole;

typedef struct {
    unsigned vr;
    const char *name;
    int role;
    int index;
    double min, max;  /* the inclusive range of a set value */
    double start;
} CtlVariable;

enum {
    CTL_NXG = CTL_NC + CTL_NG,                 /* controller state: observer or filter, then integrators */
    CTL_NS = 3 + CTL_NXG + 1 + 2 + CTL_NEXO,   /* F's input: counts, xc, g, one, V, exo */
    CTL_NROWS = CTL_NXG + 2,                   /* F's output: xc', g', cmd */
    CTL_NIN = 3 + CTL_NEXO_IN,                 /* inputs: elevation, pitch, travel, the exogenous ones */
    CTL_NOUT = 4 + CTL_NEST + 3,               /* outputs: V, cmd, estimates, w_d, w_p, w_t */
    /* the real parameters, in this order */
    CTL_P_F = 0,
    CTL_P_X0 = CTL_P_F + CTL_NROWS * CTL_NS,
    CTL_P_Q = CTL_P_X0 + CTL_NXG,
    CTL_P_TS = CTL_P_Q + 3,
    CTL_P_V_MAX,
    CTL_P_U0,
    CTL_P_HOLD_BELOW,
    CTL_P_OFF_AT,
    CTL_NPREAL
};

/* The integer parameters (flags, 0 or 1). */
enum { CTL_F_QUANTISED = 0, CTL_F_HOLD, CTL_F_OFF, CTL_F_FILTER_START, CTL_F_TABLE, CTL_NFLAGS };

/* The most samples one communication step may take. */
#define CTL_MAX_SAMPLES_PER_STEP 10000000L

typedef void CtlLogFunction(void *environment, const char *instance_name, CtlStatus status,
                            const char *category, const char *message);

/* Everything a snapshot (FMU state) holds: plain data, copied bitwise. */
typedef struct {
    CtlMode mode;
    double time, start_time, stop_time;
    int stop_time_defined;
    double in[CTL_NIN];
    double p[CTL_NPREAL];
    int flags[CTL_NFLAGS];
    double xg[CTL_NXG];  /* xc, g after the last sample */
    double V[2];         /* the voltages of the last sample (after the limit), V */
    double cmd[2];       /* the commands of the last sample (before the limit), V */
    int started;         /* 1 after the first sample */
} CtlState;

/* The signal table (resources/signals.csv), read at instantiation; not part of a snapshot. */
typedef struct {
    double *time;    /* rows, s, strictly increasing */
    double *values;  /* rows x CTL_NEXO */
    size_t rows;
} CtlTable;

typedef struct {
    CtlState s;
    CtlTable table;
    char name[128];
    CtlLogFunction *log;
    void *environment;
    int debug_logging;
    CtlState **snapshots;
    size_t n_snapshots, snapshot_capacity;
} Ctl;

/* NULL (after a message) when memory is short or the signal table cannot be read. `resources`:
 * the folder of resources/ as a plain path, or NULL. */
Ctl *ctl_new(const char *instance_name, const char *resources, CtlLogFunction *log, void *environment,
             int debug_logging);
void ctl_free(Ctl *c);
void ctl_reset(Ctl *c);

void ctl_log(const Ctl *c, CtlStatus status, const char *category, const char *format, ...)
#if defined(__MINGW32__)
    __attribute__((format(gnu_printf, 4, 5)))
#elif defined(__GNUC__)
    __attribute__((format(printf, 4, 5)))
#endif
    ;

CtlStatus ctl_check_mode(Ctl *c, const char *function, unsigned allowed);
CtlStatus ctl_check_array(Ctl *c, const char *function, const char *argument, const void *array, size_t n);

CtlStatus ctl_setup(Ctl *c, double start_time, int stop_time_defined, double stop_time);
CtlStatus ctl_enter_initialization(Ctl *c);
CtlStatus ctl_exit_initialization(Ctl *c);

CtlStatus ctl_get_real(Ctl *c, unsigned vr, double *value);
/* Sets n variables, or none: each value is checked first (Discard outside its range, Error for a
 * variable that cannot be set now), then all are taken. */
CtlStatus ctl_set_reals(Ctl *c, const unsigned vr[], size_t n, const double value[]);
CtlStatus ctl_get_integer(Ctl *c, unsigned vr, int *value);
CtlStatus ctl_set_integers(Ctl *c, const unsigned vr[], size_t n, const int value[]);

/* The samples t, t + Ts, ..., t + h - Ts with the inputs held; h must be a multiple of Ts. */
CtlStatus ctl_do_step(Ctl *c, const char *function, double t, double h);

CtlStatus ctl_snapshot_get(Ctl *c, const char *function, void **snapshot);
CtlStatus ctl_snapshot_set(Ctl *c, const char *function, const void *snapshot);
CtlStatus ctl_snapshot_free(Ctl *c, const char *function, void **snapshot);
CtlStatus ctl_snapshot_size(Ctl *c, const char *function, const void *snapshot, size_t *size);
CtlStatus ctl_snapshot_serialize(Ctl *c, const char *function, const void *snapshot, unsigned char *buffer,
                                 size_t size);
CtlStatus ctl_snapshot_deserialize(Ctl *c, const char *function, const unsigned char *buffer, size_t size,
                                   void **snapshot);

/* A file: URI (FMI 2's fmuResourceLocation) as a plain path in `out` (percent-decoded); 0 when
 * it is not one or does not fit. */
int ctl_uri_to_path(const char *uri, char *out, size_t size);

#endif
