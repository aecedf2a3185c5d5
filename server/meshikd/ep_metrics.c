/*
 * ep_metrics.c - GET /metrics (Prometheus text format 0.0.4) and
 * GET /healthz.
 */
#include <dirent.h>
#include <stddef.h>
#include <stdarg.h>
#include <time.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "endpoints.h"
#include "mmsg.h"

static void line(mmsg_buf *b, const char *fmt, ...) MKD_PRINTF(2, 3);
static void line(mmsg_buf *b, const char *fmt, ...)
{
	char tmp[512];
	va_list ap;
	va_start(ap, fmt);
	int n = vsnprintf(tmp, sizeof tmp, fmt, ap);
	va_end(ap);
	if (n > 0)
		mmsg_buf_append(b, tmp, (size_t)n < sizeof tmp ? (size_t)n : sizeof tmp - 1);
}

static void help(mmsg_buf *b, const char *name, const char *type, const char *text)
{
	line(b, "# HELP %s %s\n# TYPE %s %s\n", name, text, name, type);
}

static long count_fds(void)
{
	DIR *dir = opendir("/proc/self/fd");
	if (!dir)
		return -1;
	long n = 0;
	struct dirent *e;
	while ((e = readdir(dir)))
		if (e->d_name[0] != '.')
			n++;
	closedir(dir);
	return n - 1; /* the directory's own descriptor */
}

/* Where the memory goes: loaded models, what sessions keep between solves,
 * and the workers' work spaces (the factors are meshikd_cache_bytes). A
 * model being loaded right now is skipped (its lock is held for the whole
 * preprocessing). */
static void memory_gauges(mkd_daemon *d, mmsg_buf *b)
{
	size_t n = 0, model_bytes = 0, session_bytes = 0;
	mkd_model **models = mkd_registry_models(d, &n);
	for (size_t i = 0; i < n; i++)
		if (pthread_mutex_trylock(&models[i]->load_lock) == 0) {
			model_bytes += meshik_model_memory_bytes(models[i]->model);
			pthread_mutex_unlock(&models[i]->load_lock);
		}
	mkd_registry_models_free(models, n);
	mkd_session **sessions = mkd_registry_sessions(d, &n);
	for (size_t i = 0; i < n; i++) {
		session_bytes += mkd_session_kept_bytes(sessions[i]);
		mkd_session_release(sessions[i]);
	}
	free(sessions);
	help(b, "meshikd_model_bytes", "gauge", "Bytes of the loaded models (features, operator, G^T G).");
	line(b, "meshikd_model_bytes %zu\n", model_bytes);
	help(b, "meshikd_session_bytes", "gauge",
	     "Bytes the sessions keep between solves (handles, weights, pose, the Gauss-Newton matrix); factors aside.");
	line(b, "meshikd_session_bytes %zu\n", session_bytes);
	help(b, "meshikd_workspace_bytes", "gauge", "Bytes of the solver workers' work spaces (one per worker).");
	line(b, "meshikd_workspace_bytes %lld\n", (long long)atomic_load(&d->metrics.workspace_bytes));
}

/* Per model and B: the reduced models' build time, fit error and bytes. */
static void reduced_gauges(mkd_daemon *d, mmsg_buf *b)
{
	help(b, "meshikd_reduced_builds_total", "counter", "Reduced models built (mode \"reduced\").");
	line(b, "meshikd_reduced_builds_total %llu\n", atomic_load(&d->metrics.reduced_builds));
	size_t n = 0;
	mkd_model **models = mkd_registry_models(d, &n);
	mmsg_buf ms = {0}, fe = {0}, by = {0};
	for (size_t i = 0; i < n; i++) {
		meshik_reduced_info info[MKD_REDUCED_KINDS];
		size_t k = mkd_model_reduced_infos(models[i], info, MKD_REDUCED_KINDS);
		for (size_t j = 0; j < k; j++) {
			line(&ms, "meshikd_reduced_build_ms{model=\"%s\",bones=\"%zu\"} %.3f\n", models[i]->id,
			     info[j].bones_requested, info[j].build_ms);
			line(&fe, "meshikd_reduced_fit_error{model=\"%s\",bones=\"%zu\"} %.6g\n", models[i]->id,
			     info[j].bones_requested, info[j].fit_error);
			line(&by, "meshikd_reduced_bytes{model=\"%s\",bones=\"%zu\"} %zu\n", models[i]->id,
			     info[j].bones_requested, info[j].memory_bytes);
		}
	}
	mkd_registry_models_free(models, n);
	help(b, "meshikd_reduced_build_ms", "gauge", "Wall time of building a reduced model, by model and B.");
	if (ms.data) mmsg_buf_append(b, ms.data, ms.len);
	help(b, "meshikd_reduced_fit_error", "gauge",
	     "RMS distance of the examples to the skinning subspace, over the bounding-box diagonal.");
	if (fe.data) mmsg_buf_append(b, fe.data, fe.len);
	help(b, "meshikd_reduced_bytes", "gauge", "Bytes of a reduced model, by model and B.");
	if (by.data) mmsg_buf_append(b, by.data, by.len);
	mmsg_buf_free(&ms);
	mmsg_buf_free(&fe);
	mmsg_buf_free(&by);
}

static void proc_status(long *rss_kb, long *threads)
{
	*rss_kb = -1;
	*threads = -1;
	FILE *f = fopen("/proc/self/status", "r");
	if (!f)
		return;
	char buf[256];
	while (fgets(buf, sizeof buf, f)) {
		if (!strncmp(buf, "VmRSS:", 6))
			*rss_kb = strtol(buf + 6, NULL, 10);
		else if (!strncmp(buf, "Threads:", 8))
			*threads = strtol(buf + 8, NULL, 10);
	}
	fclose(f);
}

/* The plain counters of mkd_metrics: name, help, field. */
static const struct counter {
	const char *name, *help;
	size_t field;
} counters[] = {
	{"meshikd_solve_errors_total", "Solves that failed (bad handles, numeric).", offsetof(mkd_metrics, solve_errors)},
	{"meshikd_cache_hits_total", "Factor cache lookups that found a factor.", offsetof(mkd_metrics, cache_hits)},
	{"meshikd_cache_misses_total", "Factor cache lookups that found none.", offsetof(mkd_metrics, cache_misses)},
	{"meshikd_cache_evictions_total", "Factors evicted under --cache-mb.", offsetof(mkd_metrics, cache_evictions)},
	{"meshikd_cache_inserts_total", "Factors inserted into the cache.", offsetof(mkd_metrics, cache_inserts)},
	{"meshikd_sessions_created_total", "Sessions created.", offsetof(mkd_metrics, sessions_created)},
	{"meshikd_websocket_connections_total", "WebSocket connections accepted.", offsetof(mkd_metrics, ws_connections_total)},
	{"meshikd_websocket_messages_received_total", "WebSocket messages received.", offsetof(mkd_metrics, ws_messages_in)},
	{"meshikd_websocket_frames_sent_total", "WebSocket messages sent.", offsetof(mkd_metrics, ws_frames_out)},
	{"meshikd_websocket_updates_coalesced_total", "Updates merged into a pending one instead of queued.",
	 offsetof(mkd_metrics, ws_coalesced)},
	{"meshikd_websocket_poses_dropped_total", "Unsent poses replaced by a newer one for a slow reader.",
	 offsetof(mkd_metrics, ws_dropped_frames)},
	{"meshikd_store_skipped_total", "Corrupt or partial files of --data-dir skipped (or torn journal tails dropped).",
	 offsetof(mkd_metrics, store_skipped)},
	{"meshikd_store_errors_total", "Writes to --data-dir that failed (the model, session or update was refused).",
	 offsetof(mkd_metrics, store_errors)},
	{"meshikd_store_loads_total", "Models and sessions rebuilt from --data-dir on first use.",
	 offsetof(mkd_metrics, store_loads)},
};

static void gauge(mmsg_buf *b, const char *name, const char *text, long long v)
{
	help(b, name, "gauge", text);
	line(b, "%s %lld\n", name, v);
}

/* Requests by endpoint and status, and the solve latency histogram. */
static void request_and_solve_counts(mkd_metrics *m, mmsg_buf *b)
{
	help(b, "meshikd_requests_total", "counter", "HTTP requests by endpoint and status.");
	for (int e = 0; e < MKD_ROUTES_MAX; e++)
		for (int s = 0; s < MKD_STATUS_SLOTS; s++) {
			unsigned long long v = atomic_load(&m->requests[e][s]);
			if (v)
				line(b, "meshikd_requests_total{endpoint=\"%s\",status=\"%u\"} %llu\n",
				     atomic_load(&m->family_names[e]), mkd_metrics_status_at(s), v);
		}
	help(b, "meshikd_solve_duration_seconds", "histogram",
	     "Wall time of one solve (handles to pose) on a worker.");
	unsigned long long cum = 0;
	for (int i = 0; i < MKD_HIST_BUCKETS; i++) {
		cum += atomic_load(&m->solve_hist[i]);
		line(b, "meshikd_solve_duration_seconds_bucket{le=\"%g\"} %llu\n",
		     mkd_hist_bounds_ms[i] / 1000.0, cum);
	}
	cum += atomic_load(&m->solve_hist[MKD_HIST_BUCKETS]);
	line(b, "meshikd_solve_duration_seconds_bucket{le=\"+Inf\"} %llu\n", cum);
	line(b, "meshikd_solve_duration_seconds_sum %.6f\n", atomic_load(&m->solve_sum_us) / 1e6);
	line(b, "meshikd_solve_duration_seconds_count %llu\n", cum);
	for (size_t i = 0; i < sizeof counters / sizeof *counters; i++) {
		help(b, counters[i].name, "counter", counters[i].help);
		line(b, "%s %llu\n", counters[i].name,
		     atomic_load((atomic_ullong *)((char *)m + counters[i].field)));
	}
	help(b, "meshikd_factorizations_total", "counter",
	     "Factors built by solvers: full factorizations and CHOLMOD modifications.");
	line(b, "meshikd_factorizations_total{kind=\"full\"} %llu\n", atomic_load(&m->factor_full));
	line(b, "meshikd_factorizations_total{kind=\"modified\"} %llu\n", atomic_load(&m->factor_modified));
}

/* What is there now: cache, workers, models, sessions, connections. */
static void load_gauges(mkd_daemon *d, mmsg_buf *b)
{
	size_t entries, bytes, cap, queued;
	mkd_cache_stats(d->cache, &entries, &bytes, &cap);
	gauge(b, "meshikd_cache_entries", "Factors held by the cache.", (long long)entries);
	gauge(b, "meshikd_cache_bytes", "Bytes of the factors held by the cache.", (long long)bytes);
	gauge(b, "meshikd_cache_capacity_bytes", "The cache cap (--cache-mb).", (long long)cap);
	int busy;
	mkd_pool_load(d, &busy, &queued);
	gauge(b, "meshikd_solves_in_progress", "Workers solving right now.", busy);
	gauge(b, "meshikd_sessions_queued", "Sessions waiting for a worker.", (long long)queued);
	gauge(b, "meshikd_models", "Models loaded.", (long long)mkd_registry_model_count(d));
	gauge(b, "meshikd_sessions", "Sessions open.", (long long)mkd_registry_session_count(d));
	gauge(b, "meshikd_websocket_clients", "WebSocket clients connected.", atomic_load(&d->metrics.ws_clients));
	gauge(b, "meshikd_http_requests_in_flight", "HTTP requests being served.",
	      atomic_load(&d->metrics.http_in_flight));
	long rss_kb, threads;
	proc_status(&rss_kb, &threads);
	gauge(b, "meshikd_resident_memory_bytes", "Resident set size (/proc/self/status).", (long long)rss_kb * 1024);
	gauge(b, "meshikd_open_fds", "Open file descriptors.", count_fds());
	gauge(b, "meshikd_threads", "Threads of the process.", threads);
}

/* This replica's name as a label (escaping backslash, double quote, newline). */
static void replica_info(mkd_daemon *d, mmsg_buf *b)
{
	const char *replica = mkd_replica(d);
	if (!replica)
		return;
	help(b, "meshikd_replica_info", "gauge", "This replica's name (--replica), always 1.");
	mmsg_buf_append_lit(b, "meshikd_replica_info{replica=\"");
	for (const char *c = replica; *c; c++) {
		if (*c == '\\' || *c == '"')
			mmsg_buf_append_lit(b, "\\");
		if (*c == '\n')
			mmsg_buf_append_lit(b, "\\n");
		else
			mmsg_buf_append(b, c, 1);
	}
	mmsg_buf_append_lit(b, "\"} 1\n");
}

enum MHD_Result mkd_ep_metrics(mkd_request *r)
{
	if (strcmp(r->method, "GET"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s /metrics: use GET", r->method);
	mkd_daemon *d = r->d;
	mmsg_buf b = {0};
	request_and_solve_counts(&d->metrics, &b);
	load_gauges(d, &b);
	memory_gauges(d, &b);
	reduced_gauges(d, &b);
	help(&b, "meshikd_rate_limited_total", "counter", "HTTP requests refused with 429 (--rate-limit).");
	line(&b, "meshikd_rate_limited_total %llu\n", mkd_ratelimit_refused(d->rl));
	replica_info(d, &b);
	struct timespec ts;
	clock_gettime(CLOCK_REALTIME, &ts);
	help(&b, "meshikd_uptime_seconds", "gauge", "Seconds since start.");
	line(&b, "meshikd_uptime_seconds %.3f\n", (ts.tv_sec * 1e3 + ts.tv_nsec / 1e6 - d->start_time) / 1000.0);
	if (b.failed) {
		mmsg_buf_free(&b);
		return mkd_reply_error(r, 503, "too_many", "out of memory");
	}
	return mkd_reply_bytes(r, 200, "text/plain; version=0.0.4; charset=utf-8", b.data, b.len);
}

enum MHD_Result mkd_ep_healthz(mkd_request *r)
{
	if (strcmp(r->method, "GET") && strcmp(r->method, "HEAD"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s /healthz: use GET", r->method);
	char *s = strdup(atomic_load(&r->d->shutting_down) ? "{\"status\":\"stopping\"}"
	                                                   : "{\"status\":\"ok\"}");
	return mkd_reply_json(r, 200, s);
}
