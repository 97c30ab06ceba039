/* A minimal FMI 2.0 co-simulation host in C99, to show that the suite's FMUs run outside Python.
 *
 * usage: fmi2_host [-q] [-r RUNS] FMU_DIR MODEL_IDENTIFIER GUID STEP N_STEPS OUTPUT_VRS [SET ...]
 *
 *   -q                instantiate with loggingOn = fmi2False (no debug logging; default on)
 *   -r RUNS           run the experiment RUNS times on one instance, with fmi2Reset between the
 *                     runs, and print the last run only (default 1)
 *   FMU_DIR           the extracted FMU (binaries/linux64/<MODEL_IDENTIFIER>.so, or
 *                     binaries\win64\<MODEL_IDENTIFIER>.dll when built for Windows; resources/
 *                     if it has one, else the resource location is NULL)
 *   STEP, N_STEPS     fixed communication step and number of steps from t = 0
 *   OUTPUT_VRS        comma-separated value references of Real variables to print
 *   SET               a start value: [r|i|b|s]VR=VALUE (Real if no type letter; b takes 0 or 1)
 *
 * Start values are set in initialization mode. One CSV line goes to stdout after
 * fmi2ExitInitializationMode and after every step: time, then the outputs (%.17g). Step k ends at
 * k * STEP (not a running sum), as in fmpy. Log messages go to stderr. Exit status: 0 on success,
 * 1 if an FMI call fails (the message names it), 2 on bad usage.
 *
 * pythonfmu FMUs need the host to have loaded libpython with its symbols global, and a Python
 * home to find the standard library (pythonfmu itself travels in the FMU's resources/): see
 * orchestrator/host_env.py and `orchestrator host-env`.
 */
#define HOST_NAME "fmi2_host"
#define FMI_PREFIX "fmi2"
#ifdef _WIN32
#define BINARY "%s\\binaries\\win64\\%s.dll"
#else
#define BINARY "%s/binaries/linux64/%s.so"
#endif
#include "host_common.h"

#include <stdarg.h>

#include "fmi2FunctionTypes.h"

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s] %s (%s): ", status_name(status), instance ? instance : "?", category ? category : "");
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

int main(int argc, char **argv)
{
    const Arguments a = parse_arguments(argc, argv);
    char library[PATH_MAX];
    snprintf(library, sizeof library, BINARY, a.fmu_dir, a.model);
    void *lib = open_library(library);
    if (!lib)
        fail("dlopen failed", library_error());

    fmi2InstantiateTYPE *instantiate = (fmi2InstantiateTYPE *)symbol(lib, "fmi2Instantiate");
    fmi2SetupExperimentTYPE *setup = (fmi2SetupExperimentTYPE *)symbol(lib, "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter_init = (fmi2EnterInitializationModeTYPE *)symbol(lib, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *exit_init = (fmi2ExitInitializationModeTYPE *)symbol(lib, "fmi2ExitInitializationMode");
    fmi2SetRealTYPE *set_real = (fmi2SetRealTYPE *)symbol(lib, "fmi2SetReal");
    fmi2SetIntegerTYPE *set_integer = (fmi2SetIntegerTYPE *)symbol(lib, "fmi2SetInteger");
    fmi2SetBooleanTYPE *set_boolean = (fmi2SetBooleanTYPE *)symbol(lib, "fmi2SetBoolean");
    fmi2SetStringTYPE *set_string = (fmi2SetStringTYPE *)symbol(lib, "fmi2SetString");
    fmi2GetRealTYPE *get_real = (fmi2GetRealTYPE *)symbol(lib, "fmi2GetReal");
    fmi2DoStepTYPE *do_step = (fmi2DoStepTYPE *)symbol(lib, "fmi2DoStep");
    fmi2TerminateTYPE *terminate = (fmi2TerminateTYPE *)symbol(lib, "fmi2Terminate");
    fmi2FreeInstanceTYPE *free_instance = (fmi2FreeInstanceTYPE *)symbol(lib, "fmi2FreeInstance");
    fmi2ResetTYPE *reset = (fmi2ResetTYPE *)symbol(lib, "fmi2Reset");

    const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    /* "file://" + the absolute path of DIR/resources. Not percent-encoded as RFC 3986 would have it:
     * pythonfmu 0.7.0 strips "file://" and uses the rest verbatim, and with a path it cannot find
     * (an encoded space, say) the host crashes in fmi2Instantiate. NULL when the FMU has no
     * resources folder (the native FMUs need none). */
    char *uri = resources_path(a.fmu_dir, "file://", "");
    fmi2Component c = instantiate(a.model, fmi2CoSimulation, a.guid, uri, &callbacks, fmi2False,
                                  a.logging_on ? fmi2True : fmi2False);
    if (!c)
        fail("fmi2Instantiate failed", uri);

    for (long run = 1; run <= a.runs; run++) {
        if (run > 1)
            check(reset(c), "fmi2Reset", 0.0);
        int print = run == a.runs;
        check(setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "fmi2SetupExperiment", 0.0);
        check(enter_init(c), "fmi2EnterInitializationMode", 0.0);
        for (int i = 0; i < a.n_settings; i++) {
            const Setting s = parse_setting(a.settings[i]);
            if (s.type == 's') {
                check(set_string(c, &s.vr, 1, &s.text), "fmi2SetString", 0.0);
            } else if (s.type == 'r') {
                check(set_real(c, &s.vr, 1, &s.real), "fmi2SetReal", 0.0);
            } else if (s.type == 'i') {
                fmi2Integer i32 = (fmi2Integer)s.integer;
                check(set_integer(c, &s.vr, 1, &i32), "fmi2SetInteger", 0.0);
            } else {
                fmi2Boolean boolean = s.integer == 1;
                check(set_boolean(c, &s.vr, 1, &boolean), "fmi2SetBoolean", 0.0);
            }
        }
        check(exit_init(c), "fmi2ExitInitializationMode", 0.0);

        fmi2Real values[MAX_VARS], t = 0.0;
        for (long k = 0;; k++) {
            check(get_real(c, a.out_vrs, a.n_out, values), "fmi2GetReal", t);
            if (print) {
                printf("%.17g", t);
                for (size_t i = 0; i < a.n_out; i++)
                    printf(",%.17g", values[i]);
                putchar('\n');
            }
            if (k == a.n_steps)
                break;
            fmi2Real next = (k + 1) * a.step;
            check(do_step(c, t, next - t, fmi2True), "fmi2DoStep", t);
            t = next;
        }

        check(terminate(c), "fmi2Terminate", t);
    }
    free_instance(c);
    free(uri);
    if (close_library(lib))
        fail("dlclose failed", library_error());
    return fflush(stdout) == 0 ? 0 : 1;
}
