/*
 * The physics of the 3DoF tandem-rotor helicopter (the contract: docs/plant-model.md).
 *
 * This file knows the equations and nothing of FMI. State
 *   x = [eps, rho, lambda, eps_dot, rho_dot, lambda_dot, T_f, T_b]   (rad, rad/s, N)
 * where T_f, T_b are the rotor thrust states of the optional motor lag (used when tau_m > 0).
 * Inputs u = [V_f, V_b, w_d, w_p, w_t] (V, V, N.m, N.m, N.m).
 */
#ifndef HELI_MODEL_H
#define HELI_MODEL_H

enum { HELI_NX = 8, HELI_NU = 5 };

/* Affine inputs of the linear model: clamped voltages, the three torques, and a constant 1. */
enum { HELI_NZ = 6 };

/* Mechanical stops (docs/plant-model.md, "Mechanical stops"): elevation (axis 0, state 0) and
 * pitch (axis 1, state 1) each have a lower and an upper stop; travel has none. The contact
 * state of an axis is HELI_FREE, HELI_ON_LOWER or HELI_ON_UPPER. */
enum { HELI_NAXES = 2 };
enum { HELI_ON_LOWER = -1, HELI_FREE = 0, HELI_ON_UPPER = 1 };

/* Event indicators: eps_min, eps_max, rho_min, rho_max, then the amplifier limit of V_f (upper,
 * lower) and of V_b (upper, lower). Each is > 0 away from its event. */
enum { HELI_NEVENTS = 8 };

/* A stop at or beyond +-HELI_NO_STOP rad is no stop (its indicator is the constant 1). */
#define HELI_NO_STOP 1000.0

/* An impact leaving the axis slower than this (rad/s) while the torque pushes it onto the stop
 * ends the bouncing: the axis rests on the stop (no endless sequence of ever shorter bounces). */
#define HELI_REST_RATE 1e-3

typedef enum { HELI_LINEAR = 0, HELI_NONLINEAR = 1 } HeliModelKind;

typedef struct {
    double g;      /* m/s2 */
    double K_t;    /* N/V */
    double M_f;    /* kg */
    double M_b;    /* kg */
    double M_w;    /* kg */
    double L_a;    /* m */
    double L_h;    /* m */
    double L_w;    /* m */
    double V_max;  /* V */
    double tau_m;  /* s, 0 = no motor lag */
    double b_e;    /* N.m.s/rad */
    double b_p;    /* N.m.s/rad */
    double b_t;    /* N.m.s/rad */
    double eps_min, eps_max;  /* rad, elevation stops */
    double rho_min, rho_max;  /* rad, pitch stops */
    double restitution;       /* rate after an impact / rate before, in [0, 1) */
    int model;     /* HeliModelKind */
} HeliParams;

/* What a stop did at an event, per axis (heli_apply_stops). */
typedef enum { HELI_NO_EVENT = 0, HELI_BOUNCE, HELI_REST, HELI_LIFT_OFF } HeliStopEventKind;

typedef struct {
    HeliStopEventKind kind;
    int stop;            /* HELI_ON_LOWER or HELI_ON_UPPER */
    double rate_before;  /* rad/s */
    double rate_after;   /* rad/s */
} HeliStopEvent;

/* Called for every stop event found inside heli_rk4_step_events: t is the time of the event. */
typedef void HeliEventFunction(void *context, double t, int axis, const HeliStopEvent *event);

/* Elevation (and travel) inertia (M_f+M_b) L_a^2 + M_w L_w^2, kg.m2 (paper e1 = e3). */
double heli_elevation_inertia(const HeliParams *p);

/* Pitch inertia (M_f+M_b) L_h^2, kg.m2 (paper e2). */
double heli_pitch_inertia(const HeliParams *p);

/* Hover voltage per motor, paper Eq. (2), V. */
double heli_hover_voltage(const HeliParams *p);

/* Amplifier limit: v clamped to [-v_max, v_max]. */
double heli_saturate(double v, double v_max);

/* Rotor thrusts (N) for state x and inputs u: the lag states, or K_t times the clamped voltage. */
void heli_thrusts(const HeliParams *p, const double x[HELI_NX], const double u[HELI_NU],
                  double *T_f, double *T_b);

/* dx/dt of the selected model. An axis resting on a stop (contact) stays there while the net
 * torque pushes it in: its angle and rate have zero derivatives. */
void heli_derivatives(const HeliParams *p, const int contact[HELI_NAXES], const double x[HELI_NX],
                      const double u[HELI_NU], double dx[HELI_NX]);

/* An upper bound (1/s) of |lambda| over the eigenvalues of the nonlinear model's Jacobian at
 * every state a step from x with inputs u can reach (angles anywhere, the thrust states between
 * x's and K_t times the clamped voltage): the damping rates b/J, the gravity and thrust
 * stiffness of elevation and pitch with their coupling p6, and 1/tau_m; and the rates of
 * elevation and pitch at x, the frequencies of the torques' cos and sin terms
 * (docs/plant-model.md, "Integration in Co-Simulation"). */
double heli_fastest_rate(const HeliParams *p, const double x[HELI_NX], const double u[HELI_NU]);

/* heli_fastest_rate for a total thrust (N: of both rotors, at most 2 |K_t V_max|) and the larger
 * of the elevation and pitch rates (rad/s, >= 0); it never decreases as either grows (every
 * operation on them is monotone, rounding included), so its value at the largest thrust and no
 * rate bounds the rate of every state whose lag states are within |K_t V_max|. */
double heli_fastest_rate_for(const HeliParams *p, double thrust, double angle_rate);

/* RK4 is stable for every eigenvalue in the left half plane with |h lambda| <= 2.5 (its
 * stability region holds that half disc), and accurate within it up to |h lambda| = 1 (at
 * h lambda = -1 it gives 0.375 for exp(-1) = 0.368, at -2 already 0.333 for 0.135): substeps
 * keep h * heli_fastest_rate at most this. */
#define HELI_RK4_STABLE 1.0

/* One classic Runge-Kutta (RK4) step of size h, inputs held, contact states held. */
void heli_rk4_step(const HeliParams *p, const int contact[HELI_NAXES], double x[HELI_NX],
                   const double u[HELI_NU], double h);

/* The event indicators z (HELI_NEVENTS values). A free axis: the distance to each stop; an axis
 * on a stop: the acceleration it would have if free, signed so that z > 0 while it is pressed
 * onto the stop (lift-off when z turns negative). The linear model has no stops (z = 1). */
void heli_event_indicators(const HeliParams *p, const int contact[HELI_NAXES], const double x[HELI_NX],
                           const double u[HELI_NU], double z[HELI_NEVENTS]);

/* The discrete changes of the stops at an event: a free axis within `tol` rad of a stop (or past
 * it) and moving in is put onto the stop, its rate reversed times the restitution, or brought to
 * rest on the stop when slower than HELI_REST_RATE and pushed in; an axis on a stop lifts off when
 * the torque no longer pushes it in. Returns the number of axes that changed; `events` (may be
 * NULL) says what happened per axis. */
int heli_apply_stops(const HeliParams *p, int contact[HELI_NAXES], double x[HELI_NX],
                     const double u[HELI_NU], double tol, HeliStopEvent events[HELI_NAXES]);

/* An RK4 step of size h from time t that stops at every stop event on the way: the instant is
 * found by bisection on the step length (to HELI_EVENT_TIME_TOL s), the step is taken to it,
 * the stops' changes applied (on_event is told), and the step resumes for what is left.
 * With `early` not NULL the step ends right after the first event instead, and *early is the
 * length integrated (h when there was none). Returns the number of events, or -1 after more
 * than HELI_MAX_EVENTS_PER_STEP of them. */
#define HELI_EVENT_TIME_TOL 1e-13
#define HELI_MAX_EVENTS_PER_STEP 1000
int heli_rk4_step_events(const HeliParams *p, int contact[HELI_NAXES], double x[HELI_NX],
                         const double u[HELI_NU], double t, double h, HeliEventFunction *on_event,
                         void *context, double *early);

/* The linear model as dx/dt = F x + G z with z = heli_linear_inputs(u). */
void heli_linear_system(const HeliParams *p, double F[HELI_NX][HELI_NX], double G[HELI_NX][HELI_NZ]);

/* z = [sat(V_f), sat(V_b), w_d, w_p, w_t, 1]. */
void heli_linear_inputs(const HeliParams *p, const double u[HELI_NU], double z[HELI_NZ]);

/* Exact zero-order-hold discretisation over h: x(t+h) = Phi x(t) + Gam z (F, G are not changed). */
void heli_linear_discretise(double F[HELI_NX][HELI_NX], double G[HELI_NX][HELI_NZ],
                            double h, double Phi[HELI_NX][HELI_NX], double Gam[HELI_NX][HELI_NZ]);

/* Returns NULL when the parameters are valid, else the name of the first invalid one and, in
 * *rule, what is allowed. */
const char *heli_check_params(const HeliParams *p, const char **rule);

#endif
