/*
 * http.c - libmicrohttpd glue: the daemon, routing, request bodies and the
 * request log.
 *
 * libmicrohttpd runs in thread-per-connection mode with upgrades allowed.
 * That makes two things simple: an HTTP handler may block while its solve
 * runs on the worker pool (the connection thread waits on the session's
 * condition variable), and a WebSocket, once upgraded, is served by the
 * same thread until it ends (mkd_ws_run), which libmicrohttpd allows in
 * this mode only.
 *
 * Bodies are accumulated into one buffer per request with a hard cap
 * (--max-body-mb): a Content-Length over the cap is refused at once with
 * 413 before any body is read; a chunked body that grows past it is
 * dropped as soon as it does, the rest is read and thrown away (up to a
 * bound, then the connection is closed) and the 413 follows its end, since
 * libmicrohttpd 0.9.75 cannot answer in the middle of an upload.
 *
 * The connection cap (--max-connections) is ours, not libmicrohttpd's:
 * libmicrohttpd's own limit is set a little higher so that a connection
 * over our cap still gets a proper 503 `too_many` answer rather than a
 * silent close.
 *
 * Every request ends in mkd_request_done (libmicrohttpd's completion
 * callback), which writes the one log line (method, path, status, bytes,
 * milliseconds) and counts the request by endpoint and status.
 */
#include <ctype.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include <arpa/inet.h>
#include <netinet/in.h>

#include "daemon.h"

static atomic_long mkd_connections;

double mkd_now_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return ts.tv_sec * 1e3 + ts.tv_nsec / 1e6;
}

const char *mkd_req_header(mkd_request *r, const char *name)
{
	return MHD_lookup_connection_value(r->conn, MHD_HEADER_KIND, name);
}

const char *mkd_req_arg(mkd_request *r, const char *name)
{
	return MHD_lookup_connection_value(r->conn, MHD_GET_ARGUMENT_KIND, name);
}

const char *mkd_req_token(mkd_request *r)
{
	const char *auth = mkd_req_header(r, "Authorization");
	if (auth) {
		while (*auth == ' ')
			auth++;
		if (!strncasecmp(auth, "Bearer ", 7)) {
			auth += 7;
			while (*auth == ' ')
				auth++;
			return auth;
		}
	}
	return mkd_req_arg(r, "token");
}

const char *mkd_req_content_type(mkd_request *r, char *buf, size_t size)
{
	const char *ct = mkd_req_header(r, "Content-Type");
	buf[0] = 0;
	if (!ct)
		return buf;
	size_t n = 0;
	while (*ct == ' ')
		ct++;
	while (ct[n] && ct[n] != ';' && ct[n] != ' ' && n + 1 < size) {
		buf[n] = (char)tolower((unsigned char)ct[n]);
		n++;
	}
	buf[n] = 0;
	return buf;
}

/* Accept: a comma-separated list of media ranges; we only care whether
 * `type` is named (we never do q-value negotiation beyond q=0). */
int mkd_req_accepts(mkd_request *r, const char *type)
{
	const char *acc = mkd_req_header(r, "Accept");
	if (!acc)
		return 0;
	size_t tl = strlen(type);
	const char *p = acc;
	while (*p) {
		while (*p == ' ' || *p == ',')
			p++;
		const char *start = p;
		while (*p && *p != ',' && *p != ';' && *p != ' ')
			p++;
		size_t len = (size_t)(p - start);
		int match = len == tl && !strncasecmp(start, type, tl);
		/* parameters up to the next comma */
		int q0 = 0;
		while (*p && *p != ',') {
			if (!strncmp(p, "q=0", 3) && (p[3] == 0 || p[3] == ',' || p[3] == ' ' ||
			                              (p[3] == '.' && strspn(p + 4, "0") > 0 &&
			                               (p[4 + strspn(p + 4, "0")] == 0 ||
			                                p[4 + strspn(p + 4, "0")] == ','))))
				q0 = 1;
			p++;
		}
		if (match && !q0)
			return 1;
	}
	return 0;
}

/* ------------------------------------------------------------------------ */
/* Routing                                                                  */
/* ------------------------------------------------------------------------ */

/* Copies path segment `idx` (0-based, split on '/') into out; returns its
 * length or -1 if absent/too long. */
static int segment(const char *path, int idx, char *out, size_t size)
{
	const char *p = path;
	if (*p == '/')
		p++;
	for (int i = 0; i < idx; i++) {
		p = strchr(p, '/');
		if (!p)
			return -1;
		p++;
	}
	size_t n = strcspn(p, "/");
	if (n >= size)
		return -1;
	memcpy(out, p, n);
	out[n] = 0;
	return (int)n;
}

static int segment_count(const char *path)
{
	if (!strcmp(path, "/") || !*path)
		return 0;
	int n = 1;
	const char *p = path + (*path == '/');
	for (; *p; p++)
		if (*p == '/')
			n++;
	if (path[strlen(path) - 1] == '/')
		n--; /* trailing slash */
	return n;
}

static int valid_id(const char *s)
{
	if (!*s)
		return 0;
	for (; *s; s++)
		if (!isalnum((unsigned char)*s) && *s != '-' && *s != '_')
			return 0;
	return 1;
}

static mkd_endpoint classify(mkd_request *r)
{
	const char *u = r->url;
	char s0[32], s1[64], s2[64], s3[32];
	int n = segment_count(u);
	if (!strcmp(u, "/healthz"))
		return MKD_EP_HEALTHZ;
	if (!strcmp(u, "/metrics"))
		return MKD_EP_METRICS;
	if (segment(u, 0, s0, sizeof s0) < 0 || strcmp(s0, "v1") != 0)
		return MKD_EP_STATIC;
	if (n < 2 || segment(u, 1, s1, sizeof s1) < 0)
		return MKD_EP_OTHER;
	if (n >= 3 && (segment(u, 2, s2, sizeof s2) < 0 || !valid_id(s2)))
		return MKD_EP_OTHER;
	if (n >= 3)
		snprintf(r->id, sizeof r->id, "%s", s2);
	if (n >= 5)
		return MKD_EP_OTHER;
	if (!strcmp(s1, "models")) {
		if (n == 2)
			return MKD_EP_MODELS;
		if (n == 3)
			return MKD_EP_MODEL;
		if (segment(u, 3, s3, sizeof s3) >= 0 && !strcmp(s3, "mesh"))
			return MKD_EP_MODEL_MESH;
		return MKD_EP_OTHER;
	}
	if (!strcmp(s1, "sessions")) {
		if (n == 2)
			return MKD_EP_SESSIONS;
		if (n == 3)
			return MKD_EP_SESSION;
		if (segment(u, 3, s3, sizeof s3) < 0)
			return MKD_EP_OTHER;
		if (!strcmp(s3, "handles"))
			return MKD_EP_HANDLES;
		if (!strcmp(s3, "mesh"))
			return MKD_EP_SESSION_MESH;
		if (!strcmp(s3, "ws"))
			return MKD_EP_WS;
	}
	return MKD_EP_OTHER;
}

static enum MHD_Result dispatch(mkd_request *r)
{
	switch (r->ep) {
	case MKD_EP_HEALTHZ: return mkd_ep_healthz(r);
	case MKD_EP_METRICS: return mkd_ep_metrics(r);
	case MKD_EP_MODELS:
	case MKD_EP_MODEL:
	case MKD_EP_MODEL_MESH: return mkd_ep_models(r);
	case MKD_EP_SESSIONS:
	case MKD_EP_SESSION: return mkd_ep_sessions(r);
	case MKD_EP_HANDLES: return mkd_ep_handles(r);
	case MKD_EP_SESSION_MESH: return mkd_ep_mesh(r);
	case MKD_EP_WS: return mkd_ep_ws(r);
	case MKD_EP_STATIC: return mkd_ep_static(r);
	default: return mkd_reply_error(r, MHD_HTTP_NOT_FOUND, "not_found", "no such path: %s", r->url);
	}
}

/* ------------------------------------------------------------------------ */
/* libmicrohttpd callbacks                                                  */
/* ------------------------------------------------------------------------ */

static enum MHD_Result on_request(void *cls, struct MHD_Connection *conn, const char *url,
                                  const char *method, const char *version,
                                  const char *upload_data, size_t *upload_data_size,
                                  void **con_cls)
{
	(void)version;
	mkd_daemon *d = cls;
	mkd_request *r = *con_cls;
	size_t cap = d->cfg.max_body_mb * 1024 * 1024;
	if (!r) {
		r = calloc(1, sizeof *r);
		if (!r)
			return MHD_NO;
		r->d = d;
		r->conn = conn;
		r->method = method;
		r->url = url;
		r->t0 = mkd_now_ms();
		*con_cls = r;
		atomic_fetch_add(&d->metrics.http_in_flight, 1);
		r->ep = classify(r);
		if (atomic_load(&mkd_connections) > (long)d->cfg.max_connections)
			return mkd_reply_error(r, 503, "too_many", "over the connection cap (%zu)",
			                       d->cfg.max_connections);
		if (atomic_load(&d->shutting_down))
			return mkd_reply_error(r, 503, "unavailable", "the server is shutting down");
		const char *cl = mkd_req_header(r, "Content-Length");
		if (cl) {
			char *end;
			unsigned long long v = strtoull(cl, &end, 10);
			if (end == cl || v > cap)
				return mkd_reply_error(r, 413, "payload_too_large",
				                       "request body over the %zu MiB cap (--max-body-mb)",
				                       d->cfg.max_body_mb);
		}
		return MHD_YES;
	}
	if (r->answered) {
		/* An early answer (413 ...) was queued: swallow what still comes. */
		*upload_data_size = 0;
		return MHD_YES;
	}
	if (*upload_data_size > 0) {
		size_t n = *upload_data_size;
		*upload_data_size = 0;
		if (r->too_large || r->body_len + n > cap) {
			/* libmicrohttpd cannot answer in the middle of an upload:
			 * drop the body, swallow the rest (up to as much again, then
			 * close), and answer 413 once it has ended. */
			free(r->body);
			r->body = NULL;
			r->body_cap = 0;
			r->too_large = 1;
			r->body_len += n;
			return r->body_len > 2 * cap + (64u << 20) ? MHD_NO : MHD_YES;
		}
		if (r->body_len + n + 1 > r->body_cap) {
			size_t nc = r->body_cap ? r->body_cap : 16384;
			while (nc < r->body_len + n + 1)
				nc *= 2;
			if (nc > cap + 1)
				nc = cap + 1;
			char *nb = realloc(r->body, nc);
			if (!nb)
				return mkd_reply_error(r, 503, "too_many", "out of memory for the request body");
			r->body = nb;
			r->body_cap = nc;
		}
		memcpy(r->body + r->body_len, upload_data, n);
		r->body_len += n;
		r->body[r->body_len] = 0;
		return MHD_YES;
	}
	if (r->too_large)
		return mkd_reply_error(r, 413, "payload_too_large",
		                       "request body over the %zu MiB cap (--max-body-mb)",
		                       d->cfg.max_body_mb);
	if (!r->body) {
		r->body = calloc(1, 1);
		if (!r->body)
			return MHD_NO;
	}
	return dispatch(r);
}

static void on_completed(void *cls, struct MHD_Connection *conn, void **con_cls,
                         enum MHD_RequestTerminationCode toe)
{
	(void)conn;
	mkd_daemon *d = cls;
	mkd_request *r = *con_cls;
	if (!r)
		return;
	*con_cls = NULL;
	double ms = mkd_now_ms() - r->t0;
	unsigned status = r->answered ? r->status : 0;
	mkd_metrics_request(&d->metrics, r->ep, status);
	if (!d->cfg.quiet)
		mkd_log("%s %s %u %zu %.3fms%s", r->method, r->url, status, r->bytes_out, ms,
		        toe == MHD_REQUEST_TERMINATED_COMPLETED_OK ? "" : " (connection ended early)");
	atomic_fetch_sub(&d->metrics.http_in_flight, 1);
	free(r->body);
	free(r);
}

static void on_connection(void *cls, struct MHD_Connection *conn, void **socket_context,
                          enum MHD_ConnectionNotificationCode toe)
{
	(void)cls;
	(void)conn;
	(void)socket_context;
	if (toe == MHD_CONNECTION_NOTIFY_STARTED)
		atomic_fetch_add(&mkd_connections, 1);
	else
		atomic_fetch_sub(&mkd_connections, 1);
}

static void on_mhd_log(void *cls, const char *fmt, va_list ap)
{
	(void)cls;
	char buf[512];
	vsnprintf(buf, sizeof buf, fmt, ap);
	size_t n = strlen(buf);
	while (n > 0 && buf[n - 1] == '\n')
		buf[--n] = 0;
	mkd_log("libmicrohttpd: %s", buf);
}

int mkd_http_start(mkd_daemon *d, int *bound_port)
{
	struct sockaddr_in6 a6;
	struct sockaddr_in a4;
	struct sockaddr *sa;
	unsigned flags = MHD_USE_INTERNAL_POLLING_THREAD | MHD_USE_THREAD_PER_CONNECTION |
	                 MHD_ALLOW_UPGRADE | MHD_USE_ERROR_LOG | MHD_USE_POLL | MHD_USE_ITC;
	memset(&a4, 0, sizeof a4);
	memset(&a6, 0, sizeof a6);
	if (inet_pton(AF_INET, d->cfg.bind, &a4.sin_addr) == 1) {
		a4.sin_family = AF_INET;
		a4.sin_port = htons((uint16_t)d->cfg.port);
		sa = (struct sockaddr *)&a4;
	} else if (inet_pton(AF_INET6, d->cfg.bind, &a6.sin6_addr) == 1) {
		a6.sin6_family = AF_INET6;
		a6.sin6_port = htons((uint16_t)d->cfg.port);
		sa = (struct sockaddr *)&a6;
		flags |= MHD_USE_IPv6;
	} else {
		mkd_log("--bind %s: not an IPv4 or IPv6 address", d->cfg.bind);
		return -1;
	}
	d->mhd = MHD_start_daemon(
	    flags, (uint16_t)d->cfg.port, NULL, NULL, on_request, d,
	    MHD_OPTION_EXTERNAL_LOGGER, on_mhd_log, d,
	    MHD_OPTION_SOCK_ADDR, sa,
	    MHD_OPTION_NOTIFY_COMPLETED, on_completed, d,
	    MHD_OPTION_NOTIFY_CONNECTION, on_connection, d,
	    MHD_OPTION_CONNECTION_LIMIT, (unsigned)(d->cfg.max_connections + 16),
	    MHD_OPTION_CONNECTION_TIMEOUT, (unsigned)d->cfg.http_timeout_s,
	    MHD_OPTION_CONNECTION_MEMORY_LIMIT, (size_t)(128 * 1024),
	    MHD_OPTION_LISTENING_ADDRESS_REUSE, (unsigned)1,
	    MHD_OPTION_END);
	if (!d->mhd)
		return -1;
	const union MHD_DaemonInfo *info = MHD_get_daemon_info(d->mhd, MHD_DAEMON_INFO_BIND_PORT);
	*bound_port = info ? info->port : d->cfg.port;
	return 0;
}

void mkd_http_quiesce(mkd_daemon *d)
{
	if (d->mhd) {
		MHD_socket s = MHD_quiesce_daemon(d->mhd);
		if (s != MHD_INVALID_SOCKET)
			close(s);
	}
}

void mkd_http_stop(mkd_daemon *d)
{
	if (d->mhd)
		MHD_stop_daemon(d->mhd);
	d->mhd = NULL;
}
