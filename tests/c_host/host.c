/* A minimal FMI 2.0 co-simulation host: dlopen an extracted FMU, run it, free it, exit.
 *
 * usage: host <unzipped FMU folder> <modelIdentifier> <GUID> <stop s> <step s>
 *             [-o <vr> ...] [-i <vr>=<integer> ...] [<vr>=<real value> ...]
 *
 * Sets the Integers given by -i in initialization mode (parameters), the given Real
 * inputs once after it, steps from 0 to <stop> with <step>, prints
 * "<value reference> <value>" of every Real given as an output by the -o option
 * (-o <vr>, repeatable), calls fmi2Terminate and fmi2FreeInstance, closes the
 * library and returns 0; any failing call prints one line on stderr and returns 1.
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
    fprintf(stderr, "[%s] %s (%d): ", name, category, (int)status);
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}

#define LOAD(type, var, name)                                                  \
    type *var = (type *)dlsym(lib, name);                                      \
    if (var == NULL) {                                                         \
        fprintf(stderr, "host: %s not exported by %s\n", name, path);          \
        return 1;                                                              \
    }

#define CHECK(call, what)                                                      \
    if ((call) > fmi2Warning) {                                                \
        fprintf(stderr, "host: %s failed\n", what);                           \
        return 1;                                                              \
    }

int main(int argc, char **argv) {
    char path[4096], uri[4200];
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2ValueReference outs[64], ins[64], ints[64];
    fmi2Real in_values[64], value;
    fmi2Integer int_values[64];
    size_t n_out = 0, n_in = 0, n_int = 0, k;
    double stop, h, t;
    long step, n_steps;
    void *lib;
    fmi2Component c;
    int a;

    if (argc < 6) {
        fprintf(stderr, "usage: host DIR MODEL GUID STOP STEP [-o VR ...] [-i VR=INT ...] "
                        "[VR=VALUE ...]\n");
        return 2;
    }
    stop = atof(argv[4]);
    h = atof(argv[5]);
    for (a = 6; a < argc && n_out < 64 && n_in < 64 && n_int < 64; a++) {
        if (strcmp(argv[a], "-o") == 0 && a + 1 < argc) {
            outs[n_out++] = (fmi2ValueReference)strtoul(argv[++a], NULL, 10);
        } else if (strcmp(argv[a], "-i") == 0 && a + 1 < argc && strchr(argv[a + 1], '=')) {
            ints[n_int] = (fmi2ValueReference)strtoul(argv[++a], NULL, 10);
            int_values[n_int++] = (fmi2Integer)strtol(strchr(argv[a], '=') + 1, NULL, 10);
        } else if (strchr(argv[a], '=') != NULL) {
            ins[n_in] = (fmi2ValueReference)strtoul(argv[a], NULL, 10);
            in_values[n_in++] = atof(strchr(argv[a], '=') + 1);
        }
    }
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", argv[1], argv[2]);
    snprintf(uri, sizeof uri, "file://%s/resources", argv[1]);
    lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "host: %s\n", dlerror());
        return 1;
    }
    {
        LOAD(fmi2InstantiateTYPE, instantiate, "fmi2Instantiate")
        LOAD(fmi2SetupExperimentTYPE, setup, "fmi2SetupExperiment")
        LOAD(fmi2EnterInitializationModeTYPE, enter_init, "fmi2EnterInitializationMode")
        LOAD(fmi2ExitInitializationModeTYPE, exit_init, "fmi2ExitInitializationMode")
        LOAD(fmi2SetRealTYPE, set_real, "fmi2SetReal")
        LOAD(fmi2SetIntegerTYPE, set_integer, "fmi2SetInteger")
        LOAD(fmi2GetRealTYPE, get_real, "fmi2GetReal")
        LOAD(fmi2DoStepTYPE, do_step, "fmi2DoStep")
        LOAD(fmi2TerminateTYPE, terminate, "fmi2Terminate")
        LOAD(fmi2FreeInstanceTYPE, free_instance, "fmi2FreeInstance")

        c = instantiate("host", fmi2CoSimulation, argv[3], uri, &cb, fmi2False, fmi2False);
        if (c == NULL) {
            fprintf(stderr, "host: fmi2Instantiate returned NULL\n");
            return 1;
        }
        CHECK(setup(c, fmi2False, 0.0, 0.0, fmi2True, stop), "fmi2SetupExperiment")
        CHECK(enter_init(c), "fmi2EnterInitializationMode")
        if (n_int > 0) {
            CHECK(set_integer(c, ints, n_int, int_values), "fmi2SetInteger")
        }
        CHECK(exit_init(c), "fmi2ExitInitializationMode")
        CHECK(set_real(c, ins, n_in, in_values), "fmi2SetReal")
        n_steps = (long)(stop / h + 0.5);
        for (step = 0; step < n_steps; step++) {
            t = step * h;
            CHECK(do_step(c, t, h, fmi2True), "fmi2DoStep")
        }
        for (k = 0; k < n_out; k++) {
            CHECK(get_real(c, &outs[k], 1, &value), "fmi2GetReal")
            printf("%u %.17g\n", (unsigned)outs[k], value);
        }
        CHECK(terminate(c), "fmi2Terminate")
        free_instance(c);
    }
    if (dlclose(lib) != 0) {
        fprintf(stderr, "host: dlclose: %s\n", dlerror());
        return 1;
    }
    return 0;
}
