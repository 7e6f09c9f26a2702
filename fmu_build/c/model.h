/* What a model provides to the generic FMI layers (fmu_core.c, fmi2_api.c, fmi3_api.c).
 *
 * The generic layers know the model only through this header and the generated table
 * model_vars.h (value references, names, causalities, start values). All model variables live
 * in one array R[] of doubles indexed by value reference, plus I[] for the Integers; a model
 * function reads parameters, inputs and states from R and writes what it computes into R.
 */
#ifndef MODEL_H
#define MODEL_H

#include <stddef.h>
#include "model_vars.h"

/* Check the inputs before a step or a derivative evaluation (finite values). On a violation
 * write the message into msg and return nonzero. */
int model_check_inputs(const double *R, char *msg, size_t len);

/* Optional features, switched on by macros in model_vars.h (the plant uses none of them):
 *
 *   MODEL_HAS_ME 0       co-simulation only: ModelExchange instantiation is refused
 *   MODEL_SAMPLED        a sampled model (sampled_model.c): doStep is one sample of
 *                        model_sampled_step on the discrete state X[N_DISCRETE] instead of RK4 on
 *                        model_evaluate; no continuous states, no directional derivatives
 *   MODEL_CHECK_ON_SET   every value set through SetReal/SetInteger is checked by
 *                        model_check_value before it is stored: an out-of-range value is refused
 *                        by the setter's own return status
 *   VAR_TUNABLE(vr)      nonzero for a parameter that may change after initialisation
 */
/* The FMI 3 independent variable `time` has the value reference after the last variable. */
#define TIME_VR ((unsigned)(N_REALS + N_INTEGERS))

#ifndef MODEL_HAS_ME
#define MODEL_HAS_ME 1
#endif
#ifndef N_DISCRETE
#define N_DISCRETE 0
#endif
#ifndef VAR_TUNABLE
#define VAR_TUNABLE(vr) 0
#endif

#ifdef MODEL_CHECK_ON_SET
/* Would storing value in variable vr be valid? Else write "name = value is out of range;
 * allowed: ..." into msg and return nonzero. */
int model_check_value(unsigned vr, double value, char *msg, size_t len);
#endif

#ifdef MODEL_SAMPLED
/* Leaving or reading in initialisation mode, with the parameters set so far: X = init(p) and the
 * outputs at the start time t0 (0 for a sampled model without feedthrough, the sample at t0 for a
 * source). Returns nonzero with a message if the model cannot be evaluated. */
int model_sampled_start(double *R, const int *I, double *X, double t0, char *msg, size_t len);

/* doStep(t, h): one sample (see fmu_build/sampled.py for the timing of each kind). t0 is the
 * start time (for the time grid). Returns nonzero with a message on failure (R and X are then
 * unchanged). */
int model_sampled_step(double *R, const int *I, double *X, double t0, double t, double h, char *msg, size_t len);
#else
/* Check the parameters; on a violation write "name = value is out of range; allowed: ..." into
 * msg and return nonzero. Called on leaving initialisation mode. */
int model_check_parameters(const double *R, const int *I, char *msg, size_t len);


/* Set the states from the initial-value parameters. */
void model_initialize(double *R, const int *I);

/* From parameters, inputs and states in R, compute the state derivatives and the algebraic
 * outputs into R. */
void model_evaluate(double *R);

/* Forward-mode directional derivative: seed[] holds increments of the states and inputs (zero
 * elsewhere); out[] receives the matching increment of every state derivative and output. */
void model_directional(const double *R, const double *seed, double *out);

/* Number of RK4 sub-steps for a communication step of length h. */
int model_substeps(const double *R, const int *I, double h);
#endif

#ifdef MODEL_EXACT_STATES
/* Optional (model_vars.h defines MODEL_EXACT_STATES): overwrite in x the states the model
 * integrates in closed form, at time s in {0, hs/2, hs} of an RK4 sub-step of length hs that
 * starts from x0 (inputs held). At s = 0 the value fed to the first stage. */
void model_exact_states(const double *R, const double *x0, double hs, double s, double *x);
#endif

#endif
