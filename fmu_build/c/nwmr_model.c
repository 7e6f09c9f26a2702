/* The nonholonomic wheeled mobile robot (NWMR) of the AFNTSMDC paper, Sect. 2.
 *
 * Kinematics (4)-(5):   x' = v cos(phi),  y' = v sin(phi),  phi' = omega
 * Dynamics: (1)-(2) reduced by S(p), i.e. S^T (7), with m = m0 + dm, I = I0 + dI:
 *
 *     m v'     = (tau_R + tau_L)/r - m h omega^2   + F_d
 *     I omega' = b (tau_R - tau_L)/r + m h v omega + T_d
 *
 * The h-terms are S^T (Mbar Sdot + Vbar S) z of the paper's matrices (2), moved to the right-hand
 * side: S^T (Mbar Sdot + Vbar S) z = [m h omega^2, -m h v omega]. (shared/design.md prints them
 * with the opposite signs; the paper's matrices give these, checked numerically in
 * tests/test_plant_physics.py.) The paper's design model (8) drops them. F_d, T_d are the
 * generalised disturbance d = -S^T tau_d of (8)-(9).
 *
 * Beyond the paper, all off by default: per-wheel viscous + tanh-smoothed Coulomb friction,
 * a first-order actuator lag and a torque saturation. Encoders: theta_R' = (v + b omega)/r,
 * theta_L' = (v - b omega)/r.
 */
#include "fp_contract.h"   /* first: no FMA contraction, whatever the flags */
#include <math.h>
#include <stdio.h>
#include "model.h"

#define P(name) R[VR_##name]

/* torque saturation; tau_max <= 0 means none */
static double sat(double u, double tau_max) {
    if (tau_max <= 0.0) return u;
    return u > tau_max ? tau_max : (u < -tau_max ? -tau_max : u);
}

static double dsat(double u, double tau_max) {
    return (tau_max <= 0.0 || fabs(u) < tau_max) ? 1.0 : 0.0;
}

/* friction torque of one wheel at wheel speed w, and its derivative d/dw */
static double friction(const double *R, double w, double *dfdw) {
    const double c_v = P(c_v), c_c = P(c_c), w_c = P(w_c);
    if (c_c == 0.0) { *dfdw = c_v; return c_v * w; }
    const double t = tanh(w / w_c);
    *dfdw = c_v + c_c * (1.0 - t * t) / w_c;
    return c_v * w + c_c * t;
}

#define CHECK(cond, ...) do { if (!(cond)) { snprintf(msg, len, __VA_ARGS__); return 1; } } while (0)

/* Each parameter against its inclusive range of the variable table (plant_variables.py -> VAR_MIN /
 * VAR_MAX in the generated model_vars.h, the same numbers as the XML min/max and the scenario
 * ranges), then the cross-parameter checks. */
int model_check_parameters(const double *R, const int *I, char *msg, size_t len) {
    for (int vr = 0; vr < N_REALS + N_INTEGERS; vr++) {
        if (VAR_CAUSALITY[vr] != CAUSALITY_PARAMETER) continue;
        const double x = vr < N_REALS ? R[vr] : (double)I[vr - N_REALS];
        const char *sep = VAR_UNITS[vr][0] ? " " : "";
        CHECK(isfinite(x), "%s = %g is not finite; allowed: [%g, %g]", VAR_NAMES[vr], x, VAR_MIN[vr], VAR_MAX[vr]);
        CHECK(x >= VAR_MIN[vr] && x <= VAR_MAX[vr], "%s = %g%s%s is out of range; allowed: [%g, %g]",
              VAR_NAMES[vr], x, sep, VAR_UNITS[vr], VAR_MIN[vr], VAR_MAX[vr]);
    }
    /* Cross-parameter: the divisions by m and I. Implied by today's ranges (m0, I0 > 0 and
     * dm, dI >= 0); kept so that widening a range (a negative payload) cannot divide by zero. */
    CHECK(P(m0) + P(dm) > 0, "m0 + dm = %g kg is out of range; allowed: m0 + dm > 0", P(m0) + P(dm));
    CHECK(P(I0) + P(dI) > 0, "I0 + dI = %g kg.m2 is out of range; allowed: I0 + dI > 0", P(I0) + P(dI));
    return 0;
}

int model_check_inputs(const double *R, char *msg, size_t len) {
    for (int vr = 0; vr < N_REALS; vr++)
        if (VAR_CAUSALITY[vr] == CAUSALITY_INPUT)
            CHECK(isfinite(R[vr]), "input %s = %g is not finite; allowed: a finite number", VAR_NAMES[vr], R[vr]);
    return 0;
}

void model_initialize(double *R, const int *I) {
    (void)I;
    P(x) = P(x0); P(y) = P(y0); P(phi) = P(phi0);
    P(v) = P(v0); P(omega) = P(omega0);
    P(theta_R) = 0.0; P(theta_L) = 0.0;
    P(tau_R_lag) = 0.0; P(tau_L_lag) = 0.0;
}

void model_evaluate(double *R) {
    const double m = P(m0) + P(dm), I = P(I0) + P(dI), r = P(r), b = P(b), h = P(h);
    const double v = P(v), omega = P(omega), phi = P(phi);
    const int lag = P(T_act) > 0.0;

    P(tau_R_act) = lag ? P(tau_R_lag) : sat(P(tau_R), P(tau_max));
    P(tau_L_act) = lag ? P(tau_L_lag) : sat(P(tau_L), P(tau_max));
    P(omega_R) = (v + b * omega) / r;
    P(omega_L) = (v - b * omega) / r;

    double d;  /* friction derivative, unused here */
    const double a_R = P(tau_R_act) - friction(R, P(omega_R), &d);
    const double a_L = P(tau_L_act) - friction(R, P(omega_L), &d);

    P(der_x) = v * cos(phi);                          /* (4)-(5): p' = S(p) z */
    P(der_y) = v * sin(phi);
    P(der_phi) = omega;
    /* (1)-(2) reduced by S^T as in (7): (8) with M, B, d of (9), plus the h-terms */
    P(der_v) = ((a_R + a_L) / r - m * h * omega * omega + P(F_d)) / m;
    P(der_omega) = (b * (a_R - a_L) / r + m * h * v * omega + P(T_d)) / I;
    P(der_theta_R) = P(omega_R);
    P(der_theta_L) = P(omega_L);
    P(der_tau_R_lag) = lag ? (sat(P(tau_R), P(tau_max)) - P(tau_R_lag)) / P(T_act) : 0.0;
    P(der_tau_L_lag) = lag ? (sat(P(tau_L), P(tau_max)) - P(tau_L_lag)) / P(T_act) : 0.0;
}

/* The analytic Jacobian of model_evaluate, applied to a seed (forward mode). */
void model_directional(const double *R, const double *seed, double *out) {
    const double m = P(m0) + P(dm), I = P(I0) + P(dI), r = P(r), b = P(b), h = P(h);
    const double v = P(v), omega = P(omega), phi = P(phi);
    const int lag = P(T_act) > 0.0;
#define S(name) seed[VR_##name]
#define O(name) out[VR_##name]
    const double dv = S(v), domega = S(omega), dphi = S(phi);

    const double dsat_R = dsat(P(tau_R), P(tau_max)), dsat_L = dsat(P(tau_L), P(tau_max));
    O(tau_R_act) = lag ? S(tau_R_lag) : dsat_R * S(tau_R);
    O(tau_L_act) = lag ? S(tau_L_lag) : dsat_L * S(tau_L);
    O(omega_R) = (dv + b * domega) / r;
    O(omega_L) = (dv - b * domega) / r;

    double fR, fL;  /* d friction / d wheel speed */
    friction(R, (v + b * omega) / r, &fR);
    friction(R, (v - b * omega) / r, &fL);
    const double da_R = O(tau_R_act) - fR * O(omega_R);
    const double da_L = O(tau_L_act) - fL * O(omega_L);

    O(der_x) = dv * cos(phi) - v * sin(phi) * dphi;
    O(der_y) = dv * sin(phi) + v * cos(phi) * dphi;
    O(der_phi) = domega;
    O(der_v) = ((da_R + da_L) / r - 2.0 * m * h * omega * domega + S(F_d)) / m;
    O(der_omega) = (b * (da_R - da_L) / r + m * h * (dv * omega + v * domega) + S(T_d)) / I;
    O(der_theta_R) = O(omega_R);
    O(der_theta_L) = O(omega_L);
    O(der_tau_R_lag) = lag ? (dsat_R * S(tau_R) - S(tau_R_lag)) / P(T_act) : 0.0;
    O(der_tau_L_lag) = lag ? (dsat_L * S(tau_L) - S(tau_L_lag)) / P(T_act) : 0.0;
    /* the states themselves are outputs: identity */
    O(x) = S(x); O(y) = S(y); O(phi) = S(phi); O(v) = S(v); O(omega) = S(omega);
    O(theta_R) = S(theta_R); O(theta_L) = S(theta_L);
#undef S
#undef O
}

int model_substeps(const double *R, const int *I, double h) {
    (void)R; (void)h;
    /* no T_act-dependent cap: the lag states are integrated exactly (model_exact_states) */
    return I[VR_n_substeps - N_REALS];
}

/* The actuator lag over one RK4 sub-step of length hs with the command u = sat(tau) held:
 * l(s) = u + (l0 - u) exp(-s / T_act), stable and exact for every T_act > 0 (RK4 on the lag ODE
 * needs hs <= 2.78 T_act: a 20 s run at T_act = 1e-7 s took hours, below ~2e-8 s it diverged).
 *
 * RK4 samples the lag at s = 0, hs/2, hs/2, hs and weighs the stages 1, 2, 2, 1 (/6): for the
 * other states the lag is a forcing integrated by Simpson's rule. With a small T_act the lag is a
 * boundary layer that Simpson's rule misses (an error (u - l0) hs / 6 per change of command, so a
 * tiny T_act would not converge to T_act = 0). At s = 0 the model therefore returns the value that
 * makes the Simpson weights integrate the exponential exactly:
 *     l_1 = (6/hs) int_0^hs l ds - 4 l(hs/2) - l(hs)
 *         = u + (l0 - u) [6 (1 - e^-q) / q - 4 e^(-q/2) - e^-q],   q = hs / T_act,
 * which is l0 (1 - q^4/480 + ...) for a slow lag (4th order kept) and u as T_act -> 0 (the
 * T_act = 0 scheme). A forcing that depends on the lag only (a straight run without friction) is
 * then integrated exactly: tests/test_plant_physics.py checks v against the closed form. */
static double lag_at(double l0, double u, double hs, double s, double T) {
    const double q = hs / T;
    if (s > 0.0) return u + (l0 - u) * exp(-s / T);
    return u + (l0 - u) * (-6.0 * expm1(-q) / q - 4.0 * exp(-0.5 * q) - exp(-q));
}

void model_exact_states(const double *R, const double *x0, double hs, double s, double *x) {
    const double T = P(T_act);
    if (!(T > 0.0)) return;  /* no lag: the states are frozen (derivative 0) */
    x[SX_tau_R_lag] = lag_at(x0[SX_tau_R_lag], sat(P(tau_R), P(tau_max)), hs, s, T);
    x[SX_tau_L_lag] = lag_at(x0[SX_tau_L_lag], sat(P(tau_L), P(tau_max)), hs, s, T);
}
