/*
 * The FMI 2.0 layer: Co-Simulation and Model Exchange in one binary. It knows the standard
 * (function signatures, the state machine, statuses) and delegates everything else to plant.c.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "plant.h"
#include "variables.h"

typedef struct {
    Plant *plant;
    fmi2CallbackFunctions callbacks;
} Fmi2Instance;

#define PLANT(c) (((Fmi2Instance *)(c))->plant)

static fmi2Status to_fmi2(PlantStatus status) {
    switch (status) {
        case PLANT_OK: return fmi2OK;
        case PLANT_WARNING: return fmi2Warning;
        case PLANT_DISCARD: return fmi2Discard;
        case PLANT_ERROR: return fmi2Error;
        case PLANT_FATAL: return fmi2Fatal;
    }
    return fmi2Fatal;
}

static void log_to_fmi2(void *environment, const char *instance_name, PlantStatus status,
                        const char *category, const char *message) {
    const fmi2CallbackFunctions *callbacks = (const fmi2CallbackFunctions *)environment;
    if (callbacks->logger) {
        callbacks->logger(callbacks->componentEnvironment, instance_name, to_fmi2(status), category,
                          message);
    }
}

/* Every function checks its instance and the mode it may be called in. */
#define BEGIN(name, modes)                                                       \
    if (!c) return fmi2Error;                                                    \
    if (plant_check_mode(PLANT(c), name, (modes)) != PLANT_OK) return fmi2Error;

#define CHECK_ARRAY(name, arg, n) \
    if (plant_check_array(PLANT(c), name, #arg, arg, n) != PLANT_OK) return fmi2Error;

#define MODES_GET (MODE_INIT | MODES_RUNNING | MODE_TERMINATED | MODE_ERROR)
#define MODES_SET (MODE_INSTANTIATED | MODE_INIT | MODES_RUNNING)

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)categories;
    (void)nCategories;
    BEGIN("fmi2SetDebugLogging", MODES_ANY)
    PLANT(c)->debug_logging = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Fmi2Instance *instance;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions) return NULL;
    if (!instanceName || !instanceName[0]) {
        if (functions->logger) {
            functions->logger(functions->componentEnvironment, "", fmi2Error, "logStatusError",
                              "fmi2Instantiate: instanceName must be a non-empty string.");
        }
        return NULL;
    }
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) {
        if (functions->logger) {
            char message[128];
            snprintf(message, sizeof(message), "fmi2Instantiate: fmuType = %d is neither fmi2ModelExchange "
                     "(%d) nor fmi2CoSimulation (%d).", (int)fmuType, (int)fmi2ModelExchange, (int)fmi2CoSimulation);
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError", message);
        }
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, HELI_INSTANTIATION_TOKEN) != 0) {
        if (functions->logger) {
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                              "fmi2Instantiate: the GUID does not match this FMU's binary "
                              "(expected " HELI_INSTANTIATION_TOKEN ").");
        }
        return NULL;
    }
    instance = (Fmi2Instance *)calloc(1, sizeof(Fmi2Instance));
    if (!instance) return NULL;
    instance->callbacks = *functions;
    instance->plant = plant_new(instanceName,
                                fmuType == fmi2CoSimulation ? PLANT_CO_SIMULATION : PLANT_MODEL_EXCHANGE,
                                log_to_fmi2, &instance->callbacks, loggingOn);
    if (!instance->plant) {
        free(instance);
        return NULL;
    }
    return instance;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    plant_free(PLANT(c));
    free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    BEGIN("fmi2SetupExperiment", MODE_INSTANTIATED)
    return to_fmi2(plant_setup(PLANT(c), startTime, stopTimeDefined, stopTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    BEGIN("fmi2EnterInitializationMode", MODE_INSTANTIATED)
    return to_fmi2(plant_enter_initialization(PLANT(c)));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    BEGIN("fmi2ExitInitializationMode", MODE_INIT)
    return to_fmi2(plant_exit_initialization(PLANT(c)));
}

fmi2Status fmi2Terminate(fmi2Component c) {
    BEGIN("fmi2Terminate", MODES_RUNNING)
    PLANT(c)->s.mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    BEGIN("fmi2Reset", MODES_ANY)
    plant_reset(PLANT(c));
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    BEGIN("fmi2GetReal", MODES_GET)
    CHECK_ARRAY("fmi2GetReal", vr, nvr)
    CHECK_ARRAY("fmi2GetReal", value, nvr)
    for (size_t i = 0; i < nvr; i++) {
        const PlantStatus status = plant_get_real(PLANT(c), vr[i], &value[i]);
        if (status != PLANT_OK) return to_fmi2(status);
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    BEGIN("fmi2GetInteger", MODES_GET)
    CHECK_ARRAY("fmi2GetInteger", vr, nvr)
    CHECK_ARRAY("fmi2GetInteger", value, nvr)
    for (size_t i = 0; i < nvr; i++) {
        int v = 0;
        if (plant_get_integer(PLANT(c), vr[i], &v) != PLANT_OK) return fmi2Error;
        value[i] = v;
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    (void)value;
    BEGIN("fmi2GetBoolean", MODES_GET)
    if (nvr == 0) return fmi2OK;
    plant_log(PLANT(c), PLANT_ERROR, "logStatusError", "fmi2GetBoolean: this FMU has no Boolean "
              "variables (value reference %u).", vr ? (unsigned)vr[0] : 0u);
    return fmi2Error;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)value;
    BEGIN("fmi2GetString", MODES_GET)
    if (nvr == 0) return fmi2OK;
    plant_log(PLANT(c), PLANT_ERROR, "logStatusError", "fmi2GetString: this FMU has no String "
              "variables (value reference %u).", vr ? (unsigned)vr[0] : 0u);
    return fmi2Error;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    BEGIN("fmi2SetReal", MODES_SET)
    CHECK_ARRAY("fmi2SetReal", vr, nvr)
    CHECK_ARRAY("fmi2SetReal", value, nvr)
    return to_fmi2(plant_set_reals(PLANT(c), vr, nvr, value));
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    BEGIN("fmi2SetInteger", MODES_SET)
    CHECK_ARRAY("fmi2SetInteger", vr, nvr)
    CHECK_ARRAY("fmi2SetInteger", value, nvr)
    return to_fmi2(plant_set_integers(PLANT(c), vr, nvr, value));
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    (void)value;
    BEGIN("fmi2SetBoolean", MODES_SET)
    if (nvr == 0) return fmi2OK;
    plant_log(PLANT(c), PLANT_ERROR, "logStatusError", "fmi2SetBoolean: this FMU has no Boolean "
              "variables (value reference %u).", vr ? (unsigned)vr[0] : 0u);
    return fmi2Error;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    (void)value;
    BEGIN("fmi2SetString", MODES_SET)
    if (nvr == 0) return fmi2OK;
    plant_log(PLANT(c), PLANT_ERROR, "logStatusError", "fmi2SetString: this FMU has no String "
              "variables (value reference %u).", vr ? (unsigned)vr[0] : 0u);
    return fmi2Error;
}

/* ---- FMU state ---------------------------------------------------------------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN("fmi2GetFMUstate", MODES_ANY)
    CHECK_ARRAY("fmi2GetFMUstate", FMUstate, 1)
    return to_fmi2(plant_snapshot_get(PLANT(c), "fmi2GetFMUstate", FMUstate));
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    BEGIN("fmi2SetFMUstate", MODES_ANY)
    CHECK_ARRAY("fmi2SetFMUstate", FMUstate, 1)
    return to_fmi2(plant_snapshot_set(PLANT(c), "fmi2SetFMUstate", FMUstate));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN("fmi2FreeFMUstate", MODES_ANY)
    return to_fmi2(plant_snapshot_free(PLANT(c), "fmi2FreeFMUstate", FMUstate));
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    BEGIN("fmi2SerializedFMUstateSize", MODES_ANY)
    CHECK_ARRAY("fmi2SerializedFMUstateSize", FMUstate, 1)
    CHECK_ARRAY("fmi2SerializedFMUstateSize", size, 1)
    return to_fmi2(plant_snapshot_size(PLANT(c), "fmi2SerializedFMUstateSize", FMUstate, size));
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    BEGIN("fmi2SerializeFMUstate", MODES_ANY)
    CHECK_ARRAY("fmi2SerializeFMUstate", FMUstate, 1)
    CHECK_ARRAY("fmi2SerializeFMUstate", serializedState, 1)
    return to_fmi2(plant_snapshot_serialize(PLANT(c), "fmi2SerializeFMUstate", FMUstate,
                                           (unsigned char *)serializedState, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    BEGIN("fmi2DeSerializeFMUstate", MODES_ANY)
    CHECK_ARRAY("fmi2DeSerializeFMUstate", serializedState, 1)
    CHECK_ARRAY("fmi2DeSerializeFMUstate", FMUstate, 1)
    return to_fmi2(plant_snapshot_deserialize(PLANT(c), "fmi2DeSerializeFMUstate",
                                             (const unsigned char *)serializedState, size, FMUstate));
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    BEGIN("fmi2GetDirectionalDerivative", MODES_ANY)
    plant_log(PLANT(c), PLANT_ERROR, "logStatusError",
              "fmi2GetDirectionalDerivative is not provided (providesDirectionalDerivative = false).");
    return fmi2Error;
}

/* ---- Model Exchange ----------------------------------------------------------------------- */

#define ME_ONLY(name)                                                                           \
    if (PLANT(c)->interface != PLANT_MODEL_EXCHANGE) {                                          \
        plant_log(PLANT(c), PLANT_ERROR, "logStatusError", "%s is a Model Exchange function; " \
                  "this instance was created for Co-Simulation.", name);                        \
        return fmi2Error;                                                                       \
    }

#define CS_ONLY(name)                                                                           \
    if (PLANT(c)->interface != PLANT_CO_SIMULATION) {                                           \
        plant_log(PLANT(c), PLANT_ERROR, "logStatusError", "%s is a Co-Simulation function; "  \
                  "this instance was created for Model Exchange.", name);                       \
        return fmi2Error;                                                                       \
    }

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    BEGIN("fmi2EnterEventMode", MODE_EVENT | MODE_CONTINUOUS)
    ME_ONLY("fmi2EnterEventMode")
    PLANT(c)->s.mode = MODE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    int changed = 0;
    BEGIN("fmi2NewDiscreteStates", MODE_EVENT)
    ME_ONLY("fmi2NewDiscreteStates")
    CHECK_ARRAY("fmi2NewDiscreteStates", eventInfo, 1)
    if (plant_update_discrete_states(PLANT(c), &changed) != PLANT_OK) return fmi2Error;
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = changed ? fmi2True : fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    BEGIN("fmi2EnterContinuousTimeMode", MODE_EVENT)
    ME_ONLY("fmi2EnterContinuousTimeMode")
    PLANT(c)->s.mode = MODE_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    BEGIN("fmi2CompletedIntegratorStep", MODE_CONTINUOUS)
    CHECK_ARRAY("fmi2CompletedIntegratorStep", enterEventMode, 1)
    CHECK_ARRAY("fmi2CompletedIntegratorStep", terminateSimulation, 1)
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    BEGIN("fmi2SetTime", MODE_EVENT | MODE_CONTINUOUS)
    ME_ONLY("fmi2SetTime")
    return to_fmi2(plant_set_time(PLANT(c), time));
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    BEGIN("fmi2SetContinuousStates", MODE_CONTINUOUS)
    ME_ONLY("fmi2SetContinuousStates")
    CHECK_ARRAY("fmi2SetContinuousStates", x, 1)
    return to_fmi2(plant_set_states(PLANT(c), x, nx));
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    BEGIN("fmi2GetDerivatives", MODE_INIT | MODES_RUNNING | MODE_TERMINATED | MODE_ERROR)
    ME_ONLY("fmi2GetDerivatives")
    CHECK_ARRAY("fmi2GetDerivatives", derivatives, 1)
    return to_fmi2(plant_get_derivatives(PLANT(c), derivatives, nx));
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    BEGIN("fmi2GetEventIndicators", MODE_INIT | MODES_RUNNING | MODE_TERMINATED | MODE_ERROR)
    ME_ONLY("fmi2GetEventIndicators")
    CHECK_ARRAY("fmi2GetEventIndicators", eventIndicators, ni)
    return to_fmi2(plant_get_event_indicators(PLANT(c), eventIndicators, ni));
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    BEGIN("fmi2GetContinuousStates", MODE_INIT | MODES_RUNNING | MODE_TERMINATED | MODE_ERROR)
    ME_ONLY("fmi2GetContinuousStates")
    CHECK_ARRAY("fmi2GetContinuousStates", x, 1)
    return to_fmi2(plant_get_states(PLANT(c), x, nx));
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    BEGIN("fmi2GetNominalsOfContinuousStates", MODES_ANY)
    ME_ONLY("fmi2GetNominalsOfContinuousStates")
    CHECK_ARRAY("fmi2GetNominalsOfContinuousStates", x_nominal, 1)
    return to_fmi2(plant_get_nominals(PLANT(c), x_nominal, nx));
}

/* ---- Co-Simulation ------------------------------------------------------------------------ */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    BEGIN("fmi2SetRealInputDerivatives", MODE_INIT | MODE_STEP)
    if (nvr == 0) return fmi2OK;
    plant_log(PLANT(c), PLANT_ERROR, "logStatusError",
              "fmi2SetRealInputDerivatives: inputs are held constant over a step "
              "(canInterpolateInputs = false).");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    BEGIN("fmi2GetRealOutputDerivatives", MODE_STEP | MODE_TERMINATED | MODE_ERROR)
    if (nvr == 0) return fmi2OK;
    plant_log(PLANT(c), PLANT_ERROR, "logStatusError",
              "fmi2GetRealOutputDerivatives is not provided (maxOutputDerivativeOrder = 0).");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    BEGIN("fmi2DoStep", MODE_STEP)
    CS_ONLY("fmi2DoStep")
    return to_fmi2(plant_do_step(PLANT(c), "fmi2DoStep", currentCommunicationPoint, communicationStepSize));
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    BEGIN("fmi2CancelStep", MODE_STEP)
    plant_log(PLANT(c), PLANT_ERROR, "logStatusError",
              "fmi2CancelStep: doStep always completes synchronously; there is nothing to cancel.");
    return fmi2Error;
}

static fmi2Status no_status(fmi2Component c, const char *function) {
    BEGIN(function, MODE_STEP | MODE_TERMINATED | MODE_ERROR)
    plant_log(PLANT(c), PLANT_DISCARD, "logStatusWarning",
              "%s: doStep is synchronous, so there is no pending status.", function);
    return fmi2Discard;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    return no_status(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (c && s == fmi2LastSuccessfulTime && value &&
        plant_check_mode(PLANT(c), "fmi2GetRealStatus", MODE_STEP | MODE_TERMINATED | MODE_ERROR) == PLANT_OK) {
        *value = PLANT(c)->s.time;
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
