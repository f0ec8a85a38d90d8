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

/* What the host holds as fmi2Component. pythonfmu's logger keeps a pointer to the
 * callbacks it is given: they live here, as long as its instance. */
typedef struct {
    fmi2Component inner; /* pythonfmu's instance */
    fmi2CallbackFunctions cb;
    VariableTable table;
    Mode mode;
    const char *model;
    char name[]; /* the instance's */
} Guard;

/* A new instance's guard, in MODE_INSTANTIATED with no inner instance yet, the host's
 * callbacks copied (a silent logger for none) and the table read from table_path; NULL
 * with the reason in why. */
Guard *guard_new(const char *model, const char *name, const fmi2CallbackFunctions *functions,
                 const char *table_path, char *why, size_t why_size);

void guard_free(Guard *g);

/* A refused call: the message to the host's logger, at category logStatusError. */
void guard_refuse(const Guard *g, const char *fmt, ...);

/* 1 (refused, logged) unless every value reference names a variable of this type, and,
 * for a set, a parameter or an input; what names the FMI function. */
int guard_refused(const Guard *g, const fmi2ValueReference vr[], size_t n, VarType type,
                  int set, const char *what);

/* text with every '%' doubled: many importers use the logger's message as a format. */
void escape_percent(const char *text, char *out, size_t size);

#endif
