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

/* Set values all or nothing: if one value is refused, or if after the call the parameters break a rule of
 * validateParameters, every value of the call is restored. The rules that join several parameters (a
 * thruster's PL map) are checked after the whole call, so that a map can be changed in one call; before
 * the end of initialization they are checked by ExitInitializationMode. */
Status setValues(ModelInstance *comp, const char *function, const ValueReference vr[], size_t nvr,
                 const double value[]) {
    ModelData saved = comp->data;
    size_t i;
    for (i = 0; i < nvr; i++) {
        Status s = setFloat64(comp, function, vr[i], value[i]);
        if (s > Warning) {
            comp->data = saved;
            return s;
        }
        logVariable(comp, function, vr[i], value[i]);
    }
    if (!(comp->state & (Instantiated | InitializationMode)) && validateParameters(comp, function) > Warning) {
        comp->data = saved;
        return Error;
    }
    comp->isDirtyValues = true;
    return OK;
}

/* One RK4 step of length hs from x (k1 = f(x) given): the new state xn, k5 = f(xn) (the next step's k1)
 * and the local error estimate relative to STEP_TOLERANCE (1 or less: accept). The estimate is the
 * difference to the embedded third-order solution with weights (1/6, 1/3, 1/3, 0, 1/6) on k1..k5,
 * hs/6 |k4 - k5|. Returns false, without logging, if a stage could not be evaluated (non-finite or
 * singular trial state, copied to xBad): the step is then rejected like a too large error. */
static bool rk4Step(ModelInstance *comp, const double x[], const double k1[], double hs, double xn[], double k5[],
                    double *err, double xBad[]) {
    double k2[NX], k3[NX], k4[NX], xs[NX];
    int i;
#define STAGE(STATE, K)                                                   \
    if (evaluateDerivatives(comp, STATE, K, false) > Warning) {           \
        for (i = 0; i < NX; i++) xBad[i] = STATE[i];                      \
        return false;                                                     \
    }
    for (i = 0; i < NX; i++) xs[i] = x[i] + 0.5 * hs * k1[i];
    STAGE(xs, k2)
    for (i = 0; i < NX; i++) xs[i] = x[i] + 0.5 * hs * k2[i];
    STAGE(xs, k3)
    for (i = 0; i < NX; i++) xs[i] = x[i] + hs * k3[i];
    STAGE(xs, k4)
    for (i = 0; i < NX; i++) xn[i] = x[i] + hs / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    STAGE(xn, k5)
#undef STAGE
    *err = 0.0;
    for (i = 0; i < NX; i++) {
        double scale = STEP_TOLERANCE * (1.0 + fmax(fabs(x[i]), fabs(xn[i])));
        double e = hs / 6.0 * fabs(k4[i] - k5[i]) / scale;
        if (!(e <= *err)) *err = e;  /* a NaN estimate becomes the error */
    }
    return isfinite(*err);
}

/* Co-simulation: classical Runge-Kutta 4 with the inputs held over the communication step h.
 * h is split into n = ceil(h / integrator_step) equal sub-steps (at most MAX_SUBSTEPS). Each is one RK4
 * step when its local error estimate is within STEP_TOLERANCE, the usual case (the result is then that of
 * fixed-step RK4), and else is covered by smaller RK4 steps chosen by the estimate (a fast transient, or
 * the stiff cubic drag at a huge input). After every accepted sub-step the state must be finite and within
 * stateBounds. On an error nothing changes: the FMU keeps the state and time of the step's start. */
Status doStep(ModelInstance *comp, const char *function, double h) {
    double x[NX], k1[NX], k5[NX], xn[NX], xFailed[NX];
    double nominal, H, hs, err = 0.0;
    long n, s, trials = 0;
    int i;
    bool failed = false;

    nominal = ceil(h / M(integrator_step) - 1e-9);
    if (!(nominal <= (double)MAX_SUBSTEPS)) {
        logError(comp, "%s: communicationStepSize = %g s would need %.3g RK4 sub-steps of at most "
                 "integrator_step_s = %g s, more than the limit of %ld per communication step: use smaller "
                 "communication steps.", function, h, nominal, M(integrator_step), MAX_SUBSTEPS);
        return Error;
    }
    n = nominal < 1.0 ? 1 : (long)nominal;
    H = h / (double)n;
    hs = H;
    getContinuousStates(comp, x);
    if (evaluateDerivatives(comp, x, k1, true) > Warning) return Error;
    for (s = 0; s < n; s++) {
        double left = H;   /* of this sub-step */
        while (left > 0.0) {
            bool last = hs >= left;
            double step = last ? left : hs;
            bool ok;
            if (++trials > MAX_SUBSTEPS) {
                logError(comp, "%s: at time %.17g the step needs more than %ld RK4 sub-steps: the model is too "
                         "stiff here (is an input or a parameter far outside its range?).", function,
                         comp->time + s * H + (H - left), MAX_SUBSTEPS);
                return Error;
            }
            ok = rk4Step(comp, x, k1, step, xn, k5, &err, xFailed);
            if (ok && err <= 1.0) {
                double t;
                for (i = 0; i < NX; i++) {
                    x[i] = xn[i];
                    k1[i] = k5[i];
                }
                left = last ? 0.0 : left - step;
                t = comp->time + s * H + (H - left);
                for (i = 0; i < NX; i++) {
                    if (!(fabs(x[i]) <= stateBounds[i])) {
                        logError(comp, "%s: at time %.17g the state %s = %g is beyond the model's range "
                                 "(|%s| <= %g): the inputs or parameters drive the vehicle out of it, so the "
                                 "step is refused.", function, t, variableName(vr_states[i]), x[i],
                                 variableName(vr_states[i]), stateBounds[i]);
                        return Error;
                    }
                }
                hs = fmin(H, step * (err > 0.0 ? fmin(5.0, 0.9 * pow(err, -0.25)) : 5.0));
                failed = false;
            } else {
                if (!ok) failed = true;   /* xFailed: the trial state whose derivatives failed */
                hs = step * (ok ? fmax(0.1, 0.9 * pow(err, -0.25)) : 0.1);
                if (hs < MIN_SUBSTEP) {
                    double start = comp->time, t = comp->time + s * H + (H - left);
                    if (failed) {  /* log why the trial state failed, at the time reached */
                        comp->time = t;
                        evaluateDerivatives(comp, xFailed, k5, true);
                        comp->time = start;
                    }
                    logError(comp, "%s: at time %.17g the RK4 sub-step fell below %g s: the state or its "
                             "derivatives diverge here, the model cannot be integrated further.", function, t,
                             MIN_SUBSTEP);
                    return Error;
                }
            }
        }
    }
    setContinuousStates(comp, x);
    for (i = 0; i < NX; i++) M(dx)[i] = k1[i];   /* f at the new state, as calculateValues would give */
    comp->time += h;
    comp->isDirtyValues = false;
    return OK;
}

/* ---- FMU state (Get/Set/Free and serialization; the FMI 2 and FMI 3 functions are thin wrappers) ---- */
/* True (with a logged error) if `snapshot` is not a state of this FMU: only its first two fields are read
 * unless they match. */
static bool foreignState(ModelInstance *comp, const char *function, const Snapshot *snapshot) {
    if (snapshot->magic != SNAPSHOT_MAGIC || snapshot->size != sizeof(Snapshot)) {
        logError(comp, "%s: The FMU state was not made by this FMU (it is not an ODIN FMU state of this "
                 "model).", function);
        return true;
    }
    if (memcmp(snapshot->token, INSTANTIATION_TOKEN, sizeof(INSTANTIATION_TOKEN)) != 0) {
        logError(comp, "%s: The FMU state was made by another ODIN FMU (instantiation token %.*s, this FMU "
                 "is %s).", function, (int)sizeof(INSTANTIATION_TOKEN) - 1, snapshot->token, INSTANTIATION_TOKEN);
        return true;
    }
    return false;
}

Status getFMUState(ModelInstance *comp, const char *function, void **state) {
    Snapshot *snapshot;
    if (nullPointer(comp, function, "FMUState", state)) return Error;
    if (*state && foreignState(comp, function, (const Snapshot *)*state)) return Error;  /* reuse a given state */
    snapshot = (Snapshot *)(*state ? *state : calloc(1, sizeof(Snapshot)));
    if (!snapshot) {
        logError(comp, "%s: Out of memory.", function);
        return Error;
    }
    snapshot->magic = SNAPSHOT_MAGIC;
    snapshot->size = sizeof(Snapshot);
    memcpy(snapshot->token, INSTANTIATION_TOKEN, sizeof(INSTANTIATION_TOKEN));
    snapshot->time = comp->time;
    snapshot->data = comp->data;
    *state = snapshot;
    return OK;
}

Status setFMUState(ModelInstance *comp, const char *function, const void *state) {
    const Snapshot *snapshot = (const Snapshot *)state;
    if (nullPointer(comp, function, "FMUState", state) || foreignState(comp, function, snapshot)) return Error;
    comp->time = snapshot->time;
    comp->data = snapshot->data;
    comp->isDirtyValues = true;
    return OK;
}

Status freeFMUState(ModelInstance *comp, const char *function, void **state) {
    if (nullPointer(comp, function, "FMUState", state)) return Error;
    if (*state == NULL) return OK;  /* freeing nothing is allowed */
    if (foreignState(comp, function, (const Snapshot *)*state)) return Error;
    ((Snapshot *)*state)->magic = 0;  /* a freed state that comes back is refused (if its memory is intact) */
    free(*state);
    *state = NULL;
    return OK;
}

/* Serialized FMU state: the bytes of the tagged snapshot. Valid on the same platform and build only, as
 * the FMI standard allows. */
Status serializedFMUStateSize(ModelInstance *comp, const char *function, const void *state, size_t *size) {
    if (nullPointer(comp, function, "FMUState", state) || nullPointer(comp, function, "size", size)) return Error;
    if (foreignState(comp, function, (const Snapshot *)state)) return Error;
    *size = sizeof(Snapshot);
    return OK;
}

Status serializeFMUState(ModelInstance *comp, const char *function, const void *state, unsigned char buffer[],
                         size_t size) {
    if (nullPointer(comp, function, "FMUState", state) || nullPointer(comp, function, "serializedState", buffer))
        return Error;
    if (foreignState(comp, function, (const Snapshot *)state)) return Error;
    if (invalidNumber(comp, function, "size", size, sizeof(Snapshot))) return Error;
    memcpy(buffer, state, sizeof(Snapshot));
    return OK;
}

Status deserializeFMUState(ModelInstance *comp, const char *function, const unsigned char buffer[], size_t size,
                           void **state) {
    Snapshot copy, *snapshot;
    if (nullPointer(comp, function, "serializedState", buffer) || nullPointer(comp, function, "FMUState", state))
        return Error;
    if (invalidNumber(comp, function, "size", size, sizeof(Snapshot))) return Error;
    memcpy(&copy, buffer, sizeof(Snapshot));
    if (foreignState(comp, function, &copy)) return Error;
    if (*state && foreignState(comp, function, (const Snapshot *)*state)) return Error;
    snapshot = (Snapshot *)(*state ? *state : malloc(sizeof(Snapshot)));
    if (!snapshot) {
        logError(comp, "%s: Out of memory.", function);
        return Error;
    }
    *snapshot = copy;
    *state = snapshot;
    return OK;
}
