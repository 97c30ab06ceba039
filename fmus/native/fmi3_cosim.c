/* The FMI 3.0 co-simulation functions of the native FMUs: a layer over the FMI 2.0 one.
 *
 * Every check, refusal, message and the FMU state live once, in fmi2_cosim.c; the 3.0 FMU compiles
 * it too, its fmi2 functions renamed to internal ones (cstr2_fmi2DoStep, ...) by the 3.0 FMU's own
 * fmi2Functions.h, and this file maps each 3.0 call onto them: fmi3EnterInitializationMode is
 * fmi2SetupExperiment plus fmi2EnterInitializationMode, Float64 is Real, Int32 is Integer, the
 * fmi3 logger gets the 2.0 layer's messages with the 3.0 names of the calls. What is new in 3.0 is
 * checked here: the number of values, the independent variable `time` (value reference
 * MODEL_N_VARIABLES, read only), the types these FMUs have no variables of, event mode (not
 * supported) and fmi3DoStep's output arguments. No call sequence crashes it: a NULL instance gets
 * fmi3Error. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cosim.h"
#include "fmi3Functions.h"

/* The 3.0 instance: the 2.0 layer's instance and the 3.0 host's logger. */
typedef struct {
    fmi2Component inner;
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log_message;
} Instance3;

#define TIME_VR ((fmi3ValueReference)MODEL_N_VARIABLES)

/* The 2.0 layer's words and their 3.0 counterparts, the longest first where one begins another. */
static const char *const RENAMED[][2] = {
    {"fmi2SetupExperiment", "fmi3EnterInitializationMode"},
    {"fmi2Instantiate", "fmi3InstantiateCoSimulation"},
    {"fmi2GetReal", "fmi3GetFloat64"},
    {"fmi2SetReal", "fmi3SetFloat64"},
    {"fmi2GetInteger", "fmi3GetInt32"},
    {"fmi2SetInteger", "fmi3SetInt32"},
    {"fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"},
    {"FMUstate", "FMUState"},
    {"fmi2", "fmi3"},
    {"Step Complete", "Step Mode"},
    {"type Real", "type Float64"},
    {"type Integer", "type Int32"},
};

/* `text` with the 2.0 words replaced by the 3.0 ones, into out[size]. */
static void rename_calls(const char *text, char *out, size_t size)
{
    size_t n = 0;
    while (*text && n + 1 < size) {
        size_t i = 0, count = sizeof RENAMED / sizeof RENAMED[0];
        while (i < count && strncmp(text, RENAMED[i][0], strlen(RENAMED[i][0])) != 0)
            i++;
        const char *word = i < count ? RENAMED[i][1] : NULL;
        if (!word) {
            out[n++] = *text++;
            continue;
        }
        size_t length = strlen(word);
        length = length < size - 1 - n ? length : size - 1 - n;
        memcpy(out + n, word, length);
        n += length;
        text += strlen(RENAMED[i][0]);
    }
    out[n] = '\0';
}

/* The 2.0 layer's logger: its message, renamed, to the 3.0 host's. */
static void forward_log(fmi2ComponentEnvironment environment, fmi2String instanceName, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    const Instance3 *inst = environment;
    char text[2 * MESSAGE_SIZE], renamed[3 * MESSAGE_SIZE];
    va_list args;
    (void)instanceName;
    va_start(args, message);
    vsnprintf(text, sizeof text, message, args);
    va_end(args);
    rename_calls(text, renamed, sizeof renamed);
    inst->log_message(inst->environment, (fmi3Status)status, category, renamed);
}

static void log_error(const Instance3 *inst, const char *format, ...)
{
    char message[MESSAGE_SIZE];
    va_list args;
    if (!inst->log_message)
        return;
    va_start(args, format);
    vsnprintf(message, sizeof message, format, args);
    va_end(args);
    inst->log_message(inst->environment, fmi3Error, "logStatusError", message);
}

static const char *instance_name(const Instance3 *inst)
{
    return ((const Instance *)inst->inner)->name;
}

/* The independent variable: the start time until initialized, then the FMU's time. */
static double fmu_time(const Instance3 *inst)
{
    const Instance *inner = inst->inner;
    return inner->state == STATE_INSTANTIATED || inner->state == STATE_INITIALIZATION_MODE ? inner->start_time
                                                                                           : inner->time;
}

/* fmi3Error, logged, unless nValues is nValueReferences (every variable is a scalar). */
static int bad_count(const Instance3 *inst, const char *call, size_t nvr, size_t nValues)
{
    if (nvr == nValues)
        return 0;
    log_error(inst, "%s '%s': %s: nValues = %zu is not nValueReferences = %zu (all variables are scalars)",
              MODEL_NAME, instance_name(inst), call, nValues, nvr);
    return 1;
}

/* --- life cycle -------------------------------------------------------------------------- */

const char *fmi3GetVersion(void)
{
    return fmi3Version;
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    Instance3 *inst = instance;
    return inst ? (fmi3Status)cstr2_fmi2SetDebugLogging(inst->inner, loggingOn, nCategories, categories) : fmi3Error;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)earlyReturnAllowed, (void)requiredIntermediateVariables, (void)intermediateUpdate;
    Instance3 *inst = calloc(1, sizeof(Instance3));
    if (!inst)
        return NULL;
    inst->environment = instanceEnvironment;
    inst->log_message = logMessage;
    const char *name = instanceName ? instanceName : "";
    if (eventModeUsed || nRequiredIntermediateVariables > 0) {
        log_error(inst, "%s '%s': fmi3InstantiateCoSimulation: %s", MODEL_NAME, name,
                  eventModeUsed ? "event mode is not supported (hasEventMode=\"false\")"
                                : "these FMUs provide no intermediate variables");
        free(inst);
        return NULL;
    }
    fmi2CallbackFunctions callbacks = {logMessage ? forward_log : NULL, NULL, NULL, NULL, inst};
    inst->inner = cstr2_fmi2Instantiate(name, fmi2CoSimulation, instantiationToken, resourcePath, &callbacks,
                                        visible, loggingOn);
    if (!inst->inner) {
        free(inst);
        return NULL;
    }
    return inst;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError", "this FMU supports co-simulation only");
    (void)instanceName;
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    Instance3 *inst = instance;
    if (!inst)
        return;
    cstr2_fmi2FreeInstance(inst->inner);
    free(inst);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    Instance3 *inst = instance;
    if (!inst)
        return fmi3Error;
    fmi2Status status =
        cstr2_fmi2SetupExperiment(inst->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime);
    return (fmi3Status)(status == fmi2OK ? cstr2_fmi2EnterInitializationMode(inst->inner) : status);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    Instance3 *inst = instance;
    return inst ? (fmi3Status)cstr2_fmi2ExitInitializationMode(inst->inner) : fmi3Error;
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    Instance3 *inst = instance;
    return inst ? (fmi3Status)cstr2_fmi2Terminate(inst->inner) : fmi3Error;
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    Instance3 *inst = instance;
    return inst ? (fmi3Status)cstr2_fmi2Reset(inst->inner) : fmi3Error;
}

/* --- values ------------------------------------------------------------------------------ */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues)
{
    Instance3 *inst = instance;
    if (!inst || bad_count(inst, "fmi3GetFloat64", nValueReferences, nValues))
        return fmi3Error;
    int has_time = 0;
    for (size_t i = 0; valueReferences && values && i < nValueReferences; i++)
        has_time |= valueReferences[i] == TIME_VR;
    if (!has_time)
        return (fmi3Status)cstr2_fmi2GetReal(inst->inner, valueReferences, nValueReferences, values);
    fmi2Status status = fmi2OK;
    for (size_t i = 0; i < nValueReferences && status <= fmi2Warning; i++) {
        if (valueReferences[i] == TIME_VR)
            values[i] = fmu_time(inst);
        else
            status = cstr2_fmi2GetReal(inst->inner, &valueReferences[i], 1, &values[i]);
    }
    return (fmi3Status)status;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues)
{
    Instance3 *inst = instance;
    if (!inst || bad_count(inst, "fmi3SetFloat64", nValueReferences, nValues))
        return fmi3Error;
    for (size_t i = 0; valueReferences && i < nValueReferences; i++) {
        if (valueReferences[i] == TIME_VR) {
            log_error(inst, "%s '%s': fmi3SetFloat64: variable time (valueReference %u) is independent and cannot be set",
                      MODEL_NAME, instance_name(inst), TIME_VR);
            return fmi3Error;
        }
    }
    return (fmi3Status)cstr2_fmi2SetReal(inst->inner, valueReferences, nValueReferences, values);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int32 values[], size_t nValues)
{
    Instance3 *inst = instance;
    if (!inst || bad_count(inst, "fmi3GetInt32", nValueReferences, nValues))
        return fmi3Error;
    return (fmi3Status)cstr2_fmi2GetInteger(inst->inner, valueReferences, nValueReferences, (fmi2Integer *)values);
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int32 values[], size_t nValues)
{
    Instance3 *inst = instance;
    if (!inst || bad_count(inst, "fmi3SetInt32", nValueReferences, nValues))
        return fmi3Error;
    return (fmi3Status)cstr2_fmi2SetInteger(inst->inner, valueReferences, nValueReferences,
                                            (const fmi2Integer *)values);
}

/* fmi3Boolean is a C bool, fmi2Boolean an int: one value at a time, the 2.0 layer checking each. */
fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Boolean values[], size_t nValues)
{
    Instance3 *inst = instance;
    if (!inst || bad_count(inst, "fmi3GetBoolean", nValueReferences, nValues))
        return fmi3Error;
    if (!valueReferences || !values) /* refused by the 2.0 layer unless nothing is asked */
        return (fmi3Status)cstr2_fmi2GetBoolean(inst->inner, valueReferences, nValueReferences, NULL);
    for (size_t i = 0; i < nValueReferences; i++) {
        fmi2Boolean value = fmi2False;
        fmi2Status status = cstr2_fmi2GetBoolean(inst->inner, &valueReferences[i], 1, &value);
        if (status != fmi2OK)
            return (fmi3Status)status;
        values[i] = value != fmi2False;
    }
    return fmi3OK;
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Boolean values[], size_t nValues)
{
    Instance3 *inst = instance;
    if (!inst || bad_count(inst, "fmi3SetBoolean", nValueReferences, nValues))
        return fmi3Error;
    if (!valueReferences || !values)
        return (fmi3Status)cstr2_fmi2SetBoolean(inst->inner, valueReferences, nValueReferences, NULL);
    for (size_t i = 0; i < nValueReferences; i++) {
        const fmi2Boolean value = values[i] ? fmi2True : fmi2False;
        fmi2Status status = cstr2_fmi2SetBoolean(inst->inner, &valueReferences[i], 1, &value);
        if (status != fmi2OK)
            return (fmi3Status)status;
    }
    return fmi3OK;
}

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         fmi3String values[], size_t nValues)
{
    Instance3 *inst = instance;
    if (!inst || bad_count(inst, "fmi3GetString", nValueReferences, nValues))
        return fmi3Error;
    return (fmi3Status)cstr2_fmi2GetString(inst->inner, valueReferences, nValueReferences, values);
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const fmi3String values[], size_t nValues)
{
    Instance3 *inst = instance;
    if (!inst || bad_count(inst, "fmi3SetString", nValueReferences, nValues))
        return fmi3Error;
    return (fmi3Status)cstr2_fmi2SetString(inst->inner, valueReferences, nValueReferences, values);
}

/* fmi3OK for no value references, else fmi3Error, logged: these FMUs have no variable of the type. */
static fmi3Status no_variables(fmi3Instance instance, const char *call, const char *type, size_t nvr)
{
    Instance3 *inst = instance;
    if (!inst)
        return fmi3Error;
    if (nvr == 0)
        return fmi3OK;
    log_error(inst, "%s '%s': %s: this FMU has no %s variables", MODEL_NAME, instance_name(inst), call, type);
    return fmi3Error;
}

/* Getters and setters of the types without variables. */
#define NO_VARIABLES(TYPE)                                                                                     \
    fmi3Status fmi3Get##TYPE(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,   \
                             fmi3##TYPE values[], size_t nValues)                                             \
    {                                                                                                          \
        (void)valueReferences, (void)values, (void)nValues;                                                   \
        return no_variables(instance, "fmi3Get" #TYPE, #TYPE, nvr);                                            \
    }                                                                                                          \
    fmi3Status fmi3Set##TYPE(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,   \
                             const fmi3##TYPE values[], size_t nValues)                                       \
    {                                                                                                          \
        (void)valueReferences, (void)values, (void)nValues;                                                   \
        return no_variables(instance, "fmi3Set" #TYPE, #TYPE, nvr);                                            \
    }

NO_VARIABLES(Float32)
NO_VARIABLES(Int8)
NO_VARIABLES(UInt8)
NO_VARIABLES(Int16)
NO_VARIABLES(UInt16)
NO_VARIABLES(UInt32)
NO_VARIABLES(Int64)
NO_VARIABLES(UInt64)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    (void)valueReferences, (void)valueSizes, (void)values, (void)nValues;
    return no_variables(instance, "fmi3GetBinary", "Binary", nvr);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
{
    (void)valueReferences, (void)valueSizes, (void)values, (void)nValues;
    return no_variables(instance, "fmi3SetBinary", "Binary", nvr);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,
                        fmi3Clock values[])
{
    (void)valueReferences, (void)values;
    return no_variables(instance, "fmi3GetClock", "Clock", nvr);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,
                        const fmi3Clock values[])
{
    (void)valueReferences, (void)values;
    return no_variables(instance, "fmi3SetClock", "Clock", nvr);
}

/* --- stepping ---------------------------------------------------------------------------- */

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    Instance3 *inst = instance;
    if (!inst)
        return fmi3Error;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime) {
        log_error(inst, "%s '%s': fmi3DoStep: %s is NULL", MODEL_NAME, instance_name(inst),
                  !eventHandlingNeeded ? "eventHandlingNeeded"
                  : !terminateSimulation ? "terminateSimulation"
                  : !earlyReturn         ? "earlyReturn"
                                         : "lastSuccessfulTime");
        return fmi3Error;
    }
    fmi2Status status = cstr2_fmi2DoStep(inst->inner, currentCommunicationPoint, communicationStepSize,
                                         noSetFMUStatePriorToCurrentPoint);
    *eventHandlingNeeded = fmi3False;
    *earlyReturn = fmi3False;
    *terminateSimulation = status == fmi2Discard; /* a refused step: every later one is refused too */
    *lastSuccessfulTime = fmu_time(inst);
    return (fmi3Status)status;
}

/* --- FMU state: the 2.0 layer's, whose states hold this FMU's instantiation token ---------- */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    Instance3 *inst = instance;
    return inst ? (fmi3Status)cstr2_fmi2GetFMUstate(inst->inner, FMUState) : fmi3Error;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    Instance3 *inst = instance;
    return inst ? (fmi3Status)cstr2_fmi2SetFMUstate(inst->inner, FMUState) : fmi3Error;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    Instance3 *inst = instance;
    return inst ? (fmi3Status)cstr2_fmi2FreeFMUstate(inst->inner, FMUState) : fmi3Error;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    Instance3 *inst = instance;
    return inst ? (fmi3Status)cstr2_fmi2SerializedFMUstateSize(inst->inner, FMUState, size) : fmi3Error;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    Instance3 *inst = instance;
    return inst ? (fmi3Status)cstr2_fmi2SerializeFMUstate(inst->inner, FMUState, (fmi2Byte *)serializedState, size)
                : fmi3Error;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    Instance3 *inst = instance;
    return inst ? (fmi3Status)cstr2_fmi2DeSerializeFMUstate(inst->inner, (const fmi2Byte *)serializedState, size,
                                                            FMUState)
                : fmi3Error;
}

/* --- what these FMUs do not support -------------------------------------------------------- */

static fmi3Status unsupported(fmi3Instance instance, const char *call)
{
    Instance3 *inst = instance;
    if (!inst)
        return fmi3Error;
    log_error(inst, "%s '%s': %s is not supported", MODEL_NAME, instance_name(inst), call);
    return fmi3Error;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    return unsupported(instance, "fmi3EnterEventMode");
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    return unsupported(instance, "fmi3EnterStepMode");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    return unsupported(instance, "fmi3EnterConfigurationMode");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    return unsupported(instance, "fmi3ExitConfigurationMode");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    return unsupported(instance, "fmi3EvaluateDiscreteStates");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime)
{
    (void)discreteStatesNeedUpdate, (void)terminateSimulation, (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged, (void)nextEventTimeDefined, (void)nextEventTime;
    return unsupported(instance, "fmi3UpdateDiscreteStates");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    (void)valueReference, (void)nDependencies;
    return unsupported(instance, "fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies)
{
    (void)dependent, (void)elementIndicesOfDependent, (void)independents, (void)elementIndicesOfIndependents;
    (void)dependencyKinds, (void)nDependencies;
    return unsupported(instance, "fmi3GetVariableDependencies");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity;
    (void)nSensitivity;
    return unsupported(instance, "fmi3GetDirectionalDerivative");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity;
    (void)nSensitivity;
    return unsupported(instance, "fmi3GetAdjointDerivative");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues)
{
    (void)valueReferences, (void)nValueReferences, (void)orders, (void)values, (void)nValues;
    return unsupported(instance, "fmi3GetOutputDerivatives");
}

/* Clocks: these FMUs have none. */
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences, (void)intervals, (void)qualifiers;
    return no_variables(instance, "fmi3GetIntervalDecimal", "Clock", nvr);
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences, (void)counters, (void)resolutions, (void)qualifiers;
    return no_variables(instance, "fmi3GetIntervalFraction", "Clock", nvr);
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,
                               fmi3Float64 shifts[])
{
    (void)valueReferences, (void)shifts;
    return no_variables(instance, "fmi3GetShiftDecimal", "Clock", nvr);
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    (void)valueReferences, (void)counters, (void)resolutions;
    return no_variables(instance, "fmi3GetShiftFraction", "Clock", nvr);
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,
                                  const fmi3Float64 intervals[])
{
    (void)valueReferences, (void)intervals;
    return no_variables(instance, "fmi3SetIntervalDecimal", "Clock", nvr);
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)valueReferences, (void)counters, (void)resolutions;
    return no_variables(instance, "fmi3SetIntervalFraction", "Clock", nvr);
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,
                               const fmi3Float64 shifts[])
{
    (void)valueReferences, (void)shifts;
    return no_variables(instance, "fmi3SetShiftDecimal", "Clock", nvr);
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)valueReferences, (void)counters, (void)resolutions;
    return no_variables(instance, "fmi3SetShiftFraction", "Clock", nvr);
}

/* Model Exchange and Scheduled Execution: exported as every FMI 3.0 binary does (hosts such as
 * fmpy bind them all), refused. */
fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    return fmi3InstantiateModelExchange(instanceName, instantiationToken, resourcePath, visible, loggingOn,
                                        instanceEnvironment, logMessage);
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    (void)clockReference, (void)activationTime;
    return unsupported(instance, "fmi3ActivateModelPartition");
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    return unsupported(instance, "fmi3EnterContinuousTimeMode");
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint, (void)enterEventMode, (void)terminateSimulation;
    return unsupported(instance, "fmi3CompletedIntegratorStep");
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    (void)time;
    return unsupported(instance, "fmi3SetTime");
}

/* The Model Exchange calls taking (instance, array, n). */
#define ME_ONLY(NAME, TYPE)                                   \
    fmi3Status NAME(fmi3Instance instance, TYPE values[], size_t n) \
    {                                                         \
        (void)values, (void)n;                                \
        return unsupported(instance, #NAME);                  \
    }

ME_ONLY(fmi3SetContinuousStates, const fmi3Float64)
ME_ONLY(fmi3GetContinuousStateDerivatives, fmi3Float64)
ME_ONLY(fmi3GetEventIndicators, fmi3Float64)
ME_ONLY(fmi3GetContinuousStates, fmi3Float64)
ME_ONLY(fmi3GetNominalsOfContinuousStates, fmi3Float64)

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    (void)nEventIndicators;
    return unsupported(instance, "fmi3GetNumberOfEventIndicators");
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    (void)nContinuousStates;
    return unsupported(instance, "fmi3GetNumberOfContinuousStates");
}
