/* The FMI 2.0 co-simulation functions of the native FMUs: see cosim.h.
 *
 * Life cycle and checks as fmus/components/slaves.py's CstrComponent under pythonfmu and its shim:
 * a bad value is logged at Error level when it is set or checked, fmi2ExitInitializationMode
 * returns fmi2Error (logging the reason again unless it found it itself), and an fmi2DoStep after
 * that returns fmi2Discard with a message naming component, variable and time; outputs are computed when read in
 * Initialization Mode; fmi2Reset brings back the start values. On top of that every call checks
 * the instance's state and answers fmi2Error, logged, when FMI 2.0 does not allow it there
 * (getters are allowed right after instantiation and reset too, as pythonfmu allows them).
 *
 * No call sequence crashes it: a NULL instance gets fmi2Error (there is no logger to tell), and
 * every other misuse gets fmi2Error at once with the reason logged: NULL arrays, an unknown value
 * reference, setting an output or, once initialized, a fixed parameter, a wrong or NULL GUID, a
 * step size that is not > 0, a communication point that is not the FMU's time. */
#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cosim.h"
#include "cstr_model.h"
#include "pycompat.h"

#define MASK(state) (1u << (state))
#define ANY_SETTABLE (MASK(STATE_INSTANTIATED) | MASK(STATE_INITIALIZATION_MODE) | MASK(STATE_STEP_COMPLETE))
#define ANY_READABLE (ANY_SETTABLE | MASK(STATE_TERMINATED))

static const char *const STATE_NAMES[] = {"Instantiated", "Initialization Mode", "Step Complete", "Terminated"};
static const char *const KIND_NAMES[] = {"parameter", "input", "output"};

static void log_error(Instance *inst, const char *format, ...)
{
    char message[2 * MESSAGE_SIZE];
    va_list args;
    va_start(args, format);
    vsnprintf(message, sizeof message, format, args);
    va_end(args);
    inst->errors_logged++;
    if (inst->callbacks.logger)
        inst->callbacks.logger(inst->callbacks.componentEnvironment, inst->name, fmi2Error, "logStatusError",
                               "%s", message);
}

/* The C library's calloc and free, not the host's callbacks: modelDescription.xml says
 * canNotUseMemoryManagementFunctions="true", as the pythonfmu FMUs do. */
void *cosim_allocate(Instance *inst, size_t count, size_t size)
{
    (void)inst;
    return calloc(count ? count : 1, size ? size : 1);
}

void cosim_free(Instance *inst, void *memory)
{
    (void)inst;
    free(memory);
}

static char *copy_string(Instance *inst, const char *text)
{
    size_t n = strlen(text) + 1;
    char *copy = cosim_allocate(inst, n, 1);
    if (copy)
        memcpy(copy, text, n);
    return copy;
}

void cosim_reject(Instance *inst, const char *message)
{
    if (!inst->problem)
        inst->problem = copy_string(inst, message);
    log_error(inst, "%s '%s': %s", MODEL_NAME, inst->name, message);
}

int cosim_non_finite(const char *const *names, const double *values, int n, char *message, size_t size)
{
    for (int i = 0; i < n; i++) {
        if (!isfinite(values[i])) {
            char text[64];
            py_repr_float(values[i], text, sizeof text);
            snprintf(message, size, "state %s became non-finite (%s)", names[i], text);
            return 1;
        }
    }
    return 0;
}

int cosim_crossed_limits(double u_min, double u_max, char *message, size_t size)
{
    if (!(u_min > u_max))
        return 0;
    char low[64], high[64];
    py_repr_float(u_min, low, sizeof low);
    py_repr_float(u_max, high, sizeof high);
    snprintf(message, size, "parameters u_min = %s > u_max = %s (u_min <= u_max required)", low, high);
    return 1;
}

int cosim_observer_problem(double epsilon, const char *scaling_name, double gamma, int *scaling, char *message,
                           size_t size)
{
    char text[256];
    if (!(epsilon > 0.0)) {
        py_repr_float(epsilon, text, sizeof text);
        snprintf(message, size, "parameter epsilon = %s must be > 0", text);
        return 1;
    }
    *scaling = strcmp(scaling_name, "paper") == 0 ? 0 : strcmp(scaling_name, "khalil") == 0 ? 1 : -1;
    if (*scaling < 0) {
        py_repr_str(scaling_name, text, sizeof text);
        snprintf(message, size, "parameter scaling = %s must be one of paper, khalil", text);
        return 1;
    }
    if (gamma <= 0.0) {
        py_repr_float(gamma, text, sizeof text);
        snprintf(message, size, "parameter gamma = %s must be > 0", text);
        return 1;
    }
    return 0;
}

/* fmi2Error, logged, unless the call is allowed in the current state; a NULL instance never is. */
static int not_allowed(Instance *inst, const char *call, unsigned allowed)
{
    if (!inst)
        return 1;
    if (allowed & MASK(inst->state))
        return 0;
    log_error(inst, "%s '%s': %s is not allowed in %s", MODEL_NAME, inst->name, call, STATE_NAMES[inst->state]);
    return 1;
}

static void release_values(Instance *inst)
{
    model_release(inst);
    if (inst->string)
        for (size_t vr = 0; vr < MODEL_N_VARIABLES; vr++)
            cosim_free(inst, inst->string[vr]);
    cosim_free(inst, inst->string);
    cosim_free(inst, inst->integer);
    cosim_free(inst, inst->real);
    cosim_free(inst, inst->problem);
    cosim_free(inst, inst->model);
    inst->string = NULL;
    inst->integer = NULL;
    inst->real = NULL;
    inst->problem = NULL;
    inst->model = NULL;
}

/* The instance as pythonfmu creates the slave: start values, no problem, not yet running. */
static int start_values(Instance *inst)
{
    inst->state = STATE_INSTANTIATED;
    inst->start_time = inst->time = 0.0;
    inst->params_changed = 1;
    inst->running = inst->initializing = 0;
    inst->real = cosim_allocate(inst, MODEL_N_VARIABLES, sizeof(double));
    inst->integer = cosim_allocate(inst, MODEL_N_VARIABLES, sizeof(int));
    inst->string = cosim_allocate(inst, MODEL_N_VARIABLES, sizeof(char *));
    inst->model = cosim_allocate(inst, 1, MODEL_STATE_SIZE);
    if (!inst->real || !inst->integer || !inst->string || !inst->model)
        return 0;
    for (size_t vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const Variable *v = &MODEL_VARIABLES[vr];
        if (v->type == TYPE_REAL)
            inst->real[vr] = v->start;
        else if (v->type == TYPE_STRING && !(inst->string[vr] = copy_string(inst, v->string_start)))
            return 0;
        else
            inst->integer[vr] = (int)v->start;
    }
    return 1;
}

static void check_parameters(Instance *inst)
{
    if (!inst->params_changed)
        return;
    inst->params_changed = 0;
    char message[MESSAGE_SIZE], value[64];
    for (size_t vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const Variable *v = &MODEL_VARIABLES[vr];
        if (v->causality != CAUSALITY_PARAMETER || (v->type != TYPE_REAL && v->type != TYPE_INTEGER))
            continue;
        const double number = v->type == TYPE_REAL ? inst->real[vr] : (double)inst->integer[vr];
        const int outside = v->range && (number < v->min || number > v->max);
        if (isfinite(number) && !outside)
            continue; /* the value's repr (up to 17 snprintf and strtod) only for a message */
        if (v->type == TYPE_REAL)
            py_repr_float(number, value, sizeof value);
        else
            snprintf(value, sizeof value, "%d", inst->integer[vr]);
        if (!isfinite(number)) {
            snprintf(message, sizeof message, "parameter %s = %s is not finite", v->name, value);
            cosim_reject(inst, message);
        } else {
            snprintf(message, sizeof message, "parameter %s = %s is outside its range %s", v->name, value, v->range);
            cosim_reject(inst, message);
        }
    }
    if (!inst->problem && model_validate(inst, message, sizeof message))
        cosim_reject(inst, message);
}

/* compute_initial_outputs: states and outputs at the start time from the current values. */
static fmi2Status initial_outputs(Instance *inst)
{
    check_parameters(inst);
    if (inst->problem)
        return fmi2OK;
    char message[MESSAGE_SIZE];
    if (model_initialize(inst, inst->start_time, message, sizeof message)) {
        cosim_reject(inst, message);
        return fmi2Error;
    }
    model_update_outputs(inst);
    return fmi2OK;
}

/* --- life cycle -------------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void)
{
    return fmi2TypesPlatform;
}

const char *fmi2GetVersion(void)
{
    return fmi2Version;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    (void)fmuResourceLocation, (void)visible, (void)loggingOn;
    if (!functions)
        return NULL;
    const char *name = instanceName ? instanceName : "";
    Instance probe = {.callbacks = *functions, .name = (char *)name, .state = STATE_INSTANTIATED};
    if (fmuType != fmi2CoSimulation) {
        log_error(&probe, "%s '%s': this FMU supports co-simulation only", MODEL_NAME, name);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        char guid[256];
        py_repr_str(fmuGUID ? fmuGUID : "", guid, sizeof guid);
        log_error(&probe, "%s '%s': fmi2Instantiate: GUID %s is not this FMU's %s (another FMU, or another version)",
                  MODEL_NAME, name, fmuGUID ? guid : "NULL", MODEL_GUID);
        return NULL;
    }
    Instance *inst = calloc(1, sizeof(Instance));
    if (!inst)
        return NULL;
    *inst = probe;
    inst->name = copy_string(inst, name);
    if (!inst->name || !start_values(inst)) {
        log_error(&probe, "%s '%s': out of memory", MODEL_NAME, name);
        release_values(inst);
        cosim_free(inst, inst->name);
        free(inst);
        return NULL;
    }
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *inst = c;
    if (!inst)
        return;
    release_values(inst);
    cosim_free(inst, inst->name);
    free(inst);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    (void)loggingOn, (void)nCategories, (void)categories;
    return c ? fmi2OK : fmi2Error; /* only Error-level messages are logged, always */
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    Instance *inst = c;
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    if (not_allowed(inst, "fmi2SetupExperiment", MASK(STATE_INSTANTIATED)))
        return fmi2Error;
    if (!isfinite(startTime)) {
        char text[64];
        py_repr_float(startTime, text, sizeof text);
        log_error(inst, "%s '%s': fmi2SetupExperiment: startTime = %s is not finite", MODEL_NAME, inst->name, text);
        return fmi2Error;
    }
    inst->start_time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    Instance *inst = c;
    if (not_allowed(inst, "fmi2EnterInitializationMode", MASK(STATE_INSTANTIATED)))
        return fmi2Error;
    inst->initializing = 1;
    inst->state = STATE_INITIALIZATION_MODE;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Instance *inst = c;
    if (not_allowed(inst, "fmi2ExitInitializationMode", MASK(STATE_INITIALIZATION_MODE)))
        return fmi2Error;
    unsigned long errors = inst->errors_logged;
    inst->initializing = 0;
    fmi2Status status = initial_outputs(inst);
    inst->state = STATE_STEP_COMPLETE; /* a host that steps anyway gets fmi2Discard */
    inst->time = inst->start_time;
    if (!inst->problem) {
        inst->running = 1;
        return status;
    }
    if (inst->errors_logged == errors) /* found earlier: say why again, as the pythonfmu slaves do */
        log_error(inst, "%s '%s': %s", MODEL_NAME, inst->name, inst->problem);
    return fmi2Error;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    Instance *inst = c;
    if (not_allowed(inst, "fmi2Terminate", MASK(STATE_STEP_COMPLETE)))
        return fmi2Error;
    inst->state = STATE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    Instance *inst = c;
    if (!inst)
        return fmi2Error;
    release_values(inst);
    if (!start_values(inst)) {
        log_error(inst, "%s '%s': out of memory", MODEL_NAME, inst->name);
        return fmi2Fatal;
    }
    return fmi2OK;
}

/* --- values ------------------------------------------------------------------------------ */

static const Variable *variable(Instance *inst, fmi2ValueReference vr, VariableType type, const char *call)
{
    static const char *const TYPE_NAMES[] = {"Real", "Integer", "Boolean", "String"};
    if (vr >= MODEL_N_VARIABLES) {
        log_error(inst, "%s '%s': %s: no variable has valueReference %u", MODEL_NAME, inst->name, call, vr);
        return NULL;
    }
    const Variable *v = &MODEL_VARIABLES[vr];
    if (v->type != type) {
        log_error(inst, "%s '%s': %s: variable %s (valueReference %u) is not of type %s", MODEL_NAME, inst->name,
                  call, v->name, vr, TYPE_NAMES[type]);
        return NULL;
    }
    return v;
}

/* A variable the setters may not change now: an output, or a fixed parameter once initialized. */
static int not_settable(Instance *inst, const Variable *v, fmi2ValueReference vr, const char *call)
{
    if (v->causality == CAUSALITY_OUTPUT) {
        log_error(inst, "%s '%s': %s: variable %s (valueReference %u) is an output and cannot be set", MODEL_NAME,
                  inst->name, call, v->name, vr);
        return 1;
    }
    if (v->fixed && inst->state == STATE_STEP_COMPLETE) {
        log_error(inst, "%s '%s': %s: parameter %s (valueReference %u) is fixed and cannot be set in %s", MODEL_NAME,
                  inst->name, call, v->name, vr, STATE_NAMES[inst->state]);
        return 1;
    }
    return 0;
}

/* fmi2Error, logged, unless the call is allowed now, the arrays are there and every vr names a
 * variable of the type (that a setter may change, when `setting`). */
static int bad_access(Instance *inst, const char *call, unsigned allowed, const fmi2ValueReference vr[], size_t nvr,
                      const void *values, VariableType type, int setting)
{
    if (not_allowed(inst, call, allowed))
        return 1;
    if (nvr > 0 && (!vr || !values)) {
        log_error(inst, "%s '%s': %s: %s is NULL for nvr = %zu", MODEL_NAME, inst->name, call, vr ? "value" : "vr",
                  nvr);
        return 1;
    }
    for (size_t i = 0; i < nvr; i++) {
        const Variable *v = variable(inst, vr[i], type, call);
        if (!v || (setting && not_settable(inst, v, vr[i], call)))
            return 1;
    }
    return 0;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    Instance *inst = c;
    if (bad_access(inst, "fmi2GetReal", ANY_READABLE, vr, nvr, value, TYPE_REAL, 0))
        return fmi2Error;
    fmi2Status status = inst->initializing ? initial_outputs(inst) : fmi2OK;
    for (size_t i = 0; i < nvr; i++)
        value[i] = inst->real[vr[i]];
    return status;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    Instance *inst = c;
    if (bad_access(inst, "fmi2GetInteger", ANY_READABLE, vr, nvr, value, TYPE_INTEGER, 0))
        return fmi2Error;
    for (size_t i = 0; i < nvr; i++)
        value[i] = inst->integer[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    Instance *inst = c;
    if (bad_access(inst, "fmi2GetBoolean", ANY_READABLE, vr, nvr, value, TYPE_BOOLEAN, 0))
        return fmi2Error;
    for (size_t i = 0; i < nvr; i++)
        value[i] = inst->integer[vr[i]] ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    Instance *inst = c;
    if (bad_access(inst, "fmi2GetString", ANY_READABLE, vr, nvr, value, TYPE_STRING, 0))
        return fmi2Error;
    for (size_t i = 0; i < nvr; i++)
        value[i] = inst->string[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    Instance *inst = c;
    if (bad_access(inst, "fmi2SetReal", ANY_SETTABLE, vr, nvr, value, TYPE_REAL, 1))
        return fmi2Error;
    char message[MESSAGE_SIZE], text[64];
    for (size_t i = 0; i < nvr; i++) {
        const Variable *v = &MODEL_VARIABLES[vr[i]];
        if (!isfinite(value[i])) {
            py_repr_float(value[i], text, sizeof text);
            snprintf(message, sizeof message, "%s %s = %s is not finite", KIND_NAMES[v->causality], v->name, text);
            cosim_reject(inst, message);
        } else {
            inst->real[vr[i]] = value[i];
            if (v->causality == CAUSALITY_PARAMETER)
                inst->params_changed = 1;
        }
    }
    if (inst->running)
        model_update_outputs(inst);
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    Instance *inst = c;
    if (bad_access(inst, "fmi2SetInteger", ANY_SETTABLE, vr, nvr, value, TYPE_INTEGER, 1))
        return fmi2Error;
    for (size_t i = 0; i < nvr; i++)
        inst->integer[vr[i]] = value[i];
    inst->params_changed = 1;
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    Instance *inst = c;
    if (bad_access(inst, "fmi2SetBoolean", ANY_SETTABLE, vr, nvr, value, TYPE_BOOLEAN, 1))
        return fmi2Error;
    for (size_t i = 0; i < nvr; i++)
        inst->integer[vr[i]] = value[i] ? 1 : 0;
    inst->params_changed = 1;
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    Instance *inst = c;
    if (bad_access(inst, "fmi2SetString", ANY_SETTABLE, vr, nvr, value, TYPE_STRING, 1))
        return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        char *copy = copy_string(inst, value[i] ? value[i] : "");
        if (!copy) {
            log_error(inst, "%s '%s': out of memory", MODEL_NAME, inst->name);
            return fmi2Fatal;
        }
        cosim_free(inst, inst->string[vr[i]]);
        inst->string[vr[i]] = copy;
    }
    inst->params_changed = 1;
    return fmi2OK;
}

/* --- stepping ---------------------------------------------------------------------------- */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Instance *inst = c;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (not_allowed(inst, "fmi2DoStep", MASK(STATE_STEP_COMPLETE)))
        return fmi2Error;
    double t = currentCommunicationPoint, h = communicationStepSize;
    char text[64], expected[64];
    if (!(h > 0.0) || !isfinite(h)) { /* h <= 0 would integrate backwards or not at all */
        py_repr_float(h, text, sizeof text);
        log_error(inst, "%s '%s': fmi2DoStep: communicationStepSize = %s must be > 0 and finite", MODEL_NAME,
                  inst->name, text);
        return fmi2Error;
    }
    check_parameters(inst);
    if (inst->problem) {
        log_error(inst, "%s '%s' refuses the step at t = %.9g: %s", MODEL_NAME, inst->name, t, inst->problem);
        return fmi2Discard;
    }
    /* The host's time is the FMU's, up to the rounding of a host that computes t0 + k h. */
    if (!(fabs(t - inst->time) <= 1e-9 * h + 16 * DBL_EPSILON * fabs(inst->time))) {
        py_repr_float(t, text, sizeof text);
        py_repr_float(inst->time, expected, sizeof expected);
        log_error(inst, "%s '%s': fmi2DoStep: currentCommunicationPoint = %s is not the FMU's time %s", MODEL_NAME,
                  inst->name, text, expected);
        return fmi2Error;
    }
    char message[MESSAGE_SIZE], failure[MESSAGE_SIZE + 128];
    if (model_advance(inst, t, h, message, sizeof message)) {
        snprintf(failure, sizeof failure, "step from t = %.9g to %.9g failed: %s", t, t + h, message);
        cosim_reject(inst, failure);
        return fmi2Discard;
    }
    inst->time = t + h;
    return fmi2OK;
}

/* --- FMU state (canGetAndSetFMUstate, canSerializeFMUstate) --------------------------------
 *
 * A state is everything a step depends on, held as the bytes fmi2SerializeFMUstate hands out:
 * the life-cycle state, start time and time, the flags, the error latch (problem), every value
 * (parameters, latched inputs, outputs) and the model file's own struct (states, the sensor
 * noise's generator, the observers' step plan). A magic word, the total size, the GUID and the
 * table's sizes head it, so that a state of another FMU, or a truncated one, is refused. Pointers
 * in a model struct are derived again by model_restored. */

#define STATE_MAGIC "cstrFMU1"
#define STATE_MAGIC_SIZE 8
#define STATE_SIZE_AT STATE_MAGIC_SIZE /* where the total size is written */

typedef struct {
    size_t size;
    unsigned char bytes[];
} Snapshot;

typedef struct {
    unsigned char *at; /* NULL: count only */
    size_t used;
} Writer;

static void put(Writer *w, const void *data, size_t n)
{
    if (w->at && n)
        memcpy(w->at + w->used, data, n);
    w->used += n;
}

static void put_int(Writer *w, int value)
{
    int32_t v = value;
    put(w, &v, sizeof v);
}

static void put_string(Writer *w, const char *text)
{
    uint32_t n = text ? (uint32_t)strlen(text) + 1 : 0; /* 0: NULL */
    put(w, &n, sizeof n);
    if (n > 1)
        put(w, text, n - 1);
}

static void encode(const Instance *inst, Writer *w)
{
    const uint64_t total = 0; /* written once known */
    const uint32_t sizes[2] = {(uint32_t)MODEL_N_VARIABLES, (uint32_t)MODEL_STATE_SIZE};
    put(w, STATE_MAGIC, STATE_MAGIC_SIZE);
    put(w, &total, sizeof total);
    put_string(w, MODEL_GUID);
    put(w, sizes, sizeof sizes);
    put_int(w, (int)inst->state);
    put_int(w, inst->params_changed);
    put_int(w, inst->running);
    put_int(w, inst->initializing);
    put(w, &inst->start_time, sizeof inst->start_time);
    put(w, &inst->time, sizeof inst->time);
    put_string(w, inst->problem);
    put(w, inst->real, MODEL_N_VARIABLES * sizeof(double));
    put(w, inst->integer, MODEL_N_VARIABLES * sizeof(int));
    for (size_t vr = 0; vr < MODEL_N_VARIABLES; vr++)
        if (MODEL_VARIABLES[vr].type == TYPE_STRING)
            put_string(w, inst->string[vr]);
    put(w, inst->model, MODEL_STATE_SIZE);
}

typedef struct {
    const unsigned char *at, *end;
} Reader;

static int take(Reader *r, void *out, size_t n)
{
    if ((size_t)(r->end - r->at) < n)
        return 0;
    if (n)
        memcpy(out, r->at, n);
    r->at += n;
    return 1;
}

static int take_int(Reader *r, int *out)
{
    int32_t v;
    if (!take(r, &v, sizeof v))
        return 0;
    *out = v;
    return 1;
}

/* A string of the state, copied into *out (NULL where it was NULL); 0 if cut short or out of memory. */
static int take_string(Instance *inst, Reader *r, char **out)
{
    uint32_t n;
    *out = NULL;
    if (!take(r, &n, sizeof n))
        return 0;
    if (n == 0)
        return 1;
    if ((size_t)(r->end - r->at) < (size_t)n - 1 || !(*out = cosim_allocate(inst, n, 1)))
        return 0;
    take(r, *out, (size_t)n - 1);
    return 1;
}

/* The state in bytes[0:size] into fresh (values allocated here, released by the caller either
 * way), or 0 with why it is refused. */
static int decode(Instance *fresh, const unsigned char *bytes, size_t size, char *why, size_t n)
{
    Reader r = {bytes, bytes + (bytes ? size : 0)};
    char magic[STATE_MAGIC_SIZE], *guid = NULL;
    uint64_t total;
    uint32_t sizes[2];
    int state = 0;
    if (!take(&r, magic, sizeof magic) || memcmp(magic, STATE_MAGIC, sizeof magic) != 0 || !take(&r, &total, 8)) {
        snprintf(why, n, "%zu bytes that are not a state of a cstr-cosim native FMU", size);
        return 0;
    }
    if (total != size) {
        snprintf(why, n, "%zu bytes, but the state holds %llu (%s)", size, (unsigned long long)total,
                 size < total ? "truncated" : "too many");
        return 0;
    }
    int same = take_string(fresh, &r, &guid) && guid && strcmp(guid, MODEL_GUID) == 0;
    if (!same) {
        char text[128];
        py_repr_str(guid ? guid : "", text, sizeof text);
        snprintf(why, n, "a state of another FMU (GUID %s, not %s)", text, MODEL_GUID);
    }
    cosim_free(fresh, guid);
    if (!same)
        return 0;
    fresh->real = cosim_allocate(fresh, MODEL_N_VARIABLES, sizeof(double));
    fresh->integer = cosim_allocate(fresh, MODEL_N_VARIABLES, sizeof(int));
    fresh->string = cosim_allocate(fresh, MODEL_N_VARIABLES, sizeof(char *));
    fresh->model = cosim_allocate(fresh, 1, MODEL_STATE_SIZE);
    int ok = fresh->real && fresh->integer && fresh->string && fresh->model && take(&r, sizes, sizeof sizes)
             && sizes[0] == MODEL_N_VARIABLES && sizes[1] == MODEL_STATE_SIZE && take_int(&r, &state)
             && state >= STATE_INSTANTIATED && state <= STATE_TERMINATED && take_int(&r, &fresh->params_changed)
             && take_int(&r, &fresh->running) && take_int(&r, &fresh->initializing)
             && take(&r, &fresh->start_time, sizeof fresh->start_time) && take(&r, &fresh->time, sizeof fresh->time)
             && take_string(fresh, &r, &fresh->problem)
             && take(&r, fresh->real, MODEL_N_VARIABLES * sizeof(double))
             && take(&r, fresh->integer, MODEL_N_VARIABLES * sizeof(int));
    for (size_t vr = 0; ok && vr < MODEL_N_VARIABLES; vr++)
        if (MODEL_VARIABLES[vr].type == TYPE_STRING)
            ok = take_string(fresh, &r, &fresh->string[vr]);
    if (ok && take(&r, fresh->model, MODEL_STATE_SIZE)) {
        model_restored(fresh); /* before anything can free the saved instance's pointers */
        fresh->state = (State)state;
        if (r.at == r.end)
            return 1;
    }
    snprintf(why, n, "%zu bytes of a corrupt state (or out of memory)", size);
    return 0;
}

/* Check the state in bytes and, when `apply`, make it the instance's; fmi2Error, logged, if refused. */
static fmi2Status restore(Instance *inst, const char *call, const unsigned char *bytes, size_t size, int apply)
{
    Instance fresh = {.callbacks = inst->callbacks, .name = inst->name, .errors_logged = inst->errors_logged};
    char why[MESSAGE_SIZE];
    if (!decode(&fresh, bytes, size, why, sizeof why)) {
        release_values(&fresh);
        log_error(inst, "%s '%s': %s: %s", MODEL_NAME, inst->name, call, why);
        return fmi2Error;
    }
    if (!apply) {
        release_values(&fresh);
        return fmi2OK;
    }
    release_values(inst);
    *inst = fresh;
    return fmi2OK;
}

/* fmi2Error, logged, unless the instance is there and the pointer argument `what` is not NULL. */
static int bad_state_call(Instance *inst, const char *call, const void *pointer, const char *what)
{
    if (not_allowed(inst, call, ANY_READABLE))
        return 1;
    if (pointer)
        return 0;
    log_error(inst, "%s '%s': %s: %s is NULL", MODEL_NAME, inst->name, call, what);
    return 1;
}

/* Room for a state of `size` bytes in *FMUstate: a new one, or the one there (a state this FMU
 * handed out, which the host passes back for re-use, as FMI 2.0 allows); NULL, logged, if not. */
static Snapshot *room(Instance *inst, const char *call, fmi2FMUstate *FMUstate, size_t size)
{
    Snapshot *old = *FMUstate;
    if (old && (old->size < STATE_MAGIC_SIZE || memcmp(old->bytes, STATE_MAGIC, STATE_MAGIC_SIZE) != 0)) {
        log_error(inst, "%s '%s': %s: *FMUstate is not a state of this FMU", MODEL_NAME, inst->name, call);
        return NULL;
    }
    Snapshot *snapshot = realloc(old, sizeof(Snapshot) + size);
    if (!snapshot) {
        log_error(inst, "%s '%s': %s: out of memory", MODEL_NAME, inst->name, call);
        return NULL;
    }
    snapshot->size = size;
    *FMUstate = snapshot;
    return snapshot;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Instance *inst = c;
    if (bad_state_call(inst, "fmi2GetFMUstate", FMUstate, "FMUstate"))
        return fmi2Error;
    Writer count = {NULL, 0};
    encode(inst, &count);
    Snapshot *snapshot = room(inst, "fmi2GetFMUstate", FMUstate, count.used);
    if (!snapshot)
        return fmi2Error;
    Writer w = {snapshot->bytes, 0};
    encode(inst, &w);
    const uint64_t total = snapshot->size;
    memcpy(snapshot->bytes + STATE_SIZE_AT, &total, sizeof total);
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    Instance *inst = c;
    if (bad_state_call(inst, "fmi2SetFMUstate", FMUstate, "FMUstate"))
        return fmi2Error;
    const Snapshot *snapshot = FMUstate;
    return restore(inst, "fmi2SetFMUstate", snapshot->bytes, snapshot->size, 1);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Instance *inst = c;
    if (bad_state_call(inst, "fmi2FreeFMUstate", FMUstate, "FMUstate"))
        return fmi2Error;
    free(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    Instance *inst = c;
    if (bad_state_call(inst, "fmi2SerializedFMUstateSize", FMUstate, "FMUstate")
        || bad_state_call(inst, "fmi2SerializedFMUstateSize", size, "size"))
        return fmi2Error;
    *size = ((const Snapshot *)FMUstate)->size;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    Instance *inst = c;
    if (bad_state_call(inst, "fmi2SerializeFMUstate", FMUstate, "FMUstate")
        || bad_state_call(inst, "fmi2SerializeFMUstate", serializedState, "serializedState"))
        return fmi2Error;
    const Snapshot *snapshot = FMUstate;
    if (size < snapshot->size) {
        log_error(inst, "%s '%s': fmi2SerializeFMUstate: a buffer of %zu bytes for a state of %zu", MODEL_NAME,
                  inst->name, size, snapshot->size);
        return fmi2Error;
    }
    memcpy(serializedState, snapshot->bytes, snapshot->size);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    Instance *inst = c;
    if (bad_state_call(inst, "fmi2DeSerializeFMUstate", FMUstate, "FMUstate"))
        return fmi2Error;
    const unsigned char *bytes = (const unsigned char *)serializedState;
    if (restore(inst, "fmi2DeSerializeFMUstate", bytes, size, 0) != fmi2OK)
        return fmi2Error;
    Snapshot *snapshot = room(inst, "fmi2DeSerializeFMUstate", FMUstate, size);
    if (!snapshot)
        return fmi2Error;
    memcpy(snapshot->bytes, bytes, size);
    return fmi2OK;
}

/* --- what these FMUs do not support -------------------------------------------------------- */

static fmi2Status unsupported(fmi2Component c, const char *call)
{
    Instance *inst = c;
    if (!inst)
        return fmi2Error;
    log_error(inst, "%s '%s': %s is not supported", MODEL_NAME, inst->name, call);
    return fmi2Error;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    return unsupported(c, "fmi2CancelStep");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

/* No asynchronous steps: no status to report (fmi2Discard, as FMI 2.0 says for that). */
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)c, (void)s, (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    (void)c, (void)s, (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)c, (void)s, (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    (void)c, (void)s, (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)c, (void)s, (void)value;
    return fmi2Discard;
}
