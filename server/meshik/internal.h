/*
 * internal.h - private helpers shared by the files of libmeshik.
 * Not installed, not part of the public API (meshik.h).
 */
#ifndef MESHIK_INTERNAL_H
#define MESHIK_INTERNAL_H

#include "meshik.h"

#if defined(__GNUC__)
#define MESHIK_PRINTF(f, a) __attribute__((format(printf, f, a)))
#else
#define MESHIK_PRINTF(f, a)
#endif

/*
 * Fills *err (if not NULL) with `code` and a printf-formatted one-line
 * message (truncated to fit, no trailing newline; newlines in the
 * formatted text are replaced by spaces) and returns `code`, so that an
 * error path reads `return meshik_fail(err, MESHIK_EPARSE, "line %zu: ...", n);`.
 */
int meshik_fail(meshik_error *err, int code, const char *fmt, ...) MESHIK_PRINTF(3, 4);

/* Sets *err (if not NULL) to MESHIK_OK with an empty message; returns MESHIK_OK. */
int meshik_ok(meshik_error *err);

/*
 * sweep.c: columns [col0, col0 + ncol) of the rows `verts` of the full
 * iteration's right-hand sides (3 (ne + 1) columns: Gh^T f, then Gh^T J)
 * before the fixed rows were zeroed, summed over the threads' parts, into
 * out (count x ncol, row-major). Valid right after mk_sweep_full_rhs, until
 * the next right-hand-side sweep on ws.
 */
void mk_sweep_acc_rows(const meshik_workspace *ws, const meshik_model *m, const uint32_t *verts, size_t count,
                       size_t col0, size_t ncol, double *out);

#endif /* MESHIK_INTERNAL_H */
