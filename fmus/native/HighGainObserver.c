/* HighGainObserver: the high-gain observer (paper eqs. 29-30) on the nominal model, RK4 or, when
 * stiff, ETDRK4 by the step plan; mirrors HighGainObserver in fmus/components/slaves.py. */
#include <stdio.h>
#include <string.h>

#include "config.h"
#include "cosim.h"
#include "cstr_model.h"
#include "pycompat.h"

typedef struct {
    double l1, l2;
    int planned;          /* a plan for step plan_step is held (the gains have not changed since) */
    double plan_step;
    int substeps, etd;
    double coefficients[18];
} Model;

MODEL_DEFINITIONS

int model_validate(Instance *inst, char *message, size_t size)
{
    Model *model = inst->model;
    int scaling;
    if (cosim_observer_problem(R(epsilon), S(scaling), R(gamma), &scaling, message, size))
        return 1;
    double gains[2];
    int err = PY_OK;
    cstr_observer_gains(R(epsilon), R(L1), R(L2), scaling, gains, &err);
    if (err) {
        snprintf(message, size, "%s: %s", py_error_type(err), py_error_text(err));
        return 1;
    }
    model->l1 = gains[0];
    model->l2 = gains[1];
    model->planned = 0; /* the gains changed: plan the next step anew */
    return 0;
}

int model_initialize(Instance *inst, double start_time, char *message, size_t size)
{
    (void)start_time, (void)message, (void)size;
    R(xhat1) = R(xhat1_0);
    R(xhat2) = R(xhat2_0);
    return 0;
}

void model_update_outputs(Instance *inst)
{
    (void)inst;
}

int model_advance(Instance *inst, double t, double h, char *message, size_t size)
{
    static const char *const names[] = {"xhat1", "xhat2"};
    Model *model = inst->model;
    int err = PY_OK;
    (void)t;
    if (!model->planned || h != model->plan_step) {
        int etd;
        double coefficients[18];
        int substeps = cstr_observer_plan(h, model->l1, model->l2, I(nsub), &etd, coefficients, &err);
        if (!err) {
            model->planned = 1;
            model->plan_step = h;
            model->substeps = substeps;
            model->etd = etd;
            memcpy(model->coefficients, coefficients, sizeof coefficients);
        }
    }
    double x[2] = {0.0, 0.0};
    if (!err)
        cstr_advance_observer(R(xhat1), R(xhat2), R(y), R(u), R(Da), R(b), R(gamma), model->l1, model->l2, h,
                              model->substeps, model->etd, model->coefficients, x, &err);
    if (err) {
        snprintf(message, size, "%s: %s", py_error_type(err), py_error_text(err));
        return 1;
    }
    if (cosim_non_finite(names, x, 2, message, size))
        return 1;
    R(xhat1) = x[0];
    R(xhat2) = x[1];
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
