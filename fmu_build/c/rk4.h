/* The fixed-step RK4 of co-simulation with zero-order-hold inputs, on the model functions of
 * model.h (model_evaluate, model_substeps, model_exact_states). One home for the plant FMU's
 * doStep (fmu_core.c) and the plant inside the closed-loop FMU (closed_loop_plant.c, which
 * includes it with the plant's functions renamed), so both integrate with the same operations
 * and give the same bits. Include after model.h; static, so each translation unit has its own.
 */
#ifndef RK4_H
#define RK4_H

#include <math.h>
#include <string.h>

static void rk4_derivatives(double *R, const double *x, double *dx) {
    for (int i = 0; i < N_STATES; i++) R[STATE_VR[i]] = x[i];
    model_evaluate(R);
    for (int i = 0; i < N_STATES; i++) dx[i] = R[DERIVATIVE_VR[i]];
}

/* States the model integrates in closed form over a sub-step (model.h, MODEL_EXACT_STATES). */
static void rk4_exact_states(const double *R, const double *x0, double hs, double s, double *x) {
#ifdef MODEL_EXACT_STATES
    model_exact_states(R, x0, hs, s, x);
#else
    (void)R; (void)x0; (void)hs; (void)s; (void)x;
#endif
}

/* Advance the states in R over h (model_substeps RK4 sub-steps, inputs in R held), then
 * evaluate the outputs. Returns -1, or the index (in STATE_VR) of a state that became
 * non-finite: R is then left as it was before the call. */
static int rk4_advance(double *R, const int *I, double h) {
    double x[N_STATES], x0[N_STATES], k1[N_STATES], k2[N_STATES], k3[N_STATES], k4[N_STATES], xt[N_STATES];
    const int n = model_substeps(R, I, h);
    const double hs = h / n;
    double saved[N_STATES];
    for (int i = 0; i < N_STATES; i++) saved[i] = x[i] = R[STATE_VR[i]];
    for (int k = 0; k < n; k++) {
        memcpy(x0, x, sizeof x);
        memcpy(xt, x0, sizeof x);
        rk4_exact_states(R, x0, hs, 0.0, xt);
        rk4_derivatives(R, xt, k1);
        for (int i = 0; i < N_STATES; i++) xt[i] = x0[i] + 0.5 * hs * k1[i];
        rk4_exact_states(R, x0, hs, 0.5 * hs, xt);
        rk4_derivatives(R, xt, k2);
        for (int i = 0; i < N_STATES; i++) xt[i] = x0[i] + 0.5 * hs * k2[i];
        rk4_exact_states(R, x0, hs, 0.5 * hs, xt);
        rk4_derivatives(R, xt, k3);
        for (int i = 0; i < N_STATES; i++) xt[i] = x0[i] + hs * k3[i];
        rk4_exact_states(R, x0, hs, hs, xt);
        rk4_derivatives(R, xt, k4);
        for (int i = 0; i < N_STATES; i++) x[i] = x0[i] + hs / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        rk4_exact_states(R, x0, hs, hs, x);
    }
    for (int i = 0; i < N_STATES; i++) {
        if (!isfinite(x[i])) {
            for (int j = 0; j < N_STATES; j++) R[STATE_VR[j]] = saved[j];
            model_evaluate(R);
            return i;
        }
    }
    for (int i = 0; i < N_STATES; i++) R[STATE_VR[i]] = x[i];
    model_evaluate(R);
    return -1;
}

#endif
