/*
 * Plumbing for the master loop: set the inputs, step and read the outputs of many FMU
 * instances in one call, through each FMU's own FMI 2 or FMI 3 functions.
 *
 * Python (orchestrator/sim/native.py) resolves the function pointers and value references once
 * and points `inputs` and `outputs` into its numpy arrays; a call per sample then replaces three
 * ctypes calls per instance. No model or control logic lives here.
 */
#include "lockstep.h"

typedef int (*Fmi2SetReal)(void *c, const unsigned int vr[], size_t nvr, const double value[]);
typedef int (*Fmi2GetReal)(void *c, const unsigned int vr[], size_t nvr, double value[]);
typedef int (*Fmi2DoStep)(void *c, double t, double h, int noSetFMUStatePriorToCurrentPoint);
typedef int (*Fmi3SetFloat64)(void *c, const unsigned int vr[], size_t nvr, const double value[],
                              size_t nvalues);
typedef int (*Fmi3GetFloat64)(void *c, const unsigned int vr[], size_t nvr, double value[], size_t nvalues);
typedef int (*Fmi3DoStep)(void *c, double t, double h, _Bool noSetFMUStatePriorToCurrentPoint,
                          _Bool *eventHandlingNeeded, _Bool *terminateSimulation, _Bool *earlyReturn,
                          double *lastSuccessfulTime);

/* A group of instances stepped together with the same step size. */
typedef struct {
    const HeliInstance *instances;
    size_t n;
    double h;
    int *status;  /* n statuses of the last step */
} HeliGroup;

int heli_step_all(const HeliInstance *instances, size_t n, double t, double h, int *status);
int heli_step_group(const HeliGroup *group, double t);

int heli_step_one(const HeliInstance *p, double t, double h) {
    double values[MAX_INPUTS];
    int s;
    for (int j = 0; j < p->n_in; j++) values[j] = p->inputs[p->in_index[j]];
    if (p->version == 2) {
        s = ((Fmi2SetReal)p->set_real)(p->component, p->vr_in, (size_t)p->n_in, values);
        if (s <= 1) s = ((Fmi2DoStep)p->do_step)(p->component, t, h, 1);
        if (s <= 1) s = ((Fmi2GetReal)p->get_real)(p->component, p->vr_out, (size_t)p->n_out, p->outputs);
    } else {
        _Bool event = 0, terminate = 0, early = 0;
        double last = 0.0;
        s = ((Fmi3SetFloat64)p->set_real)(p->component, p->vr_in, (size_t)p->n_in, values, (size_t)p->n_in);
        if (s <= 1) s = ((Fmi3DoStep)p->do_step)(p->component, t, h, 1, &event, &terminate, &early, &last);
        if (s <= 1) {
            s = ((Fmi3GetFloat64)p->get_real)(p->component, p->vr_out, (size_t)p->n_out, p->outputs,
                                              (size_t)p->n_out);
        }
    }
    return s;
}

/* Steps every instance from t to t + h. Returns the index of the first instance whose FMU did
 * not return OK or Warning (its status in status[i]), or -1 when all succeeded. */
int heli_step_all(const HeliInstance *instances, size_t n, double t, double h, int *status) {
    int first_failure = -1;
    for (size_t i = 0; i < n; i++) {
        int s = heli_step_one(&instances[i], t, h);
        status[i] = s;
        if (s > 1 && first_failure < 0) first_failure = (int)i;
    }
    return first_failure;
}

/* heli_step_all for a prepared group: one pointer and the time, the cheapest call from Python. */
int heli_step_group(const HeliGroup *group, double t) {
    return heli_step_all(group->instances, group->n, t, group->h, group->status);
}
