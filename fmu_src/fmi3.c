/*
 * The FMI 3.0 layer: Co-Simulation and Model Exchange in one binary. It knows the standard
 * (function signatures, the state machine, statuses) and delegates everything else to plant.c.
 * It defines no FMI3_FUNCTION_PREFIX: the functions keep their standard names, as fmpy's
 * rebuild from sources/ expects on Linux.
 */
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "plant.h"
#include "variables.h"

typedef struct {
    Plant *plant;
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log_message;
} Fmi3Instance;

#define PLANT(c) (((Fmi3Instance *)(c))->plant)

static fmi3Status to_fmi3(PlantStatus status) {
    switch (status) {
        case PLANT_OK: return fmi3OK;
        case PLANT_WARNING: return fmi3Warning;
        case PLANT_DISCARD: return fmi3Discard;
        case PLANT_ERROR: return fmi3Error;
        case PLANT_FATAL: return fmi3Fatal;
    }
    return fmi3Fatal;
}

static void log_to_fmi3(void *environment, const char *instance_name, PlantStatus status,
                        const char *category, const char *message) {
    const Fmi3Instance *instance = (const Fmi3Instance *)environment;
    (void)instance_name;
    if (instance->log_message) instance->log_message(instance->environment, to_fmi3(status), category, message);
}

#define BEGIN(name, modes)                                                       \
    if (!instance) return fmi3Error;                                             \
    if (plant_check_mode(PLANT(instance), name, (modes)) != PLANT_OK) return fmi3Error;

#define CHECK_ARRAY(name, arg, n) \
    if (plant_check_array(PLANT(instance), name, #arg, arg, n) != PLANT_OK) return fmi3Error;

#define ONLY(name, kind, text)                                                                   \
    if (PLANT(instance)->interface != kind) {                                                    \
        plant_log(PLANT(instance), PLANT_ERROR, "logStatusError", "%s is %s.", name, text);     \
        return fmi3Error;                                                                        \
    }
#define ME_ONLY(name) ONLY(name, PLANT_MODEL_EXCHANGE, "for Model Exchange instances only")
#define CS_ONLY(name) ONLY(name, PLANT_CO_SIMULATION, "for Co-Simulation instances only")

#define MODES_GET (MODE_INIT | MODES_RUNNING | MODE_TERMINATED | MODE_ERROR)
#define MODES_SET (MODE_INSTANTIATED | MODE_INIT | MODES_RUNNING)

static fmi3Status unsupported(fmi3Instance instance, const char *function, const char *why) {
    if (!instance) return fmi3Error;
    plant_log(PLANT(instance), PLANT_ERROR, "logStatusError", "%s: %s.", function, why);
    return fmi3Error;
}

static fmi3Status check_counts(fmi3Instance instance, const char *function, size_t nvr, size_t nValues) {
    if (nvr == nValues) return fmi3OK;
    plant_log(PLANT(instance), PLANT_ERROR, "logStatusError",
              "%s: %zu values for %zu scalar variables (they must be equal).", function, nValues, nvr);
    return fmi3Error;
}

/* ---- inquire version, logging, instantiation ---------------------------------------------- */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)nCategories;
    (void)categories;
    BEGIN("fmi3SetDebugLogging", MODES_ANY)
    PLANT(instance)->debug_logging = loggingOn;
    return fmi3OK;
}

static fmi3Instance instantiate(const char *function, PlantInterface interface, fmi3String instanceName,
                                fmi3String instantiationToken, fmi3Boolean loggingOn,
                                fmi3InstanceEnvironment environment, fmi3LogMessageCallback logMessage) {
    Fmi3Instance *instance;
    if (!instanceName || !instanceName[0] || !instantiationToken ||
        strcmp(instantiationToken, HELI_INSTANTIATION_TOKEN) != 0) {
        if (logMessage) {
            logMessage(environment, fmi3Error, "logStatusError",
                       !instanceName || !instanceName[0]
                           ? "Instantiate: instanceName must be a non-empty string."
                           : "Instantiate: the instantiationToken does not match this FMU's binary "
                             "(expected " HELI_INSTANTIATION_TOKEN ").");
        }
        (void)function;
        return NULL;
    }
    instance = (Fmi3Instance *)calloc(1, sizeof(Fmi3Instance));
    if (!instance) return NULL;
    instance->environment = environment;
    instance->log_message = logMessage;
    instance->plant = plant_new(instanceName, interface, log_to_fmi3, instance, loggingOn);
    if (!instance->plant) {
        free(instance);
        return NULL;
    }
    return instance;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)resourcePath;
    (void)visible;
    return instantiate("fmi3InstantiateModelExchange", PLANT_MODEL_EXCHANGE, instanceName,
                       instantiationToken, loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    fmi3Instance instance;
    (void)resourcePath;
    (void)visible;
    (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    if (eventModeUsed) {
        if (logMessage) {
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: eventModeUsed = true, but this FMU has no event mode "
                       "in Co-Simulation (hasEventMode = false).");
        }
        return NULL;
    }
    instance = instantiate("fmi3InstantiateCoSimulation", PLANT_CO_SIMULATION, instanceName,
                           instantiationToken, loggingOn, instanceEnvironment, logMessage);
    if (instance) PLANT(instance)->early_return_allowed = earlyReturnAllowed ? 1 : 0;
    return instance;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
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
    if (logMessage) {
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: this FMU offers Co-Simulation and Model Exchange only.");
    }
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    if (!instance) return;
    plant_free(PLANT(instance));
    free(instance);
}

/* ---- initialization, termination, reset --------------------------------------------------- */

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    BEGIN("fmi3EnterInitializationMode", MODE_INSTANTIATED)
    if (plant_setup(PLANT(instance), startTime, stopTimeDefined, stopTime) != PLANT_OK) return fmi3Error;
    return to_fmi3(plant_enter_initialization(PLANT(instance)));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    BEGIN("fmi3ExitInitializationMode", MODE_INIT)
    return to_fmi3(plant_exit_initialization(PLANT(instance)));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    BEGIN("fmi3EnterEventMode", MODE_CONTINUOUS | MODE_EVENT)
    ME_ONLY("fmi3EnterEventMode")
    PLANT(instance)->s.mode = MODE_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    BEGIN("fmi3Terminate", MODES_RUNNING)
    PLANT(instance)->s.mode = MODE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    BEGIN("fmi3Reset", MODES_ANY)
    plant_reset(PLANT(instance));
    return fmi3OK;
}

/* ---- getters and setters ------------------------------------------------------------------ */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
    BEGIN("fmi3GetFloat64", MODES_GET)
    CHECK_ARRAY("fmi3GetFloat64", valueReferences, nValueReferences)
    CHECK_ARRAY("fmi3GetFloat64", values, nValues)
    if (check_counts(instance, "fmi3GetFloat64", nValueReferences, nValues) != fmi3OK) return fmi3Error;
    for (size_t i = 0; i < nValueReferences; i++) {
        const PlantStatus status = plant_get_real(PLANT(instance), valueReferences[i], &values[i]);
        if (status != PLANT_OK) return to_fmi3(status);
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
    BEGIN("fmi3SetFloat64", MODES_SET)
    CHECK_ARRAY("fmi3SetFloat64", valueReferences, nValueReferences)
    CHECK_ARRAY("fmi3SetFloat64", values, nValues)
    if (check_counts(instance, "fmi3SetFloat64", nValueReferences, nValues) != fmi3OK) return fmi3Error;
    return to_fmi3(plant_set_reals(PLANT(instance), valueReferences, nValueReferences, values));
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues) {
    BEGIN("fmi3GetInt32", MODES_GET)
    CHECK_ARRAY("fmi3GetInt32", valueReferences, nValueReferences)
    CHECK_ARRAY("fmi3GetInt32", values, nValues)
    if (check_counts(instance, "fmi3GetInt32", nValueReferences, nValues) != fmi3OK) return fmi3Error;
    for (size_t i = 0; i < nValueReferences; i++) {
        int v = 0;
        if (plant_get_integer(PLANT(instance), valueReferences[i], &v) != PLANT_OK) return fmi3Error;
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
    return to_fmi3(plant_set_integers(PLANT(instance), valueReferences, nValueReferences, values));
}

#define FMI3_UNUSED_BEGIN BEGIN
#define FMI3_UNUSED_LOG(instance, ...) plant_log(PLANT(instance), PLANT_ERROR, "logStatusError", __VA_ARGS__)
#define FMI3_UNUSED_REFUSE unsupported
#define FMI3_UNUSED_MODES_GET MODES_GET
#define FMI3_UNUSED_MODES_SET MODES_SET
#define FMI3_UNUSED_MODES_ANY MODES_ANY
#include "fmi3_unused.h"

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    BEGIN("fmi3GetFMUState", MODES_ANY)
    CHECK_ARRAY("fmi3GetFMUState", FMUState, 1)
    return to_fmi3(plant_snapshot_get(PLANT(instance), "fmi3GetFMUState", FMUState));
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    BEGIN("fmi3SetFMUState", MODES_ANY)
    CHECK_ARRAY("fmi3SetFMUState", FMUState, 1)
    return to_fmi3(plant_snapshot_set(PLANT(instance), "fmi3SetFMUState", FMUState));
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    BEGIN("fmi3FreeFMUState", MODES_ANY)
    return to_fmi3(plant_snapshot_free(PLANT(instance), "fmi3FreeFMUState", FMUState));
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    BEGIN("fmi3SerializedFMUStateSize", MODES_ANY)
    CHECK_ARRAY("fmi3SerializedFMUStateSize", FMUState, 1)
    CHECK_ARRAY("fmi3SerializedFMUStateSize", size, 1)
    return to_fmi3(plant_snapshot_size(PLANT(instance), "fmi3SerializedFMUStateSize", FMUState, size));
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    BEGIN("fmi3SerializeFMUState", MODES_ANY)
    CHECK_ARRAY("fmi3SerializeFMUState", FMUState, 1)
    CHECK_ARRAY("fmi3SerializeFMUState", serializedState, 1)
    return to_fmi3(plant_snapshot_serialize(PLANT(instance), "fmi3SerializeFMUState", FMUState,
                                           (unsigned char *)serializedState, size));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    BEGIN("fmi3DeserializeFMUState", MODES_ANY)
    CHECK_ARRAY("fmi3DeserializeFMUState", serializedState, 1)
    CHECK_ARRAY("fmi3DeserializeFMUState", FMUState, 1)
    return to_fmi3(plant_snapshot_deserialize(PLANT(instance), "fmi3DeserializeFMUState",
                                             (const unsigned char *)serializedState, size, FMUState));
}

/* ---- Model Exchange ----------------------------------------------------------------------- */

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    int changed = 0;
    BEGIN("fmi3UpdateDiscreteStates", MODE_EVENT)
    if (PLANT(instance)->interface == PLANT_MODEL_EXCHANGE &&
        plant_update_discrete_states(PLANT(instance), &changed) != PLANT_OK) {
        return fmi3Error;
    }
    if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
    if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = changed ? fmi3True : fmi3False;
    if (nextEventTimeDefined) *nextEventTimeDefined = fmi3False;
    if (nextEventTime) *nextEventTime = 0.0;
    return fmi3OK;
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    BEGIN("fmi3EnterContinuousTimeMode", MODE_EVENT)
    ME_ONLY("fmi3EnterContinuousTimeMode")
    PLANT(instance)->s.mode = MODE_CONTINUOUS;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    BEGIN("fmi3CompletedIntegratorStep", MODE_CONTINUOUS)
    CHECK_ARRAY("fmi3CompletedIntegratorStep", enterEventMode, 1)
    CHECK_ARRAY("fmi3CompletedIntegratorStep", terminateSimulation, 1)
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    BEGIN("fmi3SetTime", MODE_EVENT | MODE_CONTINUOUS)
    ME_ONLY("fmi3SetTime")
    return to_fmi3(plant_set_time(PLANT(instance), time));
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    BEGIN("fmi3SetContinuousStates", MODE_CONTINUOUS)
    ME_ONLY("fmi3SetContinuousStates")
    CHECK_ARRAY("fmi3SetContinuousStates", continuousStates, 1)
    return to_fmi3(plant_set_states(PLANT(instance), continuousStates, nContinuousStates));
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    BEGIN("fmi3GetContinuousStateDerivatives", MODE_INIT | MODES_RUNNING | MODE_TERMINATED | MODE_ERROR)
    ME_ONLY("fmi3GetContinuousStateDerivatives")
    CHECK_ARRAY("fmi3GetContinuousStateDerivatives", derivatives, 1)
    return to_fmi3(plant_get_derivatives(PLANT(instance), derivatives, nContinuousStates));
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    BEGIN("fmi3GetEventIndicators", MODE_INIT | MODES_RUNNING | MODE_TERMINATED | MODE_ERROR)
    ME_ONLY("fmi3GetEventIndicators")
    CHECK_ARRAY("fmi3GetEventIndicators", eventIndicators, nEventIndicators)
    return to_fmi3(plant_get_event_indicators(PLANT(instance), eventIndicators, nEventIndicators));
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    BEGIN("fmi3GetContinuousStates", MODE_INIT | MODES_RUNNING | MODE_TERMINATED | MODE_ERROR)
    ME_ONLY("fmi3GetContinuousStates")
    CHECK_ARRAY("fmi3GetContinuousStates", continuousStates, 1)
    return to_fmi3(plant_get_states(PLANT(instance), continuousStates, nContinuousStates));
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    BEGIN("fmi3GetNominalsOfContinuousStates", MODES_ANY)
    ME_ONLY("fmi3GetNominalsOfContinuousStates")
    CHECK_ARRAY("fmi3GetNominalsOfContinuousStates", nominals, 1)
    return to_fmi3(plant_get_nominals(PLANT(instance), nominals, nContinuousStates));
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    BEGIN("fmi3GetNumberOfEventIndicators", MODES_ANY)
    CHECK_ARRAY("fmi3GetNumberOfEventIndicators", nEventIndicators, 1)
    *nEventIndicators = HELI_NEVENTS;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    BEGIN("fmi3GetNumberOfContinuousStates", MODES_ANY)
    CHECK_ARRAY("fmi3GetNumberOfContinuousStates", nContinuousStates, 1)
    *nContinuousStates = HELI_NX;
    return fmi3OK;
}

/* ---- Co-Simulation ------------------------------------------------------------------------ */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    BEGIN("fmi3EnterStepMode", MODE_EVENT)
    CS_ONLY("fmi3EnterStepMode")
    PLANT(instance)->s.mode = MODE_STEP;
    return fmi3OK;
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)valueReferences;
    (void)orders;
    (void)values;
    (void)nValues;
    BEGIN("fmi3GetOutputDerivatives", MODE_STEP | MODE_TERMINATED | MODE_ERROR)
    if (nValueReferences == 0) return fmi3OK;
    return unsupported(instance, "fmi3GetOutputDerivatives", "not provided (maxOutputDerivativeOrder = 0)");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    PlantStatus status;
    (void)noSetFMUStatePriorToCurrentPoint;
    BEGIN("fmi3DoStep", MODE_STEP)
    CS_ONLY("fmi3DoStep")
    status = plant_do_step(PLANT(instance), "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = PLANT(instance)->returned_early ? fmi3True : fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = PLANT(instance)->s.time;
    return to_fmi3(status);
}
