/* The CSTR closed-loop equations in C: a faithful translation of fmus/components/equations.py.
 *
 * Every function takes the same arguments as its Python twin and evaluates the same operations
 * in the same order, so that the results agree to the last bit on the same libm. Where Python
 * raises, the C function records the first such error in *err (a pycompat.h py_error, sticky)
 * and goes on with a harmless value; the caller then discards the result, as the exception would.
 * tests/test_native.py pins every function to the Python one on random inputs.
 */
#ifndef CSTR_MODEL_H
#define CSTR_MODEL_H

#include <stddef.h>

#include "pycompat.h"

#define CSTR_RK4_STEP_LIMIT 2.0
#define CSTR_ETD_STEP 0.02

double cstr_arrhenius(double x2, double gamma, int *err);
double cstr_reaction(double x1, double x2, double Da, double gamma, int *err);
void cstr_plant_rhs(double x1, double x2, double u, double d, double Da, double b, double gamma,
                    double out[2], int *err);
/* scaling: 0 = paper, 1 = khalil */
void cstr_observer_gains(double epsilon, double L1, double L2, int scaling, double out[2], int *err);
void cstr_observer_rhs(double xh1, double xh2, double y, double u, double Da, double b, double gamma,
                       double l1, double l2, double out[2], int *err);
double cstr_fl_control(double xh1, double xh2, double yr, double dyr, double Da, double b, double gamma,
                       double k_e, double u_min, double u_max, double sigmahat, int *err);
/* The extended high-gain observer: states (xhat1, xhat2, sigmahat), gains (l1, l2, l3). */
void cstr_extended_observer_gains(double epsilon, double L1, double L2, double L3, int scaling, double out[3],
                                  int *err);
void cstr_extended_observer_rhs(double xh1, double xh2, double sh, double y, double u, double Da, double b,
                                double gamma, double l1, double l2, double l3, double out[3], int *err);
void cstr_rk4_extended_observer(double xh1, double xh2, double sh, double y, double u, double Da, double b,
                                double gamma, double l1, double l2, double l3, double h, int n, double out[3],
                                int *err);
int cstr_extended_observer_substeps(double h, double l1, double l2, double l3, int nsub, int *err);
void cstr_reference(double t, double offset, double amplitude, double omega, const double *steps,
                    size_t n_steps, double out[2], int *err);
double cstr_disturbance(double t, double amplitude, double omega, int *err);
void cstr_rk4_plant(double x1, double x2, double u, double d, double Da, double b, double gamma,
                    double h, int n, double out[2], int *err);
void cstr_rk4_observer(double xh1, double xh2, double y, double u, double Da, double b, double gamma,
                       double l1, double l2, double h, int n, double out[2], int *err);
int cstr_observer_substeps(double h, double l1, double l2, int nsub, int *err);
void cstr_phi_functions(double x, double out[4], int *err);
/* coefficients: E2, Q2, E, F1, F2, F3, each (m11, m12, m22): 18 numbers */
void cstr_etd_coefficients(double l1, double l2, double dt, double out[18], int *err);
/* The observer's plan for a step h: returns the substeps; *etd is 1 when coefficients holds
 * ETDRK4 coefficients, 0 for RK4. */
int cstr_observer_plan(double h, double l1, double l2, int nsub, int *etd, double coefficients[18], int *err);
void cstr_etdrk4_observer(double xh1, double xh2, double y, double u, double Da, double b, double gamma,
                          double l1, double l2, const double coefficients[18], int n, double out[2], int *err);
void cstr_advance_observer(double xh1, double xh2, double y, double u, double Da, double b, double gamma,
                           double l1, double l2, double h, int n, int etd, const double coefficients[18],
                           double out[2], int *err);
/* out: u; returns the saturation (-1, 0, +1) */
int cstr_pid_output(double e, double integral, double e_filtered, double Kp, double Ki, double Kd, double Tf,
                    double u_min, double u_max, double *u, int *err);
void cstr_pid_advance(double e, double integral, double e_filtered, int saturation, double Ki, double Tf,
                      double h, int anti_windup, double out[2], int *err);

/* parse_steps: text -> sorted (time, value) pairs in steps[2k], steps[2k + 1] (room for
 * cstr_count_steps(text) pairs). Returns the number of pairs, or -1 with message holding the
 * ValueError's text ("step entry '2:five' is not 'time:value' with numbers"). */
size_t cstr_count_steps(const char *text);
long cstr_parse_steps(const char *text, double *steps, char *message, size_t size);

#endif
