/* ODIN FMU: the FMI 3.0 function layer (Model Exchange and Co-Simulation).
 *
 * Every function of the FMI 3.0 standard is defined. Each entry point checks the instance, the call
 * sequence (the state masks below) and its pointer and size arguments; functions this FMU does not
 * support (clocks, scheduled execution, configuration mode, directional derivatives, variable types
 * other than Float64) log why and return fmi3Error. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "config.h"
#include "model.h"
#include "fmi3Functions.h"

#if FMI_VERSION != 3
#error "fmi3Functions.c needs FMI_VERSION 3 (config.h)"
#endif

/* ---- allowed states of each function (FMI 3.0 state machines) ------------------------------- */
#define MASK_fmi3SetDebugLogging          ANY_STATE
#define MASK_fmi3EnterInitializationMode  Instantiated
#define MASK_fmi3ExitInitializationMode   InitializationMode
#define MASK_fmi3EnterEventMode           ContinuousTimeMode
#define MASK_fmi3Terminate                (ContinuousTimeMode | StepMode | StepFailed | EventMode)
#define MASK_fmi3Reset                    ANY_STATE
#define MASK_fmi3GetFloat64               (InitializationMode | EventMode | ContinuousTimeMode | StepMode \
                                           | StepFailed | Terminated | ErrorState)
#define MASK_fmi3SetFloat64               (Instantiated | InitializationMode | EventMode | ContinuousTimeMode \
                                           | StepMode | Terminated)
#define MASK_fmi3GetOther                 MASK_fmi3GetFloat64
#define MASK_fmi3SetOther                 (Instantiated | InitializationMode | EventMode | StepMode | Terminated)
#define MASK_fmi3GetNumberOfVariableDependencies ANY_STATE
#define MASK_fmi3GetVariableDependencies  ANY_STATE
#define MASK_fmi3GetFMUState              (Instantiated | InitializationMode | EventMode | ContinuousTimeMode \
                                           | StepMode | StepFailed | Terminated | ErrorState)
#define MASK_fmi3SetFMUState              MASK_fmi3GetFMUState
#define MASK_fmi3FreeFMUState             ANY_STATE
#define MASK_fmi3SerializedFMUStateSize   ANY_STATE
#define MASK_fmi3SerializeFMUState        ANY_STATE
#define MASK_fmi3DeserializeFMUState      ANY_STATE
#define MASK_fmi3GetDirectionalDerivative (InitializationMode | EventMode | ContinuousTimeMode | StepMode \
                                           | Terminated | ErrorState)
#define MASK_fmi3GetAdjointDerivative     MASK_fmi3GetDirectionalDerivative
#define MASK_fmi3EnterConfigurationMode   (Instantiated | StepMode | EventMode)
#define MASK_fmi3ExitConfigurationMode    ConfigurationMode
#define MASK_fmi3Clocks                   ANY_STATE
#define MASK_fmi3EvaluateDiscreteStates   (EventMode | InitializationMode)
#define MASK_fmi3UpdateDiscreteStates     EventMode
/* Model Exchange */
#define MASK_fmi3EnterContinuousTimeMode  EventMode
#define MASK_fmi3CompletedIntegratorStep  ContinuousTimeMode
#define MASK_fmi3SetTime                  (EventMode | ContinuousTimeMode)
#define MASK_fmi3SetContinuousStates      ContinuousTimeMode
#define MASK_fmi3GetContinuousStateDerivatives (InitializationMode | EventMode | ContinuousTimeMode | Terminated \
                                                | ErrorState)
#define MASK_fmi3GetEventIndicators       MASK_fmi3GetContinuousStateDerivatives
#define MASK_fmi3GetContinuousStates      MASK_fmi3GetContinuousStateDerivatives
#define MASK_fmi3GetNominalsOfContinuousStates MASK_fmi3GetContinuousStateDerivatives
#define MASK_fmi3GetNumberOfEventIndicators ANY_STATE
#define MASK_fmi3GetNumberOfContinuousStates ANY_STATE
/* Co-Simulation */
#define MASK_fmi3EnterStepMode            (InitializationMode | EventMode)
#define MASK_fmi3GetOutputDerivatives     (StepMode | StepFailed | Terminated | ErrorState)
#define MASK_fmi3DoStep                   StepMode
#define MASK_fmi3ActivateModelPartition   ANY_STATE

#define S ((ModelInstance *)instance)
#define ENTER(F) if (!allowedState(S, MASK_##F, #F)) return fmi3Error;
#define ENTER_AS(MASK, F) if (!allowedState(S, MASK_##MASK, #F)) return fmi3Error;
#define NOT_NULL(F, ARG) if (nullPointer(S, #F, #ARG, (const void *)(ARG))) return fmi3Error;

static void forward3(ModelInstance *comp, Status status, const char *category, const char *message) {
    ((fmi3LogMessageCallback)comp->importerLogger)(comp->environment, (fmi3Status)status, category, message);
}

static fmi3Status afterError(ModelInstance *comp, Status status) {
    if (status >= Error) comp->state = ErrorState;
    return (fmi3Status)status;
}

/* ---- inquiry, logging, creation ------------------------------------------------------------- */
const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    ENTER(fmi3SetDebugLogging)
    return (fmi3Status)setDebugLogging(S, loggingOn, nCategories, categories);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)visible;
    if (!HAS_MODEL_EXCHANGE) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateModelExchange: This FMU was exported without Model Exchange (--kind cs).");
        return NULL;
    }
    return createModelInstance(instanceName, instantiationToken, resourcePath, loggingOn, ModelExchange,
                               instanceEnvironment, (GenericFunction)logMessage, forward3,
                               "fmi3InstantiateModelExchange");
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    ModelInstance *comp;
    (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables; (void)intermediateUpdate;
    if (!HAS_CO_SIMULATION) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: This FMU was exported without Co-Simulation (--kind me).");
        return NULL;
    }
    comp = createModelInstance(instanceName, instantiationToken, resourcePath, loggingOn, CoSimulation,
                               instanceEnvironment, (GenericFunction)logMessage, forward3,
                               "fmi3InstantiateCoSimulation");
    if (!comp) return NULL;
    if (eventModeUsed) {
        logError(comp, "fmi3InstantiateCoSimulation: eventModeUsed = true, but hasEventMode is false "
                 "(the model has no events).");
        freeModelInstance(comp);
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        logError(comp, "fmi3InstantiateCoSimulation: providesIntermediateUpdate is false, but %lu required "
                 "intermediate variables were given.", (unsigned long)nRequiredIntermediateVariables);
        freeModelInstance(comp);
        return NULL;
    }
    return comp;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: Not supported by this FMU (Model Exchange and "
                   "Co-Simulation only).");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    if (!S) return;
    logCall(S, "fmi3FreeInstance");
    freeModelInstance(S);
}

/* ---- initialization, events, termination, reset --------------------------------------------- */
fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    ENTER(fmi3EnterInitializationMode)
    if (!isfinite(startTime)) {
        logError(S, "fmi3EnterInitializationMode: Invalid argument startTime = %g.", startTime);
        return fmi3Error;
    }
    S->startTime = startTime;
    S->time = startTime;
    S->state = InitializationMode;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Status status;
    ENTER(fmi3ExitInitializationMode)
    if (validateParameters(S, "fmi3ExitInitializationMode") > Warning) return fmi3Error;
    status = calculateValues(S);
    if (status > Warning) return afterError(S, status);
    S->isDirtyValues = false;
    S->state = S->type == ModelExchange ? EventMode : StepMode;
    return (fmi3Status)status;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    ENTER(fmi3EnterEventMode)
    S->state = EventMode;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    ENTER(fmi3Terminate)
    S->state = Terminated;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    ENTER(fmi3Reset)
    S->state = Instantiated;
    S->time = 0.0;
    S->startTime = 0.0;
    setStartValues(S);
    S->isDirtyValues = true;
    return fmi3OK;
}

/* ---- getting and setting variables ---------------------------------------------------------- */
fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
    size_t i;
    Status status = OK;
    ENTER(fmi3GetFloat64)
    if (nValueReferences == 0) return fmi3OK;
    NOT_NULL(fmi3GetFloat64, valueReferences)
    NOT_NULL(fmi3GetFloat64, values)
    /* every variable is a scalar: one value per value reference */
    if (invalidNumber(S, "fmi3GetFloat64", "nValues", nValues, nValueReferences)) return fmi3Error;
    if (S->isDirtyValues) {
        status = calculateValues(S);
        if (status > Warning) return afterError(S, status);
        S->isDirtyValues = false;
    }
    for (i = 0; i < nValueReferences; i++) {
        Status s = getFloat64(S, "fmi3GetFloat64", valueReferences[i], &values[i]);
        if (s > status) status = s;
        if (s <= Warning) logVariable(S, "fmi3GetFloat64", valueReferences[i], values[i]);
        if (status > Warning) return (fmi3Status)status;
    }
    return (fmi3Status)status;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
    ENTER(fmi3SetFloat64)
    if (nValueReferences == 0) return fmi3OK;
    NOT_NULL(fmi3SetFloat64, valueReferences)
    NOT_NULL(fmi3SetFloat64, values)
    if (invalidNumber(S, "fmi3SetFloat64", "nValues", nValues, nValueReferences)) return fmi3Error;
    return (fmi3Status)setValues(S, "fmi3SetFloat64", valueReferences, nValueReferences, values);
}

/* The model has only Float64 variables: a reference to any other type is unexpected. */
#define NO_VARIABLES_OF_TYPE(DIRECTION, F, T, CONST)                                                      \
    fmi3Status F(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, \
                 CONST T values[], size_t nValues) {                                                      \
        (void)nValues;                                                                                    \
        ENTER_AS(DIRECTION, F)                                                                            \
        if (nValueReferences == 0) return fmi3OK;                                                         \
        NOT_NULL(F, valueReferences)                                                                      \
        NOT_NULL(F, values)                                                                               \
        return (fmi3Status)unexpectedValueReference(S, #F, valueReferences[0]);                           \
    }

NO_VARIABLES_OF_TYPE(fmi3GetOther, fmi3GetFloat32, fmi3Float32, )
NO_VARIABLES_OF_TYPE(fmi3GetOther, fmi3GetInt8, fmi3Int8, )
NO_VARIABLES_OF_TYPE(fmi3GetOther, fmi3GetUInt8, fmi3UInt8, )
NO_VARIABLES_OF_TYPE(fmi3GetOther, fmi3GetInt16, fmi3Int16, )
NO_VARIABLES_OF_TYPE(fmi3GetOther, fmi3GetUInt16, fmi3UInt16, )
NO_VARIABLES_OF_TYPE(fmi3GetOther, fmi3GetInt32, fmi3Int32, )
NO_VARIABLES_OF_TYPE(fmi3GetOther, fmi3GetUInt32, fmi3UInt32, )
NO_VARIABLES_OF_TYPE(fmi3GetOther, fmi3GetInt64, fmi3Int64, )
NO_VARIABLES_OF_TYPE(fmi3GetOther, fmi3GetUInt64, fmi3UInt64, )
NO_VARIABLES_OF_TYPE(fmi3GetOther, fmi3GetBoolean, fmi3Boolean, )
NO_VARIABLES_OF_TYPE(fmi3GetOther, fmi3GetString, fmi3String, )
NO_VARIABLES_OF_TYPE(fmi3SetOther, fmi3SetFloat32, fmi3Float32, const)
NO_VARIABLES_OF_TYPE(fmi3SetOther, fmi3SetInt8, fmi3Int8, const)
NO_VARIABLES_OF_TYPE(fmi3SetOther, fmi3SetUInt8, fmi3UInt8, const)
NO_VARIABLES_OF_TYPE(fmi3SetOther, fmi3SetInt16, fmi3Int16, const)
NO_VARIABLES_OF_TYPE(fmi3SetOther, fmi3SetUInt16, fmi3UInt16, const)
NO_VARIABLES_OF_TYPE(fmi3SetOther, fmi3SetInt32, fmi3Int32, const)
NO_VARIABLES_OF_TYPE(fmi3SetOther, fmi3SetUInt32, fmi3UInt32, const)
NO_VARIABLES_OF_TYPE(fmi3SetOther, fmi3SetInt64, fmi3Int64, const)
NO_VARIABLES_OF_TYPE(fmi3SetOther, fmi3SetUInt64, fmi3UInt64, const)
NO_VARIABLES_OF_TYPE(fmi3SetOther, fmi3SetBoolean, fmi3Boolean, const)
NO_VARIABLES_OF_TYPE(fmi3SetOther, fmi3SetString, fmi3String, const)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)nValues;
    ENTER_AS(fmi3GetOther, fmi3GetBinary)
    if (nValueReferences == 0) return fmi3OK;
    NOT_NULL(fmi3GetBinary, valueReferences)
    NOT_NULL(fmi3GetBinary, valueSizes)
    NOT_NULL(fmi3GetBinary, values)
    return (fmi3Status)unexpectedValueReference(S, "fmi3GetBinary", valueReferences[0]);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)nValues;
    ENTER_AS(fmi3SetOther, fmi3SetBinary)
    if (nValueReferences == 0) return fmi3OK;
    NOT_NULL(fmi3SetBinary, valueReferences)
    NOT_NULL(fmi3SetBinary, valueSizes)
    NOT_NULL(fmi3SetBinary, values)
    return (fmi3Status)unexpectedValueReference(S, "fmi3SetBinary", valueReferences[0]);
}

/* ---- clocks (the model has none) ------------------------------------------------------------ */
#define NO_CLOCKS(F) { ENTER_AS(fmi3Clocks, F) \
    if (nValueReferences == 0) return fmi3OK; \
    NOT_NULL(F, valueReferences) \
    return (fmi3Status)unexpectedValueReference(S, #F, valueReferences[0]); }

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[])
{ (void)values; NO_CLOCKS(fmi3GetClock) }

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[])
{ (void)values; NO_CLOCKS(fmi3SetClock) }

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
{ (void)intervals; (void)qualifiers; NO_CLOCKS(fmi3GetIntervalDecimal) }

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[])
{ (void)counters; (void)resolutions; (void)qualifiers; NO_CLOCKS(fmi3GetIntervalFraction) }

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{ (void)shifts; NO_CLOCKS(fmi3GetShiftDecimal) }

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{ (void)counters; (void)resolutions; NO_CLOCKS(fmi3GetShiftFraction) }

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{ (void)intervals; NO_CLOCKS(fmi3SetIntervalDecimal) }

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[])
{ (void)counters; (void)resolutions; NO_CLOCKS(fmi3SetIntervalFraction) }

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{ (void)shifts; NO_CLOCKS(fmi3SetShiftDecimal) }

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{ (void)counters; (void)resolutions; NO_CLOCKS(fmi3SetShiftFraction) }

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    ENTER(fmi3EvaluateDiscreteStates)
    return fmi3OK;  /* no discrete states */
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    ENTER(fmi3UpdateDiscreteStates)
    NOT_NULL(fmi3UpdateDiscreteStates, discreteStatesNeedUpdate)
    NOT_NULL(fmi3UpdateDiscreteStates, terminateSimulation)
    NOT_NULL(fmi3UpdateDiscreteStates, nominalsOfContinuousStatesChanged)
    NOT_NULL(fmi3UpdateDiscreteStates, valuesOfContinuousStatesChanged)
    NOT_NULL(fmi3UpdateDiscreteStates, nextEventTimeDefined)
    NOT_NULL(fmi3UpdateDiscreteStates, nextEventTime)
    *discreteStatesNeedUpdate = false;
    *terminateSimulation = false;
    *nominalsOfContinuousStatesChanged = false;
    *valuesOfContinuousStatesChanged = false;
    *nextEventTimeDefined = false;
    *nextEventTime = 0.0;
    return fmi3OK;
}

/* ---- variable dependencies, FMU state, derivatives, configuration --------------------------- */
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference; (void)nDependencies;
    ENTER(fmi3GetNumberOfVariableDependencies)
    return (fmi3Status)notSupported(S, "fmi3GetNumberOfVariableDependencies", "providesPerElementDependencies is false");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies;
    ENTER(fmi3GetVariableDependencies)
    return (fmi3Status)notSupported(S, "fmi3GetVariableDependencies", "providesPerElementDependencies is false");
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    ENTER(fmi3GetFMUState)
    return (fmi3Status)getFMUState(S, "fmi3GetFMUState", FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    ENTER(fmi3SetFMUState)
    return (fmi3Status)setFMUState(S, "fmi3SetFMUState", FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    ENTER(fmi3FreeFMUState)
    return (fmi3Status)freeFMUState(S, "fmi3FreeFMUState", FMUState);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    ENTER(fmi3SerializedFMUStateSize)
    return (fmi3Status)serializedFMUStateSize(S, "fmi3SerializedFMUStateSize", FMUState, size);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size) {
    ENTER(fmi3SerializeFMUState)
    return (fmi3Status)serializeFMUState(S, "fmi3SerializeFMUState", FMUState, (unsigned char *)serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size, fmi3FMUState *FMUState) {
    ENTER(fmi3DeserializeFMUState)
    return (fmi3Status)deserializeFMUState(S, "fmi3DeserializeFMUState", (const unsigned char *)serializedState, size,
                                             FMUState);
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    ENTER(fmi3GetDirectionalDerivative)
    if (invalidNumber(S, "fmi3GetDirectionalDerivative", "nSeed", nSeed, nKnowns)
        || invalidNumber(S, "fmi3GetDirectionalDerivative", "nSensitivity", nSensitivity, nUnknowns))
        return fmi3Error;
    return (fmi3Status)getPartialDerivatives(S, "fmi3GetDirectionalDerivative", unknowns, nUnknowns, knowns, nKnowns,
                                             seed, sensitivity, false);
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    ENTER(fmi3GetAdjointDerivative)
    if (invalidNumber(S, "fmi3GetAdjointDerivative", "nSeed", nSeed, nUnknowns)
        || invalidNumber(S, "fmi3GetAdjointDerivative", "nSensitivity", nSensitivity, nKnowns))
        return fmi3Error;
    return (fmi3Status)getPartialDerivatives(S, "fmi3GetAdjointDerivative", unknowns, nUnknowns, knowns, nKnowns,
                                             seed, sensitivity, true);
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    ENTER(fmi3EnterConfigurationMode)
    return (fmi3Status)notSupported(S, "fmi3EnterConfigurationMode", "the model has no structural parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    ENTER(fmi3ExitConfigurationMode)  /* never reached: configuration mode cannot be entered */
    return fmi3Error;
}

/* ---- Model Exchange ------------------------------------------------------------------------- */
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    ENTER(fmi3EnterContinuousTimeMode)
    S->state = ContinuousTimeMode;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    ENTER(fmi3CompletedIntegratorStep)
    NOT_NULL(fmi3CompletedIntegratorStep, enterEventMode)
    NOT_NULL(fmi3CompletedIntegratorStep, terminateSimulation)
    *enterEventMode = false;
    *terminateSimulation = false;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    ENTER(fmi3SetTime)
    if (!isfinite(time)) {
        logError(S, "fmi3SetTime: Invalid argument time = %g.", time);
        return fmi3Error;
    }
    S->time = time;
    return fmi3OK;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    size_t i;
    ENTER(fmi3SetContinuousStates)
    if (invalidNumber(S, "fmi3SetContinuousStates", "nContinuousStates", nContinuousStates, NX)) return fmi3Error;
    NOT_NULL(fmi3SetContinuousStates, continuousStates)
    for (i = 0; i < nContinuousStates; i++) {
        if (!isfinite(continuousStates[i])) {
            logError(S, "fmi3SetContinuousStates: State %s = %g is not finite.", variableName(vr_states[i]),
                     continuousStates[i]);
            return fmi3Error;
        }
    }
    setContinuousStates(S, continuousStates);
    S->isDirtyValues = true;
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    ENTER(fmi3GetContinuousStateDerivatives)
    if (invalidNumber(S, "fmi3GetContinuousStateDerivatives", "nContinuousStates", nContinuousStates, NX))
        return fmi3Error;
    NOT_NULL(fmi3GetContinuousStateDerivatives, derivatives)
    return afterError(S, getDerivatives(S, derivatives));
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    (void)eventIndicators;
    ENTER(fmi3GetEventIndicators)
    if (invalidNumber(S, "fmi3GetEventIndicators", "nEventIndicators", nEventIndicators, 0)) return fmi3Error;
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    ENTER(fmi3GetContinuousStates)
    if (invalidNumber(S, "fmi3GetContinuousStates", "nContinuousStates", nContinuousStates, NX)) return fmi3Error;
    NOT_NULL(fmi3GetContinuousStates, continuousStates)
    getContinuousStates(S, continuousStates);
    return fmi3OK;
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates) {
    size_t i;
    ENTER(fmi3GetNominalsOfContinuousStates)
    if (invalidNumber(S, "fmi3GetNominalsOfContinuousStates", "nContinuousStates", nContinuousStates, NX))
        return fmi3Error;
    NOT_NULL(fmi3GetNominalsOfContinuousStates, nominals)
    for (i = 0; i < nContinuousStates; i++) nominals[i] = 1.0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    ENTER(fmi3GetNumberOfEventIndicators)
    NOT_NULL(fmi3GetNumberOfEventIndicators, nEventIndicators)
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    ENTER(fmi3GetNumberOfContinuousStates)
    NOT_NULL(fmi3GetNumberOfContinuousStates, nContinuousStates)
    *nContinuousStates = NX;
    return fmi3OK;
}

/* ---- Co-Simulation -------------------------------------------------------------------------- */
fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    ENTER(fmi3EnterStepMode)
    if (S->type != CoSimulation) {
        logError(S, "fmi3EnterStepMode: Only for a Co-Simulation instance.");
        return fmi3Error;
    }
    S->state = StepMode;
    return fmi3OK;
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
    ENTER(fmi3GetOutputDerivatives)
    return (fmi3Status)notSupported(S, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    ENTER(fmi3DoStep)
    NOT_NULL(fmi3DoStep, eventHandlingNeeded)
    NOT_NULL(fmi3DoStep, terminateSimulation)
    NOT_NULL(fmi3DoStep, earlyReturn)
    NOT_NULL(fmi3DoStep, lastSuccessfulTime)
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize)) {
        logError(S, "fmi3DoStep: Invalid argument communicationStepSize = %g, expected > 0.", communicationStepSize);
        return fmi3Error;
    }
    if (fabs(currentCommunicationPoint - S->time) > 1e-9 * (1.0 + fabs(S->time))) {
        logError(S, "fmi3DoStep: Invalid argument currentCommunicationPoint = %.17g, the FMU is at time %.17g.",
                 currentCommunicationPoint, S->time);
        return fmi3Error;
    }
    *eventHandlingNeeded = false;
    *terminateSimulation = false;
    *earlyReturn = false;
    status = doStep(S, "fmi3DoStep", communicationStepSize);
    *lastSuccessfulTime = S->time;
    if (status > Warning) {
        S->state = StepFailed;
        return (fmi3Status)status;
    }
    return fmi3OK;
}

/* ---- Scheduled Execution -------------------------------------------------------------------- */
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime;
    ENTER(fmi3ActivateModelPartition)
    return (fmi3Status)notSupported(S, "fmi3ActivateModelPartition", "no Scheduled Execution");
}
