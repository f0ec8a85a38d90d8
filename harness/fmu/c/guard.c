/* The guard of a Python FMU's instance: its variable table, checks and refusals (guard.h). */
#include "guard.h"

#include <errno.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define TABLE_FORMAT "capsule-cosim variables 1"
#define MAX_TABLE_BYTES (1L << 22)
#define MAX_VALUE_REFERENCES (1UL << 20)

static const char *const TYPES[VAR_KINDS] = {"", "Real", "Integer", "Boolean", "String"};

/* The whole file, NUL-terminated; NULL with the reason in why. */
static char *read_all(const char *path, char *why, size_t why_size) {
    FILE *f = fopen(path, "rb");
    char *text = NULL;
    long n;
    if (f == NULL) {
        snprintf(why, why_size, "%s", strerror(errno));
        return NULL;
    }
    if (fseek(f, 0, SEEK_END) != 0 || (n = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
        snprintf(why, why_size, "%s", strerror(errno));
    } else if (n > MAX_TABLE_BYTES) {
        snprintf(why, why_size, "larger than %ld bytes", MAX_TABLE_BYTES);
    } else if ((text = (char *)malloc((size_t)n + 1)) == NULL) {
        snprintf(why, why_size, "out of memory");
    } else if (fread(text, 1, (size_t)n, f) != (size_t)n) {
        snprintf(why, why_size, "read error");
        free(text);
        text = NULL;
    } else {
        text[n] = '\0';
    }
    fclose(f);
    return text;
}

/* The next line at *cursor, NUL-terminated in place; NULL at the end of the text. */
static char *next_line(char **cursor) {
    char *line = *cursor, *end;
    if (*line == '\0') return NULL;
    end = strchr(line, '\n');
    if (end != NULL) {
        *end = '\0';
        *cursor = end + 1;
    } else {
        *cursor = line + strlen(line);
    }
    return line;
}

/* The value of the line "<key> <value>", or NULL where line is not one. */
static char *value_of(char *line, const char *key) {
    size_t n = strlen(key);
    if (line == NULL || strncmp(line, key, n) != 0 || line[n] != ' ' || line[n + 1] == '\0')
        return NULL;
    return line + n + 1;
}

/* The word at *cursor, NUL-terminated in place, *cursor moved past its space; NULL if
 * no space follows it. */
static char *word(char **cursor) {
    char *start = *cursor, *space = strchr(start, ' ');
    if (space == NULL || space == start) return NULL;
    *space = '\0';
    *cursor = space + 1;
    return start;
}

static int flag(const char *value, int *out) {
    if (value == NULL || (strcmp(value, "0") != 0 && strcmp(value, "1") != 0)) return 1;
    *out = value[0] == '1';
    return 0;
}

static int parse_variable(VariableTable *t, char *line) {
    char *end, *type, *causality;
    unsigned long vr = strtoul(line, &end, 10);
    VarType k;
    if (end == line || *end != ' ' || vr >= t->size || t->vars[vr].type != VAR_NONE) return 1;
    line = end + 1;
    if ((type = word(&line)) == NULL || (causality = word(&line)) == NULL || *line == '\0')
        return 1;
    for (k = VAR_REAL; k < VAR_KINDS && strcmp(type, TYPES[k]) != 0; k++) {
    }
    if (k == VAR_KINDS) return 1;
    t->vars[vr].type = k;
    t->vars[vr].settable = strcmp(causality, "parameter") == 0 || strcmp(causality, "input") == 0;
    t->vars[vr].causality = causality;
    t->vars[vr].name = line;
    t->has[k] = 1;
    return 0;
}

static void table_free(VariableTable *t) {
    free(t->vars);
    free(t->text);
    memset(t, 0, sizeof *t);
}

/* 0 with the table read from path; else 1, with the reason in why and nothing held. */
static int table_read(const char *path, VariableTable *t, char *why, size_t why_size) {
    char *cursor, *line, *size, *end;
    size_t number = 1;
    memset(t, 0, sizeof *t);
    if ((t->text = read_all(path, why, why_size)) == NULL) return 1;
    cursor = t->text;
    line = next_line(&cursor);
    if (line == NULL || strcmp(line, TABLE_FORMAT) != 0) {
        snprintf(why, why_size, "line 1 is not \"" TABLE_FORMAT "\"");
        goto fail;
    }
    number++;
    if ((t->guid = value_of(next_line(&cursor), "guid")) == NULL) goto bad_line;
    number++;
    if (flag(value_of(next_line(&cursor), "canGetAndSetFMUstate"), &t->can_get_set_state))
        goto bad_line;
    number++;
    if (flag(value_of(next_line(&cursor), "canSerializeFMUstate"), &t->can_serialize_state))
        goto bad_line;
    number++;
    size = value_of(next_line(&cursor), "size");
    if (size == NULL) goto bad_line;
    t->size = strtoul(size, &end, 10);
    if (*end != '\0' || t->size > MAX_VALUE_REFERENCES) goto bad_line;
    t->vars = (TableVariable *)calloc(t->size ? t->size : 1, sizeof *t->vars);
    if (t->vars == NULL) {
        snprintf(why, why_size, "out of memory");
        goto fail;
    }
    while ((line = next_line(&cursor)) != NULL) {
        number++;
        if (parse_variable(t, line) != 0) goto bad_line;
    }
    return 0;
bad_line:
    snprintf(why, why_size, "line %lu is not as the build writes it", (unsigned long)number);
fail:
    table_free(t);
    return 1;
}

/* The logger of a host that gives none: the native FMUs then log nothing either. */
static void quiet_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                         fmi2String category, fmi2String message, ...) {
    (void)env;
    (void)name;
    (void)status;
    (void)category;
    (void)message;
}

/* Does category pass the host's list? pythonfmu's rule: an empty list passes all, and a
 * message without one is of category "". */
static int category_passes(const Guard *g, fmi2String category) {
    size_t k;
    if (g->n_categories == 0) return 1;
    for (k = 0; k < g->n_categories; k++)
        if (strcmp(g->categories[k], category ? category : "") == 0) return 1;
    return 0;
}

/* pythonfmu's message is a printf format without arguments ("%%" for '%': the adapter
 * escapes its text so), formatted here once: a lone '%' (pythonfmu's own messages quote
 * Python's text as it is) stays as written instead of converting an argument that was
 * never passed. The text goes on with every '%' doubled, into out (size bytes) where it
 * fits, else into memory the caller frees; NULL: no memory. */
static char *host_text(const char *format, char *out, size_t size) {
    size_t i, j = 0, n = strlen(format);
    if (2 * n + 1 > size && (out = (char *)malloc(2 * n + 1)) == NULL) return NULL;
    for (i = 0; i < n; i++) {
        out[j++] = format[i];
        if (format[i] != '%') continue;
        out[j++] = '%';
        if (format[i + 1] == '%') i++;
    }
    out[j] = '\0';
    return out;
}

/* pythonfmu's logger (its componentEnvironment is the guard): see Guard. */
static void guard_log(fmi2ComponentEnvironment env, fmi2String instanceName, fmi2Status status,
                      fmi2String category, fmi2String message, ...) {
    Guard *g = (Guard *)env;
    char small[1024], *text;
    (void)instanceName;
    if (status >= fmi2Error) g->errors++;
    else if (status == fmi2Warning) g->warnings++;
    else if (!g->logging_on || !category_passes(g, category)) return;
    text = host_text(message ? message : "", small, sizeof small);
    g->host.logger(g->host.componentEnvironment, g->name, status, category,
                   text ? text : "(message lost: out of memory)");
    if (text != small) free(text);
}

Guard *guard_new(const char *model, const char *name, const fmi2CallbackFunctions *functions,
                 int logging_on, const char *table_path, char *why, size_t why_size) {
    Guard *g = (Guard *)calloc(1, sizeof *g + strlen(name) + 1);
    if (g == NULL) {
        snprintf(why, why_size, "out of memory");
        return NULL;
    }
    if (table_read(table_path, &g->table, why, why_size) != 0) {
        free(g);
        return NULL;
    }
    strcpy(g->name, name);
    g->model = model;
    if (functions != NULL) g->host = *functions;
    if (g->host.logger == NULL) g->host.logger = quiet_logger;
    g->cb = g->host;
    g->cb.logger = guard_log;
    g->cb.componentEnvironment = g;
    g->logging_on = logging_on != 0;
    g->mode = MODE_INSTANTIATED;
    return g;
}

void guard_free(Guard *g) {
    if (g == NULL) return;
    table_free(&g->table);
    free(g->categories);
    free(g);
}

int guard_set_logging(Guard *g, int on, size_t n, const fmi2String categories[]) {
    size_t k, bytes = n * sizeof(char *);
    char **copy = NULL, *text;
    for (k = 0; k < n; k++) {
        if (categories == NULL || categories[k] == NULL) {
            guard_refuse(g, "%s: fmi2SetDebugLogging: category %lu is NULL", g->model,
                         (unsigned long)k);
            return 1;
        }
        bytes += strlen(categories[k]) + 1;
    }
    if (n > 0) {
        if ((copy = (char **)malloc(bytes)) == NULL) {
            guard_refuse(g, "%s: fmi2SetDebugLogging: out of memory", g->model);
            return 1;
        }
        text = (char *)(copy + n);
        for (k = 0; k < n; k++) {
            copy[k] = strcpy(text, categories[k]);
            text += strlen(text) + 1;
        }
    }
    free(g->categories);
    g->categories = copy;
    g->n_categories = n;
    g->logging_on = on != 0;
    return 0;
}

LogCount guard_count(const Guard *g) {
    LogCount count = {g->errors, g->warnings};
    return count;
}

fmi2Status guard_status(const Guard *g, LogCount before, fmi2Status status) {
    if (status <= fmi2Warning && g->errors != before.errors) return fmi2Error;
    if (status == fmi2OK && g->warnings != before.warnings) return fmi2Warning;
    return status;
}

void escape_percent(const char *text, char *out, size_t size) {
    size_t i, j = 0;
    for (i = 0; text[i] != '\0' && j + 2 < size; i++) {
        if (text[i] == '%') out[j++] = '%';
        out[j++] = text[i];
    }
    out[j] = '\0';
}

void guard_refuse(const Guard *g, const char *fmt, ...) {
    char text[1024], escaped[2048];
    va_list args;
    va_start(args, fmt);
    vsnprintf(text, sizeof text, fmt, args);
    va_end(args);
    escape_percent(text, escaped, sizeof escaped);
    g->host.logger(g->host.componentEnvironment, g->name, fmi2Error, "logStatusError", escaped);
}

/* The checks of the native FMUs (harness/fmu/native/c/capsule_fmu.c), in their words. */
int guard_refused(const Guard *g, const fmi2ValueReference vr[], size_t n, VarType type,
                  int set, const char *what) {
    const VariableTable *t = &g->table;
    size_t k;
    if (n > 0 && !t->has[type]) {
        guard_refuse(g, "%s: %s: the model has no %s variable", g->model, what, TYPES[type]);
        return 1;
    }
    for (k = 0; k < n; k++) {
        const TableVariable *var = vr[k] < t->size ? &t->vars[vr[k]] : NULL;
        if (var == NULL || var->type == VAR_NONE) {
            guard_refuse(g, "%s: %s: no variable with value reference %u", g->model, what,
                         (unsigned)vr[k]);
            return 1;
        }
        if (var->type != type) {
            guard_refuse(g, "%s: %s: variable %s is of another type", g->model, what,
                         var->name);
            return 1;
        }
        if (set && !var->settable) {
            guard_refuse(g, "%s: %s %s cannot be set", g->model, var->causality, var->name);
            return 1;
        }
    }
    return 0;
}
