/* FMI 2.0 co-simulation functions shared by the capsule-cosim native FMUs.
 *
 * Behaviour of the Python FMU of the same component, kept here:
 *  - parameters are fixed: set before fmi2ExitInitializationMode, later sets are
 *    ignored with a warning;
 *  - the model is built from the parameters in fmi2ExitInitializationMode (a value out
 *    of its accepted range is an error naming the parameter, its value and the range);
 *  - in initialization mode the outputs read are the initial ones computed from the
 *    parameters set so far (fmi2GetReal/fmi2GetInteger initialise a scratch copy);
 *  - outputs change only in fmi2DoStep; a failed step (an input that is not finite,
 *    an invalid step: not finite, not positive, or not starting at the instance's
 *    time, STEP_START_TOLERANCE) returns fmi2Discard with the reason logged, and the instance then
 *    refuses further steps but can still be terminated and freed; it then answers
 *    fmi2GetBooleanStatus(fmi2Terminated) with true, and fmi2GetRealStatus
 *    (fmi2LastSuccessfulTime) with the end of its last successful step, as pythonfmu's
 *    loader does for the Python FMU;
 *  - the instance's time does not move once it steps: fmi2SetupExperiment after
 *    initialization, and fmi2EnterInitializationMode once initialized (which would
 *    build the model anew at its start), are refused (fmi2Error), as the Python FMU's
 *    guard does;
 *  - the whole state (variables and model state) can be saved and restored.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "capsule_fmu.h"

#define LOG_CATEGORY(status)                                                         \
    ((status) == fmi2Warning   ? "logStatusWarning"                                  \
     : (status) == fmi2Discard ? "logStatusDiscard"                                  \
     : (status) == fmi2Error   ? "logStatusError"                                    \
     : (status) == fmi2Fatal   ? "logStatusFatal"                                    \
                               : "logAll")

void fmu_log(const Instance *inst, fmi2Status status, const char *fmt, ...) {
    char text[1024], escaped[2048];
    size_t i, j = 0;
    va_list args;
    if (inst == NULL || inst->cb.logger == NULL) return;
    if (status == fmi2OK && !inst->logging_on) return;
    va_start(args, fmt);
    vsnprintf(text, sizeof text, fmt, args);
    va_end(args);
    /* The logger's message is a printf format that many importers print as it is: pass
     * the text itself, with every '%' doubled. */
    for (i = 0; text[i] != '\0' && j + 2 < sizeof escaped; i++) {
        if (text[i] == '%') escaped[j++] = '%';
        escaped[j++] = text[i];
    }
    escaped[j] = '\0';
    inst->cb.logger(inst->cb.componentEnvironment, inst->name, status, LOG_CATEGORY(status),
                    escaped);
}

static void set_defaults(Instance *inst) {
    size_t k;
    for (k = 0; k < N_VARIABLES; k++) inst->v[k] = MODEL_VARIABLES[k].start;
}

/* --- common functions -------------------------------------------------------- */

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn,
                                           size_t nCategories, const fmi2String categories[]) {
    Instance *inst = (Instance *)c;
    (void)nCategories;
    (void)categories;
    if (inst == NULL) return fmi2Error;
    inst->logging_on = loggingOn;
    return fmi2OK;
}

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn) {
    Instance probe;
    Instance *inst;
    (void)fmuResourceLocation;
    (void)visible;
    memset(&probe, 0, sizeof probe);
    if (functions != NULL) probe.cb = *functions;
    probe.name = (char *)(instanceName ? instanceName : MODEL_IDENTIFIER);
    if (fmuType != fmi2CoSimulation) {
        fmu_log(&probe, fmi2Error, "%s: only co-simulation is supported", MODEL_IDENTIFIER);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, MODEL_GUID) != 0) {
        fmu_log(&probe, fmi2Error, "%s: GUID %s does not match this binary's %s",
                MODEL_IDENTIFIER, fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        return NULL;
    }
    inst = (Instance *)calloc(1, sizeof *inst);
    if (inst == NULL) return NULL;
    inst->cb = probe.cb;
    inst->logging_on = loggingOn;
    inst->name = (char *)malloc(strlen(probe.name) + 1);
    inst->state = model_new();
    if (inst->name == NULL || inst->state == NULL) {
        free(inst->name);
        model_free(inst->state);
        free(inst);
        return NULL;
    }
    strcpy(inst->name, probe.name);
    inst->mode = MODE_INSTANTIATED;
    set_defaults(inst);
    return inst;
}

FMI2_Export void fmi2FreeInstance(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return;
    model_free(inst->state);
    free(inst->name);
    free(inst);
}

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                                           fmi2Real tolerance, fmi2Real startTime,
                                           fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance *inst = (Instance *)c;
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (inst == NULL) return fmi2Error;
    /* the start time is the instance's time: it does not move once the instance steps */
    if (inst->mode == MODE_STEPPING || inst->mode == MODE_TERMINATED) {
        fmu_log(inst, fmi2Error, "%s: fmi2SetupExperiment after initialization",
                MODEL_IDENTIFIER);
        return fmi2Error;
    }
    inst->last_time = startTime;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    if (inst->mode != MODE_INSTANTIATED) {
        fmu_log(inst, fmi2Error, "%s: fmi2EnterInitializationMode once initialized",
                MODEL_IDENTIFIER);
        return fmi2Error;
    }
    inst->mode = MODE_INITIALIZATION;
    return fmi2OK;
}

static int check_parameters(Instance *inst) {
    size_t k;
    for (k = 0; k < N_VARIABLES; k++) {
        const Variable *var = &MODEL_VARIABLES[k];
        double value = inst->v[k];
        int bad;
        if (var->causality != CAUSALITY_PARAMETER) continue;
        bad = !isfinite(value);
        if (!bad && var->has_low) bad = var->low_open ? value <= var->low : value < var->low;
        if (!bad && var->has_high) bad = value > var->high;
        if (bad) {
            fmu_log(inst, fmi2Error, "%s: parameter %s = %.17g%s%s is out of range: accepted %s",
                    MODEL_IDENTIFIER, var->name, value, var->unit[0] ? " " : "", var->unit,
                    var->accepted);
            return 1;
        }
    }
    return model_check(inst);
}

FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    if (inst->mode != MODE_INITIALIZATION) {
        fmu_log(inst, fmi2Error, "%s: fmi2ExitInitializationMode outside initialization mode",
                MODEL_IDENTIFIER);
        return fmi2Error;
    }
    if (check_parameters(inst) != 0 || model_init(inst) != 0) return fmi2Error;
    inst->failed = 0;
    inst->mode = MODE_STEPPING;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Terminate(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    inst->mode = MODE_TERMINATED;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Reset(fmi2Component c) {
    Instance *inst = (Instance *)c;
    ModelState *fresh;
    if (inst == NULL) return fmi2Error;
    fresh = model_new();
    if (fresh == NULL) return fmi2Error;
    model_free(inst->state);
    inst->state = fresh;
    inst->mode = MODE_INSTANTIATED;
    inst->failed = 0;
    inst->last_time = 0.0;
    set_defaults(inst);
    return fmi2OK;
}

/* --- variable access --------------------------------------------------------- */

/* In initialization mode the outputs (InitialUnknowns, depending on the parameters
 * only) are those of the model initialised from the parameters set so far, on a
 * scratch state and silently: parameters it refuses leave the start values, and the
 * refusal is reported by fmi2ExitInitializationMode. */
static void preview_outputs(Instance *inst) {
    Instance probe = *inst;
    size_t k;
    for (k = 0; k < N_VARIABLES; k++) {
        if (MODEL_VARIABLES[k].causality == CAUSALITY_OUTPUT) probe.v[k] = MODEL_VARIABLES[k].start;
    }
    probe.cb.logger = NULL;
    probe.state = model_new();
    if (probe.state == NULL) return;
    if (check_parameters(&probe) != 0 || model_init(&probe) != 0) {
        for (k = 0; k < N_VARIABLES; k++) probe.v[k] = MODEL_VARIABLES[k].start;
    }
    for (k = 0; k < N_VARIABLES; k++) {
        if (MODEL_VARIABLES[k].causality == CAUSALITY_OUTPUT) inst->v[k] = probe.v[k];
    }
    model_free(probe.state);
}

static int check_vr(const Instance *inst, fmi2ValueReference vr, VarType type, const char *what) {
    if (vr >= N_VARIABLES) {
        fmu_log(inst, fmi2Error, "%s: %s: no variable with value reference %u", MODEL_IDENTIFIER,
                what, (unsigned)vr);
        return 1;
    }
    if (MODEL_VARIABLES[vr].type != type) {
        fmu_log(inst, fmi2Error, "%s: %s: variable %s is of another type", MODEL_IDENTIFIER, what,
                MODEL_VARIABLES[vr].name);
        return 1;
    }
    return 0;
}

/* 0: set; 1: error; 2: ignored with a warning (parameter after initialization). */
static int settable(const Instance *inst, fmi2ValueReference vr) {
    const Variable *var = &MODEL_VARIABLES[vr];
    if (var->causality == CAUSALITY_OUTPUT) {
        fmu_log(inst, fmi2Error, "%s: output %s cannot be set", MODEL_IDENTIFIER, var->name);
        return 1;
    }
    if (var->causality == CAUSALITY_PARAMETER && inst->mode != MODE_INSTANTIATED &&
        inst->mode != MODE_INITIALIZATION) {
        fmu_log(inst, fmi2Warning, "%s: parameter %s is fixed after initialization",
                MODEL_IDENTIFIER, var->name);
        return 2;
    }
    return 0;
}

FMI2_Export fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                   fmi2Real value[]) {
    Instance *inst = (Instance *)c;
    size_t k;
    if (inst == NULL) return fmi2Error;
    if (inst->mode == MODE_INITIALIZATION) preview_outputs(inst);
    for (k = 0; k < nvr; k++) {
        if (check_vr(inst, vr[k], VAR_REAL, "fmi2GetReal")) return fmi2Error;
        value[k] = inst->v[vr[k]];
    }
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[],
                                      size_t nvr, fmi2Integer value[]) {
    Instance *inst = (Instance *)c;
    size_t k;
    if (inst == NULL) return fmi2Error;
    if (inst->mode == MODE_INITIALIZATION) preview_outputs(inst);
    for (k = 0; k < nvr; k++) {
        if (check_vr(inst, vr[k], VAR_INTEGER, "fmi2GetInteger")) return fmi2Error;
        value[k] = (fmi2Integer)inst->v[vr[k]];
    }
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[],
                                      size_t nvr, fmi2Boolean value[]) {
    Instance *inst = (Instance *)c;
    (void)vr;
    (void)value;
    if (inst == NULL) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    fmu_log(inst, fmi2Error, "%s: fmi2GetBoolean: the model has no Boolean variable",
            MODEL_IDENTIFIER);
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                     fmi2String value[]) {
    Instance *inst = (Instance *)c;
    (void)vr;
    (void)value;
    if (inst == NULL) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    fmu_log(inst, fmi2Error, "%s: fmi2GetString: the model has no String variable",
            MODEL_IDENTIFIER);
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                   const fmi2Real value[]) {
    Instance *inst = (Instance *)c;
    fmi2Status status = fmi2OK;
    size_t k;
    if (inst == NULL) return fmi2Error;
    for (k = 0; k < nvr; k++) {
        int how;
        if (check_vr(inst, vr[k], VAR_REAL, "fmi2SetReal")) return fmi2Error;
        how = settable(inst, vr[k]);
        if (how == 1) return fmi2Error;
        if (how == 2) {
            status = fmi2Warning;
            continue;
        }
        inst->v[vr[k]] = value[k];
    }
    return status;
}

FMI2_Export fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[],
                                      size_t nvr, const fmi2Integer value[]) {
    Instance *inst = (Instance *)c;
    fmi2Status status = fmi2OK;
    size_t k;
    if (inst == NULL) return fmi2Error;
    for (k = 0; k < nvr; k++) {
        int how;
        if (check_vr(inst, vr[k], VAR_INTEGER, "fmi2SetInteger")) return fmi2Error;
        how = settable(inst, vr[k]);
        if (how == 1) return fmi2Error;
        if (how == 2) {
            status = fmi2Warning;
            continue;
        }
        inst->v[vr[k]] = (double)value[k];
    }
    return status;
}

FMI2_Export fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[],
                                      size_t nvr, const fmi2Boolean value[]) {
    Instance *inst = (Instance *)c;
    (void)vr;
    (void)value;
    if (inst == NULL) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    fmu_log(inst, fmi2Error, "%s: fmi2SetBoolean: the model has no Boolean variable",
            MODEL_IDENTIFIER);
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                     const fmi2String value[]) {
    Instance *inst = (Instance *)c;
    (void)vr;
    (void)value;
    if (inst == NULL) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    fmu_log(inst, fmi2Error, "%s: fmi2SetString: the model has no String variable",
            MODEL_IDENTIFIER);
    return fmi2Error;
}

/* --- FMU state ---------------------------------------------------------------- */

typedef struct {
    Mode mode;
    int failed;
    double last_time;
    double v[N_VARIABLES];
    ModelState *state;
} Snapshot;

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance *inst = (Instance *)c;
    Snapshot *snap;
    ModelState *copy;
    if (inst == NULL || FMUstate == NULL) return fmi2Error;
    copy = model_copy(inst->state);
    if (copy == NULL) return fmi2Error;
    snap = (Snapshot *)*FMUstate;
    if (snap == NULL) {
        snap = (Snapshot *)calloc(1, sizeof *snap);
        if (snap == NULL) {
            model_free(copy);
            return fmi2Error;
        }
    } else {
        model_free(snap->state);
    }
    snap->mode = inst->mode;
    snap->failed = inst->failed;
    snap->last_time = inst->last_time;
    memcpy(snap->v, inst->v, sizeof snap->v);
    snap->state = copy;
    *FMUstate = snap;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    Instance *inst = (Instance *)c;
    const Snapshot *snap = (const Snapshot *)FMUstate;
    ModelState *copy;
    if (inst == NULL || snap == NULL) return fmi2Error;
    copy = model_copy(snap->state);
    if (copy == NULL) return fmi2Error;
    model_free(inst->state);
    inst->state = copy;
    inst->mode = snap->mode;
    inst->failed = snap->failed;
    inst->last_time = snap->last_time;
    memcpy(inst->v, snap->v, sizeof inst->v);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Snapshot *snap;
    (void)c;
    if (FMUstate == NULL) return fmi2OK;
    snap = (Snapshot *)*FMUstate;
    if (snap != NULL) {
        model_free(snap->state);
        free(snap);
    }
    *FMUstate = NULL;
    return fmi2OK;
}

static fmi2Status unsupported(fmi2Component c, const char *function) {
    fmu_log((Instance *)c, fmi2Error, "%s: %s is not supported", MODEL_IDENTIFIER, function);
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate,
                                                  size_t *size) {
    (void)FMUstate;
    (void)size;
    return unsupported(c, "fmi2SerializedFMUstateSize");
}

FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                             fmi2Byte serializedState[], size_t size) {
    (void)FMUstate;
    (void)serializedState;
    (void)size;
    return unsupported(c, "fmi2SerializeFMUstate");
}

FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c,
                                               const fmi2Byte serializedState[], size_t size,
                                               fmi2FMUstate *FMUstate) {
    (void)serializedState;
    (void)size;
    (void)FMUstate;
    return unsupported(c, "fmi2DeSerializeFMUstate");
}

FMI2_Export fmi2Status fmi2GetDirectionalDerivative(
    fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
    const fmi2ValueReference vKnown_ref[], size_t nKnown, const fmi2Real dvKnown[],
    fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}

/* --- co-simulation ------------------------------------------------------------ */

FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c,
                                                   const fmi2ValueReference vr[], size_t nvr,
                                                   const fmi2Integer order[],
                                                   const fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}

FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c,
                                                    const fmi2ValueReference vr[], size_t nvr,
                                                    const fmi2Integer order[],
                                                    fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                                  fmi2Real communicationStepSize,
                                  fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *inst = (Instance *)c;
    double t = currentCommunicationPoint, h = communicationStepSize;
    size_t k;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (inst == NULL) return fmi2Error;
    if (inst->mode != MODE_STEPPING) {
        fmu_log(inst, fmi2Error, "%s: fmi2DoStep before initialization or after termination",
                MODEL_IDENTIFIER);
        return fmi2Error;
    }
    if (inst->failed) {
        fmu_log(inst, fmi2Error, "%s: not stepped, instance failed before this step",
                MODEL_IDENTIFIER);
        return fmi2Discard;
    }
    if (!(isfinite(t) && isfinite(h) && h > 0.0)) {
        fmu_log(inst, fmi2Error, "%s: invalid step t = %.17g s, h = %.17g s", MODEL_IDENTIFIER,
                t, h);
        inst->failed = 1;
        return fmi2Discard;
    }
    /* a step starts at the instance's time (fmus/capsule_fmu_description.py, as the
     * Python FMUs): the models' sample instants and states follow it */
    if (fabs(t - inst->last_time) > STEP_START_TOLERANCE * fmax(1.0, fabs(inst->last_time))) {
        fmu_log(inst, fmi2Error, "%s: invalid step t = %.15g s: the instance is at %.15g s",
                MODEL_IDENTIFIER, t, inst->last_time);
        inst->failed = 1;
        return fmi2Discard;
    }
    for (k = 0; k < N_VARIABLES; k++) {
        if (MODEL_VARIABLES[k].causality == CAUSALITY_INPUT && !isfinite(inst->v[k])) {
            fmu_log(inst, fmi2Error, "%s: input %s = %g at t = %.6f s is not finite",
                    MODEL_IDENTIFIER, MODEL_VARIABLES[k].name, inst->v[k], t);
            inst->failed = 1;
            return fmi2Discard;
        }
    }
    if (model_step(inst, t, h) != 0) {
        inst->failed = 1;
        return fmi2Discard;
    }
    inst->last_time = t + h;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2CancelStep(fmi2Component c) {
    return unsupported(c, "fmi2CancelStep");
}

FMI2_Export fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    return unsupported(c, "fmi2GetStatus");
}

/* The two inquiries an importer makes after a discarded step: when the instance last
 * stepped, and whether it can go on (a failed instance refuses further steps). */
FMI2_Export fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s,
                                         fmi2Real *value) {
    if (c == NULL || value == NULL) return fmi2Error;
    if (s != fmi2LastSuccessfulTime) return unsupported(c, "fmi2GetRealStatus of this kind");
    *value = ((Instance *)c)->last_time;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s,
                                            fmi2Integer *value) {
    (void)s;
    (void)value;
    return unsupported(c, "fmi2GetIntegerStatus");
}

FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s,
                                            fmi2Boolean *value) {
    if (c == NULL || value == NULL) return fmi2Error;
    if (s != fmi2Terminated) return unsupported(c, "fmi2GetBooleanStatus of this kind");
    *value = ((Instance *)c)->failed ? fmi2True : fmi2False;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s,
                                           fmi2String *value) {
    (void)s;
    (void)value;
    return unsupported(c, "fmi2GetStringStatus");
}
