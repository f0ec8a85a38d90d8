/* What the binary of a Python FMU checks each instance's calls against (python_loader.c).
 *
 * The build writes the FMU's variable table beside its model description, as
 * resources/capsule_cosim_variables.txt (harness/fmu/python_loader.py, variable_table),
 * one item a line:
 *
 *   capsule-cosim variables 1
 *   guid <the GUID of modelDescription.xml>
 *   canGetAndSetFMUstate <0|1>
 *   canSerializeFMUstate <0|1>
 *   size <largest value reference + 1>
 *   <value reference> <Real|Integer|Boolean|String> <causality> <name>   (one per variable)
 *
 * It is read once per instance, at fmi2Instantiate, so that a call is checked by indexing
 * an array with each value reference.
 */
#ifndef CAPSULE_GUARD_H
#define CAPSULE_GUARD_H

#include <stddef.h>

#include "fmi2Functions.h"

#define VARIABLE_TABLE "capsule_cosim_variables.txt"

typedef enum { VAR_NONE, VAR_REAL, VAR_INTEGER, VAR_BOOLEAN, VAR_STRING, VAR_KINDS } VarType;

typedef enum { MODE_INSTANTIATED, MODE_INITIALIZATION, MODE_STEPPING, MODE_TERMINATED } Mode;

typedef struct {
    VarType type;          /* VAR_NONE: no variable has this value reference */
    int settable;          /* a parameter or an input */
    const char *causality; /* as in the model description */
    const char *name;
} TableVariable;

typedef struct {
    char *text; /* the file, split in place: the strings below point into it */
    const char *guid;
    int can_get_set_state, can_serialize_state;
    size_t size;
    TableVariable *vars; /* indexed by value reference, size entries */
    int has[VAR_KINDS];  /* some variable is of this type */
} VariableTable;

/* What the host holds as fmi2Component.
 *
 * pythonfmu forwards its messages only while its debug logging is on, and the adapter
 * refuses a value with an error message, pythonfmu returning fmi2OK. So pythonfmu is
 * given the guard's logger, with its logging always on, and the guard applies the host's
 * logging switch and categories itself: a message goes to the host's logger when the
 * host turned logging on and its category passes the host's list (pythonfmu's rule: an
 * empty list passes all), and always when its status is fmi2Warning or worse, as the
 * native FMUs send theirs. Those are counted, so that a call during which pythonfmu
 * logged an error returns fmi2Error, and one during which it logged only a warning
 * returns fmi2Warning.
 * pythonfmu keeps a pointer to the callbacks it is given: they live here, as long as its
 * instance. */
typedef struct {
    fmi2Component inner;        /* pythonfmu's instance */
    fmi2CallbackFunctions cb;   /* pythonfmu's: guard_log, with this guard as environment */
    fmi2CallbackFunctions host; /* the host's (a silent logger for none) */
    VariableTable table;
    Mode mode;
    int logging_on;      /* the host's switch, from fmi2Instantiate or fmi2SetDebugLogging */
    size_t n_categories; /* and its categories, none: all */
    char **categories;
    unsigned long errors;   /* messages pythonfmu logged with status fmi2Error or fmi2Fatal */
    unsigned long warnings; /* and with status fmi2Warning */
    const char *model;
    char name[]; /* the instance's */
} Guard;

/* A new instance's guard, in MODE_INSTANTIATED with no inner instance yet, the host's
 * callbacks copied (a silent logger for none), its logging switch logging_on with all
 * categories, and the table read from table_path; NULL with the reason in why. */
Guard *guard_new(const char *model, const char *name, const fmi2CallbackFunctions *functions,
                 int logging_on, const char *table_path, char *why, size_t why_size);

void guard_free(Guard *g);

/* The host's fmi2SetDebugLogging: 0, or 1 (refused, logged, the old setting kept) for
 * a NULL category or no memory for the copy. */
int guard_set_logging(Guard *g, int on, size_t n, const fmi2String categories[]);

/* The counts of pythonfmu's messages before a call (guard_status). */
typedef struct {
    unsigned long errors, warnings;
} LogCount;

LogCount guard_count(const Guard *g);

/* status, or fmi2Error where it is fmi2OK or fmi2Warning and pythonfmu logged an error
 * since the count before: how pythonfmu's adapter refuses a value; or fmi2Warning where
 * it is fmi2OK and pythonfmu logged a warning (a fixed parameter set in Step Mode,
 * ignored). */
fmi2Status guard_status(const Guard *g, LogCount before, fmi2Status status);

/* A refused call: the message to the host's logger, at category logStatusError. */
void guard_refuse(const Guard *g, const char *fmt, ...);

/* 1 (refused, logged) unless every value reference names a variable of this type, and,
 * for a set, a parameter or an input; what names the FMI function. */
int guard_refused(const Guard *g, const fmi2ValueReference vr[], size_t n, VarType type,
                  int set, const char *what);

/* text with every '%' doubled: many importers use the logger's message as a format. */
void escape_percent(const char *text, char *out, size_t size);

#endif
