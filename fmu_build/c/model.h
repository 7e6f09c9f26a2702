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

/* Check the parameters; on a violation write "name = value is out of range; allowed: ..." into
 * msg and return nonzero. Called on leaving initialisation mode. */
int model_check_parameters(const double *R, const int *I, char *msg, size_t len);

/* Check the inputs before a step or a derivative evaluation (finite values). Same convention. */
int model_check_inputs(const double *R, char *msg, size_t len);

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

#ifdef MODEL_EXACT_STATES
/* Optional (model_vars.h defines MODEL_EXACT_STATES): overwrite in x the states the model
 * integrates in closed form, at time s in {0, hs/2, hs} of an RK4 sub-step of length hs that
 * starts from x0 (inputs held). At s = 0 the value fed to the first stage. */
void model_exact_states(const double *R, const double *x0, double hs, double s, double *x);
#endif

#endif
