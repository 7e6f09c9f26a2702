/* Between the closed-loop model (closed_loop_model.c, its own variable table model_vars.h) and
 * the plant compiled inside it (closed_loop_plant.c, the plant's table plant_vars.h): plain
 * arrays only, so neither needs the other's table. PR is the plant's R[] (value references of
 * fmu_build/plant_variables.py, PVR_* in model_vars.h), n_substeps its one Integer.
 */
#ifndef CLOSED_LOOP_H
#define CLOSED_LOOP_H

#include <stddef.h>

/* The closed loop's one entry point beyond the FMI functions (nwmr_closed_loop_run) is exported
 * the way the FMI headers export theirs: dllexport from a Windows DLL (where only what is marked
 * is exported), default visibility where the build hides everything else (-fvisibility=hidden),
 * nothing for another compiler. */
#if defined(_WIN32) || defined(__CYGWIN__)
#define NWMR_EXPORT __declspec(dllexport)
#elif defined(__GNUC__) && __GNUC__ >= 4
#define NWMR_EXPORT __attribute__((visibility("default")))
#else
#define NWMR_EXPORT
#endif

/* Number of Reals of the plant's table (the closed loop checks its own copy against it). */
int cl_plant_n_reals(void);

/* PR = the plant's start values (REAL_START of plant_vars.h). */
void cl_plant_defaults(double *PR);

/* Check the parameters in PR (as the plant FMU does on leaving initialisation), set the states
 * from the initial-value parameters and evaluate the outputs. Nonzero with a message on a bad
 * parameter. */
int cl_plant_start(double *PR, int n_substeps, char *msg, size_t len);

/* The plant FMU's doStep(t, h) on PR with the inputs in PR held: input check, RK4, outputs.
 * Nonzero with the plant FMU's message on failure (PR then as before the call). */
int cl_plant_step(double *PR, int n_substeps, double t, double h, char *msg, size_t len);

#endif
