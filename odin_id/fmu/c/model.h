/* ODIN FMU: the model instance shared by the FMI 2 and FMI 3 function layers.
 *
 * Written for the ODIN toolkit (odin_id.fmu) in the structure of the Modelica Reference-FMUs:
 * a model is config.h (identifier, token, value references, data struct) plus model.c (start
 * values, derivatives, get/set); this header, instance.c and fmi2Functions.c / fmi3Functions.c
 * are the glue written once for every model.
 */
#ifndef ODIN_MODEL_H
#define ODIN_MODEL_H

#include <stddef.h>
#include <stdbool.h>

#include "config.h"

/* Status codes, numbered as fmi2Status and fmi3Status. */
typedef enum { OK = 0, Warning = 1, Discard = 2, Error = 3, Fatal = 4 } Status;

/* States of the FMI state machines (one bit each, so a set of allowed states is a mask).
 * StepMode is FMI 2 "stepComplete" and FMI 3 "Step Mode". */
typedef enum {
    StartAndEnd        = 1 << 0,
    Instantiated       = 1 << 1,
    InitializationMode = 1 << 2,
    EventMode          = 1 << 3,
    ContinuousTimeMode = 1 << 4,
    StepMode           = 1 << 5,
    StepInProgress     = 1 << 6,
    StepFailed         = 1 << 7,
    StepCanceled       = 1 << 8,
    Terminated         = 1 << 9,
    ErrorState         = 1 << 10,
    FatalState         = 1 << 11,
    ConfigurationMode  = 1 << 12
} ModelState;

#define ANY_STATE (~0)

typedef enum { ModelExchange, CoSimulation } InterfaceType;

/* What the set functions may change in which state (FMI 2 table 2, FMI 3 section 2.3.1). */
#define SETTABLE_INPUT   (Instantiated | InitializationMode | EventMode | ContinuousTimeMode | StepMode)
#define SETTABLE_TUNABLE (Instantiated | InitializationMode | EventMode | StepMode)
#define SETTABLE_START   (Instantiated | InitializationMode)

/* Log categories (the LogCategories of modelDescription.xml). */
#define LOG_EVENTS      0
#define LOG_ERRORS      1
#define LOG_FMI_CALLS   2
#define N_LOG_CATEGORIES 3

struct ModelInstance;

/* any function pointer (the importer's logger is stored as one and cast back by the FMI layer) */
typedef void (*GenericFunction)(void);

/* The FMI layer supplies this: it forwards one formatted message to the importer's logger. */
typedef void (*MessageForwarder)(struct ModelInstance *comp, Status status, const char *category,
                                 const char *message);

/* Everything that Get/SetFMUstate saves and restores, tagged so that a state of another FMU (or not a
 * state at all) is refused before more than its first two fields are read: the tag is SNAPSHOT_MAGIC,
 * the size of this struct and the instantiation token (which identifies the parameters, the FMI version,
 * the interfaces, the inputs and the exporting version). A serialized state is these same bytes. */
#define SNAPSHOT_MAGIC 0x4F44494EU   /* "ODIN" */
typedef struct {
    unsigned int magic;
    unsigned int size;
    char token[sizeof(INSTANTIATION_TOKEN)];
    double time;
    ModelData data;
} Snapshot;


typedef struct ModelInstance {
    char *instanceName;
    char *resourceLocation;
    InterfaceType type;
    void *environment;          /* fmi2ComponentEnvironment / fmi3InstanceEnvironment */
    GenericFunction importerLogger;   /* the importer's logging callback, called by `forward` */
    MessageForwarder forward;
    bool loggingOn;
    bool logCategories[N_LOG_CATEGORIES];
    ModelState state;
    double time;
    double startTime;
    bool isDirtyValues;         /* inputs, states or parameters changed since the last evaluation */
    ModelData data;
} ModelInstance;

/* shorthand to access the model's variables, as in the Reference-FMUs */
#define M(v) (comp->data.v)

/* ---- implemented by the generated model.c ------------------------------------------------- */
void setStartValues(ModelInstance *comp);
Status calculateValues(ModelInstance *comp);
Status evaluateDerivatives(ModelInstance *comp, const double x[], double dx[], bool report);
Status validateParameters(ModelInstance *comp, const char *function);  /* the rules of VehicleParams */
extern const double stateBounds[NX];   /* largest |x_i| of a co-simulation state (INFINITY: finite only) */
Status getFloat64(ModelInstance *comp, const char *function, ValueReference vr, double *value);
Status setFloat64(ModelInstance *comp, const char *function, ValueReference vr, double value);
const char *variableName(ValueReference vr);
Status evaluateJacobians(ModelInstance *comp, double A[], double B[]);
extern const ValueReference vr_states[NX];   /* value references of the continuous states, in order */
extern const ValueReference vr_derivatives[NX];
extern const ValueReference vr_inputs[NU];
void getContinuousStates(ModelInstance *comp, double x[]);
void setContinuousStates(ModelInstance *comp, const double x[]);

/* ---- implemented by instance.c ------------------------------------------------------------ */
ModelInstance *createModelInstance(const char *instanceName, const char *token, const char *resourceLocation,
                                   bool loggingOn, InterfaceType type, void *environment,
                                   GenericFunction importerLogger, MessageForwarder forward,
                                   const char *function);
void freeModelInstance(ModelInstance *comp);
Status setDebugLogging(ModelInstance *comp, bool loggingOn, size_t nCategories, const char *const categories[]);
void logEvent(ModelInstance *comp, const char *format, ...);
void logError(ModelInstance *comp, const char *format, ...);
void logCall(ModelInstance *comp, const char *function);
void logVariable(ModelInstance *comp, const char *function, ValueReference vr, double value);
bool allowedState(ModelInstance *comp, int mask, const char *function);
bool nullPointer(ModelInstance *comp, const char *function, const char *argument, const void *pointer);
bool invalidNumber(ModelInstance *comp, const char *function, const char *argument, size_t actual,
                   size_t expected);
bool settable(ModelInstance *comp, const char *function, ValueReference vr, int mask);
const char *stateName(ModelState state);
Status unexpectedValueReference(ModelInstance *comp, const char *function, ValueReference vr);
Status notSupported(ModelInstance *comp, const char *function, const char *reason);
Status getDerivatives(ModelInstance *comp, double dx[]);
Status getPartialDerivatives(ModelInstance *comp, const char *function, const ValueReference unknowns[],
                             size_t nUnknowns, const ValueReference knowns[], size_t nKnowns, const double seed[],
                             double sensitivity[], bool adjoint);
Status doStep(ModelInstance *comp, const char *function, double communicationStepSize);
Status setValues(ModelInstance *comp, const char *function, const ValueReference vr[], size_t nvr,
                 const double value[]);
Status getFMUState(ModelInstance *comp, const char *function, void **state);
Status setFMUState(ModelInstance *comp, const char *function, const void *state);
Status freeFMUState(ModelInstance *comp, const char *function, void **state);
Status serializedFMUStateSize(ModelInstance *comp, const char *function, const void *state, size_t *size);
Status serializeFMUState(ModelInstance *comp, const char *function, const void *state, unsigned char buffer[],
                         size_t size);
Status deserializeFMUState(ModelInstance *comp, const char *function, const unsigned char buffer[], size_t size,
                           void **state);

#endif /* ODIN_MODEL_H */
