/* The binary of a capsule-cosim Python FMU: loads libpython, then pythonfmu's loader.
 *
 * pythonfmu's loader library (libpythonfmu-export.so, stored beside this library in
 * binaries/<platform>/) runs the FMU's Python code, but is not linked against
 * libpython: it expects the host to have loaded it (a Python host has; a C host would
 * have to preload it). This library is what the host loads as binaries/<platform>/
 * <modelIdentifier>.so. At the first fmi2Instantiate it makes the Python symbols
 * global, loading libpython only where the process has none yet:
 *
 *   1. the process already holds an interpreter's symbols (a Python host, a host
 *      linked against libpython, or LD_PRELOAD): nothing is loaded;
 *   2. else the libpython of the Python that built the FMU (CAPSULE_LIBPYTHON, its
 *      LIBDIR/INSTSONAME, set when this file is compiled);
 *   3. else that library's file name through the dynamic loader's search path.
 *
 * Where it loads the building Python's own library (2.), it also gives the interpreter
 * that Python's home (CAPSULE_PYTHONHOME, its prefix:exec_prefix) unless the host set
 * PYTHONHOME: an embedded interpreter otherwise derives its standard library from the
 * first "python3" on the host's PATH, which may be another installation.
 *
 * It then loads pythonfmu's loader and forwards every FMI 2.0 function to it. Neither
 * library is ever unloaded, as pythonfmu's interpreter lives until the process exits.
 * A failure is one line on stderr, also sent to the host's logger, and fmi2Instantiate
 * returns NULL.
 *
 * pythonfmu checks nothing itself and turns a Python exception into fmi2Fatal, after
 * which its next call can crash the host. So each instance is guarded as the native
 * FMUs guard theirs (harness/fmu/native/c/capsule_fmu.c), with their messages: a value
 * reference that names no variable, or one of another type, an output set, a step
 * outside Step Mode, fmi2SetupExperiment or fmi2EnterInitializationMode once the
 * instance is initialized, an FMU state the model description does not offer, are
 * refused with fmi2Error and one message to the host's logger, and the instance stays usable; a GUID
 * that is not the model description's fails fmi2Instantiate, and so does a NULL
 * fmuResourceLocation (with one line); a NULL instance name is the model's, as in the
 * native FMUs. The adapter refuses a value
 * (a parameter out of range at fmi2ExitInitializationMode, a tunable parameter's value
 * in Step Mode) with an error message, as an exception would be fmi2Fatal, and pythonfmu
 * returns fmi2OK: the guard receives pythonfmu's messages (guard.h), and such a call
 * returns fmi2Error, as the native FMUs' does; an error message reaches the host's
 * logger whether or not the host turned logging on, and so does a warning (a fixed
 * parameter set in Step Mode, ignored: fmi2Warning, as the native FMUs'). The variables come from
 * the table the build writes into the FMU's resources (guard.h), read at each
 * fmi2Instantiate from beside this library, so that it is this FMU's whatever resource
 * location the host passes. A host that gives no logger gets a silent one in its
 * place; the native FMUs likewise accept none and log nothing.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "guard.h"

#ifndef CAPSULE_LIBPYTHON
#error "compile with -DCAPSULE_LIBPYTHON=\"/path/to/libpython3.X.so.1.0\""
#endif
#ifndef CAPSULE_LIBPYTHON_NAME
#error "compile with -DCAPSULE_LIBPYTHON_NAME=\"libpython3.X.so.1.0\""
#endif
#ifndef CAPSULE_PYTHONHOME
#error "compile with -DCAPSULE_PYTHONHOME=\"/prefix:/exec_prefix\" of that Python"
#endif
#define PYTHONFMU_LOADER "libpythonfmu-export.so"

#define FMI2_API_FUNCTIONS(X)                                                               \
    X(SetDebugLogging) X(FreeInstance) X(SetupExperiment) X(EnterInitializationMode)      \
    X(ExitInitializationMode) X(Terminate) X(Reset) X(GetReal) X(GetInteger)              \
    X(GetBoolean) X(GetString) X(SetReal) X(SetInteger) X(SetBoolean) X(SetString)        \
    X(GetFMUstate) X(SetFMUstate) X(FreeFMUstate) X(SerializedFMUstateSize)               \
    X(SerializeFMUstate) X(DeSerializeFMUstate) X(GetDirectionalDerivative)               \
    X(SetRealInputDerivatives) X(GetRealOutputDerivatives) X(DoStep) X(CancelStep)        \
    X(GetStatus) X(GetRealStatus) X(GetIntegerStatus) X(GetBooleanStatus)                 \
    X(GetStringStatus)

static struct {
    fmi2InstantiateTYPE *Instantiate;
#define DECLARE(name) fmi2##name##TYPE *name;
    FMI2_API_FUNCTIONS(DECLARE)
#undef DECLARE
    void (*finalize)(void);
} loader;

static pthread_once_t load_once = PTHREAD_ONCE_INIT;
static char load_error[1024];
static char model[256] = "?"; /* this library's file name without .so: the model */

/* The folder holding this library, with its trailing '/'; "" if unknown. */
static void own_folder(char *out, size_t size) {
    Dl_info info;
    const char *slash;
    out[0] = '\0';
    if (dladdr((void *)own_folder, &info) == 0 || info.dli_fname == NULL) return;
    slash = strrchr(info.dli_fname, '/');
    if (slash != NULL && (size_t)(slash - info.dli_fname) + 2 <= size) {
        memcpy(out, info.dli_fname, (size_t)(slash - info.dli_fname) + 1);
        out[slash - info.dli_fname + 1] = '\0';
    }
}

/* The building Python's home for the interpreter of its library lib, unless the host
 * gave one (PYTHONHOME); the string stays allocated, as Py_SetPythonHome requires. */
static void set_home(void *lib) {
    void *(*decode)(const char *, size_t *);
    void (*set)(const void *);
    void *home;
    *(void **)&decode = dlsym(lib, "Py_DecodeLocale");
    *(void **)&set = dlsym(lib, "Py_SetPythonHome");
    if (getenv("PYTHONHOME") != NULL || decode == NULL || set == NULL) return;
    home = decode(CAPSULE_PYTHONHOME, NULL);
    if (home != NULL) set(home);
}

/* 0 when the Python symbols are global; else 1, with the reason in why. */
static int load_libpython(char *why, size_t size) {
    const char *first;
    void *lib;
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL) return 0;
    if ((lib = dlopen(CAPSULE_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL)) != NULL) {
        set_home(lib);
        return 0;
    }
    first = dlerror();
    snprintf(why, size, "%s", first ? first : "not found");
    if (dlopen(CAPSULE_LIBPYTHON_NAME, RTLD_NOW | RTLD_GLOBAL) != NULL) return 0;
    return 1;
}

static void load(void) {
    char path[4096], why[512];
    void *lib;
    Dl_info self;
    if (dladdr((void *)load, &self) != 0 && self.dli_fname != NULL) {
        const char *base = strrchr(self.dli_fname, '/');
        snprintf(model, sizeof model, "%s", base ? base + 1 : self.dli_fname);
        if (strlen(model) > 3 && strcmp(model + strlen(model) - 3, ".so") == 0)
            model[strlen(model) - 3] = '\0';
        /* it stays mapped: the exit handlers registered by the FMU point into it */
        dlopen(self.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE);
    }
    if (load_libpython(why, sizeof why) != 0) {
        snprintf(load_error, sizeof load_error,
                 "cannot load %s (%s), nor %s from the loader's search path; preload it "
                 "(LD_PRELOAD) or link the host against it",
                 CAPSULE_LIBPYTHON, why, CAPSULE_LIBPYTHON_NAME);
        return;
    }
    own_folder(path, sizeof path - sizeof PYTHONFMU_LOADER);
    strcat(path, PYTHONFMU_LOADER);
    lib = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
    if (lib == NULL) {
        const char *err = dlerror();
        snprintf(load_error, sizeof load_error, "cannot load pythonfmu's loader (%s)",
                 err ? err : path);
        return;
    }
    loader.Instantiate = (fmi2InstantiateTYPE *)dlsym(lib, "fmi2Instantiate");
#define RESOLVE(name) loader.name = (fmi2##name##TYPE *)dlsym(lib, "fmi2" #name);
    FMI2_API_FUNCTIONS(RESOLVE)
#undef RESOLVE
    *(void **)&loader.finalize = dlsym(lib, "finalizePythonInterpreter");
#define REQUIRE(name) || loader.name == NULL
    if (loader.Instantiate == NULL FMI2_API_FUNCTIONS(REQUIRE))
        snprintf(load_error, sizeof load_error, "%s lacks the FMI 2.0 functions", path);
#undef REQUIRE
}

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

/* A refused fmi2Instantiate: one line on stderr, as a failed load, and the same message
 * to the host's logger (if any). */
static fmi2Component refuse_instance(const fmi2CallbackFunctions *functions, const char *name,
                                     const char *fmt, ...) {
    char text[1024], escaped[2048];
    va_list args;
    va_start(args, fmt);
    vsnprintf(text, sizeof text, fmt, args);
    va_end(args);
    fprintf(stderr, "FMU %s\n", text);
    if (functions != NULL && functions->logger != NULL) {
        escape_percent(text, escaped, sizeof escaped);
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                          escaped);
    }
    return NULL;
}

/* The variable table of this library's own FMU: <fmu>/binaries/<platform>/../../resources. */
static void table_path(char *out, size_t size) {
    char real[PATH_MAX];
    own_folder(out, size - sizeof "../../resources/" VARIABLE_TABLE);
    strcat(out, "../../resources");
    if (realpath(out, real) != NULL && strlen(real) + sizeof "/" VARIABLE_TABLE <= size)
        strcpy(out, real);
    strcat(out, "/" VARIABLE_TABLE);
}

static fmi2Status unsupported(const Guard *g, const char *function) {
    guard_refuse(g, "%s: %s is not supported", model, function);
    return fmi2Error;
}

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn) {
    const char *name;
    char path[4096], why[512];
    Guard *g;
    pthread_once(&load_once, load);
    /* FMI 2.0 asks for a name; the native FMUs take the model's for none, and so does this
     * one (pythonfmu would abort the host on a NULL one) */
    name = instanceName ? instanceName : model;
    if (load_error[0] != '\0') {
        fprintf(stderr, "FMU %s: %s\n", model, load_error);
        if (functions != NULL && functions->logger != NULL)
            functions->logger(functions->componentEnvironment, name, fmi2Error,
                              "logStatusError", "%s", load_error);
        return NULL;
    }
    if (fmuType != fmi2CoSimulation)
        return refuse_instance(functions, name, "%s: only co-simulation is supported", model);
    /* pythonfmu finds the FMU's Python code there, and would abort the host on NULL */
    if (fmuResourceLocation == NULL)
        return refuse_instance(functions, name,
                               "%s: fmuResourceLocation is NULL (the URI of the FMU's "
                               "resources folder is needed)",
                               model);
    /* this FMU's own table, whatever resource location the host passes */
    table_path(path, sizeof path);
    if ((g = guard_new(model, name, functions, loggingOn, path, why, sizeof why)) == NULL)
        return refuse_instance(functions, name, "%s: cannot read the variable table %s (%s)",
                               model, path, why);
    if (fmuGUID == NULL || strcmp(fmuGUID, g->table.guid) != 0) {
        refuse_instance(functions, name, "%s: GUID %s does not match this binary's %s", model,
                        fmuGUID ? fmuGUID : "(null)", g->table.guid);
        guard_free(g);
        return NULL;
    }
    /* pythonfmu's logging always on: the guard filters its messages for the host */
    g->inner = loader.Instantiate(name, fmuType, fmuGUID, fmuResourceLocation, &g->cb, visible,
                                  fmi2True);
    if (g->inner == NULL) {
        guard_free(g);
        return NULL;
    }
    return g;
}

/* pythonfmu's own teardown (the FMU registers it as an exit handler of the process) */
FMI2_Export void finalizePythonInterpreter(void) {
    if (loader.finalize != NULL) loader.finalize();
}

/* Every other function takes an instance, which only a successful load makes: a host
 * that calls one without (after a failed fmi2Instantiate, say) gets fmi2Error. */
#define GUARD(c)                                                                            \
    Guard *g = (Guard *)(c);                                                                \
    if (g == NULL) return fmi2Error

#define FORWARD(name, params, args)                                                         \
    FMI2_Export fmi2Status fmi2##name params {                                              \
        GUARD(c);                                                                           \
        return loader.name args;                                                            \
    }

/* Get and set: the value references checked against the table, then forwarded; a value
 * the adapter refuses (a tunable parameter's, in Step Mode) is fmi2Error. */
#define ACCESS(name, value_type, type, set)                                                 \
    FMI2_Export fmi2Status fmi2##name(fmi2Component c, const fmi2ValueReference vr[],       \
                                      size_t n, value_type value[]) {                       \
        LogCount before;                                                                    \
        GUARD(c);                                                                           \
        if (guard_refused(g, vr, n, type, set, "fmi2" #name)) return fmi2Error;             \
        before = guard_count(g);                                                            \
        return guard_status(g, before, loader.name(g->inner, vr, n, value));                \
    }

FMI2_Export void fmi2FreeInstance(fmi2Component c) {
    Guard *g = (Guard *)c;
    if (g == NULL) return;
    loader.FreeInstance(g->inner);
    guard_free(g);
}

/* The host's setting is the guard's; pythonfmu's logging stays on, for all categories. */
FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                                           const fmi2String cat[]) {
    GUARD(c);
    if (guard_set_logging(g, on, n, cat) != 0) return fmi2Error;
    return loader.SetDebugLogging(g->inner, fmi2True, 0, NULL);
}

/* The start time is the instance's time (fmus/capsule_fmu_adapter.py): it does not move
 * once the instance steps, as the native FMUs'. */
FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol,
                                           fmi2Real start, fmi2Boolean stopDef, fmi2Real stop) {
    GUARD(c);
    if (g->mode == MODE_STEPPING || g->mode == MODE_TERMINATED) {
        guard_refuse(g, "%s: fmi2SetupExperiment after initialization", model);
        return fmi2Error;
    }
    return loader.SetupExperiment(g->inner, tolDef, tol, start, stopDef, stop);
}

/* Only once per start (after fmi2Instantiate or fmi2Reset): entered again, the model
 * would be built anew at its start while the instance's time stays, as the native FMUs'. */
FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    fmi2Status status;
    GUARD(c);
    if (g->mode != MODE_INSTANTIATED) {
        guard_refuse(g, "%s: fmi2EnterInitializationMode once initialized", model);
        return fmi2Error;
    }
    status = loader.EnterInitializationMode(g->inner);
    if (status <= fmi2Warning) g->mode = MODE_INITIALIZATION;
    return status;
}

/* A parameter the adapter refuses is an error message: fmi2Error, the instance staying in
 * Initialization Mode, as the native FMUs'. */
FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    fmi2Status status;
    LogCount before;
    GUARD(c);
    if (g->mode != MODE_INITIALIZATION) {
        guard_refuse(g, "%s: fmi2ExitInitializationMode outside initialization mode", model);
        return fmi2Error;
    }
    before = guard_count(g);
    status = guard_status(g, before, loader.ExitInitializationMode(g->inner));
    if (status <= fmi2Warning) g->mode = MODE_STEPPING;
    return status;
}

FMI2_Export fmi2Status fmi2Terminate(fmi2Component c) {
    GUARD(c);
    g->mode = MODE_TERMINATED;
    return loader.Terminate(g->inner);
}

FMI2_Export fmi2Status fmi2Reset(fmi2Component c) {
    fmi2Status status;
    GUARD(c);
    status = loader.Reset(g->inner);
    if (status <= fmi2Warning) g->mode = MODE_INSTANTIATED;
    return status;
}

ACCESS(GetReal, fmi2Real, VAR_REAL, 0)
ACCESS(GetInteger, fmi2Integer, VAR_INTEGER, 0)
ACCESS(GetBoolean, fmi2Boolean, VAR_BOOLEAN, 0)
ACCESS(GetString, fmi2String, VAR_STRING, 0)
ACCESS(SetReal, const fmi2Real, VAR_REAL, 1)
ACCESS(SetInteger, const fmi2Integer, VAR_INTEGER, 1)
ACCESS(SetBoolean, const fmi2Boolean, VAR_BOOLEAN, 1)
ACCESS(SetString, const fmi2String, VAR_STRING, 1)

/* --- FMU state: what the model description declares, with the mode -------------- */

/* An FMU state: pythonfmu's, with the mode it was taken in (restored with it, as the
 * native FMUs restore theirs). */
typedef struct {
    fmi2FMUstate inner;
    Mode mode;
} SavedState;

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    SavedState *saved;
    fmi2FMUstate inner = NULL;
    fmi2Status status;
    GUARD(c);
    if (!g->table.can_get_set_state) return unsupported(g, "fmi2GetFMUstate");
    if (FMUstate == NULL) return fmi2Error;
    saved = (SavedState *)*FMUstate;
    if (saved == NULL && (saved = (SavedState *)calloc(1, sizeof *saved)) == NULL)
        return fmi2Error;
    status = loader.GetFMUstate(g->inner, &inner);
    if (status > fmi2Warning) {
        if (*FMUstate == NULL) free(saved);
        return status;
    }
    if (saved->inner != NULL) loader.FreeFMUstate(g->inner, &saved->inner);
    saved->inner = inner;
    saved->mode = g->mode;
    *FMUstate = saved;
    return status;
}

FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    const SavedState *saved = (const SavedState *)FMUstate;
    fmi2Status status;
    GUARD(c);
    if (!g->table.can_get_set_state) return unsupported(g, "fmi2SetFMUstate");
    if (saved == NULL) return fmi2Error;
    status = loader.SetFMUstate(g->inner, saved->inner);
    if (status <= fmi2Warning) g->mode = saved->mode;
    return status;
}

FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    SavedState *saved;
    fmi2Status status = fmi2OK;
    GUARD(c);
    if (FMUstate == NULL || *FMUstate == NULL) return fmi2OK;
    saved = (SavedState *)*FMUstate;
    if (saved->inner != NULL) status = loader.FreeFMUstate(g->inner, &saved->inner);
    free(saved);
    *FMUstate = NULL;
    return status;
}

FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate,
                                                  size_t *size) {
    GUARD(c);
    if (!g->table.can_serialize_state) return unsupported(g, "fmi2SerializedFMUstateSize");
    if (FMUstate == NULL) return fmi2Error;
    return loader.SerializedFMUstateSize(g->inner, ((SavedState *)FMUstate)->inner, size);
}

FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                             fmi2Byte bytes[], size_t size) {
    GUARD(c);
    if (!g->table.can_serialize_state) return unsupported(g, "fmi2SerializeFMUstate");
    if (FMUstate == NULL) return fmi2Error;
    return loader.SerializeFMUstate(g->inner, ((SavedState *)FMUstate)->inner, bytes, size);
}

/* pythonfmu's bytes do not hold the mode: a state read back takes the instance's. */
FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[],
                                               size_t size, fmi2FMUstate *FMUstate) {
    SavedState *saved;
    fmi2FMUstate inner = NULL;
    fmi2Status status;
    GUARD(c);
    if (!g->table.can_serialize_state) return unsupported(g, "fmi2DeSerializeFMUstate");
    if (FMUstate == NULL) return fmi2Error;
    status = loader.DeSerializeFMUstate(g->inner, bytes, size, &inner);
    if (status > fmi2Warning) return status;
    if ((saved = (SavedState *)calloc(1, sizeof *saved)) == NULL) {
        loader.FreeFMUstate(g->inner, &inner);
        return fmi2Error;
    }
    saved->inner = inner;
    saved->mode = g->mode;
    *FMUstate = saved;
    return status;
}

/* --- co-simulation ---------------------------------------------------------------- */

FORWARD(GetDirectionalDerivative,
        (fmi2Component c, const fmi2ValueReference vU[], size_t nU,
         const fmi2ValueReference vK[], size_t nK, const fmi2Real dvK[], fmi2Real dvU[]),
        (g->inner, vU, nU, vK, nK, dvK, dvU))
FORWARD(SetRealInputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],
         const fmi2Real value[]),
        (g->inner, vr, n, order, value))
FORWARD(GetRealOutputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],
         fmi2Real value[]),
        (g->inner, vr, n, order, value))

/* Only after fmi2ExitInitializationMode: the adapter (fmus/capsule_fmu_adapter.py) would
 * otherwise build the model from the parameters set so far, and ignore those set later. */
FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h,
                                  fmi2Boolean noSetPrior) {
    GUARD(c);
    if (g->mode != MODE_STEPPING) {
        guard_refuse(g, "%s: fmi2DoStep before initialization or after termination", model);
        return fmi2Error;
    }
    return loader.DoStep(g->inner, t, h, noSetPrior);
}

FORWARD(CancelStep, (fmi2Component c), (g->inner))
FORWARD(GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *v), (g->inner, s, v))
FORWARD(GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real *v), (g->inner, s, v))
FORWARD(GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *v),
        (g->inner, s, v))
FORWARD(GetBooleanStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v),
        (g->inner, s, v))
FORWARD(GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *v),
        (g->inner, s, v))
