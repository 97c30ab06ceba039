/* A shim in front of pythonfmu's FMI 2.0 co-simulation library (Linux).
 *
 * `orchestrator build` puts this library at binaries/linux64/<modelIdentifier>.so and
 * pythonfmu's own library beside it as pythonfmu-export.so (PYTHONFMU_LIBRARY). Every fmi2
 * function is forwarded to pythonfmu's; the shim adds what pythonfmu 0.7.0 lacks:
 *
 * - Callbacks: the host's fmi2CallbackFunctions are copied into the shim's instance, and the
 *   inner FMU gets callbacks of the shim's own (its logger, the instance as environment), so a
 *   host whose struct lives on its stack (fmpy's container FMU) is safe.
 * - Logging: the inner FMU always has debug logging on (pythonfmu drops every message
 *   otherwise, Errors too), and the shim forwards to the host's logger: Warning, Error and Fatal
 *   always; the other statuses only while the host enabled debug logging, for the categories it
 *   named (all when it named none), as fmi2SetDebugLogging says. pythonfmu passes its text as
 *   the printf format with no arguments, so the format is forwarded unchanged.
 * - Refusal: fmi2ExitInitializationMode returns fmi2Error when the inner FMU logged an Error
 *   (or Fatal) message during the call. pythonfmu 0.7.0 returns fmi2OK unless Python raises, and
 *   a raise becomes fmi2Fatal after which fmi2Reset crashes; so the slaves log their refusal
 *   at Error level during the call instead, and the shim turns it into the status. The
 *   instance stays usable: fmi2Reset (forwarded) brings back the start values.
 * - Resource location: pythonfmu 0.7.0 strips "file://" from fmuResourceLocation and uses the
 *   rest as a path, without decoding the URI's %XX escapes; a folder whose path has a space or a
 *   non-ASCII letter (TMPDIR=/tmp/tmp_ü) then names no folder and its instantiation segfaults.
 *   The shim hands it "file://" plus the decoded path (file:/p, file:///p, file://localhost/p).
 *
 * pythonfmu's library is loaded once per process, on the first fmi2Instantiate, from the shim's
 * own folder (dladdr), and never unloaded: it embeds Python state in the host's interpreter.
 * A failure to load it is logged through the host's logger and fmi2Instantiate returns NULL.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define PYTHONFMU_LIBRARY "pythonfmu-export.so"

/* The functions forwarded to pythonfmu's library (all of FMI 2.0 co-simulation). */
#define FORWARDED(X) \
    X(SetDebugLogging) X(Instantiate) X(FreeInstance) X(SetupExperiment) X(EnterInitializationMode) \
    X(ExitInitializationMode) X(Terminate) X(Reset) X(GetReal) X(GetInteger) X(GetBoolean) X(GetString) \
    X(SetReal) X(SetInteger) X(SetBoolean) X(SetString) X(GetFMUstate) X(SetFMUstate) X(FreeFMUstate) \
    X(SerializedFMUstateSize) X(SerializeFMUstate) X(DeSerializeFMUstate) X(GetDirectionalDerivative) \
    X(SetRealInputDerivatives) X(GetRealOutputDerivatives) X(DoStep) X(CancelStep) X(GetStatus) \
    X(GetRealStatus) X(GetIntegerStatus) X(GetBooleanStatus) X(GetStringStatus)

typedef struct {
#define FIELD(name) fmi2##name##TYPE *name;
    FORWARDED(FIELD)
#undef FIELD
} Inner;

static Inner inner;
static char load_error[1024]; /* why pythonfmu's library could not be loaded, or "" */
static pthread_once_t load_once = PTHREAD_ONCE_INIT;

typedef struct {
    fmi2Component component;        /* pythonfmu's instance */
    fmi2CallbackFunctions host;     /* a copy of the host's callbacks */
    fmi2CallbackFunctions own;      /* what pythonfmu gets: the shim's logger, this instance */
    char *name;
    int logging_on;                 /* the host's fmi2SetDebugLogging */
    size_t n_categories;
    char **categories;
    unsigned long errors;           /* Error and Fatal messages the inner FMU logged so far */
} Instance;

static void load_inner(void)
{
    Dl_info self;
    if (!dladdr((void *)load_inner, &self) || !self.dli_fname) {
        snprintf(load_error, sizeof load_error, "cannot find the shim's own path (dladdr)");
        return;
    }
    const char *slash = strrchr(self.dli_fname, '/');
    size_t folder = slash ? (size_t)(slash - self.dli_fname) + 1 : 0;
    char path[4096];
    if (folder + sizeof PYTHONFMU_LIBRARY > sizeof path) {
        snprintf(load_error, sizeof load_error, "the FMU's folder path is too long");
        return;
    }
    memcpy(path, self.dli_fname, folder);
    memcpy(path + folder, PYTHONFMU_LIBRARY, sizeof PYTHONFMU_LIBRARY);
    void *library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!library) {
        snprintf(load_error, sizeof load_error, "cannot load pythonfmu's library: %s", dlerror());
        return;
    }
#define LOOKUP(name)                                                                                     \
    if (!(*(void **)&inner.name = dlsym(library, "fmi2" #name))) {                                     \
        snprintf(load_error, sizeof load_error, "%s has no function fmi2" #name, PYTHONFMU_LIBRARY);    \
        return;                                                                                          \
    }
    FORWARDED(LOOKUP)
#undef LOOKUP
}

/* Log the shim's own message at Error level; a literal % is doubled, as the host formats it. */
static void log_error(const fmi2CallbackFunctions *host, fmi2String name, const char *text)
{
    char format[2 * sizeof load_error + 1], *out = format;
    for (const char *p = text; *p && out < format + sizeof format - 2; p++) {
        if (*p == '%')
            *out++ = '%';
        *out++ = *p;
    }
    *out = '\0';
    if (host && host->logger)
        host->logger(host->componentEnvironment, name, fmi2Error, "logStatusError", format);
}

static int forwarded(const Instance *inst, fmi2Status status, fmi2String category)
{
    if (status == fmi2Warning || status == fmi2Error || status == fmi2Fatal)
        return 1;
    if (!inst->logging_on)
        return 0;
    if (inst->n_categories == 0)
        return 1;
    for (size_t i = 0; i < inst->n_categories; i++)
        if (category && strcmp(category, inst->categories[i]) == 0)
            return 1;
    return 0;
}

static void shim_logger(fmi2ComponentEnvironment env, fmi2String instanceName, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    Instance *inst = env;
    (void)instanceName; /* pythonfmu's copy of inst->name */
    if (status == fmi2Error || status == fmi2Fatal)
        inst->errors++;
    if (inst->host.logger && forwarded(inst, status, category))
        inst->host.logger(inst->host.componentEnvironment, inst->name, status, category, message);
}

static char *copy_string(const char *text)
{
    size_t size = strlen(text) + 1;
    char *copy = malloc(size);
    if (copy)
        memcpy(copy, text, size);
    return copy;
}

static int hex_digit(char c)
{
    return c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : c >= 'A' && c <= 'F' ? c - 'A' + 10 : -1;
}

/* "file://" and the path of a file URI with its %XX escapes decoded (malloc'ed), or a copy of
 * `uri` when it is no file URI; NULL when out of memory. */
static char *resource_path_uri(const char *uri)
{
    const char *path = uri;
    if (strncmp(uri, "file://localhost/", 17) == 0)
        path = uri + 16;
    else if (strncmp(uri, "file:///", 8) == 0)
        path = uri + 7;
    else if (strncmp(uri, "file:/", 6) == 0)
        path = uri + 5;
    if (path == uri)
        return copy_string(uri);
    char *out = malloc(strlen("file://") + strlen(path) + 1);
    if (!out)
        return NULL;
    char *end = out + strlen(strcpy(out, "file://"));
    for (const char *p = path; *p; p++) {
        int high = p[1] ? hex_digit(p[1]) : -1, low = high >= 0 && p[2] ? hex_digit(p[2]) : -1;
        if (*p == '%' && low >= 0) {
            *end++ = (char)(high * 16 + low);
            p += 2;
        } else {
            *end++ = *p;
        }
    }
    *end = '\0';
    return out;
}

static void free_categories(Instance *inst)
{
    for (size_t i = 0; i < inst->n_categories; i++)
        free(inst->categories[i]);
    free(inst->categories);
    inst->categories = NULL;
    inst->n_categories = 0;
}

static void free_instance(Instance *inst)
{
    free_categories(inst);
    free(inst->name);
    free(inst);
}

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
    fmi2String name = instanceName ? instanceName : "";
    pthread_once(&load_once, load_inner);
    if (load_error[0]) {
        log_error(functions, name, load_error);
        return NULL;
    }
    Instance *inst = calloc(1, sizeof *inst);
    if (!inst || !(inst->name = copy_string(name))) {
        free(inst);
        log_error(functions, name, "out of memory");
        return NULL;
    }
    if (functions)
        inst->host = *functions;
    inst->own = inst->host;
    inst->own.logger = shim_logger;
    inst->own.componentEnvironment = inst;
    inst->logging_on = loggingOn == fmi2True;
    char *resources = fmuResourceLocation ? resource_path_uri(fmuResourceLocation) : NULL;
    if (fmuResourceLocation && !resources) {
        free_instance(inst);
        log_error(functions, name, "out of memory");
        return NULL;
    }
    inst->component = inner.Instantiate(instanceName, fmuType, fmuGUID, resources, &inst->own, visible, fmi2True);
    free(resources); /* pythonfmu keeps a copy */
    if (!inst->component) {
        free_instance(inst);
        return NULL;
    }
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *inst = c;
    if (!inst)
        return;
    inner.FreeInstance(inst->component);
    free_instance(inst);
}

/* The host's setting, kept here: the inner FMU logs everything, and the shim filters. */
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    Instance *inst = c;
    free_categories(inst);
    inst->logging_on = loggingOn == fmi2True;
    if (nCategories > 0) {
        if (!categories || !(inst->categories = calloc(nCategories, sizeof *inst->categories))) {
            log_error(&inst->host, inst->name, categories ? "out of memory" : "fmi2SetDebugLogging: categories is NULL");
            return fmi2Error;
        }
        for (; inst->n_categories < nCategories; inst->n_categories++) {
            const char *category = categories[inst->n_categories] ? categories[inst->n_categories] : "";
            if (!(inst->categories[inst->n_categories] = copy_string(category))) {
                log_error(&inst->host, inst->name, "out of memory");
                return fmi2Error;
            }
        }
    }
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Instance *inst = c;
    unsigned long before = inst->errors;
    fmi2Status status = inner.ExitInitializationMode(inst->component);
    if (inst->errors != before && status < fmi2Error)
        status = fmi2Error; /* the model refused its values, and logged why */
    return status;
}

/* The rest is forwarded as it is, with pythonfmu's instance in place of the shim's. */
#define FORWARD(name, parameters, arguments) \
    fmi2Status fmi2##name parameters { return inner.name(((Instance *)c)->component, FORWARD_ARGS arguments); }
#define FORWARD_ARGS(...) __VA_ARGS__

FORWARD(SetupExperiment,
        (fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance, fmi2Real startTime,
         fmi2Boolean stopTimeDefined, fmi2Real stopTime),
        (toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))
FORWARD(GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]), (vr, nvr, value))
FORWARD(GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]), (vr, nvr, value))
FORWARD(GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]), (vr, nvr, value))
FORWARD(GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]), (vr, nvr, value))
FORWARD(SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]), (vr, nvr, value))
FORWARD(SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]),
        (vr, nvr, value))
FORWARD(SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]),
        (vr, nvr, value))
FORWARD(SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]),
        (vr, nvr, value))
FORWARD(GetFMUstate, (fmi2Component c, fmi2FMUstate *state), (state))
FORWARD(SetFMUstate, (fmi2Component c, fmi2FMUstate state), (state))
FORWARD(FreeFMUstate, (fmi2Component c, fmi2FMUstate *state), (state))
FORWARD(SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate state, size_t *size), (state, size))
FORWARD(SerializeFMUstate, (fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size),
        (state, bytes, size))
FORWARD(DeSerializeFMUstate, (fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state),
        (bytes, size, state))
FORWARD(GetDirectionalDerivative,
        (fmi2Component c, const fmi2ValueReference vUnknown[], size_t nUnknown, const fmi2ValueReference vKnown[],
         size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]),
        (vUnknown, nUnknown, vKnown, nKnown, dvKnown, dvUnknown))
FORWARD(SetRealInputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
         const fmi2Real value[]),
        (vr, nvr, order, value))
FORWARD(GetRealOutputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[], fmi2Real value[]),
        (vr, nvr, order, value))
FORWARD(DoStep,
        (fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
         fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint),
        (currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentCommunicationPoint))
FORWARD(GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *value), (s, value))
FORWARD(GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real *value), (s, value))
FORWARD(GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *value), (s, value))
FORWARD(GetBooleanStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value), (s, value))
FORWARD(GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *value), (s, value))

/* The calls with no argument but the instance. */
#define FORWARD_BARE(name) \
    fmi2Status fmi2##name(fmi2Component c) { return inner.name(((Instance *)c)->component); }
FORWARD_BARE(EnterInitializationMode)
FORWARD_BARE(Terminate)
FORWARD_BARE(Reset)
FORWARD_BARE(CancelStep)
