/* ExtendedHighGainObserver: the high-gain observer plus sigmahat, the estimate of the lumped
 * uncertainty in the measured state's equation (Khalil and Praly 2014; docs/model.md), by RK4
 * with automatic substeps; mirrors ExtendedHighGainObserver in fmus/components/slaves.py. */
#include <stdio.h>

#include "config.h"
#include "cosim.h"
#include "cstr_model.h"
#include "pycompat.h"

typedef struct {
    double l1, l2, l3;
    int planned; /* substeps for step plan_step are counted (the gains have not changed since) */
    double plan_step;
    int substeps;
} Model;

MODEL_DEFINITIONS

int model_validate(Instance *inst, char *message, size_t size)
{
    Model *model = inst->model;
    int scaling;
    if (cosim_observer_problem(R(epsilon), S(scaling), R(gamma), &scaling, message, size))
        return 1;
    double gains[3];
    int err = PY_OK;
    cstr_extended_observer_gains(R(epsilon), R(L1), R(L2), R(L3), scaling, gains, &err);
    if (err) {
        snprintf(message, size, "%s: %s", py_error_type(err), py_error_text(err));
        return 1;
    }
    model->l1 = gains[0];
    model->l2 = gains[1];
    model->l3 = gains[2];
    model->planned = 0; /* the gains changed: count the substeps anew */
    return 0;
}

int model_initialize(Instance *inst, double start_time, char *message, size_t size)
{
    (void)start_time, (void)message, (void)size;
    R(xhat1) = R(xhat1_0);
    R(xhat2) = R(xhat2_0);
    R(sigmahat) = R(sigmahat_0);
    return 0;
}

void model_update_outputs(Instance *inst)
{
    (void)inst;
}

int model_advance(Instance *inst, double t, double h, char *message, size_t size)
{
    static const char *const names[] = {"xhat1", "xhat2", "sigmahat"};
    Model *model = inst->model;
    int err = PY_OK;
    (void)t;
    if (!model->planned || h != model->plan_step) {
        int substeps = cstr_extended_observer_substeps(h, model->l1, model->l2, model->l3, I(nsub), &err);
        if (!err) {
            model->planned = 1;
            model->plan_step = h;
            model->substeps = substeps;
        }
    }
    double x[3] = {0.0, 0.0, 0.0};
    if (!err)
        cstr_rk4_extended_observer(R(xhat1), R(xhat2), R(sigmahat), R(y), R(u), R(Da), R(b), R(gamma), model->l1,
                                   model->l2, model->l3, h, model->substeps, x, &err);
    if (err) {
        snprintf(message, size, "%s: %s", py_error_type(err), py_error_text(err));
        return 1;
    }
    if (cosim_non_finite(names, x, 3, message, size))
        return 1;
    R(xhat1) = x[0];
    R(xhat2) = x[1];
    R(sigmahat) = x[2];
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
