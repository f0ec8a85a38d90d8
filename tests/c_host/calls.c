/* An FMI 2.0 host that makes the calls it is given, in order, and prints each status.
 *
 * usage: calls <unzipped FMU folder> <modelIdentifier> <GUID> [--no-logger] [--logging-on]
 *              [--no-name] [--no-resources] CALL ...
 *
 * CALL is one of: setup, enter, exit, step (1 ms from the host's time t), stepfrom:T
 * (1 ms from T s), terminate, reset, getstate, setstate, freestate, statesize, and
 * getreal:VR, getinteger:VR,
 * getboolean:VR, getstring:VR, setreal:VR=X, setinteger:VR=N, setboolean:VR=N,
 * setstring:VR=TEXT, debug:ON (fmi2SetDebugLogging, ON 0 or 1, no categories) and
 * debug:ON=CATEGORY,... (with those categories). fmi2Instantiate comes first (with a NULL logger given --no-logger,
 * loggingOn given --logging-on, a NULL instanceName given --no-name and a NULL
 * fmuResourceLocation given --no-resources), fmi2FreeInstance and dlclose last. Each call prints one line on stdout:
 * "<CALL> <status>", followed by the value read where a get returns fmi2OK. The logger
 * writes each message as one line on stderr. The host's time t starts at 0, moves to the
 * end of each step the FMU accepts (fmi2OK or fmi2Warning), goes back to 0 with setup
 * and reset, and to the state's time with setstate. Exit code 0, or 1 where fmi2Instantiate
 * returns NULL ("instantiate NULL" on stdout) or the library cannot be loaded.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    (void)env;
    fprintf(stderr, "[%s] %s (%d): ", name, category ? category : "", (int)status);
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}

#define SYMBOL(type, name) ((type *)dlsym(lib, name))

int main(int argc, char **argv) {
    char path[4096], uri[4200];
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2FMUstate state = NULL;
    fmi2Component c;
    double t = 0.0, t_state = 0.0;
    fmi2Boolean logging_on = fmi2False;
    const char *name = "calls", *resources = uri;
    void *lib;
    int a = 4;

    if (argc < 4) {
        fprintf(stderr, "usage: calls DIR MODEL GUID [--no-logger] [--logging-on] [--no-name] "
                        "[--no-resources] CALL ...\n");
        return 2;
    }
    if (a < argc && strcmp(argv[a], "--no-logger") == 0) {
        cb.logger = NULL;
        a++;
    }
    if (a < argc && strcmp(argv[a], "--logging-on") == 0) {
        logging_on = fmi2True;
        a++;
    }
    if (a < argc && strcmp(argv[a], "--no-name") == 0) {
        name = NULL;
        a++;
    }
    if (a < argc && strcmp(argv[a], "--no-resources") == 0) {
        resources = NULL;
        a++;
    }
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", argv[1], argv[2]);
    snprintf(uri, sizeof uri, "file://%s/resources", argv[1]);
    if ((lib = dlopen(path, RTLD_NOW | RTLD_LOCAL)) == NULL) {
        fprintf(stderr, "calls: %s\n", dlerror());
        return 1;
    }
    c = SYMBOL(fmi2InstantiateTYPE, "fmi2Instantiate")(name, fmi2CoSimulation, argv[3],
                                                        resources, &cb, fmi2False, logging_on);
    if (c == NULL) {
        printf("instantiate NULL\n");
        return 1;
    }
    for (; a < argc; a++) {
        const char *call = argv[a], *arg = strchr(call, ':');
        fmi2ValueReference vr = arg ? (fmi2ValueReference)strtoul(arg + 1, NULL, 10) : 0;
        const char *value = arg && strchr(arg, '=') ? strchr(arg, '=') + 1 : "0";
        size_t n = arg ? (size_t)(arg - call) : strlen(call);
        fmi2Status s;
        char shown[128] = "";
#define IS(name) (n == strlen(name) && strncmp(call, name, n) == 0)
        if (IS("setup")) {
            s = SYMBOL(fmi2SetupExperimentTYPE, "fmi2SetupExperiment")(c, fmi2False, 0.0, 0.0,
                                                                        fmi2False, 0.0);
            t = 0.0;
        } else if (IS("enter")) {
            s = SYMBOL(fmi2EnterInitializationModeTYPE, "fmi2EnterInitializationMode")(c);
        } else if (IS("exit")) {
            s = SYMBOL(fmi2ExitInitializationModeTYPE, "fmi2ExitInitializationMode")(c);
        } else if (IS("step") || IS("stepfrom")) {
            double from = IS("stepfrom") && arg ? atof(arg + 1) : t;
            s = SYMBOL(fmi2DoStepTYPE, "fmi2DoStep")(c, from, 1e-3, fmi2True);
            if (s <= fmi2Warning) t = from + 1e-3;
        } else if (IS("terminate")) {
            s = SYMBOL(fmi2TerminateTYPE, "fmi2Terminate")(c);
        } else if (IS("reset")) {
            s = SYMBOL(fmi2ResetTYPE, "fmi2Reset")(c);
            t = 0.0;
        } else if (IS("getstate")) {
            s = SYMBOL(fmi2GetFMUstateTYPE, "fmi2GetFMUstate")(c, &state);
            if (s <= fmi2Warning) t_state = t;
        } else if (IS("setstate")) {
            s = SYMBOL(fmi2SetFMUstateTYPE, "fmi2SetFMUstate")(c, state);
            if (s <= fmi2Warning) t = t_state;
        } else if (IS("freestate")) {
            s = SYMBOL(fmi2FreeFMUstateTYPE, "fmi2FreeFMUstate")(c, &state);
        } else if (IS("statesize")) {
            size_t size = 0;
            s = SYMBOL(fmi2SerializedFMUstateSizeTYPE, "fmi2SerializedFMUstateSize")(c, state,
                                                                                    &size);
        } else if (IS("getreal")) {
            fmi2Real v = 0.0;
            s = SYMBOL(fmi2GetRealTYPE, "fmi2GetReal")(c, &vr, 1, &v);
            snprintf(shown, sizeof shown, " %.17g", v);
        } else if (IS("getinteger")) {
            fmi2Integer v = 0;
            s = SYMBOL(fmi2GetIntegerTYPE, "fmi2GetInteger")(c, &vr, 1, &v);
            snprintf(shown, sizeof shown, " %d", (int)v);
        } else if (IS("getboolean")) {
            fmi2Boolean v = 0;
            s = SYMBOL(fmi2GetBooleanTYPE, "fmi2GetBoolean")(c, &vr, 1, &v);
            snprintf(shown, sizeof shown, " %d", (int)v);
        } else if (IS("getstring")) {
            fmi2String v = NULL;
            s = SYMBOL(fmi2GetStringTYPE, "fmi2GetString")(c, &vr, 1, &v);
            snprintf(shown, sizeof shown, " %s", v ? v : "(null)");
        } else if (IS("setreal")) {
            fmi2Real v = atof(value);
            s = SYMBOL(fmi2SetRealTYPE, "fmi2SetReal")(c, &vr, 1, &v);
        } else if (IS("setinteger")) {
            fmi2Integer v = (fmi2Integer)atoi(value);
            s = SYMBOL(fmi2SetIntegerTYPE, "fmi2SetInteger")(c, &vr, 1, &v);
        } else if (IS("setboolean")) {
            fmi2Boolean v = (fmi2Boolean)atoi(value);
            s = SYMBOL(fmi2SetBooleanTYPE, "fmi2SetBoolean")(c, &vr, 1, &v);
        } else if (IS("setstring")) {
            s = SYMBOL(fmi2SetStringTYPE, "fmi2SetString")(c, &vr, 1, &value);
        } else if (IS("debug")) {
            char names[512];
            const char *categories[16];
            size_t count = 0;
            if (arg != NULL && strchr(arg, '=') != NULL) {
                char *next = names;
                snprintf(names, sizeof names, "%s", value);
                while (next != NULL && count < sizeof categories / sizeof categories[0]) {
                    categories[count++] = next;
                    next = strchr(next, ',');
                    if (next != NULL) *next++ = '\0';
                }
            }
            s = SYMBOL(fmi2SetDebugLoggingTYPE, "fmi2SetDebugLogging")(c, (fmi2Boolean)vr, count,
                                                                      categories);
        } else {
            fprintf(stderr, "calls: unknown call %s\n", call);
            return 2;
        }
#undef IS
        printf("%s %d%s\n", call, (int)s, s == fmi2OK ? shown : "");
        fflush(stdout);
    }
    if (state != NULL) SYMBOL(fmi2FreeFMUstateTYPE, "fmi2FreeFMUstate")(c, &state);
    SYMBOL(fmi2FreeInstanceTYPE, "fmi2FreeInstance")(c);
    if (dlclose(lib) != 0) {
        fprintf(stderr, "calls: dlclose: %s\n", dlerror());
        return 1;
    }
    return 0;
}
