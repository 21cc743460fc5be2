/*
 * The FMI 3.0 Co-Simulation layer of the controller FMU: the standard's functions, its state
 * machine and statuses; everything else is ctl.c. The Model Exchange and Scheduled Execution
 * functions exist (the standard's header declares them) and refuse with Error. No
 * FMI3_FUNCTION_PREFIX: the functions keep their standard names.
 */
#include <stdlib.h>
#include <string.h>

#include "ctl.h"
#include "fmi3Functions.h"

typedef struct {
    Ctl *ctl;
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log_message;
} Fmi3Instance;

#define CTL(c) (((Fmi3Instance *)(c))->ctl)

static fmi3Status to_fmi3(CtlStatus status) {
    switch (status) {
        case CTL_OK: return fmi3OK;
        case CTL_WARNING: return fmi3Warning;
        case CTL_DISCARD: return fmi3Discard;
        case CTL_ERROR: return fmi3Error;
        case CTL_FATAL: return fmi3Fatal;
    }
    return fmi3Fatal;
}

static void log_to_fmi3(void *environment, const char *instance_name, CtlStatus status, const char *category,
                        const char *message) {
    const Fmi3Instance *instance = (const Fmi3Instance *)environment;
    (void)instance_name;
    if (instance->log_message) instance->log_message(instance->environment, to_fmi3(status), category, message);
}

#define BEGIN(name, modes)                                                         \
    if (!instance) return fmi3Error;                                               \
    if (ctl_check_mode(CTL(instance), name, (modes)) != CTL_OK) return fmi3Error;

#define CHECK_ARRAY(name, arg, n) \
    if (ctl_check_array(CTL(instance), name, #arg, arg, n) != CTL_OK) return fmi3Error;

#define MODES_ANY CTL_MODES_ANY
#define MODES_GET (CTL_MODE_INIT | CTL_MODE_STEP | CTL_MODE_TERMINATED | CTL_MODE_ERROR)
#define MODES_SET (CTL_MODE_INSTANTIATED | CTL_MODE_INIT | CTL_MODE_STEP)

static fmi3Status unsupported(fmi3Instance instance, const char *function, const char *why) {
    if (!instance) return fmi3Error;
    ctl_log(CTL(instance), CTL_ERROR, "logStatusError", "%s: %s.", function, why);
    return fmi3Error;
}

static fmi3Status check_counts(fmi3Instance instance, const char *function, size_t nvr, size_t nValues) {
    if (nvr == nValues) return fmi3OK;
    ctl_log(CTL(instance), CTL_ERROR, "logStatusError", "%s: %zu values for %zu scalar variables (they must be "
            "equal).", function, nValues, nvr);
    return fmi3Error;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)nCategories;
    (void)categories;
    BEGIN("fmi3SetDebugLogging", MODES_ANY)
    CTL(instance)->debug_logging = loggingOn;
    return fmi3OK;
}

static void refuse_instance(fmi3InstanceEnvironment environment, fmi3LogMessageCallback logMessage,
                            const char *message) {
    if (logMessage) logMessage(environment, fmi3Error, "logStatusError", message);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    refuse_instance(instanceEnvironment, logMessage, "fmi3InstantiateModelExchange: this FMU offers Co-Simulation "
                                                     "only.");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    Fmi3Instance *instance;
    char resources[4096];
    size_t n;
    (void)visible;
    (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    if (!instanceName || !instanceName[0]) {
        refuse_instance(instanceEnvironment, logMessage, "fmi3InstantiateCoSimulation: instanceName must be a "
                                                         "non-empty string.");
        return NULL;
    }
    if (!instantiationToken || strcmp(instantiationToken, CTL_TOKEN) != 0) {
        refuse_instance(instanceEnvironment, logMessage, "fmi3InstantiateCoSimulation: the instantiationToken does "
                                                         "not match this FMU's binary (expected " CTL_TOKEN ").");
        return NULL;
    }
    if (eventModeUsed) {
        refuse_instance(instanceEnvironment, logMessage, "fmi3InstantiateCoSimulation: eventModeUsed = true, but "
                                                         "this FMU has no event mode (hasEventMode = false).");
        return NULL;
    }
    n = resourcePath ? strlen(resourcePath) : 0;
    if (!resourcePath || n == 0 || n >= sizeof(resources)) {
        refuse_instance(instanceEnvironment, logMessage, "fmi3InstantiateCoSimulation: resourcePath must name the "
                                                         "FMU's resources folder (it holds the signal table).");
        return NULL;
    }
    memcpy(resources, resourcePath, n + 1);
    while (n > 1 && (resources[n - 1] == '/' || resources[n - 1] == '\\')) resources[--n] = '\0';
    instance = (Fmi3Instance *)calloc(1, sizeof(Fmi3Instance));
    if (!instance) return NULL;
    instance->environment = instanceEnvironment;
    instance->log_message = logMessage;
    instance->ctl = ctl_new(instanceName, resources, log_to_fmi3, instance, loggingOn);
    if (!instance->ctl) {
        free(instance);
        return NULL;
    }
    return instance;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    refuse_instance(instanceEnvironment, logMessage, "fmi3InstantiateScheduledExecution: this FMU offers "
                                                     "Co-Simulation only.");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    if (!instance) return;
    ctl_free(CTL(instance));
    free(instance);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    BEGIN("fmi3EnterInitializationMode", CTL_MODE_INSTANTIATED)
    if (ctl_setup(CTL(instance), startTime, stopTimeDefined, stopTime) != CTL_OK) return fmi3Error;
    return to_fmi3(ctl_enter_initialization(CTL(instance)));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    BEGIN("fmi3ExitInitializationMode", CTL_MODE_INIT)
    return to_fmi3(ctl_exit_initialization(CTL(instance)));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterEventMode", "this FMU has no event mode");
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    BEGIN("fmi3Terminate", CTL_MODE_STEP | CTL_MODE_ERROR)
    CTL(instance)->s.mode = CTL_MODE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    BEGIN("fmi3Reset", MODES_ANY)
    ctl_reset(CTL(instance));
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
    BEGIN("fmi3GetFloat64", MODES_GET)
    CHECK_ARRAY("fmi3GetFloat64", valueReferences, nValueReferences)
    CHECK_ARRAY("fmi3GetFloat64", values, nValues)
    if (check_counts(instance, "fmi3GetFloat64", nValueReferences, nValues) != fmi3OK) return fmi3Error;
    for (size_t i = 0; i < nValueReferences; i++) {
        const CtlStatus status = ctl_get_real(CTL(instance), valueReferences[i], &values[i]);
        if (status != CTL_OK) return to_fmi3(status);
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
    BEGIN("fmi3SetFloat64", MODES_SET)
    CHECK_ARRAY("fmi3SetFloat64", valueReferences, nValueReferences)
    CHECK_ARRAY("fmi3SetFloat64", values, nValues)
    if (check_counts(instance, "fmi3SetFloat64", nValueReferences, nValues) != fmi3OK) return fmi3Error;
    return to_fmi3(ctl_set_reals(CTL(instance), valueReferences, nValueReferences, values));
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues) {
    BEGIN("fmi3GetInt32", MODES_GET)
    CHECK_ARRAY("fmi3GetInt32", valueReferences, nValueReferences)
    CHECK_ARRAY("fmi3GetInt32", values, nValues)
    if (check_counts(instance, "fmi3GetInt32", nValueReferences, nValues) != fmi3OK) return fmi3Error;
    for (size_t i = 0; i < nValueReferences; i++) {
        int v = 0;
        if (ctl_get_integer(CTL(instance), valueReferences[i], &v) != CTL_OK) return fmi3Error;
        values[i] = v;
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int32 values[], size_t nValues) {
    BEGIN("fmi3SetInt32", MODES_SET)
    CHECK_ARRAY("fmi3SetInt32", valueReferences, nValueReferences)
    CHECK_ARRAY("fmi3SetInt32", values, nValues)
    if (check_counts(instance, "fmi3SetInt32", nValueReferences, nValues) != fmi3OK) return fmi3Error;
    return to_fmi3(ctl_set_integers(CTL(instance), valueReferences, nValueReferences, values));
}

#define FMI3_UNUSED_BEGIN BEGIN
#define FMI3_UNUSED_LOG(instance, ...) ctl_log(CTL(instance), CTL_ERROR, "logStatusError", __VA_ARGS__)
#define FMI3_UNUSED_REFUSE unsupported
#define FMI3_UNUSED_MODES_GET MODES_GET
#define FMI3_UNUSED_MODES_SET MODES_SET
#define FMI3_UNUSED_MODES_ANY MODES_ANY
#include "fmi3_unused.h"

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    BEGIN("fmi3GetFMUState", MODES_ANY)
    CHECK_ARRAY("fmi3GetFMUState", FMUState, 1)
    return to_fmi3(ctl_snapshot_get(CTL(instance), "fmi3GetFMUState", FMUState));
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    BEGIN("fmi3SetFMUState", MODES_ANY)
    CHECK_ARRAY("fmi3SetFMUState", FMUState, 1)
    return to_fmi3(ctl_snapshot_set(CTL(instance), "fmi3SetFMUState", FMUState));
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    BEGIN("fmi3FreeFMUState", MODES_ANY)
    return to_fmi3(ctl_snapshot_free(CTL(instance), "fmi3FreeFMUState", FMUState));
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    BEGIN("fmi3SerializedFMUStateSize", MODES_ANY)
    CHECK_ARRAY("fmi3SerializedFMUStateSize", FMUState, 1)
    CHECK_ARRAY("fmi3SerializedFMUStateSize", size, 1)
    return to_fmi3(ctl_snapshot_size(CTL(instance), "fmi3SerializedFMUStateSize", FMUState, size));
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    BEGIN("fmi3SerializeFMUState", MODES_ANY)
    CHECK_ARRAY("fmi3SerializeFMUState", FMUState, 1)
    CHECK_ARRAY("fmi3SerializeFMUState", serializedState, 1)
    return to_fmi3(ctl_snapshot_serialize(CTL(instance), "fmi3SerializeFMUState", FMUState,
                                           (unsigned char *)serializedState, size));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    BEGIN("fmi3DeserializeFMUState", MODES_ANY)
    CHECK_ARRAY("fmi3DeserializeFMUState", serializedState, 1)
    CHECK_ARRAY("fmi3DeserializeFMUState", FMUState, 1)
    return to_fmi3(ctl_snapshot_deserialize(CTL(instance), "fmi3DeserializeFMUState",
                                             (const unsigned char *)serializedState, size, FMUState));
}

/* ---- Model Exchange and event mode: not offered -------------------------------------------- */

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    (void)discreteStatesNeedUpdate;
    (void)terminateSimulation;
    (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged;
    (void)nextEventTimeDefined;
    (void)nextEventTime;
    return unsupported(instance, "fmi3UpdateDiscreteStates", "this FMU has no event mode");
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterContinuousTimeMode", "this FMU offers Co-Simulation only");
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    (void)enterEventMode;
    (void)terminateSimulation;
    return unsupported(instance, "fmi3CompletedIntegratorStep", "this FMU offers Co-Simulation only");
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    (void)time;
    return unsupported(instance, "fmi3SetTime", "this FMU offers Co-Simulation only");
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates;
    (void)nContinuousStates;
    return unsupported(instance, "fmi3SetContinuousStates", "this FMU has no continuous states");
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    (void)derivatives;
    (void)nContinuousStates;
    return unsupported(instance, "fmi3GetContinuousStateDerivatives", "this FMU has no continuous states");
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    (void)eventIndicators;
    (void)nEventIndicators;
    return unsupported(instance, "fmi3GetEventIndicators", "this FMU has no event indicators");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates;
    (void)nContinuousStates;
    return unsupported(instance, "fmi3GetContinuousStates", "this FMU has no continuous states");
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    (void)nominals;
    (void)nContinuousStates;
    return unsupported(instance, "fmi3GetNominalsOfContinuousStates", "this FMU has no continuous states");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    BEGIN("fmi3GetNumberOfEventIndicators", MODES_ANY)
    CHECK_ARRAY("fmi3GetNumberOfEventIndicators", nEventIndicators, 1)
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    BEGIN("fmi3GetNumberOfContinuousStates", MODES_ANY)
    CHECK_ARRAY("fmi3GetNumberOfContinuousStates", nContinuousStates, 1)
    *nContinuousStates = 0;
    return fmi3OK;
}

/* ---- Co-Simulation ------------------------------------------------------------------------ */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterStepMode", "this FMU has no event mode (it is in step mode after "
                                                      "initialisation)");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)valueReferences;
    (void)orders;
    (void)values;
    (void)nValues;
    BEGIN("fmi3GetOutputDerivatives", CTL_MODE_STEP | CTL_MODE_TERMINATED | CTL_MODE_ERROR)
    if (nValueReferences == 0) return fmi3OK;
    return unsupported(instance, "fmi3GetOutputDerivatives", "not provided (maxOutputDerivativeOrder = 0)");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    CtlStatus status;
    (void)noSetFMUStatePriorToCurrentPoint;
    BEGIN("fmi3DoStep", CTL_MODE_STEP)
    status = ctl_do_step(CTL(instance), "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = CTL(instance)->s.time;
    return to_fmi3(status);
}
