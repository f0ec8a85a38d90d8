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
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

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
    if (loader.Instantiate == NULL || loader.DoStep == NULL)
        snprintf(load_error, sizeof load_error, "%s lacks the FMI 2.0 functions", path);
}

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn) {
    pthread_once(&load_once, load);
    if (load_error[0] != '\0') {
        fprintf(stderr, "FMU %s: %s\n", model, load_error);
        if (functions != NULL && functions->logger != NULL)
            functions->logger(functions->componentEnvironment,
                              instanceName ? instanceName : model, fmi2Error, "logStatusError",
                              "%s", load_error);
        return NULL;
    }
    return loader.Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions,
                              visible, loggingOn);
}

/* pythonfmu's own teardown (the FMU registers it as an exit handler of the process) */
FMI2_Export void finalizePythonInterpreter(void) {
    if (loader.finalize != NULL) loader.finalize();
}

/* Every other function takes an instance, so it follows a successful load; a host that
 * calls one without (after a failed fmi2Instantiate, say) gets fmi2Error. */
#define FORWARD(name, params, args)                                                         \
    FMI2_Export fmi2Status fmi2##name params {                                              \
        return loader.name != NULL ? loader.name args : fmi2Error;                          \
    }

FMI2_Export void fmi2FreeInstance(fmi2Component c) {
    if (loader.FreeInstance != NULL) loader.FreeInstance(c);
}

FORWARD(SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]),
        (c, on, n, cat))
FORWARD(SetupExperiment,
        (fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start, fmi2Boolean stopDef,
         fmi2Real stop),
        (c, tolDef, tol, start, stopDef, stop))
FORWARD(EnterInitializationMode, (fmi2Component c), (c))
FORWARD(ExitInitializationMode, (fmi2Component c), (c))
FORWARD(Terminate, (fmi2Component c), (c))
FORWARD(Reset, (fmi2Component c), (c))
FORWARD(GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]),
        (c, vr, n, v))
FORWARD(GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]),
        (c, vr, n, v))
FORWARD(GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]),
        (c, vr, n, v))
FORWARD(GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]),
        (c, vr, n, v))
FORWARD(SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]),
        (c, vr, n, v))
FORWARD(SetInteger,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]),
        (c, vr, n, v))
FORWARD(SetBoolean,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]),
        (c, vr, n, v))
FORWARD(SetString,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]),
        (c, vr, n, v))
FORWARD(GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))
FORWARD(SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))
FORWARD(FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))
FORWARD(SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *size), (c, s, size))
FORWARD(SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size),
        (c, s, b, size))
FORWARD(DeSerializeFMUstate,
        (fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s), (c, b, size, s))
FORWARD(GetDirectionalDerivative,
        (fmi2Component c, const fmi2ValueReference vU[], size_t nU,
         const fmi2ValueReference vK[], size_t nK, const fmi2Real dvK[], fmi2Real dvU[]),
        (c, vU, nU, vK, nK, dvK, dvU))
FORWARD(SetRealInputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],
         const fmi2Real value[]),
        (c, vr, n, order, value))
FORWARD(GetRealOutputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],
         fmi2Real value[]),
        (c, vr, n, order, value))
FORWARD(DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior), (c, t, h, noSetPrior))
FORWARD(CancelStep, (fmi2Component c), (c))
FORWARD(GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *v), (c, s, v))
FORWARD(GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real *v), (c, s, v))
FORWARD(GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *v), (c, s, v))
FORWARD(GetBooleanStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v), (c, s, v))
FORWARD(GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *v), (c, s, v))
