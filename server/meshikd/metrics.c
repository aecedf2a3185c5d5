/*
 * metrics.c - the daemon's counters and the solve latency histogram.
 */
#include <string.h>

#include "util.h"

static const unsigned mkd_status_table[MKD_STATUS_SLOTS] = {
    0, 101, 200, 201, 204, 400, 401, 403, 404, 405, 406, 409, 413, 415, 422, 426, 429, 500, 503};

const double mkd_hist_bounds_ms[MKD_HIST_BUCKETS] = {0.5, 1, 2, 5, 10, 20, 35, 50,
                                                      75, 100, 200, 500, 1000, 2000, 5000, 10000};

unsigned mkd_metrics_status_at(int slot)
{
	return mkd_status_table[slot];
}

void mkd_metrics_init(mkd_metrics *m)
{
	memset(m, 0, sizeof *m);
}

void mkd_metrics_request(mkd_metrics *m, int family, const char *name, unsigned status)
{
	int slot = 0;
	for (int i = 0; i < MKD_STATUS_SLOTS; i++)
		if (mkd_status_table[i] == status)
			slot = i;
	if ((unsigned)family >= MKD_ROUTES_MAX)
		return;
	atomic_store(&m->family_names[family], name);
	atomic_fetch_add(&m->requests[family][slot], 1);
}

void mkd_metrics_solve(mkd_metrics *m, double ms, int ok)
{
	if (!ok) {
		atomic_fetch_add(&m->solve_errors, 1);
		return;
	}
	atomic_fetch_add(&m->solves, 1);
	int b = MKD_HIST_BUCKETS;
	for (int i = 0; i < MKD_HIST_BUCKETS; i++)
		if (ms <= mkd_hist_bounds_ms[i]) {
			b = i;
			break;
		}
	atomic_fetch_add(&m->solve_hist[b], 1);
	atomic_fetch_add(&m->solve_sum_us, (unsigned long long)(ms * 1000.0));
}
