/* A sampled model (controller, reference, disturbance source) behind model.h: the model is two
 * CasADi-generated functions (sampled_casadi.c) and the table model_vars.h, both written by
 * fmu_build/sampled_fmu.py from a fmu_build.sampled.SampledModel.
 *
 *     SM_INIT(p) -> x0                    discrete state at the start
 *     SM_STEP(t, u, p, x) -> (y, x_next)  one sample
 *
 * Layout in the generic instance: R[] = inputs u, outputs y, Real parameters; I[] = Integer
 * parameters; p is gathered from both in the model's order (PARAM_VR). The discrete state
 * lives in X[N_DISCRETE] of the FMU state.
 *
 * Timing (fmu_build/sampled.py):
 *   sampled: doStep(t_n, h): (y_n, x_{n+1}) = step(t_n, u(t_n), p, x_n); outputs hold y_n.
 *            Before the first doStep the outputs are 0.
 *   source:  outputs are step(t, [], p, x).y at the FMU's time t; doStep(t_n, h) advances
 *            x with the sample at t_n, then evaluates the outputs at t_n + h (snapped to the
 *            time grid t0 + k g when the model names a time-grid parameter g > 0 and t_n + h is
 *            within 1e-9 g of a grid point).
 */
#include "fp_contract.h"   /* first: no FMA contraction, whatever the flags */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "model.h"

/* the generated functions (sampled_casadi.c) */
int SM_INIT(const double **arg, double **res, long long int *iw, double *w, int mem);
int SM_STEP(const double **arg, double **res, long long int *iw, double *w, int mem);

#define AT_LEAST_1(n) ((n) > 0 ? (n) : 1)

int model_check_inputs(const double *R, char *msg, size_t len) {
    for (int i = 0; i < N_INPUTS; i++) {
        const double u = R[INPUT_VR[i]];
        if (!isfinite(u)) {
            snprintf(msg, len, "input %s = %g is not finite; allowed: a finite number", VAR_NAMES[INPUT_VR[i]], u);
            return 1;
        }
    }
    return 0;
}

/* model_check_value: sampled_params.c (shared with the closed loop) */

static void gather_params(const double *R, const int *I, double *p) {
    for (int k = 0; k < N_PARAMS; k++) {
        const int vr = PARAM_VR[k];
        p[k] = vr < N_REALS ? R[vr] : (double)I[vr - N_REALS];
    }
}

/* vr: value references naming the entries (outputs), or NULL (states: named by index) */
static int all_finite(const double *v, int n, const int *vr, const char *what, double t, char *msg, size_t len) {
    for (int i = 0; i < n; i++) {
        if (isfinite(v[i])) continue;
        if (vr) snprintf(msg, len, "%s %s became non-finite (%g) at t = %.17g s", what, VAR_NAMES[vr[i]], v[i], t);
        else snprintf(msg, len, "%s %d became non-finite (%g) at t = %.17g s", what, i, v[i], t);
        return 0;
    }
    return 1;
}

/* (y, x_next) = step(t, u, p, x) */
static int eval_step(const double *R, const int *I, const double *x, double t, int with_inputs, double *y, double *x_next) {
    double p[AT_LEAST_1(N_PARAMS)], u[AT_LEAST_1(N_INPUTS)];
    gather_params(R, I, p);
    for (int i = 0; i < N_INPUTS; i++) u[i] = with_inputs ? R[INPUT_VR[i]] : 0.0;
    const double *arg[AT_LEAST_1(SM_STEP_SZ_ARG)] = {0};
    double *res[AT_LEAST_1(SM_STEP_SZ_RES)] = {0};
    long long int iw[AT_LEAST_1(SM_STEP_SZ_IW)];
    double w[AT_LEAST_1(SM_STEP_SZ_W)];
    arg[0] = &t; arg[1] = N_INPUTS ? u : NULL; arg[2] = N_PARAMS ? p : NULL; arg[3] = N_DISCRETE ? x : NULL;
    res[0] = N_OUTPUTS ? y : NULL; res[1] = N_DISCRETE ? x_next : NULL;
    return SM_STEP(arg, res, iw, w, 0);
}

static double grid_time(const double *R, const int *I, double t0, double t) {
#if TIME_GRID_PARAM >= 0
    double p[AT_LEAST_1(N_PARAMS)];
    gather_params(R, I, p);
    const double g = p[TIME_GRID_PARAM];
    if (g > 0.0) {
        const double tg = t0 + nearbyint((t - t0) / g) * g;  /* round half to even, as Python's round */
        if (fabs(t - tg) <= 1e-9 * g) return tg;
    }
#else
    (void)R; (void)I; (void)t0;
#endif
    return t;
}

int model_sampled_start(double *R, const int *I, double *X, double t0, char *msg, size_t len) {
    double p[AT_LEAST_1(N_PARAMS)], x0[AT_LEAST_1(N_DISCRETE)];
    gather_params(R, I, p);
    const double *arg[AT_LEAST_1(SM_INIT_SZ_ARG)] = {0};
    double *res[AT_LEAST_1(SM_INIT_SZ_RES)] = {0};
    long long int iw[AT_LEAST_1(SM_INIT_SZ_IW)];
    double w[AT_LEAST_1(SM_INIT_SZ_W)];
    arg[0] = N_PARAMS ? p : NULL;
    res[0] = N_DISCRETE ? x0 : NULL;
    if (SM_INIT(arg, res, iw, w, 0)) { snprintf(msg, len, "the model's init function failed"); return 1; }
    if (!all_finite(x0, N_DISCRETE, NULL, "the initial discrete state", t0, msg, len)) return 1;
    double y[AT_LEAST_1(N_OUTPUTS)] = {0}, xn[AT_LEAST_1(N_DISCRETE)];
    if (MODEL_KIND_SOURCE) {
        if (eval_step(R, I, x0, t0, 0, y, xn)) { snprintf(msg, len, "the model's step function failed"); return 1; }
        if (!all_finite(y, N_OUTPUTS, OUTPUT_VR, "output", t0, msg, len)) return 1;
    }
    memcpy(X, x0, sizeof(double) * N_DISCRETE);
    for (int i = 0; i < N_OUTPUTS; i++) R[OUTPUT_VR[i]] = y[i];  /* a sampled model: 0 until the first step */
    return 0;
}

int model_sampled_step(double *R, const int *I, double *X, double t0, double t, double h, char *msg, size_t len) {
    double y[AT_LEAST_1(N_OUTPUTS)], xn[AT_LEAST_1(N_DISCRETE)];
    if (eval_step(R, I, X, t, !MODEL_KIND_SOURCE, y, xn)) { snprintf(msg, len, "the model's step function failed"); return 1; }
    if (!all_finite(xn, N_DISCRETE, NULL, "discrete state", t, msg, len)) return 1;
    if (MODEL_KIND_SOURCE) {
        const double t1 = grid_time(R, I, t0, t + h);
        double unused[AT_LEAST_1(N_DISCRETE)];
        if (eval_step(R, I, xn, t1, 0, y, unused)) { snprintf(msg, len, "the model's step function failed"); return 1; }
    }
    if (!all_finite(y, N_OUTPUTS, OUTPUT_VR, "output", t, msg, len)) return 1;
    memcpy(X, xn, sizeof(double) * N_DISCRETE);
    for (int i = 0; i < N_OUTPUTS; i++) R[OUTPUT_VR[i]] = y[i];
    return 0;
}
