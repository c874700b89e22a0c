/* ODIN FMU: the FMI 2.0 function layer (Model Exchange and Co-Simulation).
 *
 * Every function of the FMI 2.0 standard is defined. Each entry point checks the instance, the call
 * sequence (the state masks below, from the state machines of the standard) and its pointer arguments;
 * functions this FMU does not support log why and return fmi2Error. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "config.h"
#include "model.h"
#include "fmi2Functions.h"

#if FMI_VERSION != 2
#error "fmi2Functions.c needs FMI_VERSION 2 (config.h)"
#endif

/* ---- allowed states of each function -------------------------------------------------------- */
#define MASK_fmi2SetDebugLogging          (Instantiated | InitializationMode | EventMode | ContinuousTimeMode \
                                           | StepMode | StepInProgress | StepFailed | StepCanceled | Terminated \
                                           | ErrorState)
#define MASK_fmi2FreeInstance             (Instantiated | InitializationMode | EventMode | ContinuousTimeMode \
                                           | StepMode | StepFailed | StepCanceled | Terminated | ErrorState)
#define MASK_fmi2SetupExperiment          Instantiated
#define MASK_fmi2EnterInitializationMode  Instantiated
#define MASK_fmi2ExitInitializationMode   InitializationMode
#define MASK_fmi2Terminate                (EventMode | ContinuousTimeMode | StepMode | StepFailed)
#define MASK_fmi2Reset                    MASK_fmi2FreeInstance
#define MASK_fmi2GetReal                  (InitializationMode | EventMode | ContinuousTimeMode | StepMode \
                                           | StepFailed | StepCanceled | Terminated | ErrorState)
#define MASK_fmi2GetInteger               MASK_fmi2GetReal
#define MASK_fmi2GetBoolean               MASK_fmi2GetReal
#define MASK_fmi2GetString                MASK_fmi2GetReal
#define MASK_fmi2SetReal                  (Instantiated | InitializationMode | EventMode | ContinuousTimeMode \
                                           | StepMode)
#define MASK_fmi2SetInteger               (Instantiated | InitializationMode | EventMode | StepMode)
#define MASK_fmi2SetBoolean               MASK_fmi2SetInteger
#define MASK_fmi2SetString                MASK_fmi2SetInteger
#define MASK_fmi2GetFMUstate              MASK_fmi2FreeInstance
#define MASK_fmi2SetFMUstate              MASK_fmi2FreeInstance
#define MASK_fmi2FreeFMUstate             MASK_fmi2FreeInstance
#define MASK_fmi2SerializedFMUstateSize   MASK_fmi2FreeInstance
#define MASK_fmi2SerializeFMUstate        MASK_fmi2FreeInstance
#define MASK_fmi2DeSerializeFMUstate      MASK_fmi2FreeInstance
#define MASK_fmi2GetDirectionalDerivative (InitializationMode | EventMode | ContinuousTimeMode | StepMode \
                                           | StepFailed | StepCanceled | Terminated | ErrorState)
/* Model Exchange */
#define MASK_fmi2EnterEventMode           (EventMode | ContinuousTimeMode)
#define MASK_fmi2NewDiscreteStates        EventMode
#define MASK_fmi2EnterContinuousTimeMode  EventMode
#define MASK_fmi2CompletedIntegratorStep  ContinuousTimeMode
#define MASK_fmi2SetTime                  (EventMode | ContinuousTimeMode)
#define MASK_fmi2SetContinuousStates      ContinuousTimeMode
#define MASK_fmi2GetEventIndicators       (InitializationMode | EventMode | ContinuousTimeMode | Terminated \
                                           | ErrorState)
#define MASK_fmi2GetContinuousStates      MASK_fmi2GetEventIndicators
#define MASK_fmi2GetDerivatives           (EventMode | ContinuousTimeMode | Terminated | ErrorState)
#define MASK_fmi2GetNominalsOfContinuousStates (Instantiated | EventMode | ContinuousTimeMode | Terminated \
                                                | ErrorState)
/* Co-Simulation */
#define MASK_fmi2SetRealInputDerivatives  (Instantiated | InitializationMode | StepMode)
#define MASK_fmi2GetRealOutputDerivatives (StepMode | StepFailed | StepCanceled | Terminated | ErrorState)
#define MASK_fmi2DoStep                   StepMode
#define MASK_fmi2CancelStep               StepInProgress
#define MASK_fmi2GetStatus                (StepMode | StepInProgress | StepFailed | Terminated)
#define MASK_fmi2GetRealStatus            MASK_fmi2GetStatus
#define MASK_fmi2GetIntegerStatus         MASK_fmi2GetStatus
#define MASK_fmi2GetBooleanStatus         MASK_fmi2GetStatus
#define MASK_fmi2GetStringStatus          MASK_fmi2GetStatus

#define S ((ModelInstance *)c)
#define ENTER(F) if (!allowedState(S, MASK_##F, #F)) return fmi2Error;
#define NOT_NULL(F, ARG) if (nullPointer(S, #F, #ARG, (const void *)(ARG))) return fmi2Error;

/* The FMI 2 logger takes a printf format: forward the finished message with '%' escaped. */
static void forward2(ModelInstance *comp, Status status, const char *category, const char *message) {
    char escaped[2048];
    size_t i, j = 0;
    for (i = 0; message[i] != '\0' && j < sizeof(escaped) - 2; i++) {
        if (message[i] == '%') escaped[j++] = '%';
        escaped[j++] = message[i];
    }
    escaped[j] = '\0';
    ((fmi2CallbackLogger)comp->importerLogger)(comp->environment, comp->instanceName, (fmi2Status)status,
                                               category, escaped);
}

static fmi2Status afterError(ModelInstance *comp, Status status) {
    if (status >= Error) comp->state = ErrorState;
    return (fmi2Status)status;
}

/* ---- inquiry, logging, creation ------------------------------------------------------------- */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    ENTER(fmi2SetDebugLogging)
    return (fmi2Status)setDebugLogging(S, loggingOn != fmi2False, nCategories, categories);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    ModelInstance probe;
    (void)visible;
    if (!functions || !functions->logger) return NULL;  /* the standard requires a logger */
    memset(&probe, 0, sizeof(probe));
    probe.instanceName = (char *)(instanceName ? instanceName : "?");
    probe.environment = functions->componentEnvironment;
    probe.importerLogger = (GenericFunction)functions->logger;
    probe.forward = forward2;
    if (fmuType == fmi2ModelExchange && !HAS_MODEL_EXCHANGE) {
        logError(&probe, "fmi2Instantiate: This FMU was exported without Model Exchange (--kind cs).");
        return NULL;
    }
    if (fmuType == fmi2CoSimulation && !HAS_CO_SIMULATION) {
        logError(&probe, "fmi2Instantiate: This FMU was exported without Co-Simulation (--kind me).");
        return NULL;
    }
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) {
        logError(&probe, "fmi2Instantiate: Invalid argument fmuType = %d.", (int)fmuType);
        return NULL;
    }
    return createModelInstance(instanceName, fmuGUID, fmuResourceLocation, loggingOn != fmi2False,
                               fmuType == fmi2ModelExchange ? ModelExchange : CoSimulation,
                               functions->componentEnvironment, (GenericFunction)functions->logger, forward2,
                               "fmi2Instantiate");
}

void fmi2FreeInstance(fmi2Component c) {
    if (!S) return;
    logCall(S, "fmi2FreeInstance");
    freeModelInstance(S);
}

/* ---- initialization, termination, reset ----------------------------------------------------- */
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    ENTER(fmi2SetupExperiment)
    if (!isfinite(startTime)) {
        logError(S, "fmi2SetupExperiment: Invalid argument startTime = %g.", startTime);
        return fmi2Error;
    }
    S->startTime = startTime;
    S->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    ENTER(fmi2EnterInitializationMode)
    S->state = InitializationMode;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Status status;
    ENTER(fmi2ExitInitializationMode)
    if (validateParameters(S, "fmi2ExitInitializationMode") > Warning) return fmi2Error;
    status = calculateValues(S);
    if (status > Warning) return afterError(S, status);
    S->isDirtyValues = false;
    S->state = S->type == ModelExchange ? EventMode : StepMode;
    return (fmi2Status)status;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    ENTER(fmi2Terminate)
    S->state = Terminated;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    ENTER(fmi2Reset)
    S->state = Instantiated;
    S->time = 0.0;
    S->startTime = 0.0;
    setStartValues(S);
    S->isDirtyValues = true;
    return fmi2OK;
}

/* ---- getting and setting variables ---------------------------------------------------------- */
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    size_t i;
    Status status = OK;
    ENTER(fmi2GetReal)
    if (nvr == 0) return fmi2OK;
    NOT_NULL(fmi2GetReal, vr)
    NOT_NULL(fmi2GetReal, value)
    if (S->isDirtyValues) {
        status = calculateValues(S);
        if (status > Warning) return afterError(S, status);
        S->isDirtyValues = false;
    }
    for (i = 0; i < nvr; i++) {
        Status s = getFloat64(S, "fmi2GetReal", vr[i], &value[i]);
        if (s > status) status = s;
        if (s <= Warning) logVariable(S, "fmi2GetReal", vr[i], value[i]);
        if (status > Warning) return (fmi2Status)status;
    }
    return (fmi2Status)status;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    ENTER(fmi2SetReal)
    if (nvr == 0) return fmi2OK;
    NOT_NULL(fmi2SetReal, vr)
    NOT_NULL(fmi2SetReal, value)
    return (fmi2Status)setValues(S, "fmi2SetReal", vr, nvr, value);
}

/* The model has only Real variables: any Integer, Boolean or String reference is unexpected. */
#define NO_VARIABLES_OF_TYPE(F, T, CONST)                                                                 \
    fmi2Status F(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, CONST T value[]) {           \
        ENTER(F)                                                                                          \
        if (nvr == 0) return fmi2OK;                                                                      \
        NOT_NULL(F, vr)                                                                                   \
        NOT_NULL(F, value)                                                                                \
        return (fmi2Status)unexpectedValueReference(S, #F, vr[0]);                                        \
    }

NO_VARIABLES_OF_TYPE(fmi2GetInteger, fmi2Integer, )
NO_VARIABLES_OF_TYPE(fmi2GetBoolean, fmi2Boolean, )
NO_VARIABLES_OF_TYPE(fmi2GetString, fmi2String, )
NO_VARIABLES_OF_TYPE(fmi2SetInteger, fmi2Integer, const)
NO_VARIABLES_OF_TYPE(fmi2SetBoolean, fmi2Boolean, const)
NO_VARIABLES_OF_TYPE(fmi2SetString, fmi2String, const)

/* ---- FMU state ------------------------------------------------------------------------------ */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    ENTER(fmi2GetFMUstate)
    return (fmi2Status)getFMUState(S, "fmi2GetFMUstate", FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    ENTER(fmi2SetFMUstate)
    return (fmi2Status)setFMUState(S, "fmi2SetFMUstate", FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    ENTER(fmi2FreeFMUstate)
    return (fmi2Status)freeFMUState(S, "fmi2FreeFMUstate", FMUstate);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    ENTER(fmi2SerializedFMUstateSize)
    return (fmi2Status)serializedFMUStateSize(S, "fmi2SerializedFMUstateSize", FMUstate, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    ENTER(fmi2SerializeFMUstate)
    return (fmi2Status)serializeFMUState(S, "fmi2SerializeFMUstate", FMUstate, (unsigned char *)serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size, fmi2FMUstate *FMUstate) {
    ENTER(fmi2DeSerializeFMUstate)
    return (fmi2Status)deserializeFMUState(S, "fmi2DeSerializeFMUstate", (const unsigned char *)serializedState, size,
                                             FMUstate);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    ENTER(fmi2GetDirectionalDerivative)
    return (fmi2Status)getPartialDerivatives(S, "fmi2GetDirectionalDerivative", vUnknown_ref, nUnknown, vKnown_ref,
                                             nKnown, dvKnown, dvUnknown, false);
}

/* ---- Model Exchange ------------------------------------------------------------------------- */
fmi2Status fmi2EnterEventMode(fmi2Component c) {
    ENTER(fmi2EnterEventMode)
    S->state = EventMode;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    ENTER(fmi2NewDiscreteStates)
    NOT_NULL(fmi2NewDiscreteStates, eventInfo)
    /* the model has no discrete states and no time or state events */
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    ENTER(fmi2EnterContinuousTimeMode)
    S->state = ContinuousTimeMode;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    ENTER(fmi2CompletedIntegratorStep)
    NOT_NULL(fmi2CompletedIntegratorStep, enterEventMode)
    NOT_NULL(fmi2CompletedIntegratorStep, terminateSimulation)
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    ENTER(fmi2SetTime)
    if (!isfinite(time)) {
        logError(S, "fmi2SetTime: Invalid argument time = %g.", time);
        return fmi2Error;
    }
    S->time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    size_t i;
    ENTER(fmi2SetContinuousStates)
    if (invalidNumber(S, "fmi2SetContinuousStates", "nx", nx, NX)) return fmi2Error;
    NOT_NULL(fmi2SetContinuousStates, x)
    for (i = 0; i < nx; i++) {
        if (!isfinite(x[i])) {
            logError(S, "fmi2SetContinuousStates: State %s = %g is not finite.", variableName(vr_states[i]), x[i]);
            return fmi2Error;
        }
    }
    setContinuousStates(S, x);
    S->isDirtyValues = true;
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    ENTER(fmi2GetDerivatives)
    if (invalidNumber(S, "fmi2GetDerivatives", "nx", nx, NX)) return fmi2Error;
    NOT_NULL(fmi2GetDerivatives, derivatives)
    return afterError(S, getDerivatives(S, derivatives));
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators;
    ENTER(fmi2GetEventIndicators)
    if (invalidNumber(S, "fmi2GetEventIndicators", "ni", ni, 0)) return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    ENTER(fmi2GetContinuousStates)
    if (invalidNumber(S, "fmi2GetContinuousStates", "nx", nx, NX)) return fmi2Error;
    NOT_NULL(fmi2GetContinuousStates, x)
    getContinuousStates(S, x);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    size_t i;
    ENTER(fmi2GetNominalsOfContinuousStates)
    if (invalidNumber(S, "fmi2GetNominalsOfContinuousStates", "nx", nx, NX)) return fmi2Error;
    NOT_NULL(fmi2GetNominalsOfContinuousStates, x_nominal)
    for (i = 0; i < nx; i++) x_nominal[i] = 1.0;
    return fmi2OK;
}

/* ---- Co-Simulation -------------------------------------------------------------------------- */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    ENTER(fmi2SetRealInputDerivatives)
    return (fmi2Status)notSupported(S, "fmi2SetRealInputDerivatives",
                                    "canInterpolateInputs is false: inputs are held over a step");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    ENTER(fmi2GetRealOutputDerivatives)
    return (fmi2Status)notSupported(S, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint) {
    Status status;
    (void)noSetFMUStatePriorToCurrentCommunicationPoint;
    ENTER(fmi2DoStep)
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize)) {
        logError(S, "fmi2DoStep: Invalid argument communicationStepSize = %g, expected > 0.",
                 communicationStepSize);
        return fmi2Error;
    }
    if (fabs(currentCommunicationPoint - S->time) > 1e-9 * (1.0 + fabs(S->time))) {
        logError(S, "fmi2DoStep: Invalid argument currentCommunicationPoint = %.17g, the FMU is at time %.17g.",
                 currentCommunicationPoint, S->time);
        return fmi2Error;
    }
    status = doStep(S, "fmi2DoStep", communicationStepSize);
    if (status > Warning) {
        S->state = StepFailed;
        return (fmi2Status)status;
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    ENTER(fmi2CancelStep)  /* doStep never returns fmi2Pending, so the state StepInProgress is never reached */
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    ENTER(fmi2GetStatus)
    NOT_NULL(fmi2GetStatus, value)
    if (s == fmi2DoStepStatus) {
        *value = S->state == StepFailed ? fmi2Error : fmi2OK;
        return fmi2OK;
    }
    return (fmi2Status)notSupported(S, "fmi2GetStatus", "only fmi2DoStepStatus is a status kind of type fmi2Status");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    ENTER(fmi2GetRealStatus)
    NOT_NULL(fmi2GetRealStatus, value)
    if (s == fmi2LastSuccessfulTime) {
        *value = S->time;
        return fmi2OK;
    }
    return (fmi2Status)notSupported(S, "fmi2GetRealStatus", "only fmi2LastSuccessfulTime is a real status");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    ENTER(fmi2GetIntegerStatus)
    return (fmi2Status)notSupported(S, "fmi2GetIntegerStatus", "there is no integer status");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    ENTER(fmi2GetBooleanStatus)
    NOT_NULL(fmi2GetBooleanStatus, value)
    if (s == fmi2Terminated) {
        *value = fmi2False;  /* the model never asks to stop the simulation */
        return fmi2OK;
    }
    return (fmi2Status)notSupported(S, "fmi2GetBooleanStatus", "only fmi2Terminated is a boolean status");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    ENTER(fmi2GetStringStatus)
    return (fmi2Status)notSupported(S, "fmi2GetStringStatus", "doStep never returns fmi2Pending");
}
