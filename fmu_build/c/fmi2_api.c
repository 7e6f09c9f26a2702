/* FMI 2.0 API layer: maps the fmi2 functions onto fmu_core. No model knowledge. */
#include "fp_contract.h"   /* first: no FMA contraction, whatever the flags */
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"
#include "fmu_core.h"

typedef struct {
    fmi2CallbackFunctions cb;
    fmi2Boolean logging_on;
} Env2;

static void log_fmi2(Instance *inst, CoreStatus status, const char *category, const char *message) {
    Env2 *env = (Env2 *)inst->env;
    if (env && env->cb.logger)
        env->cb.logger(env->cb.componentEnvironment, inst->name, (fmi2Status)status, category, "%s", message);
}

/* fmu_core's messages name the fmi2 function called (CoreName order) */
static const char *const NAMES2[FN_COUNT] = {
    "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2GetReal (time)",
    "fmi2GetReal", "fmi2SetReal", "fmi2GetInteger", "fmi2SetInteger", "fmi2DoStep", "fmi2SetTime",
    "fmi2SetContinuousStates", "fmi2GetContinuousStates", "fmi2GetDerivatives",
    "fmi2GetNominalsOfContinuousStates", "fmi2GetDirectionalDerivative", "fmi2GetFMUstate",
    "fmi2SetFMUstate", "fmi2FreeFMUstate", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
    "Real", "Integer"};

#define INST ((Instance *)c)
#define GUARD(allowed, fn) if (core_refuse(INST, (allowed), fn)) return fmi2Error

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories, const fmi2String categories[]) {
    (void)nCategories; (void)categories;
    if (!c) return fmi2Error;
    INST->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation; (void)visible;
    if (fmuType != fmi2CoSimulation && (fmuType != fmi2ModelExchange || !MODEL_HAS_ME)) {
        if (functions && functions->logger)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                              "fmuType %d is not provided by this FMU", (int)fmuType);
        return NULL;
    }
    Env2 *env = calloc(1, sizeof(Env2));
    if (!env) return NULL;
    if (functions) env->cb = *functions;
    Instance *inst = core_new(instanceName, fmuType == fmi2CoSimulation ? KIND_CS : KIND_ME, log_fmi2, env, loggingOn, NAMES2);
    if (!inst) { free(env); return NULL; }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        core_log(inst, CORE_ERROR, "logStatusError", "GUID '%s' does not match this FMU's '%s'",
                 fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        core_free(inst); free(env);
        return NULL;
    }
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    free(INST->env);
    core_free(INST);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    GUARD(MODE_INSTANTIATED, "fmi2SetupExperiment");
    INST->s.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    if (!c) return fmi2Error;
    return (fmi2Status)core_enter_initialization(INST, INST->s.time);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    if (!c) return fmi2Error;
    return (fmi2Status)core_exit_initialization(INST);
}

fmi2Status fmi2Terminate(fmi2Component c) { return c ? (fmi2Status)core_terminate(INST) : fmi2Error; }

fmi2Status fmi2Reset(fmi2Component c) {
    if (!c) return fmi2Error;
    core_reset(INST);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return c ? (fmi2Status)core_get_real(INST, vr, nvr, value) : fmi2Error;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return c ? (fmi2Status)core_get_integer(INST, vr, nvr, value) : fmi2Error;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return c ? (fmi2Status)core_set_real(INST, vr, nvr, value) : fmi2Error;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    return c ? (fmi2Status)core_set_integer(INST, vr, nvr, value) : fmi2Error;
}

/* the model has no Boolean or String variables */
static fmi2Status no_such_type(fmi2Component c, size_t nvr, const char *fn) {
    if (!c) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    core_log(INST, CORE_ERROR, "logStatusError", "%s: this FMU has no variables of that type", fn);
    return fmi2Error;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    (void)vr; (void)value; return no_such_type(c, nvr, "fmi2GetBoolean");
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr; (void)value; return no_such_type(c, nvr, "fmi2GetString");
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    (void)vr; (void)value; return no_such_type(c, nvr, "fmi2SetBoolean");
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr; (void)value; return no_such_type(c, nvr, "fmi2SetString");
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    return c ? (fmi2Status)core_get_snapshot(INST, (void **)FMUstate) : fmi2Error;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    return c ? (fmi2Status)core_set_snapshot(INST, FMUstate) : fmi2Error;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    if (!c || !FMUstate) return fmi2Error;
    const CoreStatus status = core_free_snapshot(INST, *FMUstate);
    if (status == CORE_OK) *FMUstate = NULL;
    return (fmi2Status)status;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    if (!c || !size) return fmi2Error;
    *size = core_serialized_size();
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    return c ? (fmi2Status)core_serialize(INST, FMUstate, serializedState, size) : fmi2Error;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size, fmi2FMUstate *FMUstate) {
    return c ? (fmi2Status)core_deserialize(INST, serializedState, size, (void **)FMUstate) : fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    return c ? (fmi2Status)core_directional_derivative(INST, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown)
             : fmi2Error;
}

/* ---- model exchange: the model has no events ---- */

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    GUARD(MODE_EVENT | MODE_CONTINUOUS, "fmi2EnterEventMode");
    INST->s.mode = MODE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    GUARD(MODE_EVENT, "fmi2NewDiscreteStates");
    if (info) {
        info->newDiscreteStatesNeeded = fmi2False;
        info->terminateSimulation = fmi2False;
        info->nominalsOfContinuousStatesChanged = fmi2False;
        info->valuesOfContinuousStatesChanged = fmi2False;
        info->nextEventTimeDefined = fmi2False;
        info->nextEventTime = 0.0;
    }
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    GUARD(MODE_EVENT, "fmi2EnterContinuousTimeMode");
    INST->s.mode = MODE_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    GUARD(MODE_CONTINUOUS, "fmi2CompletedIntegratorStep");
    if (enterEventMode) *enterEventMode = fmi2False;
    if (terminateSimulation) *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) { return c ? (fmi2Status)core_set_time(INST, time) : fmi2Error; }

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    return c ? (fmi2Status)core_set_states(INST, x, nx) : fmi2Error;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    return c ? (fmi2Status)core_get_derivatives(INST, derivatives, nx) : fmi2Error;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators;
    if (!c) return fmi2Error;
    if (ni == 0) return fmi2OK;
    core_log(INST, CORE_ERROR, "logStatusError", "fmi2GetEventIndicators: the model has no event indicators, %zu requested", ni);
    return fmi2Error;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    return c ? (fmi2Status)core_get_states(INST, x, nx) : fmi2Error;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    return c ? (fmi2Status)core_get_nominals(INST, x_nominal, nx) : fmi2Error;
}

/* ---- co-simulation ---- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    return no_such_type(c, nvr, "fmi2SetRealInputDerivatives (canInterpolateInputs is false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    return no_such_type(c, nvr, "fmi2GetRealOutputDerivatives (maxOutputDerivativeOrder is 0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    return c ? (fmi2Status)core_do_step(INST, currentCommunicationPoint, communicationStepSize) : fmi2Error;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    GUARD(MODE_STEP, "fmi2CancelStep");
    return fmi2OK;  /* doStep is synchronous: nothing to cancel */
}

static fmi2Status status_query(fmi2Component c, const char *fn) {
    if (!c) return fmi2Error;
    core_log(INST, CORE_ERROR, "logStatusError", "%s: doStep is synchronous, no status to report", fn);
    return fmi2Discard;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s; (void)value; return status_query(c, "fmi2GetStatus");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (c && s == fmi2LastSuccessfulTime && value) { *value = INST->s.time; return fmi2OK; }
    return status_query(c, "fmi2GetRealStatus");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value; return status_query(c, "fmi2GetIntegerStatus");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)s; (void)value; return status_query(c, "fmi2GetBooleanStatus");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value; return status_query(c, "fmi2GetStringStatus");
}
