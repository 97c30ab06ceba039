/* What the C hosts fmi2_host.c and fmi3_host.c share: loading the FMU's library, failing with a
 * message, and the command line (see fmi2_host.c for its usage). Each host defines HOST_NAME
 * ("fmi2_host"), FMI_PREFIX ("fmi2") and BINARY (the library's path from FMU_DIR and the model
 * identifier, by platform), and may define USAGE (a command line of its own), before including it. */
#ifndef HOST_COMMON_H
#define HOST_COMMON_H

#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#ifdef _WIN32
#include <windows.h>
static void *open_library(const char *path) { return (void *)LoadLibraryA(path); }
static const char *library_error(void) { return "LoadLibraryA failed"; }
static int close_library(void *lib) { return !FreeLibrary((HMODULE)lib); }
static void *library_symbol(void *lib, const char *name)
{
    FARPROC f = GetProcAddress((HMODULE)lib, name);
    void *p;
    memcpy(&p, &f, sizeof p);
    return p;
}
static char *absolute_path(const char *path, char *out) { return _fullpath(out, path, PATH_MAX); }
#else
#include <dlfcn.h>
static void *open_library(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static const char *library_error(void) { return dlerror(); }
static int close_library(void *lib) { return dlclose(lib); }
static void *library_symbol(void *lib, const char *name) { return dlsym(lib, name); }
static char *absolute_path(const char *path, char *out) { return realpath(path, out); }
#endif

#define MAX_VARS 64

/* "fmi2OK", "fmi3Error", ...: the status (the same numbers in both versions) as the host's FMI version names it. */
static const char *status_name(int s)
{
    static const char *names[] = {FMI_PREFIX "OK",    FMI_PREFIX "Warning", FMI_PREFIX "Discard",
                                  FMI_PREFIX "Error", FMI_PREFIX "Fatal",   FMI_PREFIX "Pending"};
    return (unsigned)s < sizeof names / sizeof names[0] ? names[s] : "unknown status";
}

static void fail(const char *what, const char *detail)
{
    fprintf(stderr, HOST_NAME ": %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
    exit(1);
}

#ifdef USAGE /* the host's own command line (the hostile hosts): the run hosts' parsing below is left out */
#define OWN_COMMAND_LINE
#else
#define USAGE "[-q] [-r RUNS] FMU_DIR MODEL_IDENTIFIER GUID STEP N_STEPS OUTPUT_VRS [[r|i|b|s]VR=VALUE ...]"
#endif

static void usage(const char *message)
{
    fprintf(stderr, HOST_NAME ": %s\nusage: " HOST_NAME " " USAGE "\n", message);
    exit(2);
}

static void *symbol(void *lib, const char *name)
{
    void *f = library_symbol(lib, name);
    if (!f)
        fail("dlsym failed", name);
    return f;
}

/* Fail unless an FMI call returned OK or Warning. */
static void check(int status, const char *call, double t)
{
    if (status != 0 && status != 1) {
        fprintf(stderr, HOST_NAME ": %s failed at t = %.17g with %s\n", call, t, status_name(status));
        exit(1);
    }
}

static unsigned parse_vr(const char *text, char **end)
{
    unsigned long vr = strtoul(text, end, 10);
    if (*end == text || vr > UINT_MAX)
        usage("bad value reference");
    return (unsigned)vr;
}

#ifndef OWN_COMMAND_LINE
/* The command line, parsed. */
typedef struct {
    long runs;
    int logging_on;
    const char *fmu_dir, *model, *guid;
    double step;
    long n_steps;
    unsigned out_vrs[MAX_VARS];
    size_t n_out;
    char **settings; /* the SET arguments */
    int n_settings;
} Arguments;

static Arguments parse_arguments(int argc, char **argv)
{
    Arguments a = {.runs = 1, .logging_on = 1};
    while (argc > 1 && argv[1][0] == '-') {
        int taken = 1;
        if (strcmp(argv[1], "-q") == 0) {
            a.logging_on = 0;
        } else if (argc > 2 && strcmp(argv[1], "-r") == 0) {
            char *last;
            a.runs = strtol(argv[2], &last, 10);
            if (*last || a.runs < 1)
                usage("RUNS must be an integer >= 1");
            taken = 2;
        } else {
            usage("unknown option");
        }
        argv[taken] = argv[0];
        argv += taken;
        argc -= taken;
    }
    if (argc < 7)
        usage("too few arguments");
    a.fmu_dir = argv[1], a.model = argv[2], a.guid = argv[3];
    char *end;
    a.step = strtod(argv[4], &end);
    if (*end || !(a.step > 0.0))
        usage("STEP must be a number > 0");
    a.n_steps = strtol(argv[5], &end, 10);
    if (*end || a.n_steps < 0)
        usage("N_STEPS must be an integer >= 0");
    for (const char *p = argv[6]; *p; p = *end ? end + 1 : end) {
        if (a.n_out == MAX_VARS)
            usage("too many outputs");
        a.out_vrs[a.n_out++] = parse_vr(p, &end);
        if (*end && *end != ',')
            usage("OUTPUT_VRS must be comma-separated value references");
    }
    a.settings = argv + 7;
    a.n_settings = argc - 7;
    return a;
}

/* One SET argument: [r|i|b|s]VR=VALUE, the value as text and, for r, i and b, as a number. */
typedef struct {
    char type;
    unsigned vr;
    const char *text;
    double real;
    long integer;
} Setting;

static Setting parse_setting(const char *argument)
{
    Setting s;
    char *end;
    s.type = argument[0] && strchr("ribs", argument[0]) ? argument[0] : 'r';
    s.vr = parse_vr(argument + (argument[0] == s.type), &end);
    if (*end != '=')
        usage("a start value must read [r|i|b|s]VR=VALUE");
    s.text = end + 1;
    s.real = 0.0;
    s.integer = 0;
    if (s.type == 'r') {
        s.real = strtod(s.text, &end);
        if (end == s.text || *end)
            usage("a Real start value must be a number");
    } else if (s.type != 's') {
        s.integer = strtol(s.text, &end, 10);
        if (end == s.text || *end || s.integer < INT_MIN || s.integer > INT_MAX
            || (s.type == 'b' && s.integer != 0 && s.integer != 1))
            usage("an Integer start value must be an int, a Boolean one 0 or 1");
    }
    return s;
}
#endif

/* prefix + the absolute path of DIR/resources + suffix, or NULL when the FMU has no resources folder. */
static char *resources_path(const char *fmu_dir, const char *prefix, const char *suffix)
{
    char path[PATH_MAX], resources[PATH_MAX + 16];
    struct stat info;
    snprintf(resources, sizeof resources, "%s/resources", fmu_dir);
    if (stat(resources, &info) != 0)
        return NULL;
    if (!absolute_path(resources, path))
        fail("cannot resolve", resources);
    char *text = malloc(strlen(prefix) + strlen(path) + strlen(suffix) + 1);
    if (!text)
        fail("out of memory", NULL);
    return strcat(strcat(strcpy(text, prefix), path), suffix);
}

#endif
