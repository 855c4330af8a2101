/* The FMI 2 logger callback, C-variadic by the standard (fmi2Functions.h):
 * formats the FMU's message with its arguments and hands the text to Rust.
 * Stable Rust can call a variadic function but not define one. */
#include <stdarg.h>
#include <stdio.h>

typedef void (*qrm_fmi2_sink)(void *env, const char *instance, int status,
                              const char *category, const char *message);

static qrm_fmi2_sink sink;

void qrm_fmi2_set_sink(qrm_fmi2_sink s) { sink = s; }

/* Messages past this length are cut: a log line, not a data channel. */
#define QRM_FMI2_MESSAGE_MAX 2048

void qrm_fmi2_logger(void *env, const char *instance, int status,
                     const char *category, const char *message, ...) {
    char text[QRM_FMI2_MESSAGE_MAX];
    va_list args;
    text[0] = '\0';
    if (message != NULL) {
        va_start(args, message);
        vsnprintf(text, sizeof text, message, args);
        va_end(args);
    }
    if (sink != NULL) {
        sink(env, instance, status, category, text);
    }
}
