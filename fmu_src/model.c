/*
 * The physics of the 3DoF helicopter: equations, RK4, exact discretisation of the linear model.
 * See model.h and docs/plant-model.md. No FMI here.
 */
#include "model.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

double heli_elevation_inertia(const HeliParams *p) {
    return (p->M_f + p->M_b) * p->L_a * p->L_a + p->M_w * p->L_w * p->L_w;
}

double heli_pitch_inertia(const HeliParams *p) {
    return (p->M_f + p->M_b) * p->L_h * p->L_h;
}

double heli_hover_voltage(const HeliParams *p) {
    return ((p->M_f + p->M_b) * p->L_a - p->M_w * p->L_w) * p->g / (2.0 * p->K_t * p->L_a);
}

double heli_saturate(double v, double v_max) {
    if (v > v_max) return v_max;
    if (v < -v_max) return -v_max;
    return v;
}

void heli_thrusts(const HeliParams *p, const double x[HELI_NX], const double u[HELI_NU],
                  double *T_f, double *T_b) {
    if (p->tau_m > 0.0) {
        *T_f = x[6];
        *T_b = x[7];
    } else {
        *T_f = p->K_t * heli_saturate(u[0], p->V_max);
        *T_b = p->K_t * heli_saturate(u[1], p->V_max);
    }
}

static void lag_rates(const HeliParams *p, const double x[HELI_NX], const double u[HELI_NU],
                      double dx[HELI_NX]) {
    if (p->tau_m > 0.0) {
        dx[6] = (p->K_t * heli_saturate(u[0], p->V_max) - x[6]) / p->tau_m;
        dx[7] = (p->K_t * heli_saturate(u[1], p->V_max) - x[7]) / p->tau_m;
    } else {
        dx[6] = 0.0;
        dx[7] = 0.0;
    }
}

/* Nonlinear equations (model = 1):
 *   J_e eps''    = L_a (T_f + T_b) cos(rho) - g ((M_f+M_b) L_a - M_w L_w) cos(eps) - b_e eps' - w_d
 *   J_p rho''    = L_h (T_f - T_b) - g (M_f - M_b) L_h cos(rho) - p6 eps'' - b_p rho' + w_p
 *   J_t lambda'' = -L_a (T_f + T_b) sin(rho) cos(eps) - b_t lambda' + w_t
 * with J_t = J_e and p6 = (M_f - M_b) L_a L_h (paper Eq. 1).
 *
 * An axis on a stop keeps the acceleration zero while it would push into the stop (the stop's
 * reaction), so the pitch equation sees eps'' = 0 while the elevation rests on its stop. The
 * free accelerations (as if no stop held the axis) go to free[] when it is not NULL. */
static double held(int contact, double accel) {
    if (contact == HELI_ON_LOWER && accel < 0.0) return 0.0;
    if (contact == HELI_ON_UPPER && accel > 0.0) return 0.0;
    return accel;
}

static inline void nonlinear_accelerations(const HeliParams *p, const int contact[HELI_NAXES],
                                    const double x[HELI_NX], const double u[HELI_NU], double acc[3],
                                    double free[HELI_NAXES]) {
    double T_f, T_b;
    const double J_e = heli_elevation_inertia(p);
    const double J_p = heli_pitch_inertia(p);
    const double eps = x[0], rho = x[1];
    const double cos_rho = cos(rho), cos_eps = cos(eps);
    heli_thrusts(p, x, u, &T_f, &T_b);

    const double gravity = p->g * ((p->M_f + p->M_b) * p->L_a - p->M_w * p->L_w) * cos_eps;
    const double free_eps = (p->L_a * (T_f + T_b) * cos_rho - gravity - p->b_e * x[3] - u[2]) / J_e;
    const double dd_eps = held(contact[0], free_eps);
    const double p6 = (p->M_f - p->M_b) * p->L_a * p->L_h;
    const double free_rho = (p->L_h * (T_f - T_b) - p->g * (p->M_f - p->M_b) * p->L_h * cos_rho
                             - p6 * dd_eps - p->b_p * x[4] + u[3]) / J_p;
    acc[0] = dd_eps;
    acc[1] = held(contact[1], free_rho);
    acc[2] = (-p->L_a * (T_f + T_b) * sin(rho) * cos_eps - p->b_t * x[5] + u[4]) / J_e;
    if (free) {
        free[0] = free_eps;
        free[1] = free_rho;
    }
}

static void nonlinear_derivatives(const HeliParams *p, const int contact[HELI_NAXES],
                                  const double x[HELI_NX], const double u[HELI_NU], double dx[HELI_NX]) {
    double acc[3];
    nonlinear_accelerations(p, contact, x, u, acc, NULL);
    dx[0] = x[3];
    dx[1] = x[4];
    dx[2] = x[5];
    dx[3] = acc[0];
    dx[4] = acc[1];
    dx[5] = acc[2];
    /* resting on a stop: the angle does not move either */
    if (contact[0] != HELI_FREE && acc[0] == 0.0) dx[0] = 0.0;
    if (contact[1] != HELI_FREE && acc[1] == 0.0) dx[1] = 0.0;
    lag_rates(p, x, u, dx);
}

/* Linear model (model = 0): the paper's Eq. (4) with D of Eq. (11), plus viscous friction and
 * the pitch and travel torques; the voltage deviations are from the hover voltage u0. */
void heli_linear_system(const HeliParams *p, double F[HELI_NX][HELI_NX], double G[HELI_NX][HELI_NZ]) {
    const double J_e = heli_elevation_inertia(p);
    const double J_p = heli_pitch_inertia(p);
    const double u0 = heli_hover_voltage(p);
    const double a1 = -2.0 * u0 * p->K_t * p->L_a;
    memset(F, 0, sizeof(double) * HELI_NX * HELI_NX);
    memset(G, 0, sizeof(double) * HELI_NX * HELI_NZ);
    F[0][3] = 1.0;
    F[1][4] = 1.0;
    F[2][5] = 1.0;
    F[3][3] = -p->b_e / J_e;
    F[4][4] = -p->b_p / J_p;
    F[5][5] = -p->b_t / J_e;
    F[5][1] = a1 / J_e;
    G[3][2] = -1.0 / J_e;
    G[4][3] = 1.0 / J_p;
    G[5][4] = 1.0 / J_e;
    G[3][5] = -2.0 * p->K_t * p->L_a * u0 / J_e;
    if (p->tau_m > 0.0) {
        /* thrust states drive the axes; they follow K_t * V with the lag */
        F[3][6] = F[3][7] = p->L_a / J_e;
        F[4][6] = p->L_h / J_p;
        F[4][7] = -p->L_h / J_p;
        F[6][6] = F[7][7] = -1.0 / p->tau_m;
        G[6][0] = G[7][1] = p->K_t / p->tau_m;
    } else {
        G[3][0] = G[3][1] = p->K_t * p->L_a / J_e;
        G[4][0] = p->K_t * p->L_h / J_p;
        G[4][1] = -p->K_t * p->L_h / J_p;
    }
}

void heli_linear_inputs(const HeliParams *p, const double u[HELI_NU], double z[HELI_NZ]) {
    z[0] = heli_saturate(u[0], p->V_max);
    z[1] = heli_saturate(u[1], p->V_max);
    z[2] = u[2];
    z[3] = u[3];
    z[4] = u[4];
    z[5] = 1.0;
}

static void linear_derivatives(const HeliParams *p, const double x[HELI_NX], const double u[HELI_NU],
                               double dx[HELI_NX]) {
    double F[HELI_NX][HELI_NX], G[HELI_NX][HELI_NZ], z[HELI_NZ];
    heli_linear_system(p, F, G);
    heli_linear_inputs(p, u, z);
    for (int i = 0; i < HELI_NX; i++) {
        double s = 0.0;
        for (int j = 0; j < HELI_NX; j++) s += F[i][j] * x[j];
        for (int j = 0; j < HELI_NZ; j++) s += G[i][j] * z[j];
        dx[i] = s;
    }
}

void heli_derivatives(const HeliParams *p, const int contact[HELI_NAXES], const double x[HELI_NX],
                      const double u[HELI_NU], double dx[HELI_NX]) {
    if (p->model == HELI_LINEAR) {
        linear_derivatives(p, x, u, dx);
    } else {
        nonlinear_derivatives(p, contact, x, u, dx);
    }
}

/* The Jacobian's (eps, rho) block is a quadratic eigenvalue problem (lambda^2 + lambda C + K) v = 0
 * (rates C, stiffness K, bounded entrywise over all angles), so |lambda| <= |C| + sqrt(|K|) in
 * the max-row-sum norm; travel (0, -b_t/J_e) and the lag (-1/tau_m) are triangular blocks. */
double heli_fastest_rate_for(const HeliParams *p, double thrust, double angle_rate) {
    const double J_e = heli_elevation_inertia(p), J_p = heli_pitch_inertia(p);
    const double p6 = fabs((p->M_f - p->M_b) * p->L_a * p->L_h) / J_p;
    /* d eps''/d(eps, rho, eps'), d rho''/d(eps, rho, eps', rho') */
    const double e_eps = p->g * fabs((p->M_f + p->M_b) * p->L_a - p->M_w * p->L_w) / J_e;
    const double e_rho = p->L_a * thrust / J_e, c_e = p->b_e / J_e;
    const double r_eps = p6 * e_eps, r_rho = p->g * fabs(p->M_f - p->M_b) * p->L_h / J_p + p6 * e_rho;
    const double c = fmax(c_e, p6 * c_e + p->b_p / J_p), k = fmax(e_eps + e_rho, r_eps + r_rho);
    double rate = fmax(c + sqrt(k), p->b_t / J_e);
    if (p->tau_m > 0.0) rate = fmax(rate, 1.0 / p->tau_m);
    /* the torques go with cos and sin of the angles: an angle turning at w rad/s makes them
     * signals of frequency w, which a substep must resolve as well */
    return fmax(rate, angle_rate);
}

double heli_fastest_rate(const HeliParams *p, const double x[HELI_NX], const double u[HELI_NU]) {
    const double T_f = fabs(p->K_t * heli_saturate(u[0], p->V_max));
    const double T_b = fabs(p->K_t * heli_saturate(u[1], p->V_max));
    const double thrust = p->tau_m > 0.0 ? fmax(fabs(x[6]), T_f) + fmax(fabs(x[7]), T_b) : T_f + T_b;
    return heli_fastest_rate_for(p, thrust, fmax(fabs(x[3]), fabs(x[4])));
}

void heli_rk4_step(const HeliParams *p, const int contact[HELI_NAXES], double x[HELI_NX],
                   const double u[HELI_NU], double h) {
    double k1[HELI_NX], k2[HELI_NX], k3[HELI_NX], k4[HELI_NX], xt[HELI_NX];
    int i;
    heli_derivatives(p, contact, x, u, k1);
    for (i = 0; i < HELI_NX; i++) xt[i] = x[i] + 0.5 * h * k1[i];
    heli_derivatives(p, contact, xt, u, k2);
    for (i = 0; i < HELI_NX; i++) xt[i] = x[i] + 0.5 * h * k2[i];
    heli_derivatives(p, contact, xt, u, k3);
    for (i = 0; i < HELI_NX; i++) xt[i] = x[i] + h * k3[i];
    heli_derivatives(p, contact, xt, u, k4);
    for (i = 0; i < HELI_NX; i++) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

/* ---- mechanical stops: event indicators, resets, event location --------------------------- */

static int has_lower(double stop) { return stop > -HELI_NO_STOP; }
static int has_upper(double stop) { return stop < HELI_NO_STOP; }

static void axis_stops(const HeliParams *p, int axis, double *lower, double *upper) {
    *lower = axis == 0 ? p->eps_min : p->rho_min;
    *upper = axis == 0 ? p->eps_max : p->rho_max;
}

void heli_event_indicators(const HeliParams *p, const int contact[HELI_NAXES], const double x[HELI_NX],
                           const double u[HELI_NU], double z[HELI_NEVENTS]) {
    double acc[3], free[HELI_NAXES] = {0.0, 0.0};
    const int nonlinear = p->model != HELI_LINEAR;
    /* the accelerations only matter for an axis on a stop */
    if (nonlinear && (contact[0] != HELI_FREE || contact[1] != HELI_FREE)) {
        nonlinear_accelerations(p, contact, x, u, acc, free);
    }
    for (int a = 0; a < HELI_NAXES; a++) {
        double lower, upper;
        axis_stops(p, a, &lower, &upper);
        z[2 * a] = !nonlinear || !has_lower(lower) ? 1.0
                   : contact[a] == HELI_ON_LOWER ? -free[a] : x[a] - lower;
        z[2 * a + 1] = !nonlinear || !has_upper(upper) ? 1.0
                       : contact[a] == HELI_ON_UPPER ? free[a] : upper - x[a];
    }
    z[4] = p->V_max - u[0];
    z[5] = u[0] + p->V_max;
    z[6] = p->V_max - u[1];
    z[7] = u[1] + p->V_max;
}

/* The free acceleration of `axis` with the angle on `stop` and the rate zero (the other axis
 * as it is). */
static double free_acceleration_at(const HeliParams *p, const int contact[HELI_NAXES],
                                   const double x[HELI_NX], const double u[HELI_NU], int axis,
                                   double stop) {
    double xs[HELI_NX], acc[3], free[HELI_NAXES];
    int c[HELI_NAXES];
    memcpy(xs, x, sizeof(xs));
    memcpy(c, contact, sizeof(c));
    xs[axis] = stop;
    xs[3 + axis] = 0.0;
    c[axis] = HELI_FREE;
    nonlinear_accelerations(p, c, xs, u, acc, free);
    return free[axis];
}

/* One axis at an event; side = HELI_ON_LOWER or HELI_ON_UPPER (the sign that points into it). */
static int impact(const HeliParams *p, int contact[HELI_NAXES], double x[HELI_NX], const double u[HELI_NU],
                  int axis, int side, double stop, HeliStopEvent *event) {
    const double before = x[3 + axis];
    const double after = -p->restitution * before;
    const double pushed = side * free_acceleration_at(p, contact, x, u, axis, stop);  /* > 0: pushes in */
    x[axis] = stop;
    event->stop = side;
    event->rate_before = before;
    if (fabs(after) < HELI_REST_RATE && pushed >= 0.0) {
        x[3 + axis] = 0.0;
        contact[axis] = side;
        event->kind = HELI_REST;
    } else {
        x[3 + axis] = after;
        event->kind = before != 0.0 ? HELI_BOUNCE : HELI_NO_EVENT;
    }
    event->rate_after = x[3 + axis];
    return event->kind != HELI_NO_EVENT;
}

int heli_apply_stops(const HeliParams *p, int contact[HELI_NAXES], double x[HELI_NX],
                     const double u[HELI_NU], double tol, HeliStopEvent events[HELI_NAXES]) {
    HeliStopEvent none[HELI_NAXES];
    int changed = 0;
    if (!events) events = none;
    memset(events, 0, sizeof(HeliStopEvent) * HELI_NAXES);
    if (p->model == HELI_LINEAR) return 0;
    for (int a = 0; a < HELI_NAXES; a++) {  /* elevation first: pitch feels its reaction */
        double lower, upper;
        HeliStopEvent *e = &events[a];
        axis_stops(p, a, &lower, &upper);
        if (contact[a] == HELI_FREE) {
            if (has_lower(lower) && x[a] <= lower + tol && x[3 + a] <= 0.0) {
                changed += impact(p, contact, x, u, a, HELI_ON_LOWER, lower, e);
            } else if (has_upper(upper) && x[a] >= upper - tol && x[3 + a] >= 0.0) {
                changed += impact(p, contact, x, u, a, HELI_ON_UPPER, upper, e);
            }
        } else {
            const double stop = contact[a] == HELI_ON_LOWER ? lower : upper;
            const double pushed = contact[a] * free_acceleration_at(p, contact, x, u, a, stop);
            if (pushed < 0.0) {
                e->kind = HELI_LIFT_OFF;
                e->stop = contact[a];
                e->rate_before = e->rate_after = x[3 + a];
                contact[a] = HELI_FREE;
                changed++;
            }
        }
    }
    return changed;
}

/* Whether a stop indicator that was >= 0 at z0 is < 0 after an RK4 step of length tau. A free
 * axis's indicators are its distances to the stops: compared directly, without the rest. */
static int crossed(const HeliParams *p, const int contact[HELI_NAXES], const double x0[HELI_NX],
                   const double u[HELI_NU], const double z0[HELI_NEVENTS], double tau, double x[HELI_NX]) {
    double z[HELI_NEVENTS];
    memcpy(x, x0, sizeof(double) * HELI_NX);
    heli_rk4_step(p, contact, x, u, tau);
    if (contact[0] == HELI_FREE && contact[1] == HELI_FREE) {
        for (int a = 0; a < HELI_NAXES; a++) {
            double lower, upper;
            axis_stops(p, a, &lower, &upper);
            if ((has_lower(lower) && z0[2 * a] >= 0.0 && x[a] < lower) ||
                (has_upper(upper) && z0[2 * a + 1] >= 0.0 && x[a] > upper)) {
                return 1;
            }
        }
        return 0;
    }
    heli_event_indicators(p, contact, x, u, z);
    for (int i = 0; i < 2 * HELI_NAXES; i++) {
        if (z0[i] >= 0.0 && z[i] < 0.0) return 1;
    }
    return 0;
}

int heli_rk4_step_events(const HeliParams *p, int contact[HELI_NAXES], double x[HELI_NX],
                         const double u[HELI_NU], double t, double h, HeliEventFunction *on_event,
                         void *context, double *early) {
    double left = h, x1[HELI_NX], z0[HELI_NEVENTS];
    int events = 0;
    if (early) *early = h;
    if (p->model == HELI_LINEAR) {
        heli_rk4_step(p, contact, x, u, h);
        return 0;
    }
    for (;;) {
        double lo = 0.0, hi = left;
        if (contact[0] == HELI_FREE && contact[1] == HELI_FREE) {
            for (int i = 0; i < HELI_NEVENTS; i++) z0[i] = 1.0;  /* free: within the stops (crossed) */
        } else {
            heli_event_indicators(p, contact, x, u, z0);
        }
        if (!crossed(p, contact, x, u, z0, left, x1)) {
            memcpy(x, x1, sizeof(x1));
            return events;
        }
        while (hi - lo > HELI_EVENT_TIME_TOL) {  /* bisection: the first crossing lies in (lo, hi] */
            const double mid = 0.5 * (lo + hi);
            if (mid <= lo || mid >= hi) break;
            if (crossed(p, contact, x, u, z0, mid, x1)) hi = mid; else lo = mid;
        }
        crossed(p, contact, x, u, z0, hi, x1);
        memcpy(x, x1, sizeof(x1));
        {
            HeliStopEvent what[HELI_NAXES];
            heli_apply_stops(p, contact, x, u, 0.0, what);
            for (int a = 0; a < HELI_NAXES; a++) {
                if (what[a].kind != HELI_NO_EVENT && on_event) on_event(context, t + (h - left) + hi, a, &what[a]);
            }
        }
        if (++events > HELI_MAX_EVENTS_PER_STEP) return -1;
        if (hi >= left) return events;
        if (early) {
            *early = (h - left) + hi;
            return events;
        }
        left -= hi;
    }
}

/* ---- matrix exponential of the augmented matrix [[F h, G h], [0, 0]] --------------------- */

enum { AUG = HELI_NX + HELI_NZ };

static void matmul(double a[AUG][AUG], double b[AUG][AUG], double c[AUG][AUG]) {
    for (int i = 0; i < AUG; i++) {
        for (int j = 0; j < AUG; j++) {
            double s = 0.0;
            for (int k = 0; k < AUG; k++) s += a[i][k] * b[k][j];
            c[i][j] = s;
        }
    }
}

static double norm1(double a[AUG][AUG]) {
    double best = 0.0;
    for (int j = 0; j < AUG; j++) {
        double s = 0.0;
        for (int i = 0; i < AUG; i++) s += fabs(a[i][j]);
        if (s > best) best = s;
    }
    return best;
}

/* Scaling and squaring with a Taylor series, truncated once a term no longer changes the sum. */
static void expm(double m[AUG][AUG], double e[AUG][AUG]) {
    double a[AUG][AUG], term[AUG][AUG], tmp[AUG][AUG];
    int squarings = 0;
    double scale = 1.0;
    const double n = norm1(m);
    while (n * scale > 0.25) {
        scale *= 0.5;
        squarings++;
    }
    for (int i = 0; i < AUG; i++) {
        for (int j = 0; j < AUG; j++) {
            a[i][j] = m[i][j] * scale;
            e[i][j] = (i == j) ? 1.0 : 0.0;
            term[i][j] = (i == j) ? 1.0 : 0.0;
        }
    }
    for (int k = 1; k <= 30; k++) {
        matmul(term, a, tmp);
        double biggest = 0.0;
        for (int i = 0; i < AUG; i++) {
            for (int j = 0; j < AUG; j++) {
                term[i][j] = tmp[i][j] / k;
                e[i][j] += term[i][j];
                if (fabs(term[i][j]) > biggest) biggest = fabs(term[i][j]);
            }
        }
        if (biggest < 1e-20) break;
    }
    for (int s = 0; s < squarings; s++) {
        matmul(e, e, tmp);
        memcpy(e, tmp, sizeof(tmp));
    }
}

void heli_linear_discretise(double F[HELI_NX][HELI_NX], double G[HELI_NX][HELI_NZ],
                            double h, double Phi[HELI_NX][HELI_NX], double Gam[HELI_NX][HELI_NZ]) {
    double m[AUG][AUG], e[AUG][AUG];
    memset(m, 0, sizeof(m));
    for (int i = 0; i < HELI_NX; i++) {
        for (int j = 0; j < HELI_NX; j++) m[i][j] = F[i][j] * h;
        for (int j = 0; j < HELI_NZ; j++) m[i][HELI_NX + j] = G[i][j] * h;
    }
    expm(m, e);
    for (int i = 0; i < HELI_NX; i++) {
        for (int j = 0; j < HELI_NX; j++) Phi[i][j] = e[i][j];
        for (int j = 0; j < HELI_NZ; j++) Gam[i][j] = e[i][HELI_NX + j];
    }
}

/* ---- parameter validity ------------------------------------------------------------------ */

const char *heli_check_params(const HeliParams *p, const char **rule) {
    static const char positive[] = "a finite number > 0";
    static const char non_negative[] = "a finite number >= 0";
    const struct { const char *name; double value; int strict; } checks[] = {
        {"K_t", p->K_t, 1},   {"M_f", p->M_f, 1},   {"M_b", p->M_b, 1},   {"M_w", p->M_w, 1},
        {"L_a", p->L_a, 1},   {"L_h", p->L_h, 1},   {"L_w", p->L_w, 1},   {"V_max", p->V_max, 1},
        {"g", p->g, 0},       {"tau_m", p->tau_m, 0}, {"b_e", p->b_e, 0}, {"b_p", p->b_p, 0},
        {"b_t", p->b_t, 0},
    };
    for (size_t i = 0; i < sizeof(checks) / sizeof(checks[0]); i++) {
        const double v = checks[i].value;
        const int ok = isfinite(v) && (checks[i].strict ? v > 0.0 : v >= 0.0);
        if (!ok) {
            *rule = checks[i].strict ? positive : non_negative;
            return checks[i].name;
        }
    }
    if (p->model != HELI_LINEAR && p->model != HELI_NONLINEAR) {
        *rule = "0 (linear) or 1 (nonlinear)";
        return "model";
    }
    if (!(isfinite(p->restitution) && p->restitution >= 0.0 && p->restitution < 1.0)) {
        *rule = "a number in [0, 1)";
        return "restitution";
    }
    {
        const struct { const char *name; double value; double other; } stops[] = {
            {"eps_min", p->eps_min, p->eps_max}, {"eps_max", p->eps_max, p->eps_min},
            {"rho_min", p->rho_min, p->rho_max}, {"rho_max", p->rho_max, p->rho_min},
        };
        for (size_t i = 0; i < sizeof(stops) / sizeof(stops[0]); i++) {
            if (!isfinite(stops[i].value)) {
                *rule = "a finite number (a stop at or beyond +-1000 rad is no stop)";
                return stops[i].name;
            }
        }
        for (size_t i = 0; i < sizeof(stops) / sizeof(stops[0]); i += 2) {
            if (!(stops[i].value < stops[i].other)) {
                *rule = i == 0 ? "a number below eps_max" : "a number below rho_max";
                return stops[i].name;
            }
        }
    }
    *rule = NULL;
    return NULL;
}
