/* FLController: the feedback-linearizing tracking law on the estimates (paper eqs. 26-28), with
 * the extended observer's sigmahat cancelled; u feeds through; mirrors FLController in
 * fmus/components/slaves.py. */
#include <stdio.h>

#include "config.h"
#include "cosim.h"
#include "cstr_model.h"
#include "pycompat.h"

typedef struct {
    int unused;
} Model;

MODEL_DEFINITIONS

int model_validate(Instance *inst, char *message, size_t size)
{
    char a[64];
    if (cosim_crossed_limits(R(u_min), R(u_max), message, size))
        return 1;
    if (R(gamma) <= 0.0) {
        py_repr_float(R(gamma), a, sizeof a);
        snprintf(message, size, "parameter gamma = %s must be > 0", a);
        return 1;
    }
    return 0;
}

int model_initialize(Instance *inst, double start_time, char *message, size_t size)
{
    (void)inst, (void)start_time, (void)message, (void)size;
    return 0;
}

void model_update_outputs(Instance *inst)
{
    if (inst->problem)
        return;
    int err = PY_OK;
    double u = cstr_fl_control(R(xhat1), R(xhat2), R(yr), R(dyr), R(Da), R(b), R(gamma), R(k_e), R(u_min),
                               R(u_max), R(sigmahat), &err);
    if (err) {
        char message[MESSAGE_SIZE], a[64], b[64];
        py_repr_float(R(xhat1), a, sizeof a);
        py_repr_float(R(xhat2), b, sizeof b);
        snprintf(message, sizeof message, "control law failed at xhat = (%s, %s): %s", a, b, py_error_text(err));
        cosim_reject(inst, message);
        return;
    }
    R(u) = u;
}

int model_advance(Instance *inst, double t, double h, char *message, size_t size)
{
    (void)inst, (void)t, (void)h, (void)message, (void)size;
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
