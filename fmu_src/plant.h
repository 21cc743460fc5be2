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
} PlantState;

typedef struct {
    PlantState s;
    PlantInterface interface;
    char name[128];
    PlantLogFunction *log;
    void *environment;
    int debug_logging;
    int early_return_allowed;  /* FMI 3 Co-Simulation: doStep may end at a stop event */
    int returned_early;        /* the last doStep ended early, at s.time */
} Plant;

Plant *plant_new(const char *instance_name, PlantInterface interface, PlantLogFunction *log,
                 void *environment, int debug_logging);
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
PlantStatus plant_set_real(Plant *plant, unsigned vr, double value);
PlantStatus plant_get_integer(Plant *plant, unsigned vr, int *value);
PlantStatus plant_set_integer(Plant *plant, unsigned vr, int value);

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

/* Snapshots: serialised form = header + PlantState. */
size_t plant_serialized_size(void);
void plant_serialize(const PlantState *state, unsigned char *buffer);
PlantStatus plant_deserialize(Plant *plant, const char *function, const unsigned char *buffer, size_t size,
                              PlantState *state);

#endif
