/* Signals: the reference yr(t) with its analytic derivative and step schedule, and the
 * disturbance d(t); mirrors Signals in fmus/components/slaves.py. */
#include <stdio.h>

#include "config.h"
#include "cosim.h"
#include "cstr_model.h"
#include "pycompat.h"

typedef struct {
    double *steps; /* (time, level) pairs, sorted */
    size_t n_steps;
} Model;

MODEL_DEFINITIONS

int model_validate(Instance *inst, char *message, size_t size)
{
    Model *model = inst->model;
    char reason[MESSAGE_SIZE];
    double *steps = cosim_allocate(inst, 2 * cstr_count_steps(S(yr_steps)), sizeof(double));
    if (!steps) {
        snprintf(message, size, "parameter yr_steps: out of memory");
        return 1;
    }
    long n = cstr_parse_steps(S(yr_steps), steps, reason, sizeof reason);
    if (n < 0) {
        cosim_free(inst, steps);
        snprintf(message, size, "parameter yr_steps: %s", reason);
        return 1;
    }
    cosim_free(inst, model->steps);
    model->steps = steps;
    model->n_steps = (size_t)n;
    return 0;
}

static int evaluate(Instance *inst, double t, char *message, size_t size)
{
    Model *model = inst->model;
    double reference[2];
    int err = PY_OK;
    cstr_reference(t, R(yr_offset), R(yr_amplitude), R(yr_omega), model->steps, model->n_steps, reference, &err);
    if (!err) {
        R(yr) = reference[0];
        R(dyr) = reference[1];
        double d = cstr_disturbance(t, R(d_amplitude), R(d_omega), &err);
        if (!err)
            R(d) = d;
    }
    if (err)
        snprintf(message, size, "%s: %s", py_error_type(err), py_error_text(err));
    return err != PY_OK;
}

int model_initialize(Instance *inst, double start_time, char *message, size_t size)
{
    return evaluate(inst, start_time, message, size);
}

void model_update_outputs(Instance *inst)
{
    (void)inst;
}

int model_advance(Instance *inst, double t, double h, char *message, size_t size)
{
    return evaluate(inst, t + h, message, size);
}

void model_release(Instance *inst)
{
    Model *model = inst->model;
    if (model) {
        cosim_free(inst, model->steps);
        model->steps = NULL;
        model->n_steps = 0;
    }
}

void model_restored(Instance *inst)
{
    Model *model = inst->model;
    char message[MESSAGE_SIZE];
    model->steps = NULL; /* the saved instance's */
    model->n_steps = 0;
    if (!inst->params_changed && !inst->problem) /* else the next check parses yr_steps anyway */
        model_validate(inst, message, sizeof message);
}
