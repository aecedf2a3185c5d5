/*
 * metrics.c - the daemon's counters and the solve latency histogram.
 */
#include <string.h>

#include "util.h"

static const unsigned mkd_status_table[MKD_STATUS_SLOTS] = {
    0, 101, 200, 201, 204, 400, 401, 403, 404, 405, 406, 409, 413, 415, 422, 426, 429, 500, 503};

const double mkd_hist_bounds_ms[MKD_HIST_BUCKETS] = {0.5, 1, 2, 5, 10, 20, 35, 50,
                                                      75, 100, 200, 500, 1000, 2000, 5000, 10000};

static const char *const mkd_ep_names[MKD_EP_COUNT] = {
    "models", "model", "model_mesh", "sessions", "session", "handles",
    "session_mesh", "ws", "healthz", "metrics", "static", "other",
    "history", "pose", "restore", "notes", "export", "model_mirror"};

const char *mkd_endpoint_name(mkd_endpoint ep)
{
	return (unsigned)ep < MKD_EP_COUNT ? mkd_ep_names[ep] : "other";
}

unsigned mkd_metrics_status_at(int slot)
{
	return mkd_status_table[slot];
}

void mkd_metrics_init(mkd_metrics *m)
{
	memset(m, 0, sizeof *m);
}

void mkd_metrics_request(mkd_metrics *m, mkd_endpoint ep, unsigned status)
{
	int slot = 0;
	for (int i = 0; i < MKD_STATUS_SLOTS; i++)
		if (mkd_status_table[i] == status)
			slot = i;
	if ((unsigned)ep >= MKD_EP_COUNT)
		ep = MKD_EP_OTHER;
	atomic_fetch_add(&m->requests[ep][slot], 1);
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
