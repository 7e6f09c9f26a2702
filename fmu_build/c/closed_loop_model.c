/* The closed loop of nwmr-cosim as one sampled model behind model.h (MODEL_SAMPLED): the plant
 * (closed_loop_plant.c: nwmr_model.c and the plant FMU's RK4), the CasADi-generated C of the
 * controller, the reference and the disturbance (closed_loop_casadi.c) and the deterministic
 * sensor stage, in one FMU with no other FMU loaded. The tables (model_vars.h) are written by
 * fmu_build/loop_fmu.py.
 *
 * One loop period from t_n = t0 + n h (h = the controller's period parameter; n counted, never
 * accumulated), exactly one iteration of nwmr_cosim.sim.engine.LoopEngine (the master):
 *
 *   plant state check (|x + y + phi + v + omega| < 1e12)
 *   -> sensor stage at t_n (encoder quantisation and odometry, a delay of 0 or 1 sample)
 *   -> controller sample (t_n, measurement, reference r(t_n)) -> finite check -> +/- torque_limit
 *   -> the plant's doStep(t_n, h) with the torque held (Gauss-Seidel, coupling = 0) or with the
 *      torque of the previous sample (Jacobi, coupling = 1: one step of delay, the first step
 *      applies 0; ssp.delayed_loop's "container" coupling) and the disturbance at t_n.
 *
 * doStep(t, k h) runs k periods. After doStep the outputs hold: the plant at t_{n+1}, the
 * reference and the tracking errors (14) at t_{n+1}, what the plant applied over the last period
 * (torques, disturbance), the measurement and the controller's diagnostics of the last sample
 * (0 before the first doStep, as in the controller FMU). Sensor noise is not generated here: the
 * export refuses a noisy scenario; nwmr_closed_loop_run takes the master's noise samples.
 *
 * The discrete state X (in the generic layer's FMU state: get/set/serialise/reset as every
 * other FMU) holds the plant's whole variable array, the controller state, n, the odometry and
 * the delay and Jacobi buffers.
 */
#include "fp_contract.h"   /* first: no FMA contraction, whatever the flags */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "model.h"
#include "fmu_core.h"
#include "closed_loop.h"

#define AT_LEAST_1(n) ((n) > 0 ? (n) : 1)
#define CL_PI 3.141592653589793
#define CL_TWO_PI (2.0 * CL_PI)
#define DIVERGED 1e12

/* what ended a period early (nwmr_closed_loop_run's codes; nwmr_cosim/sim/whole_run.py) */
enum { CL_OK = 0, CL_DIVERGED = 1, CL_TORQUE = 2, CL_CONTROLLER = 3, CL_PLANT = 4 };

int CTRL_INIT(const double **arg, double **res, long long int *iw, double *w, int mem);
int CTRL_STEP(const double **arg, double **res, long long int *iw, double *w, int mem);
int REF_STEP(const double **arg, double **res, long long int *iw, double *w, int mem);
#if HAS_DIST
int DIST_STEP(const double **arg, double **res, long long int *iw, double *w, int mem);
#endif

int model_check_inputs(const double *R, char *msg, size_t len) {
    (void)R; (void)msg; (void)len;
    return 0;  /* no inputs */
}

static double pget(const double *R, const int *I, int vr) {
    if (vr < 0) return 0.0;  /* a source's time_grid: the loop's own clock is exact */
    return vr < N_REALS ? R[vr] : (double)I[vr - N_REALS];
}

static int ival(const int *I, int vr) { return I[vr - N_REALS]; }

static int ctrl_init(const double *R, const int *I, double *x0) {
    double p[AT_LEAST_1(CTRL_NP)];
    for (int k = 0; k < CTRL_NP; k++) p[k] = pget(R, I, CTRL_P_VR[k]);
    const double *arg[AT_LEAST_1(CTRL_INIT_SZ_ARG)] = {0};
    double *res[AT_LEAST_1(CTRL_INIT_SZ_RES)] = {0};
    long long int iw[AT_LEAST_1(CTRL_INIT_SZ_IW)];
    double w[AT_LEAST_1(CTRL_INIT_SZ_W)];
    arg[0] = CTRL_NP ? p : NULL;
    res[0] = CTRL_NX ? x0 : NULL;
    return CTRL_INIT(arg, res, iw, w, 0);
}

static int ctrl_step(const double *R, const int *I, double t, const double *u, const double *x, double *y, double *xn) {
    double p[AT_LEAST_1(CTRL_NP)];
    for (int k = 0; k < CTRL_NP; k++) p[k] = pget(R, I, CTRL_P_VR[k]);
    const double *arg[AT_LEAST_1(CTRL_STEP_SZ_ARG)] = {0};
    double *res[AT_LEAST_1(CTRL_STEP_SZ_RES)] = {0};
    long long int iw[AT_LEAST_1(CTRL_STEP_SZ_IW)];
    double w[AT_LEAST_1(CTRL_STEP_SZ_W)];
    arg[0] = &t; arg[1] = u; arg[2] = CTRL_NP ? p : NULL; arg[3] = CTRL_NX ? x : NULL;
    res[0] = y; res[1] = CTRL_NX ? xn : NULL;
    return CTRL_STEP(arg, res, iw, w, 0);
}

/* the reference (x_r, y_r, phi_r, v_r, omega_r, dv_r, domega_r) at t */
static int ref_at(const double *R, const int *I, double t, double *r) {
    double p[AT_LEAST_1(REF_NP)];
    for (int k = 0; k < REF_NP; k++) p[k] = pget(R, I, REF_P_VR[k]);
    const double *arg[AT_LEAST_1(REF_STEP_SZ_ARG)] = {0};
    double *res[AT_LEAST_1(REF_STEP_SZ_RES)] = {0};
    long long int iw[AT_LEAST_1(REF_STEP_SZ_IW)];
    double w[AT_LEAST_1(REF_STEP_SZ_W)];
    arg[0] = &t; arg[2] = REF_NP ? p : NULL;
    res[0] = r;
    return REF_STEP(arg, res, iw, w, 0);
}

/* (F_d, T_d) at t */
static int dist_at(const double *R, const int *I, double t, double *d) {
#if HAS_DIST
    double p[AT_LEAST_1(DIST_NP)];
    for (int k = 0; k < DIST_NP; k++) p[k] = pget(R, I, DIST_P_VR[k]);
    const double *arg[AT_LEAST_1(DIST_STEP_SZ_ARG)] = {0};
    double *res[AT_LEAST_1(DIST_STEP_SZ_RES)] = {0};
    long long int iw[AT_LEAST_1(DIST_STEP_SZ_IW)];
    double w[AT_LEAST_1(DIST_STEP_SZ_W)];
    arg[0] = &t; arg[2] = DIST_NP ? p : NULL;
    res[0] = d;
    return DIST_STEP(arg, res, iw, w, 0);
#else
    (void)R; (void)I; (void)t;
    d[0] = d[1] = 0.0;
    return 0;
#endif
}

static int all_finite(const double *v, int n) {
    for (int i = 0; i < n; i++) if (!isfinite(v[i])) return 0;
    return 1;
}

/* ops.wrap_angle: a wrapped to (-pi, pi] */
static double wrap(double a) { return a + CL_TWO_PI * floor((CL_PI - a) / CL_TWO_PI); }

/* outputs that follow the plant state and the time t: plant outputs, reference, errors (14) */
static int set_state_outputs(double *R, const int *I, const double *PR, double t) {
    for (int i = 0; i < N_PLANT_OUT; i++) R[OUT_PLANT + i] = PR[PLANT_OUT_PVR[i]];
    double *r = R + OUT_REF;
    if (ref_at(R, I, t, r) || !all_finite(r, 7)) return 1;
    const double x = PR[PVR_x], y = PR[PVR_y], phi = PR[PVR_phi];
    const double c = cos(phi), s = sin(phi), dx = r[0] - x, dy = r[1] - y;
    R[OUT_ERR] = c * dx + s * dy;
    R[OUT_ERR + 1] = -s * dx + c * dy;
    R[OUT_ERR + 2] = wrap(r[2] - phi);
    return 0;
}

/* sensors.SensorModel at sample n (noise: the 5 samples to add, or NULL): the measurement is
 * written to meas (what the record keeps), the controller's view (after the delay) to seen. */
static void sensor(const double *R, const int *I, double *X, double n, double h, const double *noise,
                   double *meas, double *seen) {
    const double *PR = X + X_PLANT;
    const int cpr = ival(I, VR_sensor_encoder_cpr);
    if (cpr > 0) {
        double *est = X + X_EST, *prev = X + X_PREV;
        const double q = 2.0 * CL_PI / cpr;
        const double qR = q * floor(PR[PVR_theta_R] / q);
        const double qL = q * floor(PR[PVR_theta_L] / q);
        double mv, mw;
        if (n == 0.0) {  /* the first sample takes the true posture and velocity */
            est[0] = PR[PVR_x]; est[1] = PR[PVR_y]; est[2] = PR[PVR_phi];
            mv = PR[PVR_v]; mw = PR[PVR_omega];
        } else {
            const double r = PR[PVR_r], b = PR[PVR_b];
            const double dR = qR - prev[0], dL = qL - prev[1];
            mv = r * (dR + dL) / (2.0 * h);
            mw = r * (dR - dL) / (2.0 * b * h);
            const double a = est[2] + 0.5 * mw * h;
            est[0] += mv * h * cos(a);
            est[1] += mv * h * sin(a);
            est[2] += mw * h;
        }
        prev[0] = qR; prev[1] = qL;
        meas[0] = est[0]; meas[1] = est[1]; meas[2] = est[2]; meas[3] = mv; meas[4] = mw;
    } else {
        meas[0] = PR[PVR_x]; meas[1] = PR[PVR_y]; meas[2] = PR[PVR_phi]; meas[3] = PR[PVR_v]; meas[4] = PR[PVR_omega];
    }
    if (noise) for (int i = 0; i < 5; i++) meas[i] += noise[i];
    double *mprev = X + X_MPREV;
    const int delayed = ival(I, VR_sensor_delay_steps) > 0 && n >= 1.0;
    for (int i = 0; i < 5; i++) {
        seen[i] = delayed ? mprev[i] : meas[i];
        mprev[i] = meas[i];
    }
}

/* One period from sample n = X[X_N]; CL_OK or what ended it (msg). On CL_PLANT the torque,
 * disturbance, measurement and diagnostic outputs of the sample are already written. */
static int loop_step(double *R, const int *I, double *X, double t0, const double *noise, char *msg, size_t len) {
    double *PR = X + X_PLANT;
    const double n = X[X_N], h = R[CTRL_PERIOD_VR];
    const double t = t0 + n * h;
    const double x = PR[PVR_x], y = PR[PVR_y], ph = PR[PVR_phi], v = PR[PVR_v], w = PR[PVR_omega];
    const double sum = x + y + ph + v + w;
    if (!(-DIVERGED < sum && sum < DIVERGED)) {
        snprintf(msg, len, "non-finite or diverged plant state at t = %.6g s", t);
        return CL_DIVERGED;
    }
    double u[12], seen[5];
    sensor(R, I, X, n, h, noise, R + OUT_MEAS, seen);
    memcpy(u, seen, sizeof seen);
    memcpy(u + 5, R + OUT_REF, 7 * sizeof(double));  /* the reference at t_n (set by the last period) */
    double yc[CTRL_NY], xn[AT_LEAST_1(CTRL_NX)];
    if (ctrl_step(R, I, t, u, X + X_CTRL, yc, xn) || !all_finite(xn, CTRL_NX) || !all_finite(yc, CTRL_NY)) {
        snprintf(msg, len, "the controller's sample at t = %.17g s failed or became non-finite", t);
        return CL_CONTROLLER;
    }
    double tR = yc[0], tL = yc[1];
    if (!(-DIVERGED < tR + tL && tR + tL < DIVERGED)) {
        snprintf(msg, len, "controller returned non-finite torque at t = %.6g s", t);
        return CL_TORQUE;
    }
    const double lim = R[VR_torque_limit];
    if (lim > 0.0) {
        tR = tR > lim ? lim : (tR < -lim ? -lim : tR);
        tL = tL > lim ? lim : (tL < -lim ? -lim : tL);
    }
    if (ival(I, VR_coupling) == 1) {  /* Jacobi: the plant gets the previous sample's torque */
        const double pR = X[X_JAC], pL = X[X_JAC + 1];
        X[X_JAC] = tR; X[X_JAC + 1] = tL;
        tR = pR; tL = pL;
    }
    double d[2];
    if (dist_at(R, I, t, d) || !all_finite(d, 2)) {
        snprintf(msg, len, "the disturbance at t = %.17g s is not finite", t);
        return CL_PLANT;
    }
    R[OUT_TAU] = tR; R[OUT_TAU + 1] = tL;
    R[OUT_DIST] = d[0]; R[OUT_DIST + 1] = d[1];
    for (int i = 0; i < N_DIAG; i++) R[OUT_DIAG + i] = yc[2 + i];
    memcpy(X + X_CTRL, xn, sizeof(double) * CTRL_NX);
    PR[PVR_tau_R] = tR; PR[PVR_tau_L] = tL; PR[PVR_F_d] = d[0]; PR[PVR_T_d] = d[1];
    if (cl_plant_step(PR, ival(I, VR_n_substeps), t, h, msg, len)) return CL_PLANT;
    X[X_N] = n + 1.0;
    if (set_state_outputs(R, I, PR, t0 + (n + 1.0) * h)) {
        snprintf(msg, len, "the reference at t = %.17g s is not finite", t0 + (n + 1.0) * h);
        return CL_PLANT;
    }
    return CL_OK;
}

int model_sampled_start(double *R, const int *I, double *X, double t0, char *msg, size_t len) {
    memset(X, 0, sizeof(double) * N_DISCRETE);
    if (cl_plant_n_reals() != PLANT_N_REALS) {
        snprintf(msg, len, "the plant's variable table (%d Reals) is not the closed loop's (%d)", cl_plant_n_reals(), PLANT_N_REALS);
        return 1;
    }
    double *PR = X + X_PLANT;
    cl_plant_defaults(PR);
    for (int k = 0; k < N_PLANT_MAP; k++) PR[PLANT_MAP_PVR[k]] = R[PLANT_MAP_VR[k]];
    double r0[7];
    if (ref_at(R, I, t0, r0) || !all_finite(r0, 7)) {
        snprintf(msg, len, "the reference at the start time %.17g s is not finite", t0);
        return 1;
    }
    PR[PVR_x0] = r0[0] + R[VR_offset_x];  /* the master's x0 = x_r(t0) + offset */
    PR[PVR_y0] = r0[1] + R[VR_offset_y];
    PR[PVR_phi0] = r0[2] + R[VR_offset_phi];
    if (cl_plant_start(PR, ival(I, VR_n_substeps), msg, len)) return 1;
    if (ctrl_init(R, I, X + X_CTRL) || !all_finite(X + X_CTRL, CTRL_NX)) {
        snprintf(msg, len, "the controller's initial state is not finite");
        return 1;
    }
    for (int i = 0; i < N_OUTPUTS; i++) R[OUTPUT_VR[i]] = 0.0;
    if (set_state_outputs(R, I, PR, t0)) {
        snprintf(msg, len, "the reference at the start time %.17g s is not finite", t0);
        return 1;
    }
    return 0;
}

int model_sampled_step(double *R, const int *I, double *X, double t0, double t, double h, char *msg, size_t len) {
    (void)t;
    const double period = R[CTRL_PERIOD_VR];
    const double k = nearbyint(h / period);
    if (!(k >= 1.0) || fabs(h - k * period) > 1e-9 * period || k > 1e9) {
        snprintf(msg, len, "communication step %.17g s is out of range; allowed: a whole multiple of the loop period %.17g s",
                 h, period);
        return 1;
    }
    for (double i = 0; i < k; i++) {
        const int code = loop_step(R, I, X, t0, NULL, msg, len);
        if (code != CL_OK) return 1;
    }
    return 0;
}

/* A whole run in one call, for nwmr_cosim.sim.whole_run: from a freshly initialised instance
 * (FMI 2 component or FMI 3 instance, in step mode at sample 0), up to n_steps periods, every
 * recorded value written into the master's arrays, one column after the other (each column
 * S = n_steps + 1 doubles long, so that Python's result columns are views, not copies):
 *   T[S] t_n;  Y[N_PLANT_OUT columns] plant outputs at t_n (row 0: at t0);
 *   U[4 columns] tau_R, tau_L, F_d, T_d applied over period n;  D[CTRL_NY columns] the
 *   controller's outputs of sample n (rows 0..N-1);  M[5 columns] or NULL: the measurement at t_n
 *   (the last row for the record);  REF[7 columns] or NULL: the reference at t_n;
 *   noise[S x 5] (row after row) or NULL: added to the measurement (the master's samples).
 * info[0..3] = n_done (rows 0..n_done of Y are valid), rows (samples whose command went out, as
 * sim.engine.LoopEngine), the code (CL_*) and the sample where the run ended. Returns the code, or -1
 * for a call the instance is not ready for (msg says why). A run that ends early leaves the
 * instance in the error state, as a failed doStep does. */
NWMR_EXPORT
int nwmr_closed_loop_run(void *instance, int n_steps, double *T, double *Y, double *U, double *D, double *M,
                         double *REF, const double *noise, int *info, char *msg, size_t len) {
    Instance *inst = (Instance *)instance;
    if (!inst || !msg || !info || !T || !Y || !U || !D || n_steps < 1) {
        if (msg && len) snprintf(msg, len, "nwmr_closed_loop_run: NULL argument or n_steps < 1");
        return -1;
    }
    if (inst->s.mode != MODE_STEP || inst->s.X[X_N] != 0.0) {
        snprintf(msg, len, "nwmr_closed_loop_run: the instance must be initialised and not stepped yet");
        return -1;
    }
    double *R = inst->s.R, *X = inst->s.X;
    const int *I = inst->s.I;
    const double t0 = inst->s.t0, h = R[CTRL_PERIOD_VR];
    const size_t S = (size_t)n_steps + 1;   /* the length of every column */
    msg[0] = 0;
    T[0] = t0;
    for (int i = 0; i < N_PLANT_OUT; i++) Y[S * i] = R[OUT_PLANT + i];
    if (REF) for (int j = 0; j < 7; j++) REF[S * j] = R[OUT_REF + j];
    int code = CL_OK, n = 0, u_rows = 0;
    for (; n < n_steps; n++) {
        code = loop_step(R, I, X, t0, noise ? noise + 5 * n : NULL, msg, len);
        if (code == CL_DIVERGED) break;
        T[n] = t0 + n * h;
        if (M) for (int j = 0; j < 5; j++) M[S * j + n] = R[OUT_MEAS + j];
        if (code == CL_TORQUE || code == CL_CONTROLLER) break;
        U[n] = R[OUT_TAU]; U[S + n] = R[OUT_TAU + 1]; U[2 * S + n] = R[OUT_DIST]; U[3 * S + n] = R[OUT_DIST + 1];
        u_rows = n + 1;
        D[n] = R[OUT_TAU]; D[S + n] = R[OUT_TAU + 1];
        for (int i = 0; i < N_DIAG; i++) D[S * (2 + i) + n] = R[OUT_DIAG + i];
        if (code == CL_PLANT) break;
        for (int i = 0; i < N_PLANT_OUT; i++) Y[S * i + n + 1] = R[OUT_PLANT + i];
        if (REF) for (int j = 0; j < 7; j++) REF[S * j + n + 1] = R[OUT_REF + j];
    }
    int n_done, rows;
    switch (code) {
    case CL_DIVERGED: n_done = n - 1; rows = n; break;
    case CL_TORQUE: n_done = n; rows = n; break;
    case CL_CONTROLLER: n_done = n > 0 ? n - 1 : 0; rows = n; break;
    case CL_PLANT: n_done = n; rows = n + 1; break;
    default: n_done = n_steps; rows = n_steps;
    }
    if (code == CL_OK) {
        T[n_steps] = t0 + n_steps * h;
        const double *PR = X + X_PLANT;
        const double sum = PR[PVR_x] + PR[PVR_y] + PR[PVR_phi] + PR[PVR_v] + PR[PVR_omega];
        if (!(-DIVERGED < sum && sum < DIVERGED)) {
            code = CL_DIVERGED; n_done = n_steps - 1;
            snprintf(msg, len, "non-finite or diverged plant state at t = %.6g s", T[n_steps]);
        } else if (M) {  /* the last sample, for the record (on a copy: the instance stays as doStep leaves it) */
            double Xc[N_DISCRETE], seen[5], last[5];
            memcpy(Xc, X, sizeof Xc);
            sensor(R, I, Xc, (double)n_steps, h, noise ? noise + 5 * n_steps : NULL, last, seen);
            for (int j = 0; j < 5; j++) M[S * j + n_steps] = last[j];
        }
    }
    for (int r = u_rows; r <= n_done; r++) {  /* rows the plant did not step: the master's prefilled disturbance */
        double d[2];
        if (dist_at(R, I, t0 + r * h, d)) d[0] = d[1] = NAN;
        U[r] = 0.0; U[S + r] = 0.0; U[2 * S + r] = d[0]; U[3 * S + r] = d[1];
    }
    info[0] = n_done; info[1] = rows; info[2] = code; info[3] = n;
    inst->s.time = t0 + (code == CL_OK ? n_steps : n) * h;
    if (code != CL_OK) {
        inst->s.mode = MODE_ERROR;
        core_log(inst, CORE_ERROR, "logStatusError", "%s", msg);
    }
    return code;
}

/* Several whole runs in one call (issue 29: a study's runs of one structure, without Python
 * between them): for each run k < n_runs, what the importer's one-run path does through the FMI
 * functions (nwmr_cosim/sim/whole_run.py: reset, the Reals in one set call, each Integer in its
 * own, enter and exit initialisation at start_time), then nwmr_closed_loop_run into run k's
 * blocks of the arrays: T + k S, Y + k ny S, U + k 4 S, D + k nd S, REF + k 7 S (S = n_steps +
 * 1; no measurement, no noise: a run with either takes the one-run path). ny and nd are the
 * caller's idea of N_PLANT_OUT and 2 + N_DIAG, checked. info[4 k ..] as nwmr_closed_loop_run's
 * (code -2: its parameters or its initialisation were refused). A run that does not end CL_OK
 * does not stop the batch: the next run resets the instance; the caller runs such a run again
 * on the one-run path for its message. Returns the number of runs that ended CL_OK, or -1 for
 * a call the instance or the arguments are not fit for (msg says why). */
NWMR_EXPORT
int nwmr_closed_loop_batch(void *instance, int n_runs, int n_steps, double start_time,
                           size_t n_real, const unsigned *real_vr, const double *real_values,
                           size_t n_int, const unsigned *int_vr, const int *int_values,
                           int ny, int nd, double *T, double *Y, double *U, double *D, double *REF,
                           int *info, char *msg, size_t len) {
    Instance *inst = (Instance *)instance;
    if (!inst || !msg || !info || !T || !Y || !U || !D || !REF || n_steps < 1 || n_runs < 0
        || (n_real && (!real_vr || !real_values)) || (n_int && (!int_vr || !int_values))) {
        if (msg && len) snprintf(msg, len, "nwmr_closed_loop_batch: NULL argument or n_steps < 1");
        return -1;
    }
    if (ny != N_PLANT_OUT || nd != 2 + N_DIAG) {
        snprintf(msg, len, "nwmr_closed_loop_batch: %d outputs and %d controller columns given, the "
                 "FMU has %d and %d", ny, nd, N_PLANT_OUT, 2 + N_DIAG);
        return -1;
    }
    const size_t S = (size_t)n_steps + 1;
    int ok = 0;
    for (int k = 0; k < n_runs; k++) {
        int *in = info + 4 * (size_t)k;
        core_reset(inst);
        inst->s.time = start_time;
        int bad = core_set_real(inst, real_vr, n_real, real_values + n_real * (size_t)k) != CORE_OK;
        for (size_t j = 0; !bad && j < n_int; j++)
            bad = core_set_integer(inst, int_vr + j, 1, int_values + n_int * (size_t)k + j) != CORE_OK;
        bad = bad || core_enter_initialization(inst, start_time) != CORE_OK
                  || core_exit_initialization(inst) != CORE_OK;
        if (bad) {
            in[0] = -1; in[1] = 0; in[2] = -2; in[3] = 0;
            continue;
        }
        int code = nwmr_closed_loop_run(inst, n_steps, T + S * k, Y + S * (size_t)ny * k, U + S * 4 * k,
                                        D + S * (size_t)nd * k, NULL, REF + S * 7 * k, NULL, in, msg, len);
        if (code < 0) return -1;
        ok += code == CL_OK;
    }
    return ok;
}
