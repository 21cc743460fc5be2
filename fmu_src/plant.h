/*
 * One plant instance, independent of the FMI version: variables by value reference, the
 * modes of the FMI state machine, integration over a communication step, and snapshots.
 * The FMI 2.0 layer (fmi2.c) and the FMI 3.0 layer (fmi3.c) translate the standards' calls
 * into these functions; the physics lives in model.c. No globals: every instance is separate.
 */
#ifndef HELI_PLANT_H
#define HELI_PLANT_H

#include <stddef.h>

#include "model.h"

typedef enum { PLANT_OK = 0, PLANT_WARNING, PLANT_DISCARD, PLANT_ERROR, PLANT_FATAL } PlantStatus;

typedef enum { PLANT_CO_SIMULATION, PLANT_MODEL_EXCHANGE } PlantInterface;

typedef enum {
    MODE_INSTANTIATED = 1 << 0,
    MODE_INIT = 1 << 1,
    MODE_STEP = 1 << 2,       /* co-simulation: step mode */
    MODE_EVENT = 1 << 3,      /* model exchange: event mode */
    MODE_CONTINUOUS = 1 << 4, /* model exchange: continuous-time mode */
    MODE_TERMINATED = 1 << 5,
    MODE_ERROR = 1 << 6
} PlantMode;

#define MODES_ANY (MODE_INSTANTIATED | MODE_INIT | MODE_STEP | MODE_EVENT | MODE_CONTINUOUS | \
                   MODE_TERMINATED | MODE_ERROR)
#define MODES_RUNNING (MODE_STEP | MODE_EVENT | MODE_CONTINUOUS)

/* Receives every message; category is one of "logStatusError", "logStatusWarning", "logEvents". */
typedef void PlantLogFunction(void *environment, const char *instance_name, PlantStatus status,
                              const char *category, const char *message);

/* Everything a snapshot (FMU state) holds: plain data, no pointers, copied bitwise. */
typedef struct {
    PlantMode mode;
    double time;
    double start_time;
    double stop_time;
    int stop_time_defined;
    double x[HELI_NX];
    int contact[HELI_NAXES];  /* elevation, pitch: HELI_FREE or on a stop */
    double u[HELI_NU];
    HeliParams p;
    double x0[6];      /* eps0, rho0, lambda0, eps_dot0, rho_dot0, lambda_dot0 */
    double step_size;  /* s, internal integration step of co-simulation */
    /* linear model: dx/dt = F x + G z, and its exact discretisation over cached_h */
    double F[HELI_NX][HELI_NX];
    double G[HELI_NX][HELI_NZ];
    double cached_h;
    double Phi[HELI_NX][HELI_NX];
    double Gam[HELI_NX][HELI_NZ];
    /* 1/s: heli_fastest_rate_for(p, 2 |K_t V_max|, 0), the fastest rate of the parameter set
     * while the lag states are within |K_t V_max| (refresh_derived) */
    double rate_bound;
} PlantState;

/* The most RK4 substeps one communication step may take (about 0.2 s of work): a longer step is
 * refused with Discard and a message saying to raise step_size or to take shorter steps. */
#define PLANT_MAX_SUBSTEPS 1000000

/* A communication step below this (s) is refused: RK4's weights h/2, h/6 would underflow (the
 * subnormal step 5e-324 has h/6 == 0) and an OK step would leave the state unchanged. */
#define PLANT_SMALLEST_STEP 1e-300

/* A time constant tau_m > 0 below this (s) is refused: the lag's rate 1/tau_m would be beyond
 * any integration step (tau_m = 0 switches the lag off). */
#define PLANT_TAU_M_SMALLEST 1e-6

typedef struct {
    PlantState s;
    PlantInterface interface;
    char name[128];
    PlantLogFunction *log;
    void *environment;
    int debug_logging;
    int early_return_allowed;  /* FMI 3 Co-Simulation: doStep may end at a stop event */
    int returned_early;        /* the last doStep ended early, at s.time */
    /* the snapshots (FMU states) this instance handed out and has not freed */
    PlantState **snapshots;
    size_t n_snapshots;
    size_t snapshot_capacity;
} Plant;

/* NULL (after a message) when memory is short or the default values fail validation. */
Plant *plant_new(const char *instance_name, PlantInterface interface, PlantLogFunction *log,
                 void *environment, int debug_logging);
/* Frees the instance and every snapshot it handed out that was not freed. */
void plant_free(Plant *plant);
void plant_reset(Plant *plant);

void plant_log(const Plant *plant, PlantStatus status, const char *category, const char *format, ...)
#if defined(__MINGW32__)
    /* mingw-w64 builds use its C99 printf (__USE_MINGW_ANSI_STDIO, set by CMakeLists.txt), not msvcrt's */
    __attribute__((format(gnu_printf, 4, 5)))
#elif defined(__GNUC__)
    __attribute__((format(printf, 4, 5)))
#endif
    ;

/* Error status and a message when the current mode is not in `allowed`. */
PlantStatus plant_check_mode(Plant *plant, const char *function, unsigned allowed);

/* Error status and a message when a pointer argument is NULL while n > 0. */
PlantStatus plant_check_array(Plant *plant, const char *function, const char *argument,
                              const void *array, size_t n);

PlantStatus plant_setup(Plant *plant, double start_time, int stop_time_defined, double stop_time);
PlantStatus plant_enter_initialization(Plant *plant);
PlantStatus plant_exit_initialization(Plant *plant);

PlantStatus plant_get_real(Plant *plant, unsigned vr, double *value);
/* Sets n variables, or none: each value is checked first (Discard for one outside its range,
 * Error for a variable that cannot be set now), then all are taken. */
PlantStatus plant_set_reals(Plant *plant, const unsigned vr[], size_t n, const double value[]);
PlantStatus plant_get_integer(Plant *plant, unsigned vr, int *value);
PlantStatus plant_set_integers(Plant *plant, const unsigned vr[], size_t n, const int value[]);

/* Co-simulation: advance from t to t + h with the inputs held (zero-order hold). */
PlantStatus plant_do_step(Plant *plant, const char *function, double t, double h);

/* Model exchange. */
PlantStatus plant_set_time(Plant *plant, double t);
PlantStatus plant_set_states(Plant *plant, const double x[], size_t n);
PlantStatus plant_get_states(Plant *plant, double x[], size_t n);
PlantStatus plant_get_derivatives(Plant *plant, double dx[], size_t n);
PlantStatus plant_get_nominals(Plant *plant, double nominals[], size_t n);
PlantStatus plant_get_event_indicators(Plant *plant, double z[], size_t n);
/* Event mode: the stops' discrete changes; *states_changed says whether x was reset. */
PlantStatus plant_update_discrete_states(Plant *plant, int *states_changed);

/* Snapshots (FMU states). Each is a PlantState the instance allocated and keeps in its registry;
 * a pointer that is not there (freed, from another instance, random) is refused without being
 * read. A state is restored only after the checks a set value gets (the one validation path).
 * Serialised form = header (magic, model hash, size) + PlantState. */
PlantStatus plant_snapshot_get(Plant *plant, const char *function, void **snapshot);
PlantStatus plant_snapshot_set(Plant *plant, const char *function, const void *snapshot);
PlantStatus plant_snapshot_free(Plant *plant, const char *function, void **snapshot);
PlantStatus plant_snapshot_size(Plant *plant, const char *function, const void *snapshot, size_t *size);
PlantStatus plant_snapshot_serialize(Plant *plant, const char *function, const void *snapshot,
                                     unsigned char *buffer, size_t size);
PlantStatus plant_snapshot_deserialize(Plant *plant, const char *function, const unsigned char *buffer,
                                       size_t size, void **snapshot);

#endif
