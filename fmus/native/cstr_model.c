/* The CSTR closed-loop equations in C: see cstr_model.h. Each function mirrors the function of
 * the same name in fmus/components/equations.py, operation for operation; Python's math, with the
 * exceptions it raises, is pycompat.h's (py_exp, py_div, py_ceil, ...). */
#include "cstr_model.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int max_int(int a, int b)
{
    return a > b ? a : b;
}

double cstr_arrhenius(double x2, double gamma, int *err)
{
    return py_exp(py_div(gamma * x2, gamma + x2, err), err);
}

double cstr_reaction(double x1, double x2, double Da, double gamma, int *err)
{
    return Da * (1.0 - x1) * py_exp(py_div(gamma * x2, gamma + x2, err), err);
}

void cstr_plant_rhs(double x1, double x2, double u, double d, double Da, double b, double gamma,
                    double out[2], int *err)
{
    double r = Da * (1.0 - x1) * py_exp(py_div(gamma * x2, gamma + x2, err), err);
    out[0] = -x1 + r;
    out[1] = -x2 - b * r + u + d;
}

void cstr_observer_gains(double epsilon, double L1, double L2, int scaling, double out[2], int *err)
{
    if (scaling == 1) {
        out[0] = py_div(L1, epsilon * epsilon, err);
        out[1] = py_div(L2, epsilon, err);
        return;
    }
    out[0] = py_div(L1, epsilon, err);
    out[1] = py_div(L2, epsilon, err);
}

void cstr_observer_rhs(double xh1, double xh2, double y, double u, double Da, double b, double gamma,
                       double l1, double l2, double out[2], int *err)
{
    double r = Da * (1.0 - xh1) * py_exp(py_div(gamma * xh2, gamma + xh2, err), err);
    double innovation = y - xh2;
    out[0] = -xh1 + r + l1 * innovation;
    out[1] = -xh2 - b * r + u + l2 * innovation;
}

double cstr_fl_control(double xh1, double xh2, double yr, double dyr, double Da, double b, double gamma,
                       double k_e, double u_min, double u_max, double sigmahat, int *err)
{
    double u = xh2 + b * Da * (1.0 - xh1) * py_exp(py_div(gamma * xh2, gamma + xh2, err), err) + dyr
               - k_e * (xh2 - yr) - sigmahat;
    double low = u_min > u ? u_min : u; /* Python's max(u, u_min), then min(., u_max) */
    return u_max < low ? u_max : low;
}

void cstr_reference(double t, double offset, double amplitude, double omega, const double *steps,
                    size_t n_steps, double out[2], int *err)
{
    double base = offset;
    for (size_t k = 0; k < n_steps; k++) {
        if (t >= steps[2 * k])
            base = steps[2 * k + 1];
        else
            break;
    }
    out[0] = base + amplitude * py_trig(sin, omega * t, err);
    out[1] = amplitude * omega * py_trig(cos, omega * t, err);
}

double cstr_disturbance(double t, double amplitude, double omega, int *err)
{
    return amplitude * py_trig(sin, omega * t, err);
}

void cstr_rk4_plant(double x1, double x2, double u, double d, double Da, double b, double gamma,
                    double h, int n, double out[2], int *err)
{
    double dt = py_div(h, (double)n, err);
    double half = 0.5 * dt, sixth = dt / 6.0, k1[2], k2[2], k3[2], k4[2];
    for (int i = 0; i < n; i++) {
        cstr_plant_rhs(x1, x2, u, d, Da, b, gamma, k1, err);
        cstr_plant_rhs(x1 + half * k1[0], x2 + half * k1[1], u, d, Da, b, gamma, k2, err);
        cstr_plant_rhs(x1 + half * k2[0], x2 + half * k2[1], u, d, Da, b, gamma, k3, err);
        cstr_plant_rhs(x1 + dt * k3[0], x2 + dt * k3[1], u, d, Da, b, gamma, k4, err);
        x1 += sixth * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]);
        x2 += sixth * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]);
        if (*err)
            break;
    }
    out[0] = x1;
    out[1] = x2;
}

void cstr_rk4_observer(double xh1, double xh2, double y, double u, double Da, double b, double gamma,
                       double l1, double l2, double h, int n, double out[2], int *err)
{
    double dt = py_div(h, (double)n, err);
    double half = 0.5 * dt, sixth = dt / 6.0, k1[2], k2[2], k3[2], k4[2];
    for (int i = 0; i < n; i++) {
        cstr_observer_rhs(xh1, xh2, y, u, Da, b, gamma, l1, l2, k1, err);
        cstr_observer_rhs(xh1 + half * k1[0], xh2 + half * k1[1], y, u, Da, b, gamma, l1, l2, k2, err);
        cstr_observer_rhs(xh1 + half * k2[0], xh2 + half * k2[1], y, u, Da, b, gamma, l1, l2, k3, err);
        cstr_observer_rhs(xh1 + dt * k3[0], xh2 + dt * k3[1], y, u, Da, b, gamma, l1, l2, k4, err);
        xh1 += sixth * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]);
        xh2 += sixth * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]);
        if (*err)
            break;
    }
    out[0] = xh1;
    out[1] = xh2;
}

void cstr_extended_observer_gains(double epsilon, double L1, double L2, double L3, int scaling, double out[3],
                                  int *err)
{
    cstr_observer_gains(epsilon, L1, L2, scaling, out, err);
    out[2] = scaling == 1 ? py_div(L3, epsilon * epsilon, err) : py_div(L3, epsilon, err);
}

void cstr_extended_observer_rhs(double xh1, double xh2, double sh, double y, double u, double Da, double b,
                                double gamma, double l1, double l2, double l3, double out[3], int *err)
{
    double r = Da * (1.0 - xh1) * py_exp(py_div(gamma * xh2, gamma + xh2, err), err);
    double innovation = y - xh2;
    out[0] = -xh1 + r + l1 * innovation;
    out[1] = -xh2 - b * r + u + sh + l2 * innovation;
    out[2] = l3 * innovation;
}

void cstr_rk4_extended_observer(double xh1, double xh2, double sh, double y, double u, double Da, double b,
                                double gamma, double l1, double l2, double l3, double h, int n, double out[3],
                                int *err)
{
    double dt = py_div(h, (double)n, err);
    double half = 0.5 * dt, sixth = dt / 6.0, k1[3], k2[3], k3[3], k4[3];
    for (int i = 0; i < n; i++) {
        cstr_extended_observer_rhs(xh1, xh2, sh, y, u, Da, b, gamma, l1, l2, l3, k1, err);
        cstr_extended_observer_rhs(xh1 + half * k1[0], xh2 + half * k1[1], sh + half * k1[2], y, u, Da, b, gamma,
                                   l1, l2, l3, k2, err);
        cstr_extended_observer_rhs(xh1 + half * k2[0], xh2 + half * k2[1], sh + half * k2[2], y, u, Da, b, gamma,
                                   l1, l2, l3, k3, err);
        cstr_extended_observer_rhs(xh1 + dt * k3[0], xh2 + dt * k3[1], sh + dt * k3[2], y, u, Da, b, gamma, l1, l2,
                                   l3, k4, err);
        xh1 += sixth * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]);
        xh2 += sixth * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]);
        sh += sixth * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]);
        if (*err)
            break;
    }
    out[0] = xh1;
    out[1] = xh2;
    out[2] = sh;
}

int cstr_extended_observer_substeps(double h, double l1, double l2, double l3, int nsub, int *err)
{
    if (nsub > 0)
        return nsub;
    double real = fabs(l2) + 1.0, complex = sqrt(fabs(l3));
    double stiffness = (complex > real ? complex : real) + sqrt(fabs(l1)); /* Python's max(real, complex) */
    return max_int(1, py_ceil(h * stiffness / CSTR_RK4_STEP_LIMIT, err));
}

int cstr_observer_substeps(double h, double l1, double l2, int nsub, int *err)
{
    if (nsub > 0)
        return nsub;
    double stiffness = fabs(l2) + 1.0 + sqrt(fabs(l1));
    return max_int(1, py_ceil(h * stiffness / CSTR_RK4_STEP_LIMIT, err));
}

void cstr_phi_functions(double x, double out[4], int *err)
{
    if (fabs(x) < 0.5) {
        double p1 = 0.0, p2 = 0.0, p3 = 0.0, term = 1.0;
        for (int j = 0; j < 20; j++) {
            p1 += term / (double)(j + 1);
            p2 += term / (double)((j + 1) * (j + 2));
            p3 += term / (double)((j + 1) * (j + 2) * (j + 3));
            term *= x / (double)(j + 1);
        }
        out[0] = py_exp(x, err);
        out[1] = p1;
        out[2] = p2;
        out[3] = p3;
        return;
    }
    double p1 = py_div(py_expm1(x, err), x, err);
    double p2 = py_div(p1 - 1.0, x, err);
    out[0] = py_exp(x, err);
    out[1] = p1;
    out[2] = p2;
    out[3] = py_div(p2 - 0.5, x, err);
}

/* f(M) for M = [[p, q], [0, s]] given f(p) and f(s): (m11, m12, m22). */
static void triangular(double fp, double fs, double p, double q, double s, double *out, int *err)
{
    out[0] = fp;
    out[1] = py_div(q * (fp - fs), p - s, err);
    out[2] = fs;
}

void cstr_etd_coefficients(double l1, double l2, double dt, double out[18], int *err)
{
    static const double combinations[3][3] = {{1.0, -3.0, 4.0}, {0.0, 1.0, -2.0}, {0.0, -1.0, 4.0}};
    double taus[2] = {0.5 * dt, dt}, fp[4] = {0}, fs[4] = {0}, p = 0.0, q = 0.0, s = 0.0;
    int k = 0;
    for (int i = 0; i < 2; i++) {
        double tau = taus[i];
        p = -tau;
        q = -l1 * tau;
        s = -(1.0 + l2) * tau;
        cstr_phi_functions(p, fp, err);
        cstr_phi_functions(s, fs, err);
        triangular(fp[0], fs[0], p, q, s, out + 3 * k++, err);
        if (tau != dt)
            triangular(tau * fp[1], tau * fs[1], p, q, s, out + 3 * k++, err);
    }
    for (int c = 0; c < 3; c++) {
        double sum_p = 0.0, sum_s = 0.0; /* Python's sum() starts from 0 */
        for (int j = 0; j < 3; j++) {
            sum_p = sum_p + combinations[c][j] * fp[j + 1];
            sum_s = sum_s + combinations[c][j] * fs[j + 1];
        }
        triangular(dt * sum_p, dt * sum_s, p, q, s, out + 3 * k++, err);
    }
}

int cstr_observer_plan(double h, double l1, double l2, int nsub, int *etd, double coefficients[18], int *err)
{
    *etd = 0;
    if (nsub > 0)
        return nsub;
    int n = cstr_observer_substeps(h, l1, l2, 0, err);
    if (n > 1) {
        int by_length = py_ceil(h / CSTR_ETD_STEP, err); /* in Python's order: the first error counts */
        int by_coupling = py_ceil(h * (1.0 + sqrt(fabs(l1))) / CSTR_RK4_STEP_LIMIT, err);
        int m = max_int(max_int(1, by_length), by_coupling);
        if (l2 * h / m >= 1.0) {
            cstr_etd_coefficients(l1, l2, h / m, coefficients, err);
            *etd = 1;
            return m;
        }
    }
    return n;
}

void cstr_etdrk4_observer(double xh1, double xh2, double y, double u, double Da, double b, double gamma,
                          double l1, double l2, const double co[18], int n, double out[2], int *err)
{
    double e1 = co[0], e2 = co[1], e3 = co[2], q1 = co[3], q2 = co[4], q3 = co[5];
    double E1 = co[6], E2 = co[7], E3 = co[8], a1 = co[9], a2 = co[10], a3 = co[11];
    double b1 = co[12], b2 = co[13], b3 = co[14], c1 = co[15], c2 = co[16], c3 = co[17];
    double c_1 = l1 * y, c_2 = u + l2 * y;
    for (int i = 0; i < n; i++) {
        double r = cstr_reaction(xh1, xh2, Da, gamma, err);
        double nu1 = r + c_1, nu2 = c_2 - b * r;
        double s1 = e1 * xh1 + e2 * xh2, s2 = e3 * xh2;
        double a_1 = s1 + q1 * nu1 + q2 * nu2, a_2 = s2 + q3 * nu2;
        r = cstr_reaction(a_1, a_2, Da, gamma, err);
        double na1 = r + c_1, na2 = c_2 - b * r;
        double b_1 = s1 + q1 * na1 + q2 * na2, b_2 = s2 + q3 * na2;
        r = cstr_reaction(b_1, b_2, Da, gamma, err);
        double nb1 = r + c_1, nb2 = c_2 - b * r;
        double d1 = 2.0 * nb1 - nu1, d2 = 2.0 * nb2 - nu2;
        double c_a1 = e1 * a_1 + e2 * a_2 + q1 * d1 + q2 * d2, c_a2 = e3 * a_2 + q3 * d2;
        r = cstr_reaction(c_a1, c_a2, Da, gamma, err);
        double nc1 = r + c_1, nc2 = c_2 - b * r;
        double m1 = 2.0 * (na1 + nb1), m2 = 2.0 * (na2 + nb2);
        double next1 = E1 * xh1 + E2 * xh2 + a1 * nu1 + a2 * nu2 + b1 * m1 + b2 * m2 + c1 * nc1 + c2 * nc2;
        double next2 = E3 * xh2 + a3 * nu2 + b3 * m2 + c3 * nc2;
        xh1 = next1;
        xh2 = next2;
        if (*err)
            break;
    }
    (void)l2;
    out[0] = xh1;
    out[1] = xh2;
}

void cstr_advance_observer(double xh1, double xh2, double y, double u, double Da, double b, double gamma,
                           double l1, double l2, double h, int n, int etd, const double coefficients[18],
                           double out[2], int *err)
{
    if (!etd)
        cstr_rk4_observer(xh1, xh2, y, u, Da, b, gamma, l1, l2, h, n, out, err);
    else
        cstr_etdrk4_observer(xh1, xh2, y, u, Da, b, gamma, l1, l2, coefficients, n, out, err);
}

int cstr_pid_output(double e, double integral, double e_filtered, double Kp, double Ki, double Kd, double Tf,
                    double u_min, double u_max, double *u, int *err)
{
    double derivative = Tf > 0.0 ? py_div(e - e_filtered, Tf, err) : 0.0;
    double v = Kp * e + Ki * integral + Kd * derivative;
    if (v > u_max) {
        *u = u_max;
        return 1;
    }
    if (v < u_min) {
        *u = u_min;
        return -1;
    }
    *u = v;
    return 0;
}

void cstr_pid_advance(double e, double integral, double e_filtered, int saturation, double Ki, double Tf,
                      double h, int anti_windup, double out[2], int *err)
{
    if (!(anti_windup && (double)saturation * Ki * e > 0.0))
        integral += e * h;
    if (Tf > 0.0)
        e_filtered += (e - e_filtered) * (1.0 - py_exp(py_div(-h, Tf, err), err));
    else
        e_filtered = e;
    out[0] = integral;
    out[1] = e_filtered;
}

/* --- the step schedule ------------------------------------------------------------------ */

size_t cstr_count_steps(const char *text)
{
    size_t n = 1;
    for (; *text; text++)
        n += *text == ',' || *text == ';';
    return n;
}

static int compare_steps(const void *a, const void *b)
{
    const double *x = a, *y = b;
    if (x[0] != y[0])
        return x[0] < y[0] ? -1 : 1;
    return x[1] < y[1] ? -1 : x[1] > y[1];
}

long cstr_parse_steps(const char *text, double *steps, char *message, size_t size)
{
    long count = 0;
    const char *item = text;
    for (;;) {
        const char *end = item + strcspn(item, ",;");
        const char *a = item, *b = end;
        while (a < b && py_isspace(*a))
            a++;
        while (b > a && py_isspace(b[-1]))
            b--;
        if (a < b) {
            const char *colon = memchr(a, ':', (size_t)(b - a));
            const char *problem = NULL;
            double time = 0.0, value = 0.0;
            if (!colon || memchr(colon + 1, ':', (size_t)(b - colon - 1)))
                problem = "is not 'time:value'";
            else if (!py_float(a, (size_t)(colon - a), &time) || !py_float(colon + 1, (size_t)(b - colon - 1), &value))
                problem = "is not 'time:value' with numbers";
            else if (!isfinite(time) || !isfinite(value))
                problem = "is not finite";
            if (problem) {
                size_t len = (size_t)(b - a);
                char *copy = malloc(len + 1), quoted[1024];
                if (!copy) {
                    snprintf(message, size, "out of memory");
                    return -1;
                }
                memcpy(copy, a, len);
                copy[len] = '\0';
                py_repr_str(copy, quoted, sizeof quoted);
                free(copy);
                snprintf(message, size, "step entry %s %s", quoted, problem);
                return -1;
            }
            steps[2 * count] = time;
            steps[2 * count + 1] = value;
            count++;
        }
        if (!*end)
            break;
        item = end + 1;
    }
    qsort(steps, (size_t)count, 2 * sizeof(double), compare_steps);
    return count;
}
