/* The cost of one fmi2DoStep as a C importer sees it: no Python between the host and
 * the FMU, so the figure is the FMU's own (for a Python FMU, its interpreter included).
 *
 * usage: step_timer <unzipped FMU folder> <modelIdentifier> <GUID> <step s> <steps>
 *                   <blocks> [<value reference>=<real value> ...]
 *
 * Instantiates the FMU, sets the given Real inputs once, initialises, takes 200
 * untimed steps, then times <blocks> blocks of <steps> fmi2DoStep calls with
 * CLOCK_MONOTONIC and prints one line per block: the mean ns per call. It ends with
 * _exit(0) once the figures are printed and flushed: what the FMU does at unload is
 * not part of the measurement (and a Python FMU's runtime may stop the process there).
 * Any failing call prints one line on stderr and exits with 1.
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    (void)env;
    if (status <= fmi2Warning) return; /* the timing loop is not the place for chatter */
    fprintf(stderr, "[%s] %s (%d): ", name, category, (int)status);
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

#define LOAD(type, var, name)                                                  \
    type *var = (type *)dlsym(lib, name);                                      \
    if (var == NULL) {                                                         \
        fprintf(stderr, "step_timer: %s not exported by %s\n", name, path);    \
        return 1;                                                              \
    }

#define CHECK(call, what)                                                      \
    if ((call) > fmi2Warning) {                                                \
        fprintf(stderr, "step_timer: %s failed\n", what);                     \
        return 1;                                                              \
    }

int main(int argc, char **argv) {
    char path[4096], uri[4200];
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2ValueReference refs[64];
    fmi2Real values[64];
    size_t n_in = 0;
    double h, t = 0.0;
    long steps, blocks, k, b;
    void *lib;
    fmi2Component c;
    int a;

    if (argc < 7) {
        fprintf(stderr, "usage: step_timer DIR MODEL GUID STEP STEPS BLOCKS [VR=VALUE ...]\n");
        return 2;
    }
    h = atof(argv[4]);
    steps = atol(argv[5]);
    blocks = atol(argv[6]);
    for (a = 7; a < argc && n_in < 64; a++) {
        char *eq = strchr(argv[a], '=');
        if (eq == NULL) {
            fprintf(stderr, "step_timer: input %s is not VR=VALUE\n", argv[a]);
            return 2;
        }
        refs[n_in] = (fmi2ValueReference)strtoul(argv[a], NULL, 10);
        values[n_in++] = atof(eq + 1);
    }
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", argv[1], argv[2]);
    snprintf(uri, sizeof uri, "file://%s/resources", argv[1]);
    lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "step_timer: %s\n", dlerror());
        return 1;
    }
    LOAD(fmi2InstantiateTYPE, instantiate, "fmi2Instantiate")
    LOAD(fmi2SetupExperimentTYPE, setup, "fmi2SetupExperiment")
    LOAD(fmi2EnterInitializationModeTYPE, enter, "fmi2EnterInitializationMode")
    LOAD(fmi2ExitInitializationModeTYPE, leave, "fmi2ExitInitializationMode")
    LOAD(fmi2SetRealTYPE, set_real, "fmi2SetReal")
    LOAD(fmi2DoStepTYPE, do_step, "fmi2DoStep")

    c = instantiate(argv[2], fmi2CoSimulation, argv[3], uri, &cb, fmi2False, fmi2False);
    if (c == NULL) {
        fprintf(stderr, "step_timer: fmi2Instantiate returned NULL\n");
        return 1;
    }
    CHECK(setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "fmi2SetupExperiment")
    CHECK(enter(c), "fmi2EnterInitializationMode")
    CHECK(leave(c), "fmi2ExitInitializationMode")
    if (n_in > 0) CHECK(set_real(c, refs, n_in, values), "fmi2SetReal")
    for (k = 0; k < 200; k++, t += h) CHECK(do_step(c, t, h, fmi2True), "fmi2DoStep")
    for (b = 0; b < blocks; b++) {
        double t0 = now_ns();
        for (k = 0; k < steps; k++) {
            if (do_step(c, t, h, fmi2True) > fmi2Warning) {
                fprintf(stderr, "step_timer: fmi2DoStep failed at t = %g s\n", t);
                return 1;
            }
            t += h;
        }
        printf("%.3f\n", (now_ns() - t0) / (double)steps);
    }
    fflush(stdout);
    _exit(0);
}
