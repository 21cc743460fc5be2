/*
 * The closed-loop kernel: the sampled-data loop of orchestrator/master.py for a chunk of
 * samples of one or many runs, entirely in C. Per sample and run, in the master's order:
 *
 *   check the plant outputs (finite, within the limits), else the run has diverged;
 *   counts = floor((y + offset) / q)           (the encoder; y itself without quantisation)
 *   exogenous block <- this sample's [w_d, w_p, w_t, r_eps, r_lam, exc_f, exc_b]
 *   [xc', g', cmd] = F s                        (the compiled affine map, orchestrator/compiled.py)
 *   g' <- g while the measured elevation is at or below hold_below (conditional integration)
 *   xc, g <- xc', g';  V = clip(cmd, -V_max, V_max), or 0 from the sample off_sample on (motors cut)
 *   record the working row; set the inputs, doStep(k h, h), get the outputs.
 *
 * The arithmetic is numpy's, operation for operation, so that a run's numbers equal those of the
 * Python path bitwise: F s is the elementwise products summed as numpy's add.reduce sums a
 * contiguous row (pairwise, eight accumulators), and the compiler may not contract a * b + c
 * (C99 without extensions: -ffp-contract=off). Time signals and sensor noise are sampled by
 * Python into arrays per chunk; nothing here knows the blocks, only the map.
 */
#include <math.h>

#include "lockstep.h"

enum { MAX_COLUMNS = 128, N_EXO = 7 };

typedef struct {
    size_t runs, width;         /* runs, doubles per working row */
    size_t s0, ns;              /* F's input: working-row columns [s0, s0 + ns) */
    size_t out0, nout;          /* F's output: columns [out0, out0 + nout) */
    size_t xc, nxg;             /* controller state and integrators: [xc, xc + nxg) <- [out0, ...) */
    size_t y, counts, v, cmd;   /* outputs (6), counts (3), applied voltages (2), commands (2) */
    size_t exo;                 /* the exogenous block (N_EXO columns) */
    int quantised;
    double h;                   /* s */
    long n;                     /* samples of a run, t_0 ... t_{n-1} */
    const double *F;            /* runs x nout x ns, row major */
    const double *q;            /* runs x 3, rad per count */
    const double *v_max;        /* runs, V */
    const double *limits;       /* runs x 6: |y| <= limit, else diverged */
    const double *hold_below;   /* runs, rad: integrators hold at or below it (-inf: never) */
    const long *off_sample;     /* runs: the motors get 0 V from this sample on (n: never) */
    double *W;                  /* runs x width: the working rows */
    const HeliInstance *plants; /* runs; inputs read W + v (5 values), outputs go to W + y */
    long *ended;                /* runs: first sample no longer valid (n while running) */
    int *status;                /* runs: 0 running or done, 1 diverged, 2 plant error */
    int *fmi_status;            /* runs: the FMI status of a failed step */
    double *y_end;              /* runs x 6: the outputs that ended a diverged run */
} HeliKernel;

long heli_kernel_run(const HeliKernel *k, long k0, long count, const double *exo, const double *offset,
                     long offset_stride, double *rows, long capacity);

/* numpy's pairwise sum of a contiguous array of n <= 128 doubles (DOUBLE_pairwise_sum). */
static double pairwise_sum(const double *a, size_t n) {
    if (n < 8) {
        double res = 0.0;
        for (size_t i = 0; i < n; i++) res += a[i];
        return res;
    }
    double r[8];
    size_t i;
    for (int j = 0; j < 8; j++) r[j] = a[j];
    for (i = 8; i < n - (n % 8); i += 8) {
        for (int j = 0; j < 8; j++) r[j] += a[i + (size_t)j];
    }
    double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for (; i < n; i++) res += a[i];
    return res;
}

/* numpy's clip of a double: max with lo, then min with hi; NaN stays NaN. */
static double clip(double x, double lo, double hi) {
    if (x != x) return x;
    x = x > lo ? x : lo;
    return x < hi ? x : hi;
}

/* One sample of run r: 0 when it goes on, else it has ended (status set). */
static int sample(const HeliKernel *k, size_t r, long kg, const double *exo, const double *offset,
                  double *record) {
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
    for (int i = 0; i < N_EXO; i++) w[k->exo + (size_t)i] = exo[i];
    const double *F = k->F + r * k->nout * k->ns;
    const double *s = w + k->s0;
    double products[MAX_COLUMNS];
    for (size_t m = 0; m < k->nout; m++) {
        const double *f = F + m * k->ns;
        for (size_t j = 0; j < k->ns; j++) products[j] = f[j] * s[j];
        w[k->out0 + m] = pairwise_sum(products, k->ns);
    }
    const double measured = k->quantised ? w[k->counts] * q[0] : w[k->counts];
    if (measured <= k->hold_below[r]) {  /* the arm on its stop: the integrators keep their value */
        for (size_t i = k->nxg - 2; i < k->nxg; i++) w[k->out0 + i] = w[k->xc + i];
    }
    for (size_t i = 0; i < k->nxg; i++) w[k->xc + i] = w[k->out0 + i];
    double vm = k->v_max[r];
    w[k->v] = clip(w[k->cmd], -vm, vm);
    w[k->v + 1] = clip(w[k->cmd + 1], -vm, vm);
    if (kg >= k->off_sample[r]) w[k->v] = w[k->v + 1] = 0.0;
    for (size_t i = 0; i < k->width; i++) record[i] = w[i];
    if (kg == k->n - 1) return 0;
    int s_fmi = heli_step_one(&k->plants[r], (double)kg * k->h, k->h);
    if (s_fmi > 1) {
        k->ended[r] = kg + 1;
        k->status[r] = 2;
        k->fmi_status[r] = s_fmi;
        return 1;
    }
    return 0;
}

/* Samples k0 ... k0 + count - 1 of every run still going. `exo`: count x runs x N_EXO values;
 * `offset`: the sensor's offset (half a count plus noise) of run r at chunk sample i is
 * offset[i * offset_stride + 3 r]; `rows`: runs x capacity x width, every sample's working row
 * (sample i of run r at row r * capacity + i). Returns the number of samples done: count, or
 * fewer when every run has ended. */
long heli_kernel_run(const HeliKernel *k, long k0, long count, const double *exo, const double *offset,
                     long offset_stride, double *rows, long capacity) {
    for (long i = 0; i < count; i++) {
        long kg = k0 + i;
        size_t going = 0;
        for (size_t r = 0; r < k->runs; r++) {
            if (k->ended[r] < k->n) continue;
            going++;
            double *record = rows + (r * (size_t)capacity + (size_t)i) * k->width;
            sample(k, r, kg, exo + ((size_t)i * k->runs + r) * N_EXO,
                   offset + (size_t)(i * offset_stride) + 3 * r, record);
        }
        if (going == 0) return i;
    }
    return count;
}
