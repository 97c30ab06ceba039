/* The FMI 2.0 co-simulation layer shared by the six native FMUs, and what each model file
 * provides to it. The layer mirrors fmus/components/slaves.py's CstrComponent: the same life
 * cycle, the same checks and the same messages; each model file mirrors its slave class.
 * No global state: everything lives in the Instance that fmi2Instantiate allocates. */
#ifndef CSTR_COSIM_H
#define CSTR_COSIM_H

#include <stddef.h>

#include "fmi2Functions.h"

typedef enum { TYPE_REAL, TYPE_INTEGER, TYPE_BOOLEAN, TYPE_STRING } VariableType;
typedef enum { CAUSALITY_PARAMETER, CAUSALITY_INPUT, CAUSALITY_OUTPUT } Causality;

/* One declared variable; its value reference is its position in MODEL_VARIABLES. Integer and
 * Boolean start values are held in `start` too. */
typedef struct {
    const char *name;
    VariableType type;
    Causality causality;
    double start;
    const char *string_start;
    double min, max;   /* the declared range (-INFINITY, INFINITY when none) */
    const char *range; /* as the pythonfmu slave writes it, e.g. "[0, inf)"; NULL when none */
    int fixed;         /* a parameter of variability fixed: not settable once initialized */
} Variable;

typedef enum { STATE_INSTANTIATED, STATE_INITIALIZATION_MODE, STATE_STEP_COMPLETE, STATE_TERMINATED } State;

#define MESSAGE_SIZE 1024

typedef struct {
    fmi2CallbackFunctions callbacks;
    char *name;
    State state;
    double start_time;
    double time;     /* the communication point the next fmi2DoStep must start from */
    double *real;    /* by value reference; unused for other types */
    int *integer;    /* Integer and Boolean values */
    char **string;
    char *problem;   /* why this instance refuses to step, once it does */
    unsigned long errors_logged; /* fmi2ExitInitializationMode logs one when it refuses */
    int params_changed, running, initializing;
    void *model;     /* the model file's own state, MODEL_STATE_SIZE bytes */
} Instance;

/* --- provided by each model file (generated config.h declares the variables) ---------------- */
extern const char MODEL_NAME[];
extern const char MODEL_GUID[]; /* modelDescription.xml's guid (generated guid.h) */
extern const Variable MODEL_VARIABLES[];
extern const size_t MODEL_N_VARIABLES;
extern const size_t MODEL_STATE_SIZE;
/* A message naming the first invalid parameter (return 1), or 0. */
int model_validate(Instance *inst, char *message, size_t size);
/* States and outputs at the start time; 1 and a message if that raised in Python. */
int model_initialize(Instance *inst, double start_time, char *message, size_t size);
/* Outputs that feed straight through from the inputs. */
void model_update_outputs(Instance *inst);
/* Advance from t to t + h; 1 and a failure message, or 0. */
int model_advance(Instance *inst, double t, double h, char *message, size_t size);
/* Release what the model allocated (called before a reset and by fmi2FreeInstance). */
void model_release(Instance *inst);
/* The model struct was just copied in, byte for byte, from a saved FMU state: make the pointers
 * it holds its own again (derive them from the values), before anything releases them. */
void model_restored(Instance *inst);

/* What every model file defines the same way: its name, GUID and variables from config.h, the size of
 * its Model struct; and accessors of the values by variable name (R(gamma), I(nsub), S(scaling)). */
#define MODEL_DEFINITIONS                                                                       \
    const char MODEL_NAME[] = MODEL_IDENTIFIER;                                                 \
    const char MODEL_GUID[] = MODEL_GUID_TEXT;                                                  \
    const Variable MODEL_VARIABLES[] = MODEL_VARIABLE_TABLE;                                    \
    const size_t MODEL_N_VARIABLES = sizeof MODEL_VARIABLES / sizeof MODEL_VARIABLES[0];        \
    const size_t MODEL_STATE_SIZE = sizeof(Model);
#define R(name) inst->real[vr_##name]
#define I(name) inst->integer[vr_##name]
#define S(name) inst->string[vr_##name]

/* --- provided by the layer to the model files ------------------------------------------------ */
/* Record the first reason this instance cannot run, and log it at Error level. */
void cosim_reject(Instance *inst, const char *message);
void *cosim_allocate(Instance *inst, size_t count, size_t size);
void cosim_free(Instance *inst, void *memory);
/* "state x1 became non-finite (inf)" for the first non-finite of values, or 0. */
int cosim_non_finite(const char *const *names, const double *values, int n, char *message, size_t size);
/* "parameters u_min = 5.0 > u_max = 1.0" (return 1) when the actuator limits cross, else 0. */
int cosim_crossed_limits(double u_min, double u_max, char *message, size_t size);
/* The refusals both observers make (epsilon > 0, scaling paper or khalil, gamma > 0): 1 and the
 * message, or 0 and *scaling = 0 (paper) or 1 (khalil). */
int cosim_observer_problem(double epsilon, const char *scaling_name, double gamma, int *scaling, char *message,
                           size_t size);

#endif
