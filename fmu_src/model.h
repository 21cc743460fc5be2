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
    int model;     /* HeliModelKind */
} HeliParams;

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

/* dx/dt of the selected model. */
void heli_derivatives(const HeliParams *p, const double x[HELI_NX], const double u[HELI_NU],
                      double dx[HELI_NX]);

/* One classic Runge-Kutta (RK4) step of size h, inputs held. */
void heli_rk4_step(const HeliParams *p, double x[HELI_NX], const double u[HELI_NU], double h);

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
