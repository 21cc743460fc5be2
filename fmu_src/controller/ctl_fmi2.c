/*
 * The FMI 2.0 Co-Simulation layer of the controller FMU: the standard's functions, its state
 * machine and statuses; everything else is ctl.c.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ctl.h"
#include "fmi2Functions.h"

typedef struct {
    Ctl *ctl;
    fmi2CallbackFunctions callbacks;
} Fmi2Instance;

#define CTL(c) (((Fmi2Instance *)(c))->ctl)

static fmi2Status to_fmi2(CtlStatus status) {
    switch (status) {
        case CTL_OK: return fmi2OK;
        case CTL_WARNING: return fmi2Warning;
        case CTL_DISCARD: return fmi2Discard;
        case CTL_ERROR: return fmi2Error;
        case CTL_FATAL: return fmi2Fatal;
    }
    return fmi2Fatal;
}

static void log_to_fmi2(void *environment, const char *instance_name, CtlStatus status, const char *category,
                        const char *message) {
    const fmi2CallbackFunctions *callbacks = (const fmi2CallbackFunctions *)environment;
    if (callbacks->logger) {
        callbacks->logger(callbacks->componentEnvironment, instance_name, to_fmi2(status), category, message);
    }
}

#define BEGIN(name, modes)                                                  \
    if (!c) return fmi2Error;                                               \
    if (ctl_check_mode(CTL(c), name, (modes)) != CTL_OK) return fmi2Error;

#define CHECK_ARRAY(name, arg, n) \
    if (ctl_check_array(CTL(c), name, #arg, arg, n) != CTL_OK) return fmi2Error;

#define MODES_GET (CTL_MODE_INIT | CTL_MODE_STEP | CTL_MODE_TERMINATED | CTL_MODE_ERROR)
#define MODES_SET (CTL_MODE_INSTANTIATED | CTL_MODE_INIT | CTL_MODE_STEP)

static fmi2Status refuse(fmi2Component c, const char *function, const char *why) {
    ctl_log(CTL(c), CTL_ERROR, "logStatusError", "%s: %s.", function, why);
    return fmi2Error;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories;
    (void)categories;
    BEGIN("fmi2SetDebugLogging", CTL_MODES_ANY)
    CTL(c)->debug_logging = loggingOn;
    return fmi2OK;
}

static void instantiate_error(const fmi2CallbackFunctions *functions, fmi2String name, const char *message) {
    if (functions->logger) {
        functions->logger(functions->componentEnvironment, name ? name : "", fmi2Error, "logStatusError",
                          message);
    }
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Fmi2Instance *instance;
    char resources[4096];
    (void)visible;
    if (!functions) return NULL;
    if (!instanceName || !instanceName[0]) {
        instantiate_error(functions, instanceName, "fmi2Instantiate: instanceName must be a non-empty string.");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        instantiate_error(functions, instanceName, "fmi2Instantiate: this FMU is for Co-Simulation only "
                                                   "(fmuType = fmi2CoSimulation).");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, CTL_TOKEN) != 0) {
        instantiate_error(functions, instanceName, "fmi2Instantiate: the GUID does not match this FMU's binary "
                                                   "(expected " CTL_TOKEN ").");
        return NULL;
    }
    if (!ctl_uri_to_path(fmuResourceLocation, resources, sizeof(resources))) {
        instantiate_error(functions, instanceName, "fmi2Instantiate: fmuResourceLocation must be a file: URI of "
                                                   "the FMU's resources folder (it holds the signal table).");
        return NULL;
    }
    instance = (Fmi2Instance *)calloc(1, sizeof(Fmi2Instance));
    if (!instance) return NULL;
    instance->callbacks = *functions;
    instance->ctl = ctl_new(instanceName, resources, log_to_fmi2, &instance->callbacks, loggingOn);
    if (!instance->ctl) {
        free(instance);
        return NULL;
    }
    return instance;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    ctl_free(CTL(c));
    free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    BEGIN("fmi2SetupExperiment", CTL_MODE_INSTANTIATED)
    return to_fmi2(ctl_setup(CTL(c), startTime, stopTimeDefined, stopTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    BEGIN("fmi2EnterInitializationMode", CTL_MODE_INSTANTIATED)
    return to_fmi2(ctl_enter_initialization(CTL(c)));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    BEGIN("fmi2ExitInitializationMode", CTL_MODE_INIT)
    return to_fmi2(ctl_exit_initialization(CTL(c)));
}

fmi2Status fmi2Terminate(fmi2Component c) {
    BEGIN("fmi2Terminate", CTL_MODE_STEP | CTL_MODE_ERROR)
    CTL(c)->s.mode = CTL_MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    BEGIN("fmi2Reset", CTL_MODES_ANY)
    ctl_reset(CTL(c));
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    BEGIN("fmi2GetReal", MODES_GET)
    CHECK_ARRAY("fmi2GetReal", vr, nvr)
    CHECK_ARRAY("fmi2GetReal", value, nvr)
    for (size_t i = 0; i < nvr; i++) {
        const CtlStatus status = ctl_get_real(CTL(c), vr[i], &value[i]);
        if (status != CTL_OK) return to_fmi2(status);
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    BEGIN("fmi2GetInteger", MODES_GET)
    CHECK_ARRAY("fmi2GetInteger", vr, nvr)
    CHECK_ARRAY("fmi2GetInteger", value, nvr)
    for (size_t i = 0; i < nvr; i++) {
        int v = 0;
        if (ctl_get_integer(CTL(c), vr[i], &v) != CTL_OK) return fmi2Error;
        value[i] = v;
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    BEGIN("fmi2GetBoolean", MODES_GET)
    return nvr == 0 ? fmi2OK : refuse(c, "fmi2GetBoolean", "this FMU has no Boolean variables");
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr;
    (void)value;
    BEGIN("fmi2GetString", MODES_GET)
    return nvr == 0 ? fmi2OK : refuse(c, "fmi2GetString", "this FMU has no String variables");
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    BEGIN("fmi2SetReal", MODES_SET)
    CHECK_ARRAY("fmi2SetReal", vr, nvr)
    CHECK_ARRAY("fmi2SetReal", value, nvr)
    return to_fmi2(ctl_set_reals(CTL(c), vr, nvr, value));
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    BEGIN("fmi2SetInteger", MODES_SET)
    CHECK_ARRAY("fmi2SetInteger", vr, nvr)
    CHECK_ARRAY("fmi2SetInteger", value, nvr)
    return to_fmi2(ctl_set_integers(CTL(c), vr, nvr, value));
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    BEGIN("fmi2SetBoolean", MODES_SET)
    return nvr == 0 ? fmi2OK : refuse(c, "fmi2SetBoolean", "this FMU has no Boolean variables");
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr;
    (void)value;
    BEGIN("fmi2SetString", MODES_SET)
    return nvr == 0 ? fmi2OK : refuse(c, "fmi2SetString", "this FMU has no String variables");
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN("fmi2GetFMUstate", CTL_MODES_ANY)
    CHECK_ARRAY("fmi2GetFMUstate", FMUstate, 1)
    return to_fmi2(ctl_snapshot_get(CTL(c), "fmi2GetFMUstate", FMUstate));
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    BEGIN("fmi2SetFMUstate", CTL_MODES_ANY)
    CHECK_ARRAY("fmi2SetFMUstate", FMUstate, 1)
    return to_fmi2(ctl_snapshot_set(CTL(c), "fmi2SetFMUstate", FMUstate));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN("fmi2FreeFMUstate", CTL_MODES_ANY)
    return to_fmi2(ctl_snapshot_free(CTL(c), "fmi2FreeFMUstate", FMUstate));
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    BEGIN("fmi2SerializedFMUstateSize", CTL_MODES_ANY)
    CHECK_ARRAY("fmi2SerializedFMUstateSize", FMUstate, 1)
    CHECK_ARRAY("fmi2SerializedFMUstateSize", size, 1)
    return to_fmi2(ctl_snapshot_size(CTL(c), "fmi2SerializedFMUstateSize", FMUstate, size));
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    BEGIN("fmi2SerializeFMUstate", CTL_MODES_ANY)
    CHECK_ARRAY("fmi2SerializeFMUstate", FMUstate, 1)
    CHECK_ARRAY("fmi2SerializeFMUstate", serializedState, 1)
    return to_fmi2(ctl_snapshot_serialize(CTL(c), "fmi2SerializeFMUstate", FMUstate,
                                          (unsigned char *)serializedState, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    BEGIN("fmi2DeSerializeFMUstate", CTL_MODES_ANY)
    CHECK_ARRAY("fmi2DeSerializeFMUstate", serializedState, 1)
    CHECK_ARRAY("fmi2DeSerializeFMUstate", FMUstate, 1)
    return to_fmi2(ctl_snapshot_deserialize(CTL(c), "fmi2DeSerializeFMUstate",
                                            (const unsigned char *)serializedState, size, FMUstate));
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    BEGIN("fmi2GetDirectionalDerivative", CTL_MODES_ANY)
    return refuse(c, "fmi2GetDirectionalDerivative", "not provided (providesDirectionalDerivative = false)");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    BEGIN("fmi2SetRealInputDerivatives", CTL_MODE_INIT | CTL_MODE_STEP)
    return nvr == 0 ? fmi2OK : refuse(c, "fmi2SetRealInputDerivatives", "inputs are sampled at the start of "
                                                                        "a step (canInterpolateInputs = false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    BEGIN("fmi2GetRealOutputDerivatives", CTL_MODE_STEP | CTL_MODE_TERMINATED | CTL_MODE_ERROR)
    return nvr == 0 ? fmi2OK : refuse(c, "fmi2GetRealOutputDerivatives", "not provided "
                                                                         "(maxOutputDerivativeOrder = 0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    BEGIN("fmi2DoStep", CTL_MODE_STEP)
    return to_fmi2(ctl_do_step(CTL(c), "fmi2DoStep", currentCommunicationPoint, communicationStepSize));
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    BEGIN("fmi2CancelStep", CTL_MODE_STEP)
    return refuse(c, "fmi2CancelStep", "doStep always completes synchronously; there is nothing to cancel");
}

static fmi2Status no_status(fmi2Component c, const char *function) {
    BEGIN(function, CTL_MODE_STEP | CTL_MODE_TERMINATED | CTL_MODE_ERROR)
    ctl_log(CTL(c), CTL_DISCARD, "logStatusWarning", "%s: doStep is synchronous, so there is no pending status.",
            function);
    return fmi2Discard;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    return no_status(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (c && s == fmi2LastSuccessfulTime && value &&
        ctl_check_mode(CTL(c), "fmi2GetRealStatus", CTL_MODE_STEP | CTL_MODE_TERMINATED | CTL_MODE_ERROR) == CTL_OK) {
        *value = CTL(c)->s.time;
        return fmi2OK;
    }
    return no_status(c, "fmi2GetRealStatus");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s;
    (void)value;
    return no_status(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)s;
    (void)value;
    return no_status(c, "fmi2GetBooleanStatus");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s;
    (void)value;
    return no_status(c, "fmi2GetStringStatus");
}
