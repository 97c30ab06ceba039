/* CSTRPlant: the nonlinear dimensionless CSTR (paper eqs. 4-5), RK4 with nsub substeps, y = x2
 * plus seeded sensor noise; mirrors CSTRPlant in fmus/components/slaves.py. */
#include <stdio.h>

#include "config.h"
#include "cosim.h"
#include "cstr_model.h"
#include "pycompat.h"

typedef struct {
    py_random noise; /* random.Random(noise_seed) */
} Model;

MODEL_DEFINITIONS

int model_validate(Instance *inst, char *message, size_t size)
{
    char text[64];
    if (R(gamma) <= 0.0) {
        py_repr_float(R(gamma), text, sizeof text);
        snprintf(message, size, "parameter gamma = %s must be > 0", text);
        return 1;
    }
    return 0;
}

/* The sensor: x2 plus Gaussian noise drawn once per communication point. */
static double measure(Instance *inst, double x2)
{
    Model *model = inst->model;
    return R(noise_std) > 0.0 ? x2 + R(noise_std) * py_random_gauss(&model->noise) : x2;
}

int model_initialize(Instance *inst, double start_time, char *message, size_t size)
{
    Model *model = inst->model;
    (void)start_time, (void)message, (void)size;
    R(x1) = R(x1_0);
    R(x2) = R(x2_0);
    py_random_seed(&model->noise, I(noise_seed));
    R(y) = measure(inst, R(x2));
    return 0;
}

void model_update_outputs(Instance *inst)
{
    (void)inst;
}

int model_advance(Instance *inst, double t, double h, char *message, size_t size)
{
    static const char *const names[] = {"x1", "x2"};
    double x[2];
    int err = PY_OK;
    (void)t;
    cstr_rk4_plant(R(x1), R(x2), R(u), R(d), R(Da), R(b), R(gamma), h, I(nsub), x, &err);
    if (err) {
        snprintf(message, size, "%s: %s", py_error_type(err), py_error_text(err));
        return 1;
    }
    if (cosim_non_finite(names, x, 2, message, size))
        return 1;
    R(x1) = x[0];
    R(x2) = x[1];
    R(y) = measure(inst, x[1]);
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
