/*
 * status.c - status names and the error-filling helper.
 *
 * Every fallible function of the library reports through a caller-owned
 * meshik_error (code + fixed-size message), so that no error path needs an
 * allocation and no state is global. meshik_fail is the one place that
 * formats a message, which keeps messages one line and bounded.
 */
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "internal.h"

const char *meshik_status_name(int code)
{
	switch (code) {
	case MESHIK_OK: return "ok";
	case MESHIK_EINVAL: return "invalid_argument";
	case MESHIK_ENOMEM: return "out_of_memory";
	case MESHIK_EPARSE: return "parse_error";
	case MESHIK_EMESH: return "invalid_mesh";
	case MESHIK_EMISMATCH: return "mismatch";
	case MESHIK_EHANDLES: return "invalid_handles";
	case MESHIK_ENUMERIC: return "numeric";
	case MESHIK_ELIMIT: return "limit";
	case MESHIK_EIO: return "io";
	default: return "unknown";
	}
}

int meshik_fail(meshik_error *err, int code, const char *fmt, ...)
{
	if (err) {
		va_list ap;
		err->code = code;
		va_start(ap, fmt);
		int n = vsnprintf(err->message, sizeof err->message, fmt, ap);
		va_end(ap);
		if (n < 0)
			snprintf(err->message, sizeof err->message, "%s", meshik_status_name(code));
		for (char *p = err->message; *p; p++)
			if (*p == '\n' || *p == '\r')
				*p = ' ';
	}
	return code;
}

int meshik_ok(meshik_error *err)
{
	if (err) {
		err->code = MESHIK_OK;
		err->message[0] = '\0';
	}
	return MESHIK_OK;
}
