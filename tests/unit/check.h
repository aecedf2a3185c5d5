/*
 * check.h - the tiny assertion layer shared by the C test programs.
 *
 * Every check prints one line that tests/run.sh counts:
 *   PASS <name>
 *   FAIL <name>: <why>
 *   SKIP <name>: <why>
 * Under CI every SKIP counts as a failure except SKIP_NO_DATA's.
 * A test program exits non-zero if any check failed.
 */
#ifndef MESHIK_CHECK_H
#define MESHIK_CHECK_H
#include <stdio.h>
#include <stdlib.h>
#include <stdarg.h>
#include <math.h>

static int check_failures_;

static void check_report_(int ok, const char *name, const char *fmt, ...)
{
	if (ok) {
		printf("PASS %s\n", name);
	} else {
		va_list ap;
		printf("FAIL %s: ", name);
		va_start(ap, fmt);
		vprintf(fmt, ap);
		va_end(ap);
		printf("\n");
		check_failures_++;
	}
	fflush(stdout);
}

/* CHECK(name, cond, fmt, ...): passes when cond holds; fmt explains a failure. */
#define CHECK(name, cond, ...) check_report_(!!(cond), (name), __VA_ARGS__)
/* CHECK_NEAR: |a - b| <= tol. */
#define CHECK_NEAR(name, a, b, tol) do { double a_ = (a), b_ = (b), t_ = (tol); \
	check_report_(fabs(a_ - b_) <= t_, (name), "%.17g vs %.17g (tol %.3g)", a_, b_, t_); } while (0)
#define SKIP(name, ...) do { printf("SKIP %s: ", (name)); printf(__VA_ARGS__); printf("\n"); fflush(stdout); } while (0)
/* SKIP_NO_DATA(name, path): the one skip CI allows (tests/run.sh): real
 * meshes from ../shared/data that are not there. A path that does exist
 * makes the runner count a FAIL instead. */
#define SKIP_NO_DATA(name, path) do { printf("SKIP %s: no ../shared/data: %s is absent\n", (name), (path)); fflush(stdout); } while (0)
#define CHECK_DONE() (check_failures_ ? 1 : 0)

#endif
