/* ODIN FMU: instance creation, logging, argument checks and the co-simulation integrator.
 * Shared by fmi2Functions.c and fmi3Functions.c; model specifics are in config.h and model.c. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "model.h"

static const char *const logCategoryNames[N_LOG_CATEGORIES] = {"logEvents", "logStatusError", "logFmiCalls"};

static char *copyString(const char *s) {
    size_t n;
    char *out;
    if (!s) return NULL;
    n = strlen(s);
    out = (char *)malloc(n + 1);
    if (out) memcpy(out, s, n + 1);
    return out;
}

static void forwardMessage(ModelInstance *comp, Status status, int category, const char *format, va_list args) {
    char message[1024];
    if (!comp || !comp->forward) return;
    vsnprintf(message, sizeof(message), format, args);
    comp->forward(comp, status, logCategoryNames[category], message);
}

void logEvent(ModelInstance *comp, const char *format, ...) {
    va_list args;
    if (!comp || !comp->loggingOn || !comp->logCategories[LOG_EVENTS]) return;
    va_start(args, format);
    forwardMessage(comp, OK, LOG_EVENTS, format, args);
    va_end(args);
}

/* Errors are always reported: an importer needs the reason of an fmiError even with logging off. */
void logError(ModelInstance *comp, const char *format, ...) {
    va_list args;
    if (!comp) return;
    va_start(args, format);
    forwardMessage(comp, Error, LOG_ERRORS, format, args);
    va_end(args);
}

void logCall(ModelInstance *comp, const char *function) {
    if (!comp || !comp->loggingOn || !comp->logCategories[LOG_FMI_CALLS]) return;
    {
        char message[256];
        snprintf(message, sizeof(message), "%s (state %s, time %.17g)", function, stateName(comp->state),
                 comp->time);
        comp->forward(comp, OK, logCategoryNames[LOG_FMI_CALLS], message);
    }
}

/* With logFmiCalls on, every value read or written is logged by name. */
void logVariable(ModelInstance *comp, const char *function, ValueReference vr, double value) {
    if (!comp || !comp->loggingOn || !comp->logCategories[LOG_FMI_CALLS]) return;
    {
        char message[256];
        snprintf(message, sizeof(message), "%s: %s = %.17g", function, variableName(vr), value);
        comp->forward(comp, OK, logCategoryNames[LOG_FMI_CALLS], message);
    }
}

const char *stateName(ModelState state) {
    switch (state) {
        case StartAndEnd: return "StartAndEnd";
        case Instantiated: return "Instantiated";
        case InitializationMode: return "InitializationMode";
        case EventMode: return "EventMode";
        case ContinuousTimeMode: return "ContinuousTimeMode";
        case StepMode: return "StepMode";
        case StepInProgress: return "StepInProgress";
        case StepFailed: return "StepFailed";
        case StepCanceled: return "StepCanceled";
        case Terminated: return "Terminated";
        case ErrorState: return "Error";
        case FatalState: return "Fatal";
        case ConfigurationMode: return "ConfigurationMode";
        default: return "unknown state";
    }
}

ModelInstance *createModelInstance(const char *instanceName, const char *token, const char *resourceLocation,
                                   bool loggingOn, InterfaceType type, void *environment,
                                   GenericFunction importerLogger, MessageForwarder forward,
                                   const char *function) {
    ModelInstance tmp, *comp;
    int i;

    /* a temporary instance so that argument errors can be logged before allocation */
    memset(&tmp, 0, sizeof(tmp));
    tmp.instanceName = (char *)(instanceName ? instanceName : "?");
    tmp.environment = environment;
    tmp.importerLogger = importerLogger;
    tmp.forward = importerLogger ? forward : NULL;

    if (!instanceName || instanceName[0] == '\0') {
        logError(&tmp, "%s: Missing instance name.", function);
        return NULL;
    }
    if (!token || strcmp(token, INSTANTIATION_TOKEN) != 0) {
        logError(&tmp, "%s: Wrong instantiation token (GUID) \"%s\", expected \"%s\": the binary does not "
                 "belong to this modelDescription.xml.", function, token ? token : "NULL", INSTANTIATION_TOKEN);
        return NULL;
    }
    comp = (ModelInstance *)calloc(1, sizeof(ModelInstance));
    if (!comp) {
        logError(&tmp, "%s: Out of memory.", function);
        return NULL;
    }
    comp->instanceName = copyString(instanceName);
    comp->resourceLocation = copyString(resourceLocation);
    comp->type = type;
    comp->environment = environment;
    comp->importerLogger = importerLogger;
    comp->forward = tmp.forward;
    comp->loggingOn = loggingOn;
    for (i = 0; i < N_LOG_CATEGORIES; i++) comp->logCategories[i] = true;
    comp->state = Instantiated;
    comp->time = 0.0;
    comp->startTime = 0.0;
    setStartValues(comp);
    comp->isDirtyValues = true;
    logEvent(comp, "%s: instance \"%s\" of %s created (%s).", function, instanceName, MODEL_IDENTIFIER_STRING,
             type == ModelExchange ? "Model Exchange" : "Co-Simulation");
    return comp;
}

void freeModelInstance(ModelInstance *comp) {
    if (!comp) return;
    free(comp->instanceName);
    free(comp->resourceLocation);
    free(comp);
}

Status setDebugLogging(ModelInstance *comp, bool loggingOn, size_t nCategories, const char *const categories[]) {
    size_t i;
    int j;
    if (nCategories > 0 && nullPointer(comp, "SetDebugLogging", "categories[]", categories)) return Error;
    comp->loggingOn = loggingOn;
    for (j = 0; j < N_LOG_CATEGORIES; j++) comp->logCategories[j] = nCategories == 0 ? loggingOn : false;
    for (i = 0; i < nCategories; i++) {
        bool found = false;
        if (nullPointer(comp, "SetDebugLogging", "categories[i]", categories[i])) return Error;
        for (j = 0; j < N_LOG_CATEGORIES; j++) {
            if (strcmp(categories[i], logCategoryNames[j]) == 0) {
                comp->logCategories[j] = loggingOn;
                found = true;
            }
        }
        if (!found) {
            logError(comp, "SetDebugLogging: Unknown log category \"%s\" (known: logEvents, logStatusError, "
                     "logFmiCalls).", categories[i]);
            return Error;
        }
    }
    return OK;
}

bool allowedState(ModelInstance *comp, int mask, const char *function) {
    if (!comp) return false;  /* nothing to log to: the importer passed a NULL instance */
    logCall(comp, function);
    if (!(comp->state & mask)) {
        logError(comp, "%s: Illegal call sequence: not allowed in state %s.", function, stateName(comp->state));
        return false;
    }
    return true;
}

bool nullPointer(ModelInstance *comp, const char *function, const char *argument, const void *pointer) {
    if (pointer == NULL) {
        logError(comp, "%s: Invalid argument %s = NULL.", function, argument);
        return true;
    }
    return false;
}

bool invalidNumber(ModelInstance *comp, const char *function, const char *argument, size_t actual,
                   size_t expected) {
    if (actual != expected) {
        logError(comp, "%s: Invalid argument %s = %lu, expected %lu.", function, argument, (unsigned long)actual,
                 (unsigned long)expected);
        return true;
    }
    return false;
}

bool settable(ModelInstance *comp, const char *function, ValueReference vr, int mask) {
    if (!(comp->state & mask)) {
        logError(comp, "%s: Variable %s (value reference %u) cannot be set in state %s.", function,
                 variableName(vr), (unsigned)vr, stateName(comp->state));
        return false;
    }
    return true;
}

Status unexpectedValueReference(ModelInstance *comp, const char *function, ValueReference vr) {
    logError(comp, "%s: Unexpected value reference: %u.", function, (unsigned)vr);
    return Error;
}

Status notSupported(ModelInstance *comp, const char *function, const char *reason) {
    logError(comp, "%s: Not supported by this FMU (%s).", function, reason);
    return Error;
}

Status getDerivatives(ModelInstance *comp, double dx[]) {
    Status status = OK;
    int i;
    if (comp->isDirtyValues) {
        status = calculateValues(comp);
        if (status > Warning) return status;
        comp->isDirtyValues = false;
    }
    for (i = 0; i < NX; i++) dx[i] = M(dx)[i];
    return status;
}

static int indexOf(const ValueReference list[], int n, ValueReference vr) {
    int i;
    for (i = 0; i < n; i++)
        if (list[i] == vr) return i;
    return -1;
}

/* Directional (J seed) or adjoint (seed^T J) derivatives of the state derivatives and of the outputs (the
 * states) with respect to the states and the inputs, J from the CasADi-generated Jacobians. */
Status getPartialDerivatives(ModelInstance *comp, const char *function, const ValueReference unknowns[],
                             size_t nUnknowns, const ValueReference knowns[], size_t nKnowns, const double seed[],
                             double sensitivity[], bool adjoint) {
    double A[NX * NX], B[NX * (NU > 0 ? NU : 1)];
    size_t i, j, nOut = adjoint ? nKnowns : nUnknowns;
    Status status;
    if (nOut > 0 && nullPointer(comp, function, "sensitivity", sensitivity)) return Error;
    for (i = 0; i < nOut; i++) sensitivity[i] = 0.0;
    if (nUnknowns == 0 || nKnowns == 0) return OK;
    if (nullPointer(comp, function, "unknowns", unknowns) || nullPointer(comp, function, "knowns", knowns)
        || nullPointer(comp, function, "seed", seed))
        return Error;
    if ((status = evaluateJacobians(comp, A, B)) > Warning) return status;
    for (i = 0; i < nUnknowns; i++) {
        int rowDer = indexOf(vr_derivatives, NX, unknowns[i]);
        int rowState = indexOf(vr_states, NX, unknowns[i]);
        if (rowDer < 0 && rowState < 0) {
            logError(comp, "%s: Unexpected value reference: %u (unknowns must be state derivatives or outputs).",
                     function, (unsigned)unknowns[i]);
            return Error;
        }
        for (j = 0; j < nKnowns; j++) {
            int colState = indexOf(vr_states, NX, knowns[j]);
            int colInput = indexOf(vr_inputs, NU, knowns[j]);
            double partial;
            if (colState < 0 && colInput < 0) {
                logError(comp, "%s: Unexpected value reference: %u (knowns must be states or inputs).", function,
                         (unsigned)knowns[j]);
                return Error;
            }
            if (rowDer >= 0)
                partial = colState >= 0 ? A[rowDer + NX * colState] : B[rowDer + NX * colInput];
            else
                partial = colState == rowState ? 1.0 : 0.0;   /* an output is its state */
            if (adjoint)
                sensitivity[j] += partial * seed[i];
            else
                sensitivity[i] += partial * seed[j];
        }
    }
    return OK;
}

/* Co-simulation: classical fixed-step Runge-Kutta 4 with the inputs held over the communication step.
 * The step h is split into n = ceil(h / integrator_step) equal sub-steps. */
Status doFixedStep(ModelInstance *comp, double h) {
    double x[NX], k1[NX], k2[NX], k3[NX], k4[NX], xs[NX];
    double hs;
    long n, s;
    int i;
    Status status;

    n = (long)ceil(h / M(integrator_step) - 1e-9);
    if (n < 1) n = 1;
    hs = h / (double)n;
    getContinuousStates(comp, x);
    for (s = 0; s < n; s++) {
        if ((status = evaluateDerivatives(comp, x, k1)) > Warning) return status;
        for (i = 0; i < NX; i++) xs[i] = x[i] + 0.5 * hs * k1[i];
        if ((status = evaluateDerivatives(comp, xs, k2)) > Warning) return status;
        for (i = 0; i < NX; i++) xs[i] = x[i] + 0.5 * hs * k2[i];
        if ((status = evaluateDerivatives(comp, xs, k3)) > Warning) return status;
        for (i = 0; i < NX; i++) xs[i] = x[i] + hs * k3[i];
        if ((status = evaluateDerivatives(comp, xs, k4)) > Warning) return status;
        for (i = 0; i < NX; i++) x[i] += hs / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    setContinuousStates(comp, x);
    comp->time += h;
    comp->isDirtyValues = true;
    return OK;
}

/* ---- FMU state (Get/Set/Free and serialization; the FMI 2 and FMI 3 functions are thin wrappers) ---- */
Status getFMUState(ModelInstance *comp, const char *function, void **state) {
    Snapshot *snapshot;
    if (nullPointer(comp, function, "FMUState", state)) return Error;
    snapshot = (Snapshot *)(*state ? *state : calloc(1, sizeof(Snapshot)));  /* reuse a given state */
    if (!snapshot) {
        logError(comp, "%s: Out of memory.", function);
        return Error;
    }
    snapshot->time = comp->time;
    snapshot->data = comp->data;
    *state = snapshot;
    return OK;
}

Status setFMUState(ModelInstance *comp, const char *function, const void *state) {
    const Snapshot *snapshot = (const Snapshot *)state;
    if (nullPointer(comp, function, "FMUState", state)) return Error;
    comp->time = snapshot->time;
    comp->data = snapshot->data;
    comp->isDirtyValues = true;
    return OK;
}

Status freeFMUState(ModelInstance *comp, const char *function, void **state) {
    if (nullPointer(comp, function, "FMUState", state)) return Error;
    free(*state);
    *state = NULL;
    return OK;
}

/* Serialized FMU state: the instantiation token (so a state from another FMU is refused), then the
 * snapshot's bytes. Valid on the same platform and build only, as the FMI standard allows. */
#define SERIALIZED_SIZE (sizeof(INSTANTIATION_TOKEN) + sizeof(Snapshot))

Status serializedFMUStateSize(ModelInstance *comp, const char *function, const void *state, size_t *size) {
    if (nullPointer(comp, function, "FMUState", state) || nullPointer(comp, function, "size", size)) return Error;
    *size = SERIALIZED_SIZE;
    return OK;
}

Status serializeFMUState(ModelInstance *comp, const char *function, const void *state, unsigned char buffer[],
                         size_t size) {
    if (nullPointer(comp, function, "FMUState", state) || nullPointer(comp, function, "serializedState", buffer))
        return Error;
    if (invalidNumber(comp, function, "size", size, SERIALIZED_SIZE)) return Error;
    memcpy(buffer, INSTANTIATION_TOKEN, sizeof(INSTANTIATION_TOKEN));
    memcpy(buffer + sizeof(INSTANTIATION_TOKEN), state, sizeof(Snapshot));
    return OK;
}

Status deserializeFMUState(ModelInstance *comp, const char *function, const unsigned char buffer[], size_t size,
                           void **state) {
    Snapshot *snapshot;
    if (nullPointer(comp, function, "serializedState", buffer) || nullPointer(comp, function, "FMUState", state))
        return Error;
    if (invalidNumber(comp, function, "size", size, SERIALIZED_SIZE)) return Error;
    if (memcmp(buffer, INSTANTIATION_TOKEN, sizeof(INSTANTIATION_TOKEN)) != 0) {
        logError(comp, "%s: The serialized state was not made by this FMU (instantiation token differs).",
                 function);
        return Error;
    }
    snapshot = (Snapshot *)(*state ? *state : malloc(sizeof(Snapshot)));
    if (!snapshot) {
        logError(comp, "%s: Out of memory.", function);
        return Error;
    }
    memcpy(snapshot, buffer + sizeof(INSTANTIATION_TOKEN), sizeof(Snapshot));
    *state = snapshot;
    return OK;
}
