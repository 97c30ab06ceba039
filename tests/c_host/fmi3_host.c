/* A minimal FMI 3.0 co-simulation host in C99, beside fmi2_host.c: the same command line and
 * output (see there), for an FMI 3.0 FMU (binaries/x86_64-linux/<MODEL_IDENTIFIER>.so, or
 * binaries\x86_64-windows\<MODEL_IDENTIFIER>.dll when built for Windows; GUID is the
 * instantiationToken). Start values are set in Initialization Mode (fmi3EnterInitializationMode
 * at t = 0), Float64 for r, Int32 for i, Boolean for b, String for s; OUTPUT_VRS are Float64
 * variables. Log messages go to stderr as "[fmi3Error] category: message". */
#define HOST_NAME "fmi3_host"
#define FMI_PREFIX "fmi3"
#ifdef _WIN32
#define BINARY "%s\\binaries\\x86_64-windows\\%s.dll"
#define SEPARATOR "\\"
#else
#define BINARY "%s/binaries/x86_64-linux/%s.so"
#define SEPARATOR "/"
#endif
#include "host_common.h"

#include "fmi3FunctionTypes.h"

static void log_message(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env;
    fprintf(stderr, "[%s] %s: %s\n", status_name(status), category ? category : "", message ? message : "");
}

int main(int argc, char **argv)
{
    const Arguments a = parse_arguments(argc, argv);
    char library[PATH_MAX];
    snprintf(library, sizeof library, BINARY, a.fmu_dir, a.model);
    void *lib = open_library(library);
    if (!lib)
        fail("dlopen failed", library_error());

    fmi3InstantiateCoSimulationTYPE *instantiate =
        (fmi3InstantiateCoSimulationTYPE *)symbol(lib, "fmi3InstantiateCoSimulation");
    fmi3EnterInitializationModeTYPE *enter_init = (fmi3EnterInitializationModeTYPE *)symbol(lib, "fmi3EnterInitializationMode");
    fmi3ExitInitializationModeTYPE *exit_init = (fmi3ExitInitializationModeTYPE *)symbol(lib, "fmi3ExitInitializationMode");
    fmi3SetFloat64TYPE *set_float64 = (fmi3SetFloat64TYPE *)symbol(lib, "fmi3SetFloat64");
    fmi3SetInt32TYPE *set_int32 = (fmi3SetInt32TYPE *)symbol(lib, "fmi3SetInt32");
    fmi3SetBooleanTYPE *set_boolean = (fmi3SetBooleanTYPE *)symbol(lib, "fmi3SetBoolean");
    fmi3SetStringTYPE *set_string = (fmi3SetStringTYPE *)symbol(lib, "fmi3SetString");
    fmi3GetFloat64TYPE *get_float64 = (fmi3GetFloat64TYPE *)symbol(lib, "fmi3GetFloat64");
    fmi3DoStepTYPE *do_step = (fmi3DoStepTYPE *)symbol(lib, "fmi3DoStep");
    fmi3TerminateTYPE *terminate = (fmi3TerminateTYPE *)symbol(lib, "fmi3Terminate");
    fmi3FreeInstanceTYPE *free_instance = (fmi3FreeInstanceTYPE *)symbol(lib, "fmi3FreeInstance");
    fmi3ResetTYPE *reset = (fmi3ResetTYPE *)symbol(lib, "fmi3Reset");

    char *resources = resources_path(a.fmu_dir, "", SEPARATOR); /* FMI 3.0: a path, ending in a separator */
    fmi3Instance c = instantiate(a.model, a.guid, resources, fmi3False, a.logging_on ? fmi3True : fmi3False,
                                 fmi3False, fmi3False, NULL, 0, NULL, log_message, NULL);
    if (!c)
        fail("fmi3InstantiateCoSimulation failed", resources);

    for (long run = 1; run <= a.runs; run++) {
        if (run > 1)
            check(reset(c), "fmi3Reset", 0.0);
        int print = run == a.runs;
        check(enter_init(c, fmi3False, 0.0, 0.0, fmi3False, 0.0), "fmi3EnterInitializationMode", 0.0);
        for (int i = 0; i < a.n_settings; i++) {
            const Setting s = parse_setting(a.settings[i]);
            if (s.type == 's') {
                check(set_string(c, &s.vr, 1, &s.text, 1), "fmi3SetString", 0.0);
            } else if (s.type == 'r') {
                check(set_float64(c, &s.vr, 1, &s.real, 1), "fmi3SetFloat64", 0.0);
            } else if (s.type == 'i') {
                fmi3Int32 i32 = (fmi3Int32)s.integer;
                check(set_int32(c, &s.vr, 1, &i32, 1), "fmi3SetInt32", 0.0);
            } else {
                fmi3Boolean boolean = s.integer == 1;
                check(set_boolean(c, &s.vr, 1, &boolean, 1), "fmi3SetBoolean", 0.0);
            }
        }
        check(exit_init(c), "fmi3ExitInitializationMode", 0.0);

        fmi3Float64 values[MAX_VARS], t = 0.0, last = 0.0;
        fmi3Boolean event = fmi3False, stop = fmi3False, early = fmi3False;
        for (long k = 0;; k++) {
            check(get_float64(c, a.out_vrs, a.n_out, values, a.n_out), "fmi3GetFloat64", t);
            if (print) {
                printf("%.17g", t);
                for (size_t i = 0; i < a.n_out; i++)
                    printf(",%.17g", values[i]);
                putchar('\n');
            }
            if (k == a.n_steps)
                break;
            fmi3Float64 next = (k + 1) * a.step;
            check(do_step(c, t, next - t, fmi3True, &event, &stop, &early, &last), "fmi3DoStep", t);
            if (stop || early)
                fail("fmi3DoStep stopped short of the communication point", NULL);
            t = next;
        }

        check(terminate(c), "fmi3Terminate", t);
    }
    free_instance(c);
    free(resources);
    if (close_library(lib))
        fail("dlclose failed", library_error());
    return fflush(stdout) == 0 ? 0 : 1;
}
