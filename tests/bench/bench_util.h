/*
 * bench_util.h - the timing helpers the benchmark programs share: a
 * monotonic wall clock, this thread's CPU clock, and the median that every
 * table reports (these machines are shared and noisy).
 */
#ifndef MESHIK_BENCH_UTIL_H
#define MESHIK_BENCH_UTIL_H

#include <stdlib.h>
#include <time.h>

static inline double bench_clock_ms(clockid_t id)
{
	struct timespec ts;
	clock_gettime(id, &ts);
	return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

/* Wall clock, milliseconds. */
static inline double now_ms(void) { return bench_clock_ms(CLOCK_MONOTONIC); }

/* CPU time of this thread, milliseconds: the work itself, less sensitive
 * than the wall clock to other processes (the programs are single
 * threaded with OPENBLAS_NUM_THREADS=1). */
static inline double cpu_ms(void) { return bench_clock_ms(CLOCK_THREAD_CPUTIME_ID); }

static int bench_cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return x < y ? -1 : x > y;
}

/* The median of v[0..n-1], n >= 1; sorts v in place. */
static inline double median(double *v, int n)
{
	qsort(v, (size_t)n, sizeof *v, bench_cmp_double);
	return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

#endif
