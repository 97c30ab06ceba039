/* A hostile FMI 2.0 host: every call of an FMU's co-simulation interface, with the arguments a
 * careless or broken importer passes (a NULL instance, NULL arrays, a wrong GUID, unknown value
 * references, steps <= 0 or from the wrong time, values it may not set), to check that the FMU
 * answers each with a status and never crashes. Built with AddressSanitizer and UBSan by
 * tests/test_native_hostile.py, which holds the statuses expected.
 *
 * usage: fmi2_hostile FMU_DIR MODEL_IDENTIFIER GUID OUTPUT_VR INPUT_VR FIXED_VR FIXED_TYPE
 *
 *   OUTPUT_VR, INPUT_VR  a Real output and a Real input (INPUT_VR -1: the FMU has none)
 *   FIXED_VR FIXED_TYPE  a parameter of variability fixed and its type, r, i, b or s (-1 -: none)
 *
 * One line per case to stdout: the case, the status the call returned (for fmi2Instantiate
 * "NULL" or "instance") and the last message the FMU logged during the call ("-" for none),
 * separated by tabs. Exit status 0 once every case ran, 2 on bad usage or a missing function.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"

static char last_message[4096];

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    (void)env, (void)instance, (void)status, (void)category;
    va_list args;
    va_start(args, message);
    vsnprintf(last_message, sizeof last_message, message, args);
    va_end(args);
}

static void *lib;

static void *symbol(const char *name)
{
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "fmi2_hostile: no function %s\n", name);
        exit(2);
    }
    return f;
}

#define FUNCTION(name) fmi2##name##TYPE *name = (fmi2##name##TYPE *)symbol("fmi2" #name)

static void start_case(void)
{
    last_message[0] = '\0';
}

static void report(const char *name, int status)
{
    for (char *c = last_message; *c; c++)
        if (*c == '\t' || *c == '\n')
            *c = ' ';
    printf("%s\t%d\t%s\n", name, status, last_message[0] ? last_message : "-");
    fflush(stdout);
}

#define CASE(name, call)        \
    do {                        \
        start_case();           \
        report(name, (call));   \
    } while (0)

/* fmi2Instantiate as a case: "instance" or "NULL", and the message logged. */
static fmi2Component instantiate_case(const char *name, fmi2InstantiateTYPE *instantiate, const char *model,
                                      fmi2Type type, const char *guid, const fmi2CallbackFunctions *callbacks)
{
    start_case();
    fmi2Component c = instantiate(model, type, guid, NULL, callbacks, fmi2False, fmi2False);
    printf("%s\t%s\t%s\n", name, c ? "instance" : "NULL", last_message[0] ? last_message : "-");
    fflush(stdout);
    return c;
}

int main(int argc, char **argv)
{
    if (argc != 8) {
        fprintf(stderr, "usage: fmi2_hostile FMU_DIR MODEL_IDENTIFIER GUID OUTPUT_VR INPUT_VR FIXED_VR FIXED_TYPE\n");
        return 2;
    }
    const char *model = argv[2], *guid = argv[3], fixed_type = argv[7][0];
    const long output = atol(argv[4]), input = atol(argv[5]), fixed = atol(argv[6]);
    char path[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", argv[1], model);
    lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "fmi2_hostile: %s\n", dlerror());
        return 2;
    }
    FUNCTION(Instantiate);
    FUNCTION(FreeInstance);
    FUNCTION(SetDebugLogging);
    FUNCTION(SetupExperiment);
    FUNCTION(EnterInitializationMode);
    FUNCTION(ExitInitializationMode);
    FUNCTION(Terminate);
    FUNCTION(Reset);
    FUNCTION(GetReal);
    FUNCTION(GetInteger);
    FUNCTION(GetBoolean);
    FUNCTION(GetString);
    FUNCTION(SetReal);
    FUNCTION(SetInteger);
    FUNCTION(SetBoolean);
    FUNCTION(SetString);
    FUNCTION(DoStep);
    FUNCTION(CancelStep);
    FUNCTION(GetFMUstate);
    FUNCTION(SetFMUstate);
    FUNCTION(FreeFMUstate);
    FUNCTION(SerializedFMUstateSize);
    FUNCTION(SerializeFMUstate);
    FUNCTION(DeSerializeFMUstate);
    FUNCTION(GetDirectionalDerivative);
    FUNCTION(SetRealInputDerivatives);
    FUNCTION(GetRealOutputDerivatives);

    const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2ValueReference vr[1] = {(fmi2ValueReference)output};
    fmi2Real real[1] = {1.0};
    fmi2Integer integer[1] = {1};
    fmi2Boolean boolean[1] = {fmi2False};
    fmi2String string[1] = {"paper"};
    fmi2FMUstate state = NULL;
    fmi2Byte bytes[16] = {0};
    size_t size = 0;
    fmi2Integer order[1] = {1};

    /* --- a NULL instance, in every call that takes one --------------------------------------- */
    fmi2Component c = NULL;
    CASE("NULL fmi2SetDebugLogging", SetDebugLogging(c, fmi2True, 0, NULL));
    CASE("NULL fmi2SetupExperiment", SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 1.0));
    CASE("NULL fmi2EnterInitializationMode", EnterInitializationMode(c));
    CASE("NULL fmi2ExitInitializationMode", ExitInitializationMode(c));
    CASE("NULL fmi2GetReal", GetReal(c, vr, 1, real));
    CASE("NULL fmi2GetInteger", GetInteger(c, vr, 1, integer));
    CASE("NULL fmi2GetBoolean", GetBoolean(c, vr, 1, boolean));
    CASE("NULL fmi2GetString", GetString(c, vr, 1, string));
    CASE("NULL fmi2SetReal", SetReal(c, vr, 1, real));
    CASE("NULL fmi2SetInteger", SetInteger(c, vr, 1, integer));
    CASE("NULL fmi2SetBoolean", SetBoolean(c, vr, 1, boolean));
    CASE("NULL fmi2SetString", SetString(c, vr, 1, string));
    CASE("NULL fmi2DoStep", DoStep(c, 0.0, 0.001, fmi2True));
    CASE("NULL fmi2CancelStep", CancelStep(c));
    CASE("NULL fmi2Terminate", Terminate(c));
    CASE("NULL fmi2Reset", Reset(c));
    CASE("NULL fmi2GetFMUstate", GetFMUstate(c, &state));
    CASE("NULL fmi2SetFMUstate", SetFMUstate(c, state));
    CASE("NULL fmi2FreeFMUstate", FreeFMUstate(c, &state));
    CASE("NULL fmi2SerializedFMUstateSize", SerializedFMUstateSize(c, state, &size));
    CASE("NULL fmi2SerializeFMUstate", SerializeFMUstate(c, state, bytes, sizeof bytes));
    CASE("NULL fmi2DeSerializeFMUstate", DeSerializeFMUstate(c, bytes, sizeof bytes, &state));
    CASE("NULL fmi2GetDirectionalDerivative", GetDirectionalDerivative(c, vr, 1, vr, 1, real, real));
    CASE("NULL fmi2SetRealInputDerivatives", SetRealInputDerivatives(c, vr, 1, order, real));
    CASE("NULL fmi2GetRealOutputDerivatives", GetRealOutputDerivatives(c, vr, 1, order, real));
    FreeInstance(NULL);

    /* --- instantiation with a wrong or NULL GUID, for model exchange, without callbacks ------- */
    const char *zero = "{00000000-0000-0000-0000-000000000000}";
    FreeInstance(instantiate_case("wrong GUID", Instantiate, model, fmi2CoSimulation, zero, &callbacks));
    FreeInstance(instantiate_case("NULL GUID", Instantiate, model, fmi2CoSimulation, NULL, &callbacks));
    FreeInstance(instantiate_case("model exchange", Instantiate, model, fmi2ModelExchange, guid, &callbacks));
    FreeInstance(instantiate_case("NULL callbacks", Instantiate, model, fmi2CoSimulation, guid, NULL));

    /* --- a good instance, initialized, given what it must refuse ----------------------------- */
    c = instantiate_case("right GUID", Instantiate, model, fmi2CoSimulation, guid, &callbacks);
    if (!c)
        return 1;
    CASE("fmi2SetupExperiment", SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 1.0));
    CASE("fmi2EnterInitializationMode", EnterInitializationMode(c));
    CASE("fmi2ExitInitializationMode", ExitInitializationMode(c));

    CASE("fmi2GetReal NULL vr", GetReal(c, NULL, 1, real));
    CASE("fmi2GetReal NULL value", GetReal(c, vr, 1, NULL));
    CASE("fmi2GetInteger NULL vr", GetInteger(c, NULL, 1, integer));
    CASE("fmi2GetBoolean NULL value", GetBoolean(c, vr, 1, NULL));
    CASE("fmi2GetString NULL vr", GetString(c, NULL, 1, string));
    CASE("fmi2GetString NULL value", GetString(c, vr, 1, NULL));
    CASE("fmi2SetReal NULL vr", SetReal(c, NULL, 1, real));
    CASE("fmi2SetReal NULL value", SetReal(c, vr, 1, NULL));
    CASE("fmi2SetInteger NULL value", SetInteger(c, vr, 1, NULL));
    CASE("fmi2SetBoolean NULL vr", SetBoolean(c, NULL, 1, boolean));
    CASE("fmi2SetString NULL value", SetString(c, vr, 1, NULL));
    CASE("fmi2GetReal nvr 0 NULL arrays", GetReal(c, NULL, 0, NULL));

    fmi2ValueReference unknown[1] = {100000};
    CASE("fmi2SetReal unknown vr", SetReal(c, unknown, 1, real));
    CASE("fmi2GetReal unknown vr", GetReal(c, unknown, 1, real));
    CASE("fmi2SetReal output", SetReal(c, vr, 1, real));
    if (input >= 0) {
        fmi2ValueReference in[1] = {(fmi2ValueReference)input};
        CASE("fmi2SetReal input", SetReal(c, in, 1, real));
    }
    if (fixed >= 0) {
        fmi2ValueReference f[1] = {(fmi2ValueReference)fixed};
        fmi2Status status = fixed_type == 'r'   ? SetReal(c, f, 1, real)
                            : fixed_type == 'i' ? SetInteger(c, f, 1, integer)
                            : fixed_type == 'b' ? SetBoolean(c, f, 1, boolean)
                                                : SetString(c, f, 1, string);
        report("set fixed parameter in Step Complete", status);
    }
    CASE("fmi2DoStep h = 0", DoStep(c, 0.0, 0.0, fmi2True));
    CASE("fmi2DoStep h = -1", DoStep(c, 0.0, -1.0, fmi2True));
    CASE("fmi2DoStep h = nan", DoStep(c, 0.0, strtod("nan", NULL), fmi2True));
    CASE("fmi2DoStep h = inf", DoStep(c, 0.0, strtod("inf", NULL), fmi2True));
    CASE("fmi2DoStep at the wrong time", DoStep(c, 0.5, 0.001, fmi2True));
    CASE("fmi2DoStep before the FMU's time", DoStep(c, -0.001, 0.001, fmi2True));
    /* after all that, the instance steps on as if nothing had happened */
    CASE("fmi2DoStep at t = 0", DoStep(c, 0.0, 0.001, fmi2True));
    CASE("fmi2DoStep at t = 0.001", DoStep(c, 0.001, 0.001, fmi2True));
    CASE("fmi2DoStep at t = 0 again", DoStep(c, 0.0, 0.001, fmi2True));
    CASE("fmi2GetReal output", GetReal(c, vr, 1, real));

    /* FMU states: NULL pointers, a buffer too small, a truncated state, and a round trip */
    fmi2FMUstate other = NULL;
    CASE("fmi2GetFMUstate NULL", GetFMUstate(c, NULL));
    CASE("fmi2SetFMUstate NULL", SetFMUstate(c, NULL));
    CASE("fmi2FreeFMUstate NULL", FreeFMUstate(c, NULL));
    CASE("fmi2SerializedFMUstateSize NULL", SerializedFMUstateSize(c, NULL, &size));
    CASE("fmi2GetFMUstate", GetFMUstate(c, &state));
    CASE("fmi2GetFMUstate again", GetFMUstate(c, &state));
    CASE("fmi2SerializedFMUstateSize", SerializedFMUstateSize(c, state, &size));
    CASE("fmi2SerializeFMUstate small buffer", SerializeFMUstate(c, state, bytes, sizeof bytes));
    fmi2Byte *serialized = malloc(size);
    CASE("fmi2SerializeFMUstate", SerializeFMUstate(c, state, serialized, size));
    CASE("fmi2DeSerializeFMUstate truncated", DeSerializeFMUstate(c, serialized, size - 1, &other));
    CASE("fmi2DeSerializeFMUstate NULL bytes", DeSerializeFMUstate(c, NULL, size, &other));
    CASE("fmi2DeSerializeFMUstate", DeSerializeFMUstate(c, serialized, size, &other));
    CASE("fmi2SetFMUstate", SetFMUstate(c, other));
    CASE("fmi2DoStep at t = 0.002 after fmi2SetFMUstate", DoStep(c, 0.002, 0.001, fmi2True));
    CASE("fmi2SetFMUstate back", SetFMUstate(c, state));
    CASE("fmi2DoStep at t = 0.002 again", DoStep(c, 0.002, 0.001, fmi2True));
    CASE("fmi2FreeFMUstate", FreeFMUstate(c, &state));
    CASE("fmi2FreeFMUstate of the deserialized", FreeFMUstate(c, &other));
    free(serialized);
    CASE("fmi2Reset", Reset(c));
    CASE("fmi2DoStep after fmi2Reset", DoStep(c, 0.0, 0.001, fmi2True));
    FreeInstance(c);
    dlclose(lib);
    return 0;
}
