/* Common part of the capsule-cosim native FMUs (FMI 2.0 co-simulation).
 *
 * capsule_fmu.c implements every FMI 2.0 function once, for any model. A model is
 * one C file implementing the model_* functions below; model_config.c (generated
 * from the component registry and its parameter dataclass) holds the variable table
 * in value-reference order: parameters, inputs, outputs, as in the Python FMU of the
 * same component. All values, Integer ones included, are stored as doubles in
 * Instance.v, indexed by value reference.
 *
 * Build (any C99 compiler; -ffp-contract=off keeps the arithmetic of the Python twin):
 *   cc -std=c99 -O2 -ffp-contract=off -fPIC -shared -fvisibility=hidden \
 *      -o <modelIdentifier>.so *.c -lm
 */
#ifndef CAPSULE_FMU_H
#define CAPSULE_FMU_H

#include <stddef.h>

#include "fmi2Functions.h"
#include "model_config.h"

typedef enum { VAR_REAL = 0, VAR_INTEGER = 1 } VarType;
typedef enum { CAUSALITY_PARAMETER = 0, CAUSALITY_INPUT = 1, CAUSALITY_OUTPUT = 2 } Causality;

/* One scalar variable; the parameters carry their accepted range. */
typedef struct {
    const char *name;
    VarType type;
    Causality causality;
    double start;
    const char *unit;
    int has_low;
    double low;
    int low_open;
    int has_high;
    double high;
    const char *accepted; /* accepted range, in words */
} Variable;

extern const char MODEL_IDENTIFIER[];
extern const char MODEL_GUID[];
extern const Variable MODEL_VARIABLES[N_VARIABLES];

typedef enum {
    MODE_INSTANTIATED = 0,
    MODE_INITIALIZATION = 1,
    MODE_STEPPING = 2,
    MODE_TERMINATED = 3
} Mode;

typedef struct ModelState ModelState; /* defined by each model */

typedef struct {
    char *name;
    fmi2CallbackFunctions cb;
    fmi2Boolean logging_on;
    Mode mode;
    int failed; /* a step failed: the instance refuses further steps */
    double last_time; /* end of the last successful step, s (fmi2LastSuccessfulTime) */
    double v[N_VARIABLES];
    ModelState *state;
} Instance;

/* Log a message (printf format) under the category of its status. */
void fmu_log(const Instance *inst, fmi2Status status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/* --- implemented by each model ------------------------------------------------ */

/* A zeroed state, or NULL when out of memory. */
ModelState *model_new(void);
void model_free(ModelState *s);
/* A deep copy (FMU state), or NULL when out of memory. */
ModelState *model_copy(const ModelState *s);
/* Checks between parameters beyond their single ranges; 0 when fine (the model logs). */
int model_check(Instance *inst);
/* Back to t = 0 from the parameters; writes the initial outputs; 0 when fine. */
int model_init(Instance *inst);
/* Advance from t over h (s) with the inputs held; 0 when fine (the model logs). */
int model_step(Instance *inst, double t, double h);

#endif
