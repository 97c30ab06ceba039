/* PIDController: the PID baseline on the measured output, derivative filter Tf, conditional
 * integration; mirrors PIDController in fmus/components/slaves.py. */
#include <stdio.h>

#include "config.h"
#include "cosim.h"
#include "cstr_model.h"
#include "pycompat.h"

typedef struct {
    double integral, e_filtered;
    int saturation;
} Model;

MODEL_DEFINITIONS

int model_validate(Instance *inst, char *message, size_t size)
{
    return cosim_crossed_limits(R(u_min), R(u_max), message, size);
}

int model_initialize(Instance *inst, double start_time, char *message, size_t size)
{
    Model *model = inst->model;
    (void)start_time, (void)message, (void)size;
    model->integral = 0.0;
    model->e_filtered = R(yr) - R(y); /* no derivative kick at the start */
    return 0;
}

void model_update_outputs(Instance *inst)
{
    Model *model = inst->model;
    if (inst->problem)
        return;
    int err = PY_OK;
    model->saturation = cstr_pid_output(R(yr) - R(y), model->integral, model->e_filtered, R(Kp), R(Ki), R(Kd),
                                        R(Tf), R(u_min), R(u_max), &R(u), &err);
}

int model_advance(Instance *inst, double t, double h, char *message, size_t size)
{
    static const char *const names[] = {"integral"};
    Model *model = inst->model;
    double next[2];
    int err = PY_OK;
    (void)t;
    cstr_pid_advance(R(yr) - R(y), model->integral, model->e_filtered, model->saturation, R(Ki), R(Tf), h,
                     I(anti_windup), next, &err);
    if (err) {
        snprintf(message, size, "%s: %s", py_error_type(err), py_error_text(err));
        return 1;
    }
    model->integral = next[0];
    model->e_filtered = next[1];
    if (cosim_non_finite(names, next, 1, message, size))
        return 1;
    model_update_outputs(inst);
    return 0;
}

void model_release(Instance *inst)
{
    (void)inst;
}

void model_restored(Instance *inst)
{
    (void)inst; /* no pointers in the model */
}
