/* Version-independent FMU machinery shared by fmi2_api.c and fmi3_api.c: the instance, the
 * FMI state machine, variable access with permission checks, the fixed-step RK4 of
 * co-simulation, directional derivatives and FMU-state snapshots. No model knowledge: the
 * model is reached only through model.h.
 */
#ifndef FMU_CORE_H
#define FMU_CORE_H

#include <stddef.h>
#include "model.h"

typedef enum { CORE_OK = 0, CORE_WARNING = 1, CORE_DISCARD = 2, CORE_ERROR = 3, CORE_FATAL = 4 } CoreStatus;

typedef enum {
    MODE_INSTANTIATED = 1,     /* after instantiate / reset */
    MODE_INITIALIZATION = 2,   /* between enter and exit initialisation mode */
    MODE_EVENT = 4,            /* ME event mode */
    MODE_CONTINUOUS = 8,       /* ME continuous-time mode */
    MODE_STEP = 16,            /* CS: step complete, ready for the next doStep */
    MODE_TERMINATED = 32,
    MODE_ERROR = 64            /* an error happened: only free/reset/get-log calls */
} Mode;

typedef enum { KIND_ME = 0, KIND_CS = 1 } Kind;

/* Everything that makes up the FMU state; get/set FMU state copy exactly this. */
typedef struct {
    double time;
    double R[N_REALS];
    int I[N_INTEGERS > 0 ? N_INTEGERS : 1];  /* ISO C has no zero-size array (sources without Integers) */
    int mode;
    int evaluated;   /* derivatives and outputs in R are up to date */
    int kind;        /* Kind of the instance it was taken from: ME and CS states do not mix */
#ifdef MODEL_SAMPLED
    double X[N_DISCRETE > 0 ? N_DISCRETE : 1];  /* discrete state of a sampled model */
    double t0;       /* start time (the time grid of a source counts from it) */
    int warned;      /* the step-size warning was logged once */
#endif
} Snapshot;

/* The words the core's messages use for the FMI function (or type) a call came through: each
 * version layer hands core_new its own table, so an FMI 3 binary says fmi3SetFloat64 where an
 * FMI 2 one says fmi2SetReal (a message names the function the importer called). */
typedef enum {
    FN_ENTER_INIT, FN_EXIT_INIT, FN_TERMINATE, FN_GET_TIME, FN_GET_REAL, FN_SET_REAL, FN_GET_INTEGER,
    FN_SET_INTEGER, FN_DO_STEP, FN_SET_TIME, FN_SET_STATES, FN_GET_STATES, FN_GET_DERIVATIVES,
    FN_GET_NOMINALS, FN_DIRECTIONAL, FN_GET_STATE, FN_SET_STATE, FN_FREE_STATE, FN_SERIALIZE,
    FN_DESERIALIZE, FN_TYPE_REAL, FN_TYPE_INTEGER, FN_COUNT
} CoreName;

typedef struct Instance Instance;
typedef void (*LogFunction)(Instance *inst, CoreStatus status, const char *category, const char *message);

struct Instance {
    Snapshot s;
    Kind kind;
    char *name;
    int logging_on;
    LogFunction log;
    void *env;       /* version layer's own data (callbacks, environment pointer) */
    void *states;    /* FMU states this instance allocated and not yet freed (freed with it) */
    const char *const *names;  /* [FN_COUNT]: the version layer's function and type names */
};

Instance *core_new(const char *name, Kind kind, LogFunction log, void *env, int logging_on,
                   const char *const *names);
void core_free(Instance *inst);
void core_reset(Instance *inst);
void core_log(Instance *inst, CoreStatus status, const char *category, const char *fmt, ...);

/* State machine guard: nonzero and a logged error if inst is NULL or not in one of `allowed`. */
int core_refuse(Instance *inst, int allowed, const char *function);

CoreStatus core_enter_initialization(Instance *inst, double start_time);
CoreStatus core_exit_initialization(Instance *inst);
CoreStatus core_terminate(Instance *inst);

/* Current time (the FMI 3 independent variable). */
CoreStatus core_get_time(Instance *inst, double *value);
CoreStatus core_get_real(Instance *inst, const unsigned *vr, size_t n, double *value);
CoreStatus core_set_real(Instance *inst, const unsigned *vr, size_t n, const double *value);
CoreStatus core_get_integer(Instance *inst, const unsigned *vr, size_t n, int *value);
CoreStatus core_set_integer(Instance *inst, const unsigned *vr, size_t n, const int *value);

CoreStatus core_do_step(Instance *inst, double t, double h);

CoreStatus core_set_time(Instance *inst, double t);
CoreStatus core_set_states(Instance *inst, const double *x, size_t n);
CoreStatus core_get_states(Instance *inst, double *x, size_t n);
CoreStatus core_get_derivatives(Instance *inst, double *dx, size_t n);
CoreStatus core_get_nominals(Instance *inst, double *x, size_t n);

CoreStatus core_directional_derivative(Instance *inst, const unsigned *unknown, size_t n_unknown,
                                       const unsigned *known, size_t n_known,
                                       const double *dknown, double *dunknown);

CoreStatus core_get_snapshot(Instance *inst, void **state);
CoreStatus core_set_snapshot(Instance *inst, const void *state);
CoreStatus core_free_snapshot(Instance *inst, void *state);
size_t core_serialized_size(void);
CoreStatus core_serialize(Instance *inst, const void *state, char *buf, size_t size);
CoreStatus core_deserialize(Instance *inst, const char *buf, size_t size, void **state);

#endif
