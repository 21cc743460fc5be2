/*
 * The FMU side shared by the lockstep helper (lockstep.c) and the closed-loop kernel (kernel.c):
 * one FMU instance as its FMI functions, value references and input/output rows.
 */
#ifndef HELI_LOCKSTEP_H
#define HELI_LOCKSTEP_H

#include <stddef.h>

enum { MAX_INPUTS = 16 };

/* Any function pointer; cast to the right FMI type before the call. */
typedef void (*AnyFunction)(void);

typedef struct {
    void *component;
    AnyFunction set_real;       /* fmi2SetReal or fmi3SetFloat64 */
    AnyFunction do_step;        /* fmi2DoStep or fmi3DoStep */
    AnyFunction get_real;       /* fmi2GetReal or fmi3GetFloat64 */
    int version;                /* 2 or 3 */
    int n_in;                   /* inputs the FMU has (<= MAX_INPUTS) */
    int n_out;
    const unsigned int *vr_in;  /* n_in value references */
    const int *in_index;        /* which entry of `inputs` each of them takes */
    const unsigned int *vr_out; /* n_out value references */
    const double *inputs;       /* the run's input row */
    double *outputs;            /* the run's output row */
} HeliInstance;

/* Set the inputs, doStep(t, h), get the outputs of one instance; the worst FMI status. */
int heli_step_one(const HeliInstance *p, double t, double h);

#endif
