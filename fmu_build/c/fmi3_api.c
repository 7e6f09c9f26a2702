/* FMI 3.0 API layer: maps the fmi3 functions onto fmu_core. No model knowledge.
 * The model uses Float64 and Int32 variables only; every other type is refused with an error. */
#include "fp_contract.h"   /* first: no FMA contraction, whatever the flags */
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"
#include "fmu_core.h"

typedef struct {
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Env3;

static void log_fmi3(Instance *inst, CoreStatus status, const char *category, const char *message) {
    Env3 *env = (Env3 *)inst->env;
    if (env && env->log) env->log(env->env, (fmi3Status)status, category, message);
}

/* fmu_core's messages name the fmi3 function called (CoreName order) */
static const char *const NAMES3[FN_COUNT] = {
    "fmi3EnterInitializationMode", "fmi3ExitInitializationMode", "fmi3Terminate", "fmi3GetFloat64 (time)",
    "fmi3GetFloat64", "fmi3SetFloat64", "fmi3GetInt32", "fmi3SetInt32", "fmi3DoStep", "fmi3SetTime",
    "fmi3SetContinuousStates", "fmi3GetContinuousStates", "fmi3GetContinuousStateDerivatives",
    "fmi3GetNominalsOfContinuousStates", "fmi3GetDirectionalDerivative", "fmi3GetFMUState",
    "fmi3SetFMUState", "fmi3FreeFMUState", "fmi3SerializeFMUState", "fmi3DeserializeFMUState",
    "Float64", "Int32"};

#define INST ((Instance *)instance)
#define GUARD(allowed, fn) if (core_refuse(INST, (allowed), fn)) return fmi3Error

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories, const fmi3String categories[]) {
    (void)nCategories; (void)categories;
    if (!instance) return fmi3Error;
    INST->logging_on = loggingOn;
    return fmi3OK;
}

static fmi3Instance instantiate(fmi3String name, fmi3String token, Kind kind, fmi3Boolean loggingOn,
                                fmi3InstanceEnvironment environment, fmi3LogMessageCallback logMessage) {
    Env3 *env = calloc(1, sizeof(Env3));
    if (!env) return NULL;
    env->env = environment;
    env->log = logMessage;
    Instance *inst = core_new(name, kind, log_fmi3, env, loggingOn, NAMES3);
    if (!inst) { free(env); return NULL; }
    if (!token || strcmp(token, MODEL_GUID) != 0) {
        core_log(inst, CORE_ERROR, "logStatusError", "instantiationToken '%s' does not match this FMU's '%s'",
                 token ? token : "(null)", MODEL_GUID);
        core_free(inst); free(env);
        return NULL;
    }
    return inst;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                          fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage) {
    (void)resourcePath; (void)visible;
    if (!MODEL_HAS_ME) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "this FMU has no model exchange interface");
        return NULL;
    }
    return instantiate(instanceName, instantiationToken, KIND_ME, loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                         fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath; (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    Instance *inst = instantiate(instanceName, instantiationToken, KIND_CS, loggingOn, instanceEnvironment, logMessage);
    if (inst && eventModeUsed) {
        core_log(inst, CORE_ERROR, "logStatusError", "event mode in co-simulation is not supported (hasEventMode is false)");
        free(inst->env); core_free(inst);
        return NULL;
    }
    return inst;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                               fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "scheduled execution is not supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    if (!instance) return;
    free(INST->env);
    core_free(INST);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    return instance ? (fmi3Status)core_enter_initialization(INST, startTime) : fmi3Error;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    return instance ? (fmi3Status)core_exit_initialization(INST) : fmi3Error;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    GUARD(MODE_EVENT | MODE_CONTINUOUS, "fmi3EnterEventMode");
    INST->s.mode = MODE_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) { return instance ? (fmi3Status)core_terminate(INST) : fmi3Error; }

fmi3Status fmi3Reset(fmi3Instance instance) {
    if (!instance) return fmi3Error;
    core_reset(INST);
    return fmi3OK;
}

static int check_n(Instance *inst, size_t nvr, size_t nvalues, const char *fn) {
    if (nvr == nvalues) return 0;  /* all variables are scalars */
    core_log(inst, CORE_ERROR, "logStatusError", "%s: %zu value references but %zu values (all variables are scalar)", fn, nvr, nvalues);
    return 1;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[], size_t nValues) {
    if (!instance || check_n(INST, nvr, nValues, "fmi3GetFloat64")) return fmi3Error;
    int has_time = 0;
    for (size_t i = 0; vr && i < nvr; i++) has_time |= vr[i] == TIME_VR;
    if (!has_time) return (fmi3Status)core_get_real(INST, vr, nvr, values);
    /* the independent variable may be inquired like any other Float64 (FMI 3.0, 2.4.7) */
    if (!values) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        const fmi3Status st = vr[i] == TIME_VR ? (fmi3Status)core_get_time(INST, &values[i])
                                               : (fmi3Status)core_get_real(INST, &vr[i], 1, &values[i]);
        if (st != fmi3OK) return st;
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 values[], size_t nValues) {
    if (!instance || check_n(INST, nvr, nValues, "fmi3SetFloat64")) return fmi3Error;
    for (size_t i = 0; vr && i < nvr; i++)
        if (vr[i] == TIME_VR) {
            core_log(INST, CORE_ERROR, "logStatusError", "fmi3SetFloat64: time (value reference %u) is the independent variable and cannot be set", TIME_VR);
            return fmi3Error;
        }
    return (fmi3Status)core_set_real(INST, vr, nvr, values);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 values[], size_t nValues) {
    if (!instance || check_n(INST, nvr, nValues, "fmi3GetInt32")) return fmi3Error;
    return (fmi3Status)core_get_integer(INST, vr, nvr, values);
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 values[], size_t nValues) {
    if (!instance || check_n(INST, nvr, nValues, "fmi3SetInt32")) return fmi3Error;
    return (fmi3Status)core_set_integer(INST, vr, nvr, values);
}

static fmi3Status no_such_type(fmi3Instance instance, size_t nvr, const char *fn) {
    if (!instance) return fmi3Error;
    if (nvr == 0) return fmi3OK;
    core_log(INST, CORE_ERROR, "logStatusError", "%s: this FMU has no variables of that type", fn);
    return fmi3Error;
}

#define NO_TYPE_GET(T, CT)                                                                                         \
    fmi3Status fmi3Get##T(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, CT values[], size_t n) { \
        (void)vr; (void)values; (void)n; return no_such_type(instance, nvr, "fmi3Get" #T);                          \
    }
#define NO_TYPE_SET(T, CT)                                                                                               \
    fmi3Status fmi3Set##T(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const CT values[], size_t n) { \
        (void)vr; (void)values; (void)n; return no_such_type(instance, nvr, "fmi3Set" #T);                                \
    }
NO_TYPE_GET(Float32, fmi3Float32) NO_TYPE_SET(Float32, fmi3Float32)
NO_TYPE_GET(Int8, fmi3Int8) NO_TYPE_SET(Int8, fmi3Int8)
NO_TYPE_GET(UInt8, fmi3UInt8) NO_TYPE_SET(UInt8, fmi3UInt8)
NO_TYPE_GET(Int16, fmi3Int16) NO_TYPE_SET(Int16, fmi3Int16)
NO_TYPE_GET(UInt16, fmi3UInt16) NO_TYPE_SET(UInt16, fmi3UInt16)
NO_TYPE_GET(UInt32, fmi3UInt32) NO_TYPE_SET(UInt32, fmi3UInt32)
NO_TYPE_GET(Int64, fmi3Int64) NO_TYPE_SET(Int64, fmi3Int64)
NO_TYPE_GET(UInt64, fmi3UInt64) NO_TYPE_SET(UInt64, fmi3UInt64)
NO_TYPE_GET(Boolean, fmi3Boolean) NO_TYPE_SET(Boolean, fmi3Boolean)
NO_TYPE_GET(String, fmi3String) NO_TYPE_SET(String, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues) {
    (void)vr; (void)valueSizes; (void)values; (void)nValues; return no_such_type(instance, nvr, "fmi3GetBinary");
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    (void)vr; (void)valueSizes; (void)values; (void)nValues; return no_such_type(instance, nvr, "fmi3SetBinary");
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    (void)vr; (void)values; return no_such_type(instance, nvr, "fmi3GetClock");
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    (void)vr; (void)values; return no_such_type(instance, nvr, "fmi3SetClock");
}

static fmi3Status unsupported(fmi3Instance instance, const char *fn) {
    if (instance) core_log(INST, CORE_ERROR, "logStatusError", "%s is not supported by this FMU", fn);
    return fmi3Error;
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference, size_t *nDependencies) {
    (void)valueReference; (void)nDependencies; return unsupported(instance, "fmi3GetNumberOfVariableDependencies");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies; return unsupported(instance, "fmi3GetVariableDependencies");
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    return instance ? (fmi3Status)core_get_snapshot(INST, (void **)FMUState) : fmi3Error;
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    return instance ? (fmi3Status)core_set_snapshot(INST, FMUState) : fmi3Error;
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    if (!instance || !FMUState) return fmi3Error;
    const CoreStatus status = core_free_snapshot(INST, *FMUState);
    if (status == CORE_OK) *FMUState = NULL;
    return (fmi3Status)status;
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    (void)FMUState;
    if (!instance || !size) return fmi3Error;
    *size = core_serialized_size();
    return fmi3OK;
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size) {
    return instance ? (fmi3Status)core_serialize(INST, FMUState, (char *)serializedState, size) : fmi3Error;
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size, fmi3FMUState *FMUState) {
    return instance ? (fmi3Status)core_deserialize(INST, (const char *)serializedState, size, (void **)FMUState) : fmi3Error;
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    if (!instance || check_n(INST, nKnowns, nSeed, "fmi3GetDirectionalDerivative") ||
        check_n(INST, nUnknowns, nSensitivity, "fmi3GetDirectionalDerivative"))
        return fmi3Error;
    return (fmi3Status)core_directional_derivative(INST, unknowns, nUnknowns, knowns, nKnowns, seed, sensitivity);
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity; (void)nSensitivity;
    return unsupported(instance, "fmi3GetAdjointDerivative (providesAdjointDerivatives is false)");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { return unsupported(instance, "fmi3EnterConfigurationMode"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { return unsupported(instance, "fmi3ExitConfigurationMode"); }

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)vr; (void)nvr; (void)intervals; (void)qualifiers; return unsupported(instance, "fmi3GetIntervalDecimal");
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions; (void)qualifiers; return unsupported(instance, "fmi3GetIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 shifts[]) {
    (void)vr; (void)nvr; (void)shifts; return unsupported(instance, "fmi3GetShiftDecimal");
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions; return unsupported(instance, "fmi3GetShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 intervals[]) {
    (void)vr; (void)nvr; (void)intervals; return unsupported(instance, "fmi3SetIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions; return unsupported(instance, "fmi3SetIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 shifts[]) {
    (void)vr; (void)nvr; (void)shifts; return unsupported(instance, "fmi3SetShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions; return unsupported(instance, "fmi3SetShiftFraction");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    GUARD(MODE_EVENT | MODE_STEP, "fmi3EvaluateDiscreteStates");
    return fmi3OK;  /* no discrete states */
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged, fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    GUARD(MODE_EVENT, "fmi3UpdateDiscreteStates");
    if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
    if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = fmi3False;
    if (nextEventTimeDefined) *nextEventTimeDefined = fmi3False;
    if (nextEventTime) *nextEventTime = 0.0;
    return fmi3OK;
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    GUARD(MODE_EVENT, "fmi3EnterContinuousTimeMode");
    INST->s.mode = MODE_CONTINUOUS;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    GUARD(MODE_CONTINUOUS, "fmi3CompletedIntegratorStep");
    if (enterEventMode) *enterEventMode = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) { return instance ? (fmi3Status)core_set_time(INST, time) : fmi3Error; }

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t nx) {
    return instance ? (fmi3Status)core_set_states(INST, x, nx) : fmi3Error;
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nx) {
    return instance ? (fmi3Status)core_get_derivatives(INST, derivatives, nx) : fmi3Error;
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t n) {
    (void)eventIndicators;
    if (!instance) return fmi3Error;
    if (n == 0) return fmi3OK;
    core_log(INST, CORE_ERROR, "logStatusError", "fmi3GetEventIndicators: the model has no event indicators, %zu requested", n);
    return fmi3Error;
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    return instance ? (fmi3Status)core_get_states(INST, x, nx) : fmi3Error;
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nx) {
    return instance ? (fmi3Status)core_get_nominals(INST, nominals, nx) : fmi3Error;
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *n) {
    if (!instance || !n) return fmi3Error;
    *n = 0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *n) {
    if (!instance || !n) return fmi3Error;
    *n = N_STATES;
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    GUARD(MODE_EVENT | MODE_STEP, "fmi3EnterStepMode");
    INST->s.mode = MODE_STEP;
    return fmi3OK;
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues) {
    (void)vr; (void)orders; (void)values; (void)nValues;
    return no_such_type(instance, nvr, "fmi3GetOutputDerivatives (maxOutputDerivativeOrder is 0)");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!instance) return fmi3Error;
    const fmi3Status status = (fmi3Status)core_do_step(INST, currentCommunicationPoint, communicationStepSize);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = INST->s.time;
    return status;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime; return unsupported(instance, "fmi3ActivateModelPartition");
}
