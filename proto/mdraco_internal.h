/*
 * mdraco_internal.h - private to the Draco shim (mdraco.cc and
 * mdraco_map.c); not part of mdraco.h's API.
 */
#ifndef MDRACO_INTERNAL_H
#define MDRACO_INTERNAL_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Formats a one-line message into err[errlen] (when err and errlen) and
 * returns status, so an error path reads `return mdraco_fail(err, n, ...)`. */
int mdraco_fail(char *err, size_t errlen, int status, const char *fmt, ...) __attribute__((format(printf, 4, 5)));

#ifdef __cplusplus
}
#endif

#endif
