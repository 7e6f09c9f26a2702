/* Version-independent FMU machinery (see fmu_core.h). */
#include "fp_contract.h"   /* first: no FMA contraction, whatever the flags */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmu_core.h"

/* the name of FMI function (or type) f as the importer called it (fmu_core.h) */
#define FN(inst, f) ((inst) ? (inst)->names[f] : "")

#define ALLOWED_GET (MODE_INITIALIZATION | MODE_EVENT | MODE_CONTINUOUS | MODE_STEP | MODE_TERMINATED | MODE_ERROR)

Instance *core_new(const char *name, Kind kind, LogFunction log, void *env, int logging_on,
                   const char *const *names) {
    Instance *inst = calloc(1, sizeof(Instance));
    if (!inst) return NULL;
    inst->name = malloc(strlen(name ? name : "") + 1);
    if (!inst->name) { free(inst); return NULL; }
    strcpy(inst->name, name ? name : "");
    inst->kind = kind;
    inst->log = log;
    inst->env = env;
    inst->logging_on = logging_on;
    inst->names = names;
    core_reset(inst);
    return inst;
}

static void free_all_states(Instance *inst);

void core_free(Instance *inst) {
    if (!inst) return;
    free_all_states(inst);  /* FMI: FreeInstance frees everything the instance allocated */
    free(inst->name);
    free(inst);
}

void core_reset(Instance *inst) {
    memset(&inst->s, 0, sizeof(Snapshot));
    for (int i = 0; i < N_REALS; i++) inst->s.R[i] = REAL_START[i];
    for (int i = 0; i < N_INTEGERS; i++) inst->s.I[i] = INTEGER_START[i];
    inst->s.mode = MODE_INSTANTIATED;
    inst->s.kind = inst->kind;
}

void core_log(Instance *inst, CoreStatus status, const char *category, const char *fmt, ...) {
    if (!inst || !inst->log) return;
    if (status == CORE_OK && !inst->logging_on) return;  /* errors and warnings are always logged */
    char buf[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    inst->log(inst, status, category, buf);
}

static const char *mode_name(int mode) {
    switch (mode) {
    case MODE_INSTANTIATED: return "Instantiated";
    case MODE_INITIALIZATION: return "InitializationMode";
    case MODE_EVENT: return "EventMode";
    case MODE_CONTINUOUS: return "ContinuousTimeMode";
    case MODE_STEP: return "StepMode";
    case MODE_TERMINATED: return "Terminated";
    default: return "Error";
    }
}

int core_refuse(Instance *inst, int allowed, const char *function) {
    if (!inst) return 1;
    if (inst->s.mode & allowed) return 0;
    core_log(inst, CORE_ERROR, "logStatusError", "%s must not be called in state %s",
             function, mode_name(inst->s.mode));
    return 1;
}

static CoreStatus fail(Instance *inst, const char *fmt, const char *detail) {
    core_log(inst, CORE_ERROR, "logStatusError", fmt, detail);
    inst->s.mode = MODE_ERROR;
    return CORE_ERROR;
}

/* Bring derivatives and outputs in R up to date with states, inputs and parameters. */
#ifdef MODEL_SAMPLED
static void evaluate(Instance *inst) {
    /* in initialisation mode the outputs follow the parameters set so far; afterwards they
       change only in doStep */
    if (inst->s.mode == MODE_INITIALIZATION) {
        char msg[512];
        if (model_sampled_start(inst->s.R, inst->s.I, inst->s.X, inst->s.t0, msg, sizeof msg))
            core_log(inst, CORE_WARNING, "logStatusWarning", "outputs at the start time: %s", msg);
    }
}
#else
static void evaluate(Instance *inst) {
    if (inst->s.mode == MODE_INITIALIZATION) {
        model_initialize(inst->s.R, inst->s.I);  /* states follow the initial-value parameters */
        model_evaluate(inst->s.R);
        return;
    }
    if (!inst->s.evaluated) {
        model_evaluate(inst->s.R);
        inst->s.evaluated = 1;
    }
}
#endif

CoreStatus core_enter_initialization(Instance *inst, double start_time) {
    if (core_refuse(inst, MODE_INSTANTIATED, FN(inst, FN_ENTER_INIT))) return CORE_ERROR;
    if (!isfinite(start_time)) {
        core_log(inst, CORE_ERROR, "logStatusError", "start time %g s is out of range; allowed: a finite number", start_time);
        return CORE_ERROR;
    }
    inst->s.time = start_time;
#ifdef MODEL_SAMPLED
    inst->s.t0 = start_time;
#endif
    inst->s.mode = MODE_INITIALIZATION;
    return CORE_OK;
}

CoreStatus core_exit_initialization(Instance *inst) {
    if (core_refuse(inst, MODE_INITIALIZATION, FN(inst, FN_EXIT_INIT))) return CORE_ERROR;
    char msg[512];
#ifdef MODEL_SAMPLED
    /* every parameter was checked when it was set */
    if (model_sampled_start(inst->s.R, inst->s.I, inst->s.X, inst->s.t0, msg, sizeof msg)) return fail(inst, "%s", msg);
    inst->s.mode = MODE_STEP;
    return CORE_OK;
#else
    if (model_check_parameters(inst->s.R, inst->s.I, msg, sizeof msg)) return fail(inst, "%s", msg);
    model_initialize(inst->s.R, inst->s.I);
    inst->s.evaluated = 0;
    inst->s.mode = inst->kind == KIND_CS ? MODE_STEP : MODE_EVENT;
    evaluate(inst);
    return CORE_OK;
#endif
}

CoreStatus core_terminate(Instance *inst) {
    if (core_refuse(inst, MODE_EVENT | MODE_CONTINUOUS | MODE_STEP, FN(inst, FN_TERMINATE))) return CORE_ERROR;
    inst->s.mode = MODE_TERMINATED;
    return CORE_OK;
}

static int check_vr(Instance *inst, unsigned vr, int integer) {
    const unsigned lo = integer ? N_REALS : 0, hi = integer ? N_REALS + N_INTEGERS : N_REALS;
    if (vr >= lo && vr < hi) return 0;
    core_log(inst, CORE_ERROR, "logStatusError", "unknown %s value reference %u",
             FN(inst, integer ? FN_TYPE_INTEGER : FN_TYPE_REAL), vr);
    return 1;
}

/* May variable vr be set in the current mode? Inputs: always; fixed parameters and exact
 * start values: before initialisation ends; calculated variables: never. */
static int check_settable(Instance *inst, unsigned vr) {
    const int c = VAR_CAUSALITY[vr];
    if (c == CAUSALITY_INPUT) return 0;
    if (c == CAUSALITY_PARAMETER && (inst->s.mode & (MODE_INSTANTIATED | MODE_INITIALIZATION))) return 0;
    if (c == CAUSALITY_PARAMETER && VAR_TUNABLE(vr) && (inst->s.mode & (MODE_EVENT | MODE_STEP))) return 0;
    core_log(inst, CORE_ERROR, "logStatusError", "variable %s (value reference %u) cannot be set in state %s%s",
             VAR_NAMES[vr], vr, mode_name(inst->s.mode),
             c == CAUSALITY_PARAMETER ? " (a fixed parameter: set it before initialisation ends)"
                                      : " (it is computed by the model)");
    return 1;
}

CoreStatus core_get_time(Instance *inst, double *value) {
    if (core_refuse(inst, ALLOWED_GET, FN(inst, FN_GET_TIME))) return CORE_ERROR;
    if (value) *value = inst->s.time;
    return CORE_OK;
}

/* Refuse the whole call (nothing stored) if one of the values is invalid for its variable; the
   instance is then in the error state, as after any other FMI error. */
static int check_values(Instance *inst, const unsigned *vr, size_t n, const double *rvalue, const int *ivalue) {
#ifdef MODEL_CHECK_ON_SET
    char msg[512];
    for (size_t i = 0; i < n; i++) {
        if (model_check_value(vr[i], rvalue ? rvalue[i] : (double)ivalue[i], msg, sizeof msg)) {
            fail(inst, "%s", msg);
            return 1;
        }
    }
#else
    (void)inst; (void)vr; (void)n; (void)rvalue; (void)ivalue;
#endif
    return 0;
}

CoreStatus core_get_real(Instance *inst, const unsigned *vr, size_t n, double *value) {
    if (core_refuse(inst, ALLOWED_GET, FN(inst, FN_GET_REAL))) return CORE_ERROR;
    if (n && (!vr || !value)) return fail(inst, "%s: NULL argument", FN(inst, FN_GET_REAL));
    for (size_t i = 0; i < n; i++) if (check_vr(inst, vr[i], 0)) return CORE_ERROR;
    if (inst->s.mode != MODE_ERROR) evaluate(inst);
    for (size_t i = 0; i < n; i++) value[i] = inst->s.R[vr[i]];
    return CORE_OK;
}

CoreStatus core_set_real(Instance *inst, const unsigned *vr, size_t n, const double *value) {
    if (core_refuse(inst, MODE_INSTANTIATED | MODE_INITIALIZATION | MODE_EVENT | MODE_CONTINUOUS | MODE_STEP, FN(inst, FN_SET_REAL)))
        return CORE_ERROR;
    if (n && (!vr || !value)) return fail(inst, "%s: NULL argument", FN(inst, FN_SET_REAL));
    for (size_t i = 0; i < n; i++)
        if (check_vr(inst, vr[i], 0) || check_settable(inst, vr[i])) return CORE_ERROR;
    if (check_values(inst, vr, n, value, NULL)) return CORE_ERROR;
    for (size_t i = 0; i < n; i++) inst->s.R[vr[i]] = value[i];
    inst->s.evaluated = 0;
    return CORE_OK;
}

CoreStatus core_get_integer(Instance *inst, const unsigned *vr, size_t n, int *value) {
    if (core_refuse(inst, ALLOWED_GET, FN(inst, FN_GET_INTEGER))) return CORE_ERROR;
    if (n && (!vr || !value)) return fail(inst, "%s: NULL argument", FN(inst, FN_GET_INTEGER));
    for (size_t i = 0; i < n; i++) if (check_vr(inst, vr[i], 1)) return CORE_ERROR;
    for (size_t i = 0; i < n; i++) value[i] = inst->s.I[vr[i] - N_REALS];
    return CORE_OK;
}

CoreStatus core_set_integer(Instance *inst, const unsigned *vr, size_t n, const int *value) {
    if (core_refuse(inst, MODE_INSTANTIATED | MODE_INITIALIZATION | MODE_EVENT | MODE_CONTINUOUS | MODE_STEP, FN(inst, FN_SET_INTEGER)))
        return CORE_ERROR;
    if (n && (!vr || !value)) return fail(inst, "%s: NULL argument", FN(inst, FN_SET_INTEGER));
    for (size_t i = 0; i < n; i++)
        if (check_vr(inst, vr[i], 1) || check_settable(inst, vr[i])) return CORE_ERROR;
    if (check_values(inst, vr, n, NULL, value)) return CORE_ERROR;
    for (size_t i = 0; i < n; i++) inst->s.I[vr[i] - N_REALS] = value[i];
    return CORE_OK;
}

/* ---- co-simulation ---- */

static CoreStatus check_step(Instance *inst, double t, double h) {
    if (core_refuse(inst, MODE_STEP, FN(inst, FN_DO_STEP))) return CORE_ERROR;
    char msg[512];
    if (!(h > 0.0) || !isfinite(h)) {
        snprintf(msg, sizeof msg, "communication step size %g s is out of range; allowed: 0 < h < inf", h);
        return fail(inst, "%s", msg);
    }
    if (fabs(t - inst->s.time) > 1e-9 * (1.0 + fabs(t))) {
        snprintf(msg, sizeof msg, "communication point %.17g s differs from the FMU time %.17g s", t, inst->s.time);
        return fail(inst, "%s", msg);
    }
    if (model_check_inputs(inst->s.R, msg, sizeof msg)) return fail(inst, "%s", msg);
    return CORE_OK;
}

#ifdef MODEL_SAMPLED
CoreStatus core_do_step(Instance *inst, double t, double h) {
    if (check_step(inst, t, h) != CORE_OK) return CORE_ERROR;
    char msg[512];
#ifndef MODEL_STEP_MULTIPLES  /* a closed loop checks h itself: a whole number of periods */
    if (!MODEL_KIND_SOURCE && !inst->s.warned && fabs(h - MODEL_PERIOD) > 1e-9 * MODEL_PERIOD) {
        inst->s.warned = 1;  /* once per instance: the integrators of a sampled law assume the period */
        core_log(inst, CORE_WARNING, "logStatusWarning",
                 "communication step %.17g s differs from the sample period %.17g s: the model's discrete "
                 "dynamics assume the period", h, (double)MODEL_PERIOD);
    }
#endif
    if (model_sampled_step(inst->s.R, inst->s.I, inst->s.X, inst->s.t0, t, h, msg, sizeof msg)) return fail(inst, "%s", msg);
    inst->s.time = t + h;
    return CORE_OK;
}

/* a sampled model has no continuous states and no model exchange interface */
static CoreStatus no_continuous_states(Instance *inst, const char *function) {
    if (core_refuse(inst, 0, function)) return CORE_ERROR;
    return CORE_ERROR;
}
CoreStatus core_set_time(Instance *inst, double t) { (void)t; return no_continuous_states(inst, FN(inst, FN_SET_TIME)); }
CoreStatus core_set_states(Instance *inst, const double *x, size_t n) {
    (void)x; (void)n; return no_continuous_states(inst, FN(inst, FN_SET_STATES));
}
CoreStatus core_get_states(Instance *inst, double *x, size_t n) {
    (void)x; (void)n; return no_continuous_states(inst, FN(inst, FN_GET_STATES));
}
CoreStatus core_get_derivatives(Instance *inst, double *dx, size_t n) {
    (void)dx; (void)n; return no_continuous_states(inst, FN(inst, FN_GET_DERIVATIVES));
}
CoreStatus core_get_nominals(Instance *inst, double *x, size_t n) {
    (void)x; if (!inst) return CORE_ERROR;
    if (n == 0) return CORE_OK;
    core_log(inst, CORE_ERROR, "logStatusError", "%s: the model has no continuous states", FN(inst, FN_GET_NOMINALS));
    return CORE_ERROR;
}
CoreStatus core_directional_derivative(Instance *inst, const unsigned *unknown, size_t n_unknown,
                                       const unsigned *known, size_t n_known,
                                       const double *dknown, double *dunknown) {
    (void)unknown; (void)n_unknown; (void)known; (void)n_known; (void)dknown; (void)dunknown;
    if (!inst) return CORE_ERROR;
    core_log(inst, CORE_ERROR, "logStatusError", "%s: not provided by this FMU", FN(inst, FN_DIRECTIONAL));
    return CORE_ERROR;
}
#else
/* fixed-step RK4 with zero-order-hold inputs (rk4.h) */
#include "rk4.h"

CoreStatus core_do_step(Instance *inst, double t, double h) {
    if (check_step(inst, t, h) != CORE_OK) return CORE_ERROR;
    char msg[512];
    const int bad = rk4_advance(inst->s.R, inst->s.I, h);
    if (bad >= 0) {
        snprintf(msg, sizeof msg, "state %s became non-finite in the step from t = %g s", VAR_NAMES[STATE_VR[bad]], t);
        return fail(inst, "%s", msg);
    }
    inst->s.evaluated = 1;
    inst->s.time = t + h;
    return CORE_OK;
}

/* ---- model exchange ---- */

CoreStatus core_set_time(Instance *inst, double t) {
    if (core_refuse(inst, MODE_EVENT | MODE_CONTINUOUS, FN(inst, FN_SET_TIME))) return CORE_ERROR;
    inst->s.time = t;
    return CORE_OK;
}

static int check_nx(Instance *inst, size_t n, const char *function) {
    if (n == N_STATES) return 0;
    core_log(inst, CORE_ERROR, "logStatusError", "%s: %zu states requested, the model has %d", function, n, N_STATES);
    return 1;
}

CoreStatus core_set_states(Instance *inst, const double *x, size_t n) {
    if (core_refuse(inst, MODE_CONTINUOUS, FN(inst, FN_SET_STATES)) || check_nx(inst, n, FN(inst, FN_SET_STATES)) || !x)
        return CORE_ERROR;
    /* All or nothing: a rejected vector leaves the states as they were, so the caller can go on
       (e.g. retry with a smaller step) instead of integrating NaN. */
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(x[i])) {
            core_log(inst, CORE_ERROR, "logStatusError",
                     "%s: state %s = %g is not finite; states left unchanged", FN(inst, FN_SET_STATES),
                     VAR_NAMES[STATE_VR[i]], x[i]);
            return CORE_ERROR;
        }
    }
    for (size_t i = 0; i < n; i++) inst->s.R[STATE_VR[i]] = x[i];
    inst->s.evaluated = 0;
    return CORE_OK;
}

CoreStatus core_get_states(Instance *inst, double *x, size_t n) {
    if (core_refuse(inst, ALLOWED_GET, FN(inst, FN_GET_STATES)) || check_nx(inst, n, FN(inst, FN_GET_STATES)) || !x)
        return CORE_ERROR;
    if (inst->s.mode != MODE_ERROR) evaluate(inst);
    for (size_t i = 0; i < n; i++) x[i] = inst->s.R[STATE_VR[i]];
    return CORE_OK;
}

CoreStatus core_get_derivatives(Instance *inst, double *dx, size_t n) {
    if (core_refuse(inst, ALLOWED_GET & ~MODE_ERROR, FN(inst, FN_GET_DERIVATIVES)) || check_nx(inst, n, FN(inst, FN_GET_DERIVATIVES)) || !dx)
        return CORE_ERROR;
    char msg[512];
    if (model_check_inputs(inst->s.R, msg, sizeof msg)) return fail(inst, "%s", msg);
    evaluate(inst);
    for (size_t i = 0; i < n; i++) dx[i] = inst->s.R[DERIVATIVE_VR[i]];
    return CORE_OK;
}

CoreStatus core_get_nominals(Instance *inst, double *x, size_t n) {
    if (core_refuse(inst, ~0, FN(inst, FN_GET_NOMINALS)) || check_nx(inst, n, FN(inst, FN_GET_NOMINALS)) || !x)
        return CORE_ERROR;
    for (size_t i = 0; i < n; i++) x[i] = 1.0;
    return CORE_OK;
}

CoreStatus core_directional_derivative(Instance *inst, const unsigned *unknown, size_t n_unknown,
                                       const unsigned *known, size_t n_known,
                                       const double *dknown, double *dunknown) {
    if (core_refuse(inst, MODE_INITIALIZATION | MODE_EVENT | MODE_CONTINUOUS | MODE_STEP | MODE_TERMINATED,
                    FN(inst, FN_DIRECTIONAL)))
        return CORE_ERROR;
    if ((n_known && (!known || !dknown)) || (n_unknown && (!unknown || !dunknown))) {
        core_log(inst, CORE_ERROR, "logStatusError", "%s: NULL argument", FN(inst, FN_DIRECTIONAL));
        return CORE_ERROR;
    }
    double seed[N_REALS] = {0}, out[N_REALS] = {0};
    for (size_t j = 0; j < n_known; j++) {
        const unsigned vr = known[j];
        if (check_vr(inst, vr, 0)) return CORE_ERROR;
        if (!VAR_IS_STATE[vr] && VAR_CAUSALITY[vr] != CAUSALITY_INPUT) {
            core_log(inst, CORE_ERROR, "logStatusError",
                     "%s: known %s is neither a state nor an input", FN(inst, FN_DIRECTIONAL), VAR_NAMES[vr]);
            return CORE_ERROR;
        }
        seed[vr] += dknown[j];
    }
    for (size_t i = 0; i < n_unknown; i++) {
        const unsigned vr = unknown[i];
        if (check_vr(inst, vr, 0)) return CORE_ERROR;
        if (!VAR_IS_DERIVATIVE[vr] && VAR_CAUSALITY[vr] != CAUSALITY_OUTPUT) {
            core_log(inst, CORE_ERROR, "logStatusError",
                     "%s: unknown %s is neither a state derivative nor an output", FN(inst, FN_DIRECTIONAL), VAR_NAMES[vr]);
            return CORE_ERROR;
        }
    }
    evaluate(inst);
    model_directional(inst->s.R, seed, out);
    for (size_t i = 0; i < n_unknown; i++) dunknown[i] = out[unknown[i]];
    return CORE_OK;
}
#endif

/* ---- FMU state: get/set/serialise a copy of the snapshot ---- */

static void checksum(const char *p, size_t n, unsigned char out[8]) {
    unsigned long long h = 1469598103934665603ULL;
    for (size_t i = 0; i < n; i++) { h ^= (unsigned char)p[i]; h *= 1099511628211ULL; }
    for (int i = 0; i < 8; i++) out[i] = (unsigned char)(h >> (8 * i));
}

/* A state that could have come from GetFMUState of an instance of this kind: known mode, never
   the error state (GetFMUState refuses there). */
static int snapshot_plausible(const Snapshot *s, int kind) {
    const int cs = MODE_INITIALIZATION | MODE_INSTANTIATED | MODE_STEP | MODE_TERMINATED;
    const int me = MODE_INITIALIZATION | MODE_INSTANTIATED | MODE_EVENT | MODE_CONTINUOUS | MODE_TERMINATED;
    if (s->kind != kind) return 0;
    if (s->mode == 0 || (s->mode & (s->mode - 1))) return 0;  /* exactly one mode bit */
    return (s->mode & (kind == KIND_CS ? cs : me)) != 0;
}

#define SNAPSHOT_MAGIC "FMUCORE1"

/* An FMU state handed to the importer: the snapshot plus the list links of its owner, so the
   owner frees forgotten states in FreeInstance; the tag catches a pointer that is not one. */
#define BOX_TAG 0x53544154u
typedef struct StateBox {
    Snapshot s;
    unsigned tag;
    Instance *owner;
    struct StateBox *prev, *next;
} StateBox;

static StateBox *box_of(Instance *inst, const void *state, const char *function) {
    StateBox *b = (StateBox *)state;
    if (!b || b->tag != BOX_TAG) {
        core_log(inst, CORE_ERROR, "logStatusError", "%s: not an FMU state of this FMU", function);
        return NULL;
    }
    return b;
}

static StateBox *new_box(Instance *inst) {
    StateBox *b = calloc(1, sizeof(StateBox));
    if (!b) return NULL;
    b->tag = BOX_TAG;
    b->owner = inst;
    b->next = inst->states;
    if (b->next) ((StateBox *)b->next)->prev = b;
    inst->states = b;
    return b;
}

static void free_box(StateBox *b) {
    Instance *o = b->owner;
    if (b->prev) b->prev->next = b->next; else o->states = b->next;
    if (b->next) b->next->prev = b->prev;
    b->tag = 0;
    free(b);
}

static void free_all_states(Instance *inst) {
    while (inst->states) free_box((StateBox *)inst->states);
}

CoreStatus core_get_snapshot(Instance *inst, void **state) {
    if (core_refuse(inst, ~MODE_ERROR, FN(inst, FN_GET_STATE))) return CORE_ERROR;
    if (!state) { core_log(inst, CORE_ERROR, "logStatusError", "%s: NULL argument", FN(inst, FN_GET_STATE)); return CORE_ERROR; }
    StateBox *b = *state ? box_of(inst, *state, FN(inst, FN_GET_STATE)) : new_box(inst);
    if (!b) { if (!*state) core_log(inst, CORE_ERROR, "logStatusError", "%s: out of memory", FN(inst, FN_GET_STATE)); return CORE_ERROR; }
    memcpy(&b->s, &inst->s, sizeof(Snapshot));
    *state = b;
    return CORE_OK;
}

CoreStatus core_set_snapshot(Instance *inst, const void *state) {
    if (core_refuse(inst, ~MODE_ERROR, FN(inst, FN_SET_STATE))) return CORE_ERROR;
    if (!state) { core_log(inst, CORE_ERROR, "logStatusError", "%s: NULL state", FN(inst, FN_SET_STATE)); return CORE_ERROR; }
    const StateBox *b = box_of(inst, state, FN(inst, FN_SET_STATE));
    if (!b) return CORE_ERROR;
    const Snapshot *snap = &b->s;
    if (snap->kind == (int)inst->kind && !snapshot_plausible(snap, inst->kind)) {
        core_log(inst, CORE_ERROR, "logStatusError", "%s: not a state of this FMU", FN(inst, FN_SET_STATE));
        return CORE_ERROR;
    }
    if (snap->kind != (int)inst->kind) {
        core_log(inst, CORE_ERROR, "logStatusError", "%s: the state is of a %s instance, this one is %s", FN(inst, FN_SET_STATE),
                 snap->kind == KIND_CS ? "co-simulation" : "model-exchange",
                 inst->kind == KIND_CS ? "co-simulation" : "model-exchange");
        return CORE_ERROR;
    }
    memcpy(&inst->s, snap, sizeof(Snapshot));
    return CORE_OK;
}

CoreStatus core_free_snapshot(Instance *inst, void *state) {
    if (!state) return CORE_OK;  /* FMI: freeing NULL is a no-op */
    StateBox *b = box_of(inst, state, FN(inst, FN_FREE_STATE));
    if (!b) return CORE_ERROR;
    free_box(b);
    return CORE_OK;
}

/* layout: magic, model GUID (fixed width), the snapshot bytes, an FNV-1a checksum of them */
#define GUID_FIELD 64
#define PAYLOAD (sizeof(SNAPSHOT_MAGIC) + GUID_FIELD)

size_t core_serialized_size(void) { return PAYLOAD + sizeof(Snapshot) + 8; }

CoreStatus core_serialize(Instance *inst, const void *state, char *buf, size_t size) {
    const StateBox *b = state ? box_of(inst, state, FN(inst, FN_SERIALIZE)) : NULL;
    if (!b || !buf || size < core_serialized_size()) {
        core_log(inst, CORE_ERROR, "logStatusError", "%s: buffer of %zu bytes, %zu needed", FN(inst, FN_SERIALIZE), size, core_serialized_size());
        return CORE_ERROR;
    }
    memset(buf, 0, core_serialized_size());
    memcpy(buf, SNAPSHOT_MAGIC, sizeof(SNAPSHOT_MAGIC));
    strncpy(buf + sizeof(SNAPSHOT_MAGIC), MODEL_GUID, GUID_FIELD - 1);
    memcpy(buf + PAYLOAD, &b->s, sizeof(Snapshot));
    checksum(buf, PAYLOAD + sizeof(Snapshot), (unsigned char *)buf + PAYLOAD + sizeof(Snapshot));
    return CORE_OK;
}

CoreStatus core_deserialize(Instance *inst, const char *buf, size_t size, void **state) {
    char guid[GUID_FIELD] = {0};
    strncpy(guid, MODEL_GUID, GUID_FIELD - 1);
    if (!buf || !state || size != core_serialized_size() || memcmp(buf, SNAPSHOT_MAGIC, sizeof(SNAPSHOT_MAGIC)) ||
        memcmp(buf + sizeof(SNAPSHOT_MAGIC), guid, GUID_FIELD)) {
        core_log(inst, CORE_ERROR, "logStatusError", "%s: not a serialised state of this model (%zu bytes)", FN(inst, FN_DESERIALIZE), size);
        return CORE_ERROR;
    }
    unsigned char sum[8];
    checksum(buf, PAYLOAD + sizeof(Snapshot), sum);
    Snapshot tmp;
    memcpy(&tmp, buf + PAYLOAD, sizeof(Snapshot));
    if (memcmp(sum, buf + PAYLOAD + sizeof(Snapshot), 8) || !snapshot_plausible(&tmp, tmp.kind == KIND_CS ? KIND_CS : KIND_ME)) {
        /* a state of the other kind passes here; SetFMUState refuses it with its own message */
        core_log(inst, CORE_ERROR, "logStatusError", "%s: the serialised state is corrupted (checksum or contents)", FN(inst, FN_DESERIALIZE));
        return CORE_ERROR;
    }
    StateBox *s = *state ? box_of(inst, *state, FN(inst, FN_DESERIALIZE)) : new_box(inst);
    if (!s) { if (!*state) core_log(inst, CORE_ERROR, "logStatusError", "%s: out of memory", FN(inst, FN_DESERIALIZE)); return CORE_ERROR; }
    memcpy(&s->s, &tmp, sizeof(Snapshot));
    *state = s;
    return CORE_OK;
}
