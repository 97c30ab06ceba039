/* What the native FMUs borrow from CPython, bit for bit, so that their values and their messages
 * are the pythonfmu FMUs' (fmus/components/slaves.py and equations.py run in CPython): the
 * exceptions Python raises, by type and text; Python's math with those exceptions (math.exp,
 * math.expm1, math.sin and cos, float division, math.ceil); float() of a str; repr() of a float
 * and of a str; random.Random(seed) and its gauss(). Nothing here knows the CSTR: the equations
 * are cstr_model.c's. tests/test_native.py pins each to CPython on random inputs.
 *
 * Where Python raises, a function records the first error in *err (sticky: later errors keep the
 * first) and goes on with a harmless value; the caller then discards the result, as the
 * exception would. */
#ifndef PYCOMPAT_H
#define PYCOMPAT_H

#include <limits.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>

/* Python exceptions, by the message Python gives them (py_error_text). */
enum py_error {
    PY_OK = 0,
    PY_RANGE,          /* OverflowError: math range error */
    PY_DOMAIN,         /* ValueError: math domain error */
    PY_ZERO_DIVISION,  /* ZeroDivisionError: float division by zero */
    PY_CEIL_INF,       /* OverflowError: cannot convert float infinity to integer */
    PY_CEIL_NAN,       /* ValueError: cannot convert float NaN to integer */
    PY_TOO_MANY        /* OverflowError: more substeps than a C int holds (Python would loop for ever) */
};

/* The Python exception's type and text: "OverflowError", "math range error". */
const char *py_error_type(int err);
const char *py_error_text(int err);

/* --- Python's math, raising as Python does (inline: the equations call them in every step) --- */

static inline void py_fail(int *err, int code)
{
    if (*err == PY_OK)
        *err = code;
}

/* Python's math functions: an infinite result of a finite argument overflows, a NaN of a
 * non-NaN argument is a domain error. */
static inline double py_checked(double r, double x, int *err)
{
    if (isnan(r) && !isnan(x))
        py_fail(err, PY_DOMAIN);
    else if (isinf(r) && isfinite(x))
        py_fail(err, PY_RANGE);
    return r;
}

static inline double py_exp(double x, int *err)
{
    return py_checked(exp(x), x, err);
}

static inline double py_expm1(double x, int *err)
{
    return py_checked(expm1(x), x, err);
}

static inline double py_trig(double (*f)(double), double x, int *err)
{
    double r = f(x);
    if ((isnan(r) && !isnan(x)) || (isinf(r) && isfinite(x)))
        py_fail(err, PY_DOMAIN);
    return r;
}

/* a / b, as Python: dividing by zero raises. */
static inline double py_div(double a, double b, int *err)
{
    if (b == 0.0) {
        py_fail(err, PY_ZERO_DIVISION);
        return 0.0;
    }
    return a / b;
}

/* math.ceil(x) where the result only ever enters max(1, ...): values below 1 come back as 0. */
static inline int py_ceil(double x, int *err)
{
    if (isnan(x)) {
        py_fail(err, PY_CEIL_NAN);
        return 1;
    }
    if (isinf(x)) {
        py_fail(err, x > 0 ? PY_CEIL_INF : PY_OK);
        return x > 0 ? 1 : 0;
    }
    double c = ceil(x);
    if (c > (double)INT_MAX) {
        py_fail(err, PY_TOO_MANY);
        return 1;
    }
    return c < 1.0 ? 0 : (int)c;
}

/* --- str and float ---------------------------------------------------------------------- */

/* str.isspace() of an ASCII character: what str.strip() and float() strip. */
int py_isspace(char c);
/* float(text[0:n]) as Python parses a str into *value; 0 if Python raises ValueError. */
int py_float(const char *text, size_t n, double *value);
/* repr() of a float and of a str, into out[size]. */
void py_repr_float(double value, char *out, size_t size);
void py_repr_str(const char *text, char *out, size_t size);

/* --- random.Random(seed).gauss(0.0, 1.0): MT19937 seeded as CPython seeds an int --------- */

typedef struct {
    uint32_t mt[624];
    int index;
    int has_next;
    double next;
} py_random;

void py_random_seed(py_random *random, long long seed);
double py_random_random(py_random *random);
double py_random_gauss(py_random *random);

#endif
