/* The per-parameter range check of MODEL_CHECK_ON_SET for the models whose table is the
 * sampled layer's (model_vars.h from fmu_build/sampled_fmu.py or fmu_build/loop_fmu.py:
 * VAR_PARAM_INDEX, PARAM_FLAGS, PARAM_LO, PARAM_HI, PARAM_ALLOWED): one home for the sampled
 * models (sampled_model.c) and the closed loop (closed_loop_model.c).
 */
#include "fp_contract.h"   /* first: no FMA contraction, whatever the flags */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "model.h"

/* Python's repr of a float for the usual values: the shortest of %.15g / %.17g that reads back */
static void fmt_value(double v, int integer, char *buf, size_t len) {
    if (integer) { snprintf(buf, len, "%d", (int)v); return; }
    snprintf(buf, len, "%.15g", v);
    double back;
    if (sscanf(buf, "%lf", &back) != 1 || back != v) snprintf(buf, len, "%.17g", v);
    if (strspn(buf, "-0123456789") == strlen(buf) && strlen(buf) + 3 <= len) strcat(buf, ".0");  /* 0 -> 0.0 */
}

int model_check_value(unsigned vr, double value, char *msg, size_t len) {
    if (vr >= (unsigned)(N_REALS + N_INTEGERS)) return 0;
    const int k = VAR_PARAM_INDEX[vr];
    if (k < 0) return 0;  /* inputs are checked at the step, where a non-finite value fails it */
    const int flags = PARAM_FLAGS[k];
    int ok = isfinite(value);
    if (ok && (flags & PARAM_HAS_LO)) ok = (flags & PARAM_LO_OPEN) ? value > PARAM_LO[k] : value >= PARAM_LO[k];
    if (ok && (flags & PARAM_HAS_HI)) ok = (flags & PARAM_HI_OPEN) ? value < PARAM_HI[k] : value <= PARAM_HI[k];
    if (ok && (flags & PARAM_NONZERO)) ok = value != 0.0;
    if (ok) return 0;
    char v[40];
    fmt_value(value, vr >= (unsigned)N_REALS, v, sizeof v);
    snprintf(msg, len, "%s = %s is out of range; allowed: %s", VAR_NAMES[vr], v, PARAM_ALLOWED[k]);
    return 1;
}

