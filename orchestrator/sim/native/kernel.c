/*
 * The closed-loop kernel: the sampled-data loop of orchestrator/sim/master.py for a chunk of
 * samples of one or many runs, entirely in C. Per sample and run, in the master's order:
 *
 *   check the plant outputs (finite, within the limits), else the run has diverged;
 *   counts = floor((y + offset) / q)           (the encoder; y itself without quantisation)
 *   exogenous block <- this sample's [w_d, w_p, w_t, r_eps, r_lam, exc_f, exc_b, plan...]
 *   [xc', g', cmd] = F s                        (the compiled affine map, orchestrator/sim/compiled.py)
 *   g' <- g while the measured elevation is at or below hold_below (conditional integration)
 *   xc, g <- xc', g';  V = clip(cmd, -V_max, V_max), or 0 from the sample off_sample on (motors cut)
 *   record the sample as the columns of SIGNALS (when the run records), add it to the run's
 *   metrics (when it is kept); set the inputs, doStep(k h, h), get the outputs (with a computation
 *   delay, the voltage inputs are those of the sample before: V and the held pair swap around the step).
 *
 * The arithmetic is numpy's, operation for operation, so that a run's numbers equal those of the
 * Python path bitwise: F s is the elementwise products summed as numpy's add.reduce sums a
 * contiguous row (pairwise, eight accumulators: pairwise_dot), and the compiler may not contract
 * a * b + c (C99 without extensions: -ffp-contract=off). Time signals and sensor noise are sampled by
 * Python into arrays per chunk; nothing here knows the blocks, only the map.
 *
 * The runs are independent, so a chunk runs one run after the other (each run's matrix, row,
 * FMU and metrics stay in cache), and the metrics of heli3dof.sim.metrics.OnlineMetrics are kept
 * here per run, sample by sample, with the same comparisons and the sums in the same order
 * (HeliMetrics; HeliStep per change of a reference command); Python finishes them.
 */
#include <math.h>
#include <stdlib.h>

#include "lockstep.h"

enum { N_SIGNALS = 36 };  /* F has at most 128 columns (native.MAX_COLUMNS) */

static const double SETTLING_FRACTION = 0.02, SETTLING_BAND = 2e-3;  /* heli3dof.sim.metrics */

/* One change of a reference command (metrics.Change: set by Python) and its running figures
 * (metrics._StepState), over the samples of its window [start, end). */
typedef struct {
    long axis;                  /* 0 elevation, 1 travel */
    double start, end, steady_from;  /* s */
    double initial, final, sign, band, rise_low, rise_high;  /* rad; sign +-1 */
    long count, steady_count, clamped, on_stop;
    long have_low, have_high;   /* the first samples at 10 % and 90 % of the step seen */
    double t_low, t_high;
    double over;                /* max (y - final) sign */
    long outside;               /* 0 never outside the band, 1 the last sample was, 2 inside since settled_at */
    double settled_at;
    double sum_sq, steady_sum;  /* sums of (r - y)^2 over the window and of r - y over its last second */
    double peak_pitch, peak_voltage;
} HeliStep;

/* Running figures of |elevation error| from some sample on (metrics._Deviation): the peak, its
 * time, the largest error, and the samples whose |error| is above every later one and above the
 * smallest band the run can still get (values decreasing from the bottom of the stack). */
typedef struct {
    double peak, peak_time, max_error;
    double *value;
    long *index;
    long size, capacity;
} HeliDeviation;

/* One run's metrics (metrics.OnlineMetrics), over the samples kept (every `every`-th, the last). */
typedef struct {
    long count, onset;          /* samples added; index of the first with a torque (-1: none yet) */
    double t_first, t_second, t_last;
    long clamped;               /* samples with a command clamped */
    double peak_voltage;
    HeliDeviation since;        /* from the onset on */
    double *tail;               /* ring of [t, w_d_est, w_d], the last tail_capacity samples added */
    long tail_capacity;
    int failed;                 /* out of memory */
    double stop[4];             /* on a stop: eps <= stop[0], eps >= stop[1], rho <= stop[2], rho >= stop[3] */
    double max_dev[3], max_dev_time[3];  /* |r_eps - eps|, |r_lam - lam|, |rho|: largest, its time */
    long on_stop[5];            /* samples on eps_min, eps_max, rho_min, rho_max, on any */
    HeliStep *steps;            /* the changes of the run's references */
    long n_steps;
} HeliMetrics;

typedef struct {
    size_t runs, width;         /* runs, doubles per working row */
    size_t s0, ns;              /* F's input: working-row columns [s0, s0 + ns) */
    size_t out0, nout;          /* F's output: columns [out0, out0 + nout) */
    size_t xc, nxg, ng;         /* controller state and integrators: [xc, xc + nxg) <- [out0, ...);
                                 * the last ng of them are the integrators (g) */
    size_t y, counts, v, cmd;   /* outputs (6), counts (3), applied voltages (2), commands (2) */
    size_t exo, nexo, nplan;    /* the exogenous block (nexo columns: [w_d, w_p, w_t, r_eps, r_lam,
                                 * exc_f, exc_b] and the tracking servo's plan, nplan of them) */
    size_t ref;                 /* the reference commands r_eps, r_lam the figures measure against */
    int quantised, observer;
    double h;                   /* s */
    long n;                     /* samples of a run, t_0 ... t_{n-1} */
    long every;                 /* the metrics take every `every`-th sample and the last */
    const double *F;            /* runs x nout x ns, row major */
    const double *q;            /* runs x 3, rad per count */
    const double *v_max;        /* runs, V */
    const double *u0;           /* runs, V: hover voltage */
    const double *gain;         /* runs, V per N m: compensation gain */
    const double *limits;       /* runs x 6: |y| <= limit, else diverged */
    const double *hold_below;   /* runs, rad: integrators hold at or below it (-inf: never) */
    const long *off_sample;     /* runs: the motors get 0 V from this sample on (n: never) */
    const long *source;         /* runs: which exogenous block the run reads */
    double *W;                  /* runs x width: the working rows */
    const HeliInstance *plants; /* runs; inputs read W + v (5 values), outputs go to W + y */
    long *ended;                /* runs: first sample no longer valid (n while running) */
    int *status;                /* runs: 0 running or done, 1 diverged, 2 plant error */
    int *fmi_status;            /* runs: the FMI status of a failed step */
    double *y_end;              /* runs x 6: the outputs that ended a diverged run */
    HeliMetrics *metrics;       /* runs */
    const int *delay;           /* runs: 1 when the plant steps with the voltages of the sample before */
    double *held;               /* runs x 2: those voltages (V), for the runs with delay */
} HeliKernel;

long heli_kernel_run(const HeliKernel *k, long k0, long count, const double *exo, long exo_capacity,
                     const double *offset, long offset_stride, double *const *dest);
void heli_metrics_free(HeliMetrics *m, size_t runs);

/* sum(f * s) for n <= 128 as numpy's add.reduce sums the contiguous products f[j] * s[j]
 * (DOUBLE_pairwise_sum: below 8 terms in order; else eight accumulators over blocks of eight, a
 * fixed tree, then the remainder in order); each product is rounded as numpy's multiply does. */
static double pairwise_dot(const double *f, const double *s, size_t n) {
    if (n < 8) {
        double res = 0.0;
        for (size_t i = 0; i < n; i++) res += f[i] * s[i];
        return res;
    }
    double r[8];
    size_t i;
    for (int j = 0; j < 8; j++) r[j] = f[j] * s[j];
    for (i = 8; i < n - (n % 8); i += 8) {
        for (int j = 0; j < 8; j++) r[j] += f[i + (size_t)j] * s[i + (size_t)j];
    }
    double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for (; i < n; i++) res += f[i] * s[i];
    return res;
}

/* numpy's clip of a double: max with lo, then min with hi; NaN stays NaN. */
static double clip(double x, double lo, double hi) {
    if (x != x) return x;
    x = x > lo ? x : lo;
    return x < hi ? x : hi;
}

/* Sample j (of those added) with elevation error e at time t. */
static void deviation_add(HeliDeviation *d, long j, double t, double e, int *failed) {
    double size = fabs(e);
    if (size > d->peak) {  /* strictly: the first sample of the largest deviation, as argmax */
        d->peak = size;
        d->peak_time = t;
    }
    if (e > d->max_error) d->max_error = e;
    double floor_ = SETTLING_FRACTION * d->peak;
    floor_ = floor_ > SETTLING_BAND ? floor_ : SETTLING_BAND;
    while (d->size > 0 && (d->value[d->size - 1] <= size || d->value[d->size - 1] <= floor_)) d->size--;
    if (!(size > floor_)) return;
    if (d->size == d->capacity) {
        long capacity = d->capacity ? 2 * d->capacity : 64;
        double *value = realloc(d->value, (size_t)capacity * sizeof *value);
        if (value) d->value = value;
        long *index = realloc(d->index, (size_t)capacity * sizeof *index);
        if (index) d->index = index;
        if (!value || !index) {
            *failed = 1;
            return;
        }
        d->capacity = capacity;
    }
    d->value[d->size] = size;
    d->index[d->size] = j;
    d->size++;
}

/* numpy's max of |voltages| kept as metrics.OnlineMetrics keeps it (a NaN wins). */
static double peak_of(double peak, const double *v) {
    for (int i = 0; i < 2; i++) {
        double a = fabs(v[i]);
        if (a > peak || a != a) peak = a;
    }
    return peak;
}

/* A sample of a change's window (metrics._step_add): y, pitch the angles, r the command, at t. */
static void step_add(HeliStep *s, double t, double y, double pitch, double r, const double *v, int clamped,
                     int on_stop) {
    s->count++;
    double progress = (y - s->initial) * s->sign;
    if (!s->have_low && progress >= s->rise_low) {
        s->have_low = 1;
        s->t_low = t;
    }
    if (!s->have_high && progress >= s->rise_high) {
        s->have_high = 1;
        s->t_high = t;
    }
    double over = (y - s->final) * s->sign;
    if (over > s->over) s->over = over;
    if (fabs(y - s->final) > s->band) {
        s->outside = 1;
    } else if (s->outside == 1) {
        s->outside = 2;
        s->settled_at = t;
    }
    double e = r - y;
    s->sum_sq += e * e;
    if (t >= s->steady_from) {
        s->steady_sum += e;
        s->steady_count++;
    }
    double p = fabs(pitch);
    if (p > s->peak_pitch) s->peak_pitch = p;
    s->peak_voltage = peak_of(s->peak_voltage, v);
    s->clamped += clamped;
    s->on_stop += on_stop;
}

/* Add a kept sample (w: its working row) to the run's metrics. */
static void metrics_add(const HeliKernel *k, HeliMetrics *m, const double *w, double t) {
    long j = m->count;
    if (j == 0) m->t_first = t;
    if (j == 1) m->t_second = t;
    m->t_last = t;
    const double *torque = w + k->exo, *y = w + k->y, *r = w + k->ref;
    if (m->onset < 0 && (torque[0] != 0.0 || torque[1] != 0.0 || torque[2] != 0.0)) m->onset = j;
    if (m->onset >= 0) deviation_add(&m->since, j, t, r[0] - y[0], &m->failed);
    double *tail = m->tail + 3 * (size_t)(j % m->tail_capacity);
    tail[0] = t;
    tail[1] = k->observer ? w[k->xc + 6] : 0.0;
    tail[2] = torque[0];
    const double *cmd = w + k->cmd, *v = w + k->v;
    int clamped = cmd[0] != v[0] || cmd[1] != v[1];
    m->clamped += clamped;
    m->peak_voltage = peak_of(m->peak_voltage, v);
    const double dev[3] = {fabs(r[0] - y[0]), fabs(r[1] - y[2]), fabs(y[1])};
    for (int i = 0; i < 3; i++) {
        if (dev[i] > m->max_dev[i]) {  /* strictly: the first sample of the largest, as argmax */
            m->max_dev[i] = dev[i];
            m->max_dev_time[i] = t;
        }
    }
    int on_stop = 0;
    if (y[0] <= m->stop[0] || y[0] >= m->stop[1] || y[1] <= m->stop[2] || y[1] >= m->stop[3]) {
        m->on_stop[0] += y[0] <= m->stop[0];
        m->on_stop[1] += y[0] >= m->stop[1];
        m->on_stop[2] += y[1] <= m->stop[2];
        m->on_stop[3] += y[1] >= m->stop[3];
        m->on_stop[4]++;
        on_stop = 1;
    }
    for (long i = 0; i < m->n_steps; i++) {
        HeliStep *s = &m->steps[i];
        if (t >= s->start && t < s->end) {
            step_add(s, t, y[2 * s->axis], y[1], r[s->axis], v, clamped, on_stop);
        }
    }
    m->count = j + 1;
}

/* The sample as the columns of heli3dof.sim.loop.SIGNALS, in master._signals' arithmetic. */
static void record(const HeliKernel *k, size_t r, const double *w, double t, double *out) {
    const double *q = k->q + 3 * r;
    out[0] = t;
    for (size_t i = 0; i < 6; i++) out[1 + i] = w[k->y + i];
    for (size_t i = 0; i < 3; i++) out[7 + i] = w[k->counts + i] * q[i];
    out[10] = w[k->exo + 3];
    out[11] = w[k->exo + 4];
    for (size_t i = 0; i < 7; i++) out[12 + i] = k->observer ? w[k->xc + i] : 0.0;
    double comp = k->observer ? k->gain[r] * w[k->xc + 6] : 0.0;
    out[19] = w[k->cmd] - ((k->u0[r] + comp) + w[k->exo + 5]);
    out[20] = w[k->cmd + 1] - ((k->u0[r] + comp) + w[k->exo + 6]);
    out[21] = comp;
    out[22] = w[k->cmd];
    out[23] = w[k->cmd + 1];
    out[24] = w[k->v];
    out[25] = w[k->v + 1];
    for (size_t i = 0; i < 3; i++) out[26 + i] = w[k->exo + i];  /* w_d, w_p, w_t */
    out[29] = w[k->exo + 5];
    out[30] = w[k->exo + 6];
    if (k->nplan) {  /* the plan (compiled.PLAN_COLUMNS); the estimates are of its deviations */
        const double *p = w + k->exo + 7;
        for (size_t i = 0; i < 6; i++) out[12 + i] = w[k->xc + i] + p[i];
        out[31] = p[0];
        out[32] = p[1];
        out[33] = p[2];
        out[34] = p[6];
        out[35] = p[7];
    } else {  /* what the other controllers track: the reference */
        out[31] = w[k->exo + 3];
        out[32] = 0.0;
        out[33] = w[k->exo + 4];
        out[34] = 0.0;
        out[35] = 0.0;
    }
}

/* One sample of run r: 0 when it goes on, else it has ended (status set). `out`: where the sample's
 * SIGNALS row goes (NULL: not recorded). */
static int sample(const HeliKernel *k, size_t r, long kg, const double *exo, const double *offset,
                  double *out) {
    double *w = k->W + r * k->width;
    const double *lim = k->limits + 6 * r;
    for (int i = 0; i < 6; i++) {
        if (!(fabs(w[k->y + (size_t)i]) <= lim[i])) {
            k->ended[r] = kg;
            k->status[r] = 1;
            for (int j = 0; j < 6; j++) k->y_end[6 * r + (size_t)j] = w[k->y + (size_t)j];
            return 1;
        }
    }
    const double *q = k->q + 3 * r;
    for (int i = 0; i < 3; i++) {
        double y = w[k->y + (size_t)i];
        w[k->counts + (size_t)i] = k->quantised ? floor((y + offset[i]) / q[i]) : y;
    }
    for (size_t i = 0; i < k->nexo; i++) w[k->exo + i] = exo[i];
    const double *F = k->F + r * k->nout * k->ns;
    const double *s = w + k->s0;
    for (size_t m = 0; m < k->nout; m++) w[k->out0 + m] = pairwise_dot(F + m * k->ns, s, k->ns);
    const double measured = k->quantised ? w[k->counts] * q[0] : w[k->counts];
    if (measured <= k->hold_below[r]) {  /* the arm on its stop: the integrators keep their value */
        for (size_t i = k->nxg - k->ng; i < k->nxg; i++) w[k->out0 + i] = w[k->xc + i];
    }
    for (size_t i = 0; i < k->nxg; i++) w[k->xc + i] = w[k->out0 + i];
    double vm = k->v_max[r];
    w[k->v] = clip(w[k->cmd], -vm, vm);
    w[k->v + 1] = clip(w[k->cmd + 1], -vm, vm);
    if (kg >= k->off_sample[r]) w[k->v] = w[k->v + 1] = 0.0;
    const double t = (double)kg * k->h;
    if (out) record(k, r, w, t, out);
    if (kg % k->every == 0 || kg == k->n - 1) metrics_add(k, &k->metrics[r], w, t);
    if (kg == k->n - 1) return 0;
    double *held = k->held + 2 * r;
    const int delayed = k->delay[r];
    if (delayed) {  /* the plant gets the voltages of the sample before; the row keeps this sample's */
        for (int i = 0; i < 2; i++) {
            const double now = w[k->v + (size_t)i];
            w[k->v + (size_t)i] = held[i];
            held[i] = now;
        }
    }
    int s_fmi = heli_step_one(&k->plants[r], t, k->h);
    if (delayed) {
        w[k->v] = held[0];
        w[k->v + 1] = held[1];
    }
    if (s_fmi > 1) {
        k->ended[r] = kg + 1;
        k->status[r] = 2;
        k->fmi_status[r] = s_fmi;
        return 1;
    }
    return 0;
}

/* Samples k0 ... k0 + count - 1 of every run still going, run after run. `exo`: blocks of
 * exo_capacity x nexo values, one per distinct set of time signals (run r reads block
 * source[r]); `offset`: the sensor's offset (half a count plus noise) of run r at chunk sample i
 * is offset[i * offset_stride + 3 r]; `dest[r]`: where run r's samples go as rows of the N_SIGNALS
 * columns of SIGNALS (chunk sample i at dest[r] + i * N_SIGNALS), or NULL. Returns the number of
 * samples done: count, or fewer when every run has ended (then up to the last run's end); -1 when
 * a run's metrics ran out of memory. */
long heli_kernel_run(const HeliKernel *k, long k0, long count, const double *exo, long exo_capacity,
                     const double *offset, long offset_stride, double *const *dest) {
    long done = 0;
    for (size_t r = 0; r < k->runs; r++) {
        long i = 0;
        for (; i < count && k->ended[r] >= k->n; i++) {
            double *out = dest[r] ? dest[r] + (size_t)i * N_SIGNALS : NULL;
            sample(k, r, k0 + i, exo + ((size_t)(k->source[r] * exo_capacity + i)) * k->nexo,
                   offset + (size_t)(i * offset_stride) + 3 * r, out);
        }
        if (k->metrics[r].failed) return -1;
        long end = k->ended[r] < k->n ? k->ended[r] - k0 : count;
        if (end > done) done = end;
    }
    return done < count ? (done > 0 ? done : 0) : count;
}

/* Free what the metrics' deviations allocated. */
void heli_metrics_free(HeliMetrics *m, size_t runs) {
    for (size_t r = 0; r < runs; r++) {
        HeliDeviation *d = &m[r].since;
        free(d->value);
        free(d->index);
        d->value = NULL;
        d->index = NULL;
        d->size = d->capacity = 0;
    }
}
