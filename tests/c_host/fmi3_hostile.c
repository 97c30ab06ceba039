/* A hostile FMI 3.0 host, the twin of fmi2_hostile.c: every call of an FMU's co-simulation
 * interface in its 3.0 form, with the arguments a careless or broken importer passes (a NULL
 * instance, NULL arrays, nValues that is not nValueReferences, a wrong or NULL instantiationToken,
 * unknown value references, an output or `time` to set, steps <= 0 or from the wrong time, a fixed
 * parameter to set in Step Mode, NULL output arguments of fmi3DoStep, a truncated or another FMU's
 * state), to check that the FMU answers each with a status and never crashes. Built with
 * AddressSanitizer and UBSan by tests/test_native_hostile.py, which holds the statuses expected;
 * the command line and the output are hostile_common.h's. */
#define HOST_NAME "fmi3_hostile"
#define FMI_PREFIX "fmi3"
#define BINARY "%s/binaries/x86_64-linux/%s.so"
#include "hostile_common.h"

#include "fmi3FunctionTypes.h"

static void log_message(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env, (void)status, (void)category;
    snprintf(last_message, sizeof last_message, "%s", message ? message : "(NULL)");
}

static void *lib;

#define FUNCTION(name) fmi3##name##TYPE *name = (fmi3##name##TYPE *)symbol(lib, "fmi3" #name)

/* fmi3InstantiateCoSimulation with the arguments these cases do not vary. */
#define INSTANTIATE(model, token, eventModeUsed, required, nRequired, logger)                                 \
    InstantiateCoSimulation(model, token, NULL, fmi3False, fmi3False, eventModeUsed, fmi3False, required,      \
                            nRequired, NULL, logger, NULL)

/* fmi3DoStep's last arguments: noSetFMUStatePriorToCurrentPoint and where its outputs go. */
#define STEP_FLAGS fmi3True, &flags[0], &flags[1], &flags[2], &last

/* A serialized state of the other FMU, initialized (its size in *size); the caller frees it. */
static fmi3Byte *foreign_state(const Hostile *h, size_t *size)
{
    void *other = open_fmu(h->other_dir, h->other_model);
#define OTHER(name) fmi3##name##TYPE *name = (fmi3##name##TYPE *)symbol(other, "fmi3" #name)
    OTHER(InstantiateCoSimulation);
    OTHER(EnterInitializationMode);
    OTHER(ExitInitializationMode);
    OTHER(GetFMUState);
    OTHER(SerializedFMUStateSize);
    OTHER(SerializeFMUState);
    OTHER(FreeFMUState);
    OTHER(FreeInstance);
#undef OTHER
    fmi3Instance c = INSTANTIATE(h->other_model, h->other_guid, fmi3False, NULL, 0, log_message);
    if (!c)
        fail("cannot instantiate the other FMU", h->other_model);
    fmi3FMUState state = NULL;
    check(EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 1.0), "fmi3EnterInitializationMode", 0.0);
    check(ExitInitializationMode(c), "fmi3ExitInitializationMode", 0.0);
    check(GetFMUState(c, &state), "fmi3GetFMUState", 0.0);
    check(SerializedFMUStateSize(c, state, size), "fmi3SerializedFMUStateSize", 0.0);
    fmi3Byte *bytes = malloc(*size);
    if (!bytes)
        fail("out of memory", NULL);
    check(SerializeFMUState(c, state, bytes, *size), "fmi3SerializeFMUState", 0.0);
    check(FreeFMUState(c, &state), "fmi3FreeFMUState", 0.0);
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
    FUNCTION(InstantiateCoSimulation);
    FUNCTION(InstantiateModelExchange);
    FUNCTION(InstantiateScheduledExecution);
    FUNCTION(FreeInstance);
    FUNCTION(SetDebugLogging);
    FUNCTION(EnterInitializationMode);
    FUNCTION(ExitInitializationMode);
    FUNCTION(EnterEventMode);
    FUNCTION(EnterStepMode);
    FUNCTION(Terminate);
    FUNCTION(Reset);
    FUNCTION(GetFloat64);
    FUNCTION(GetInt32);
    FUNCTION(GetBoolean);
    FUNCTION(GetString);
    FUNCTION(GetFloat32);
    FUNCTION(GetBinary);
    FUNCTION(SetFloat64);
    FUNCTION(SetInt32);
    FUNCTION(SetBoolean);
    FUNCTION(SetString);
    FUNCTION(SetInt64);
    FUNCTION(GetClock);
    FUNCTION(DoStep);
    FUNCTION(GetFMUState);
    FUNCTION(SetFMUState);
    FUNCTION(FreeFMUState);
    FUNCTION(SerializedFMUStateSize);
    FUNCTION(SerializeFMUState);
    FUNCTION(DeserializeFMUState);
    FUNCTION(GetDirectionalDerivative);
    FUNCTION(GetOutputDerivatives);
    FUNCTION(UpdateDiscreteStates);

    fmi3ValueReference vr[1] = {h.output};
    fmi3Float64 real[2] = {1.0, 2.0};
    fmi3Float32 real32[1] = {1.0f};
    fmi3Int32 integer[1] = {1};
    fmi3Int64 integer64[1] = {1};
    fmi3Boolean boolean[1] = {fmi3False}, flags[6];
    fmi3String string[1] = {"paper"};
    fmi3Binary binary[1] = {NULL};
    size_t binary_size[1] = {0};
    fmi3Clock clock[1] = {fmi3False};
    fmi3FMUState state = NULL;
    fmi3Byte bytes[16] = {0};
    size_t size = 0;
    fmi3Int32 order[1] = {1};
    fmi3Float64 last = 0.0;

    /* --- a NULL instance, in every call that takes one --------------------------------------- */
    fmi3Instance c = NULL;
    CASE("NULL fmi3SetDebugLogging", SetDebugLogging(c, fmi3True, 0, NULL));
    CASE("NULL fmi3EnterInitializationMode", EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 1.0));
    CASE("NULL fmi3ExitInitializationMode", ExitInitializationMode(c));
    CASE("NULL fmi3EnterEventMode", EnterEventMode(c));
    CASE("NULL fmi3EnterStepMode", EnterStepMode(c));
    CASE("NULL fmi3GetFloat64", GetFloat64(c, vr, 1, real, 1));
    CASE("NULL fmi3GetInt32", GetInt32(c, vr, 1, integer, 1));
    CASE("NULL fmi3GetBoolean", GetBoolean(c, vr, 1, boolean, 1));
    CASE("NULL fmi3GetString", GetString(c, vr, 1, string, 1));
    CASE("NULL fmi3GetFloat32", GetFloat32(c, vr, 1, real32, 1));
    CASE("NULL fmi3GetBinary", GetBinary(c, vr, 1, binary_size, binary, 1));
    CASE("NULL fmi3SetFloat64", SetFloat64(c, vr, 1, real, 1));
    CASE("NULL fmi3SetInt32", SetInt32(c, vr, 1, integer, 1));
    CASE("NULL fmi3SetBoolean", SetBoolean(c, vr, 1, boolean, 1));
    CASE("NULL fmi3SetString", SetString(c, vr, 1, string, 1));
    CASE("NULL fmi3SetInt64", SetInt64(c, vr, 1, integer64, 1));
    CASE("NULL fmi3GetClock", GetClock(c, vr, 1, clock));
    CASE("NULL fmi3DoStep", DoStep(c, 0.0, 0.001, STEP_FLAGS));
    CASE("NULL fmi3Terminate", Terminate(c));
    CASE("NULL fmi3Reset", Reset(c));
    CASE("NULL fmi3GetFMUState", GetFMUState(c, &state));
    CASE("NULL fmi3SetFMUState", SetFMUState(c, state));
    CASE("NULL fmi3FreeFMUState", FreeFMUState(c, &state));
    CASE("NULL fmi3SerializedFMUStateSize", SerializedFMUStateSize(c, state, &size));
    CASE("NULL fmi3SerializeFMUState", SerializeFMUState(c, state, bytes, sizeof bytes));
    CASE("NULL fmi3DeserializeFMUState", DeserializeFMUState(c, bytes, sizeof bytes, &state));
    CASE("NULL fmi3GetDirectionalDerivative", GetDirectionalDerivative(c, vr, 1, vr, 1, real, 1, real, 1));
    CASE("NULL fmi3GetOutputDerivatives", GetOutputDerivatives(c, vr, 1, order, real, 1));
    CASE("NULL fmi3UpdateDiscreteStates",
         UpdateDiscreteStates(c, &flags[0], &flags[1], &flags[2], &flags[3], &flags[4], &last));
    FreeInstance(NULL);

    /* --- instantiation: a wrong or NULL token, what these FMUs do not support, no logger ------ */
    const char *zero = "{00000000-0000-0000-0000-000000000000}";
    INSTANCE_CASE("wrong instantiationToken", c, INSTANTIATE(model, zero, fmi3False, NULL, 0, log_message));
    FreeInstance(c);
    INSTANCE_CASE("NULL instantiationToken", c, INSTANTIATE(model, NULL, fmi3False, NULL, 0, log_message));
    FreeInstance(c);
    INSTANCE_CASE("event mode used", c, INSTANTIATE(model, guid, fmi3True, NULL, 0, log_message));
    FreeInstance(c);
    INSTANCE_CASE("intermediate variables", c, INSTANTIATE(model, guid, fmi3False, vr, 1, log_message));
    FreeInstance(c);
    INSTANCE_CASE("model exchange",
                  c, InstantiateModelExchange(model, guid, NULL, fmi3False, fmi3False, NULL, log_message));
    FreeInstance(c);
    INSTANCE_CASE("scheduled execution", c,
                  InstantiateScheduledExecution(model, guid, NULL, fmi3False, fmi3False, NULL, log_message, NULL,
                                                NULL, NULL));
    FreeInstance(c);
    INSTANCE_CASE("NULL logMessage", c, INSTANTIATE(model, guid, fmi3False, NULL, 0, NULL));
    if (c) { /* allowed in 3.0: it runs, silently refusing what it must */
        CASE("NULL logMessage fmi3SetFloat64 output", SetFloat64(c, vr, 1, real, 1));
        CASE("NULL logMessage fmi3DoStep h = 0", DoStep(c, 0.0, 0.0, STEP_FLAGS));
    }
    FreeInstance(c);

    /* --- a good instance, initialized, given what it must refuse ----------------------------- */
    char *resources = resources_path(h.fmu_dir, "", "/"); /* NULL without resources/ */
    INSTANCE_CASE("right instantiationToken", c,
                  InstantiateCoSimulation(model, guid, resources, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0,
                                          NULL, log_message, NULL));
    free(resources);
    if (!c)
        return 1;
    CASE("fmi3EnterInitializationMode", EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 1.0));
    CASE("fmi3ExitInitializationMode", ExitInitializationMode(c));

    CASE("fmi3GetFloat64 NULL vr", GetFloat64(c, NULL, 1, real, 1));
    CASE("fmi3GetFloat64 NULL value", GetFloat64(c, vr, 1, NULL, 1));
    CASE("fmi3GetInt32 NULL vr", GetInt32(c, NULL, 1, integer, 1));
    CASE("fmi3GetBoolean NULL value", GetBoolean(c, vr, 1, NULL, 1));
    CASE("fmi3GetString NULL vr", GetString(c, NULL, 1, string, 1));
    CASE("fmi3GetString NULL value", GetString(c, vr, 1, NULL, 1));
    CASE("fmi3SetFloat64 NULL vr", SetFloat64(c, NULL, 1, real, 1));
    CASE("fmi3SetFloat64 NULL value", SetFloat64(c, vr, 1, NULL, 1));
    CASE("fmi3SetInt32 NULL value", SetInt32(c, vr, 1, NULL, 1));
    CASE("fmi3SetBoolean NULL vr", SetBoolean(c, NULL, 1, boolean, 1));
    CASE("fmi3SetString NULL value", SetString(c, vr, 1, NULL, 1));
    CASE("fmi3GetFloat64 nvr 0 NULL arrays", GetFloat64(c, NULL, 0, NULL, 0));
    CASE("fmi3GetFloat64 nValues 2", GetFloat64(c, vr, 1, real, 2));
    CASE("fmi3SetFloat64 nValues 0", SetFloat64(c, vr, 1, real, 0));
    CASE("fmi3GetFloat32", GetFloat32(c, vr, 1, real32, 1));
    CASE("fmi3SetInt64", SetInt64(c, vr, 1, integer64, 1));

    fmi3ValueReference unknown[1] = {100000};
    CASE("fmi3SetFloat64 unknown vr", SetFloat64(c, unknown, 1, real, 1));
    CASE("fmi3GetFloat64 unknown vr", GetFloat64(c, unknown, 1, real, 1));
    CASE("fmi3SetFloat64 output", SetFloat64(c, vr, 1, real, 1));
    if (h.has_input)
        CASE("fmi3SetFloat64 input", SetFloat64(c, &h.input, 1, real, 1));
    if (h.has_fixed) {
        const fmi3ValueReference *f = &h.fixed;
        CASE("set fixed parameter in Step Mode", h.fixed_type == 'r'   ? SetFloat64(c, f, 1, real, 1)
                                                 : h.fixed_type == 'i' ? SetInt32(c, f, 1, integer, 1)
                                                 : h.fixed_type == 'b' ? SetBoolean(c, f, 1, boolean, 1)
                                                                       : SetString(c, f, 1, string, 1));
    }
    CASE("fmi3EnterEventMode", EnterEventMode(c));
    CASE("fmi3DoStep h = 0", DoStep(c, 0.0, 0.0, STEP_FLAGS));
    CASE("fmi3DoStep h = -1", DoStep(c, 0.0, -1.0, STEP_FLAGS));
    CASE("fmi3DoStep h = nan", DoStep(c, 0.0, strtod("nan", NULL), STEP_FLAGS));
    CASE("fmi3DoStep h = inf", DoStep(c, 0.0, strtod("inf", NULL), STEP_FLAGS));
    CASE("fmi3DoStep at the wrong time", DoStep(c, 0.5, 0.001, STEP_FLAGS));
    CASE("fmi3DoStep before the FMU's time",
         DoStep(c, -0.001, 0.001, STEP_FLAGS));
    CASE("fmi3DoStep NULL lastSuccessfulTime", DoStep(c, 0.0, 0.001, fmi3True, &flags[0], &flags[1], &flags[2], NULL));
    /* after all that, the instance steps on as if nothing had happened */
    CASE("fmi3DoStep at t = 0", DoStep(c, 0.0, 0.001, STEP_FLAGS));
    CASE("fmi3DoStep at t = 0.001", DoStep(c, 0.001, 0.001, STEP_FLAGS));
    CASE("fmi3DoStep at t = 0 again", DoStep(c, 0.0, 0.001, STEP_FLAGS));
    CASE("fmi3GetFloat64 output", GetFloat64(c, vr, 1, real, 1));

    /* FMU states: NULL pointers, a buffer too small, a truncated or another FMU's state, a round trip */
    fmi3FMUState other = NULL;
    CASE("fmi3GetFMUState NULL", GetFMUState(c, NULL));
    CASE("fmi3SetFMUState NULL", SetFMUState(c, NULL));
    CASE("fmi3FreeFMUState NULL", FreeFMUState(c, NULL));
    CASE("fmi3SerializedFMUStateSize NULL", SerializedFMUStateSize(c, NULL, &size));
    CASE("fmi3GetFMUState", GetFMUState(c, &state));
    CASE("fmi3GetFMUState again", GetFMUState(c, &state));
    CASE("fmi3SerializedFMUStateSize", SerializedFMUStateSize(c, state, &size));
    CASE("fmi3SerializeFMUState small buffer", SerializeFMUState(c, state, bytes, sizeof bytes));
    fmi3Byte *serialized = malloc(size);
    CASE("fmi3SerializeFMUState", SerializeFMUState(c, state, serialized, size));
    CASE("fmi3DeserializeFMUState truncated", DeserializeFMUState(c, serialized, size - 1, &other));
    CASE("fmi3DeserializeFMUState NULL bytes", DeserializeFMUState(c, NULL, size, &other));
    size_t foreign_size = 0;
    fmi3Byte *foreign = foreign_state(&h, &foreign_size);
    CASE("fmi3DeserializeFMUState of another FMU", DeserializeFMUState(c, foreign, foreign_size, &other));
    free(foreign);
    CASE("fmi3DeserializeFMUState", DeserializeFMUState(c, serialized, size, &other));
    CASE("fmi3SetFMUState", SetFMUState(c, other));
    CASE("fmi3DoStep at t = 0.002 after fmi3SetFMUState",
         DoStep(c, 0.002, 0.001, STEP_FLAGS));
    CASE("fmi3SetFMUState back", SetFMUState(c, state));
    CASE("fmi3DoStep at t = 0.002 again", DoStep(c, 0.002, 0.001, STEP_FLAGS));
    CASE("fmi3FreeFMUState", FreeFMUState(c, &state));
    CASE("fmi3FreeFMUState of the deserialized", FreeFMUState(c, &other));
    free(serialized);
    CASE("fmi3Reset", Reset(c));
    CASE("fmi3DoStep after fmi3Reset", DoStep(c, 0.0, 0.001, STEP_FLAGS));
    FreeInstance(c);
    if (close_library(lib))
        fail("cannot unload the FMU", library_error());
    return 0;
}
