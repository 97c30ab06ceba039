/* What the hostile hosts fmi2_hostile.c and fmi3_hostile.c share, over host_common.h: their
 * command line, loading an FMU's library, the last message the FMU logged and one line per case.
 * Each host defines HOST_NAME, FMI_PREFIX and BINARY as for host_common.h before including it.
 *
 * usage: HOST FMU_DIR MODEL_IDENTIFIER GUID OUTPUT_VR INPUT_VR FIXED_VR FIXED_TYPE OTHER_DIR OTHER_MODEL OTHER_GUID
 *
 *   OUTPUT_VR, INPUT_VR  a Real (3.0: Float64) output and input of the FMU (INPUT_VR "-": it has none)
 *   FIXED_VR FIXED_TYPE  a parameter of variability fixed and its type, r, i, b or s ("- -": none)
 *   OTHER_DIR ...        another FMU of the same FMI version, whose serialized state the FMU must refuse
 *
 * One line per case to stdout: the case, the status the call returned (for an instantiation "NULL"
 * or "instance") and the last message the FMU logged during the call ("-" for none), separated by
 * tabs. Exit status 0 once every case ran, 1 when a call the host needs fails, 2 on bad usage. */
#ifndef HOSTILE_COMMON_H
#define HOSTILE_COMMON_H

#define USAGE "FMU_DIR MODEL_IDENTIFIER GUID OUTPUT_VR INPUT_VR FIXED_VR FIXED_TYPE OTHER_DIR OTHER_MODEL OTHER_GUID"
#include "host_common.h"

/* The command line, parsed. */
typedef struct {
    const char *fmu_dir, *model, *guid;
    unsigned output, input, fixed;
    int has_input, has_fixed;
    char fixed_type;
    const char *other_dir, *other_model, *other_guid;
} Hostile;

/* 0 for "-", else 1 and the value reference in *vr. */
static int optional_vr(const char *text, unsigned *vr)
{
    char *end;
    if (strcmp(text, "-") == 0)
        return 0;
    *vr = parse_vr(text, &end);
    if (*end)
        usage("a value reference must be a number or -");
    return 1;
}

static Hostile parse_hostile(int argc, char **argv)
{
    Hostile h = {0};
    char *end;
    if (argc != 11)
        usage("wrong number of arguments");
    h.fmu_dir = argv[1], h.model = argv[2], h.guid = argv[3];
    h.output = parse_vr(argv[4], &end);
    if (*end)
        usage("OUTPUT_VR must be a value reference");
    h.has_input = optional_vr(argv[5], &h.input);
    h.has_fixed = optional_vr(argv[6], &h.fixed);
    h.fixed_type = argv[7][0];
    if (h.has_fixed && (!h.fixed_type || !strchr("ribs", h.fixed_type) || argv[7][1]))
        usage("FIXED_TYPE must be r, i, b or s");
    h.other_dir = argv[8], h.other_model = argv[9], h.other_guid = argv[10];
    return h;
}

/* The FMU's library in dir (BINARY), or exit 1. */
static void *open_fmu(const char *dir, const char *model)
{
    char path[PATH_MAX];
    snprintf(path, sizeof path, BINARY, dir, model);
    void *lib = open_library(path);
    if (!lib)
        fail("cannot load the FMU's library", library_error());
    return lib;
}

/* The last message the FMU logged; each host's logger writes it. */
static char last_message[4096];

static void start_case(void)
{
    last_message[0] = '\0';
}

/* The case's line: its name, the status (as text) and the message logged since start_case. */
static void report(const char *name, const char *status)
{
    for (char *c = last_message; *c; c++)
        if (*c == '\t' || *c == '\n')
            *c = ' ';
    printf("%s\t%s\t%s\n", name, status, last_message[0] ? last_message : "-");
    fflush(stdout);
}

static void report_status(const char *name, int status)
{
    char text[16];
    snprintf(text, sizeof text, "%d", status);
    report(name, text);
}

/* A call as a case: its status. */
#define CASE(name, call)                     \
    do {                                     \
        start_case();                        \
        report_status(name, (int)(call));    \
    } while (0)

/* An instantiation as a case: "instance" or "NULL", the instance (or NULL) in `instance`. */
#define INSTANCE_CASE(name, instance, call)                 \
    do {                                                    \
        start_case();                                       \
        instance = (call);                                  \
        report(name, instance ? "instance" : "NULL");       \
    } while (0)

#endif
