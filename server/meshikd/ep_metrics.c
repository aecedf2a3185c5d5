/*
 * ep_metrics.c - GET /metrics (Prometheus text format 0.0.4) and
 * GET /healthz.
 */
#include <dirent.h>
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

enum MHD_Result mkd_ep_metrics(mkd_request *r)
{
	if (strcmp(r->method, "GET"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s /metrics: use GET", r->method);
	mkd_daemon *d = r->d;
	mkd_metrics *m = &d->metrics;
	mmsg_buf b = {0};
	help(&b, "meshikd_requests_total", "counter", "HTTP requests by endpoint and status.");
	for (int e = 0; e < MKD_EP_COUNT; e++)
		for (int s = 0; s < MKD_STATUS_SLOTS; s++) {
			unsigned long long v = atomic_load(&m->requests[e][s]);
			if (v)
				line(&b, "meshikd_requests_total{endpoint=\"%s\",status=\"%u\"} %llu\n",
				     mkd_endpoint_name((mkd_endpoint)e), mkd_metrics_status_at(s), v);
		}
	help(&b, "meshikd_solve_duration_seconds", "histogram",
	     "Wall time of one solve (handles to pose) on a worker.");
	unsigned long long cum = 0;
	for (int i = 0; i < MKD_HIST_BUCKETS; i++) {
		cum += atomic_load(&m->solve_hist[i]);
		line(&b, "meshikd_solve_duration_seconds_bucket{le=\"%g\"} %llu\n",
		     mkd_hist_bounds_ms[i] / 1000.0, cum);
	}
	cum += atomic_load(&m->solve_hist[MKD_HIST_BUCKETS]);
	line(&b, "meshikd_solve_duration_seconds_bucket{le=\"+Inf\"} %llu\n", cum);
	line(&b, "meshikd_solve_duration_seconds_sum %.6f\n", atomic_load(&m->solve_sum_us) / 1e6);
	line(&b, "meshikd_solve_duration_seconds_count %llu\n", cum);
	help(&b, "meshikd_solve_errors_total", "counter", "Solves that failed (bad handles, numeric).");
	line(&b, "meshikd_solve_errors_total %llu\n", atomic_load(&m->solve_errors));

	size_t entries, bytes, cap;
	mkd_cache_stats(d->cache, &entries, &bytes, &cap);
	help(&b, "meshikd_cache_hits_total", "counter", "Factor cache lookups that found a factor.");
	line(&b, "meshikd_cache_hits_total %llu\n", atomic_load(&m->cache_hits));
	help(&b, "meshikd_cache_misses_total", "counter", "Factor cache lookups that found none.");
	line(&b, "meshikd_cache_misses_total %llu\n", atomic_load(&m->cache_misses));
	help(&b, "meshikd_cache_evictions_total", "counter", "Factors evicted under --cache-mb.");
	line(&b, "meshikd_cache_evictions_total %llu\n", atomic_load(&m->cache_evictions));
	help(&b, "meshikd_cache_inserts_total", "counter", "Factors inserted into the cache.");
	line(&b, "meshikd_cache_inserts_total %llu\n", atomic_load(&m->cache_inserts));
	help(&b, "meshikd_cache_entries", "gauge", "Factors held by the cache.");
	line(&b, "meshikd_cache_entries %zu\n", entries);
	help(&b, "meshikd_cache_bytes", "gauge", "Bytes of the factors held by the cache.");
	line(&b, "meshikd_cache_bytes %zu\n", bytes);
	help(&b, "meshikd_cache_capacity_bytes", "gauge", "The cache cap (--cache-mb).");
	line(&b, "meshikd_cache_capacity_bytes %zu\n", cap);
	help(&b, "meshikd_factorizations_total", "counter",
	     "Factors built by solvers: full factorizations and CHOLMOD modifications.");
	line(&b, "meshikd_factorizations_total{kind=\"full\"} %llu\n", atomic_load(&m->factor_full));
	line(&b, "meshikd_factorizations_total{kind=\"modified\"} %llu\n",
	     atomic_load(&m->factor_modified));

	int busy;
	size_t queued;
	mkd_pool_load(d, &busy, &queued);
	help(&b, "meshikd_solves_in_progress", "gauge", "Workers solving right now.");
	line(&b, "meshikd_solves_in_progress %d\n", busy);
	help(&b, "meshikd_sessions_queued", "gauge", "Sessions waiting for a worker.");
	line(&b, "meshikd_sessions_queued %zu\n", queued);
	help(&b, "meshikd_models", "gauge", "Models loaded.");
	line(&b, "meshikd_models %zu\n", mkd_registry_model_count(d));
	help(&b, "meshikd_sessions", "gauge", "Sessions open.");
	line(&b, "meshikd_sessions %zu\n", mkd_registry_session_count(d));
	help(&b, "meshikd_sessions_created_total", "counter", "Sessions created.");
	line(&b, "meshikd_sessions_created_total %llu\n", atomic_load(&m->sessions_created));
	help(&b, "meshikd_websocket_clients", "gauge", "WebSocket clients connected.");
	line(&b, "meshikd_websocket_clients %lld\n", (long long)atomic_load(&m->ws_clients));
	help(&b, "meshikd_websocket_connections_total", "counter", "WebSocket connections accepted.");
	line(&b, "meshikd_websocket_connections_total %llu\n", atomic_load(&m->ws_connections_total));
	help(&b, "meshikd_websocket_messages_received_total", "counter", "WebSocket messages received.");
	line(&b, "meshikd_websocket_messages_received_total %llu\n", atomic_load(&m->ws_messages_in));
	help(&b, "meshikd_websocket_frames_sent_total", "counter", "WebSocket messages sent.");
	line(&b, "meshikd_websocket_frames_sent_total %llu\n", atomic_load(&m->ws_frames_out));
	help(&b, "meshikd_websocket_updates_coalesced_total", "counter",
	     "Updates merged into a pending one instead of queued.");
	line(&b, "meshikd_websocket_updates_coalesced_total %llu\n", atomic_load(&m->ws_coalesced));
	help(&b, "meshikd_websocket_poses_dropped_total", "counter",
	     "Unsent poses replaced by a newer one for a slow reader.");
	line(&b, "meshikd_websocket_poses_dropped_total %llu\n", atomic_load(&m->ws_dropped_frames));
	help(&b, "meshikd_store_skipped_total", "counter",
	     "Corrupt or partial files of --data-dir skipped (or torn journal tails dropped).");
	line(&b, "meshikd_store_skipped_total %llu\n", atomic_load(&m->store_skipped));
	help(&b, "meshikd_store_errors_total", "counter",
	     "Writes to --data-dir that failed (the model, session or update was refused).");
	line(&b, "meshikd_store_errors_total %llu\n", atomic_load(&m->store_errors));
	help(&b, "meshikd_store_loads_total", "counter",
	     "Models and sessions rebuilt from --data-dir on first use.");
	line(&b, "meshikd_store_loads_total %llu\n", atomic_load(&m->store_loads));
	help(&b, "meshikd_http_requests_in_flight", "gauge", "HTTP requests being served.");
	line(&b, "meshikd_http_requests_in_flight %lld\n", (long long)atomic_load(&m->http_in_flight));

	memory_gauges(d, &b);
	reduced_gauges(d, &b);
	long rss_kb, threads;
	proc_status(&rss_kb, &threads);
	help(&b, "meshikd_resident_memory_bytes", "gauge", "Resident set size (/proc/self/status).");
	line(&b, "meshikd_resident_memory_bytes %lld\n", (long long)rss_kb * 1024);
	help(&b, "meshikd_open_fds", "gauge", "Open file descriptors.");
	line(&b, "meshikd_open_fds %ld\n", count_fds());
	help(&b, "meshikd_threads", "gauge", "Threads of the process.");
	line(&b, "meshikd_threads %ld\n", threads);
	help(&b, "meshikd_rate_limited_total", "counter",
	     "HTTP requests refused with 429 (--rate-limit).");
	line(&b, "meshikd_rate_limited_total %llu\n", mkd_ratelimit_refused(d->rl));
	const char *replica = mkd_replica(d);
	if (replica) {
		help(&b, "meshikd_replica_info", "gauge", "This replica's name (--replica), always 1.");
		mmsg_buf_append_lit(&b, "meshikd_replica_info{replica=\"");
		/* A label value escapes backslash, double quote and newline. */
		for (const char *c = replica; *c; c++) {
			if (*c == '\\' || *c == '"')
				mmsg_buf_append_lit(&b, "\\");
			if (*c == '\n')
				mmsg_buf_append_lit(&b, "\\n");
			else
				mmsg_buf_append(&b, c, 1);
		}
		mmsg_buf_append_lit(&b, "\"} 1\n");
	}
	help(&b, "meshikd_uptime_seconds", "gauge", "Seconds since start.");
	struct timespec ts;
	clock_gettime(CLOCK_REALTIME, &ts);
	line(&b, "meshikd_uptime_seconds %.3f\n",
	     (ts.tv_sec * 1e3 + ts.tv_nsec / 1e6 - d->start_time) / 1000.0);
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
