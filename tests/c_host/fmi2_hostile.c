/* A hostile FMI 2.0 host: every call of an FMU's co-simulation interface, with the arguments a
 * careless or broken importer passes (a NULL instance, NULL arrays, a wrong GUID, unknown value
 * references, steps <= 0 or from the wrong time, values it may not set, another FMU's state), to
 * check that the FMU answers each with a status and never crashes. Built with AddressSanitizer
 * and UBSan by tests/test_native_hostile.py, which holds the statuses expected; the command line
 * and the output are hostile_common.h's (fmi3_hostile.c is its FMI 3.0 twin). */
#define HOST_NAME "fmi2_hostile"
#define FMI_PREFIX "fmi2"
#define BINARY "%s/binaries/linux64/%s.so"
#include "hostile_common.h"

#include <stdarg.h>

#include "fmi2FunctionTypes.h"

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

#define FUNCTION(name) fmi2##name##TYPE *name = (fmi2##name##TYPE *)symbol(lib, "fmi2" #name)

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

/* A serialized state of the other FMU, initialized (its size in *size); the caller frees it. */
static fmi2Byte *foreign_state(const Hostile *h, size_t *size)
{
    void *other = open_fmu(h->other_dir, h->other_model);
#define OTHER(name) fmi2##name##TYPE *name = (fmi2##name##TYPE *)symbol(other, "fmi2" #name)
    OTHER(Instantiate);
    OTHER(SetupExperiment);
    OTHER(EnterInitializationMode);
    OTHER(ExitInitializationMode);
    OTHER(GetFMUstate);
    OTHER(SerializedFMUstateSize);
    OTHER(SerializeFMUstate);
    OTHER(FreeFMUstate);
    OTHER(FreeInstance);
#undef OTHER
    fmi2Component c = Instantiate(h->other_model, fmi2CoSimulation, h->other_guid, NULL, &callbacks, fmi2False,
                                  fmi2False);
    if (!c)
        fail("cannot instantiate the other FMU", h->other_model);
    fmi2FMUstate state = NULL;
    check(SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 1.0), "fmi2SetupExperiment", 0.0);
    check(EnterInitializationMode(c), "fmi2EnterInitializationMode", 0.0);
    check(ExitInitializationMode(c), "fmi2ExitInitializationMode", 0.0);
    check(GetFMUstate(c, &state), "fmi2GetFMUstate", 0.0);
    check(SerializedFMUstateSize(c, state, size), "fmi2SerializedFMUstateSize", 0.0);
    fmi2Byte *bytes = malloc(*size);
    if (!bytes)
        fail("out of memory", NULL);
    check(SerializeFMUstate(c, state, bytes, *size), "fmi2SerializeFMUstate", 0.0);
    check(FreeFMUstate(c, &state), "fmi2FreeFMUstate", 0.0);
    FreeInstance(c);
    if (close_library(other))
        fail("cannot unload the other FMU", library_error());
    return bytes;
}

int main(int argc, char **argv)
{
    const Hostile h = parse_hostile(argc, argv);
    const char *model = h.model, *guid = h.guid;
    lib = open_fmu(h.fmu_dir, model);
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
    fmi2ValueReference vr[1] = {h.output};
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
    INSTANCE_CASE("wrong GUID", c, Instantiate(model, fmi2CoSimulation, zero, NULL, &callbacks, fmi2False, fmi2False));
    FreeInstance(c);
    INSTANCE_CASE("NULL GUID", c, Instantiate(model, fmi2CoSimulation, NULL, NULL, &callbacks, fmi2False, fmi2False));
    FreeInstance(c);
    INSTANCE_CASE("model exchange",
                  c, Instantiate(model, fmi2ModelExchange, guid, NULL, &callbacks, fmi2False, fmi2False));
    FreeInstance(c);
    INSTANCE_CASE("NULL callbacks", c, Instantiate(model, fmi2CoSimulation, guid, NULL, NULL, fmi2False, fmi2False));
    FreeInstance(c);

    /* --- a good instance, initialized, given what it must refuse ----------------------------- */
    char *resources = resources_path(h.fmu_dir, "file://", ""); /* NULL without resources/ */
    INSTANCE_CASE("right GUID", c,
                  Instantiate(model, fmi2CoSimulation, guid, resources, &callbacks, fmi2False, fmi2False));
    free(resources);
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
    if (h.has_input)
        CASE("fmi2SetReal input", SetReal(c, &h.input, 1, real));
    if (h.has_fixed) {
        const fmi2ValueReference *f = &h.fixed;
        CASE("set fixed parameter in Step Complete", h.fixed_type == 'r'   ? SetReal(c, f, 1, real)
                                                     : h.fixed_type == 'i' ? SetInteger(c, f, 1, integer)
                                                     : h.fixed_type == 'b' ? SetBoolean(c, f, 1, boolean)
                                                                           : SetString(c, f, 1, string));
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
    size_t foreign_size = 0;
    fmi2Byte *foreign = foreign_state(&h, &foreign_size);
    CASE("fmi2DeSerializeFMUstate of another FMU", DeSerializeFMUstate(c, foreign, foreign_size, &other));
    free(foreign);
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
    if (close_library(lib))
        fail("cannot unload the FMU", library_error());
    return 0;
}
