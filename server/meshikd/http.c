/*
 * http.c - libmicrohttpd glue: the daemon, request bodies, security checks,
 * dispatch through the route table (routes.c) and the request log
 * (DESIGN.md, "HTTP").
 */
#include <ctype.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include <arpa/inet.h>
#include <netinet/in.h>

#include "http.h"

static atomic_long mkd_connections;

/* What mkd_http_security_init read and parsed at start. */
struct mkd_security {
	char *api_key;           /* --api-key-file content, or NULL */
	size_t api_key_len;
	char *tls_cert, *tls_key; /* PEM text, or NULL */
	char **cors;             /* --cors-origin entries (not "*") */
	size_t cors_count;
	int cors_any;            /* "*" was listed */
	int cors_configured;
};

/* ------------------------------------------------------------------------ */
/* Security: set-up                                                         */
/* ------------------------------------------------------------------------ */

/* Reads a whole small file (at most max bytes), NUL-terminated. */
static char *read_small_file(const char *path, size_t max, size_t *len, char *msg, size_t msz)
{
	int err;
	char *buf = (char *)mkd_read_file(path, max, len, &err);
	if (!buf && err == EFBIG)
		snprintf(msg, msz, "%s is larger than %zu bytes", path, max);
	else if (!buf)
		snprintf(msg, msz, "cannot read %s: %s", path, strerror(err));
	return buf;
}

/* "scheme://host[:port]", scheme http or https, no path, no userinfo. */
static int valid_origin(const char *o)
{
	const char *rest;
	if (!strncasecmp(o, "http://", 7))
		rest = o + 7;
	else if (!strncasecmp(o, "https://", 8))
		rest = o + 8;
	else
		return 0;
	if (!*rest)
		return 0;
	for (const char *c = rest; *c; c++)
		if (*c == '/' || *c == '@' || *c == '?' || *c == '#' || *c <= ' ' || *c > '~')
			return 0;
	return 1;
}

static int parse_cors(struct mkd_security *sec, const char *list)
{
	const char *p = list;
	while (*p) {
		while (*p == ' ' || *p == ',')
			p++;
		if (!*p)
			break;
		size_t n = strcspn(p, ", ");
		char *o = strndup(p, n);
		if (!o)
			return -1;
		p += n;
		sec->cors_configured = 1;
		if (!strcmp(o, "*")) {
			sec->cors_any = 1;
			free(o);
			continue;
		}
		if (!valid_origin(o)) {
			mkd_log("--cors-origin: '%s' is not an origin: use scheme://host[:port] (http or "
			        "https, no path, no trailing '/') or *",
			        o);
			free(o);
			return -1;
		}
		char **nc = realloc(sec->cors, (sec->cors_count + 1) * sizeof *nc);
		if (!nc) {
			free(o);
			return -1;
		}
		sec->cors = nc;
		sec->cors[sec->cors_count++] = o;
	}
	return 0;
}

#define REFUSE(...) return (mkd_log(__VA_ARGS__), -1)

/* --api-key-file: one line of printable ASCII without spaces. */
static int load_api_key(struct mkd_security *sec, const mkd_config *c)
{
	size_t n;
	char msg[1200], *k = read_small_file(c->api_key_file, 4096, &n, msg, sizeof msg);
	if (!k)
		REFUSE("--api-key-file: %s", msg);
	while (n > 0 && (k[n - 1] == '\n' || k[n - 1] == '\r'))
		k[--n] = 0;
	sec->api_key = k; /* freed by mkd_http_security_free, refused or not */
	sec->api_key_len = n;
	if (n == 0)
		REFUSE("--api-key-file %s is empty: refusing to start without a key", c->api_key_file);
	for (size_t i = 0; i < n; i++)
		if (k[i] <= ' ' || k[i] > '~')
			REFUSE("--api-key-file %s: the key must be one line of printable ASCII without "
			       "spaces (byte %zu is 0x%02x)", c->api_key_file, i, (unsigned char)k[i]);
	return 0;
}

/* --tls-cert and --tls-key: both or neither, each with its PEM block. */
static int load_tls(mkd_daemon *d, struct mkd_security *sec, const mkd_config *c)
{
	size_t n;
	char msg[1200];
	if (!c->tls_cert[0] != !c->tls_key[0])
		REFUSE("TLS needs both --tls-cert and --tls-key (only %s was given)",
		       c->tls_cert[0] ? "--tls-cert" : "--tls-key");
	if (!c->tls_cert[0])
		return 0;
	if (MHD_is_feature_supported(MHD_FEATURE_TLS) != MHD_YES)
		REFUSE("--tls-cert: this libmicrohttpd was built without TLS support");
	if (!(sec->tls_cert = read_small_file(c->tls_cert, 1 << 20, &n, msg, sizeof msg)))
		REFUSE("--tls-cert: %s", msg);
	if (!strstr(sec->tls_cert, "-----BEGIN CERTIFICATE-----"))
		REFUSE("--tls-cert %s: no PEM certificate in it (-----BEGIN CERTIFICATE-----)", c->tls_cert);
	if (!(sec->tls_key = read_small_file(c->tls_key, 1 << 20, &n, msg, sizeof msg)))
		REFUSE("--tls-key: %s", msg);
	if (!strstr(sec->tls_key, "PRIVATE KEY-----"))
		REFUSE("--tls-key %s: no PEM private key in it (-----BEGIN ... PRIVATE KEY-----)", c->tls_key);
	d->tls = 1;
	return 0;
}

int mkd_http_security_init(mkd_daemon *d)
{
	mkd_config *c = &d->cfg;
	struct mkd_security *sec = calloc(1, sizeof *sec);
	if (!sec)
		REFUSE("out of memory");
	d->sec = sec;
	if ((c->api_key_file[0] && load_api_key(sec, c)) || load_tls(d, sec, c))
		return -1;
	if (c->cors_origin[0] && parse_cors(sec, c->cors_origin))
		return -1;
	if (c->rate_limit > 0) {
		double burst = c->rate_burst > 0 ? c->rate_burst : 2.0 * c->rate_limit;
		if (!(d->rl = mkd_ratelimit_new(c->rate_limit, burst, 16384)))
			REFUSE("--rate-limit: cannot allocate the client table");
	}
	return 0;
}
#undef REFUSE

void mkd_http_security_free(mkd_daemon *d)
{
	struct mkd_security *sec = d->sec;
	if (!sec)
		return;
	if (sec->api_key)
		memset(sec->api_key, 0, sec->api_key_len);
	free(sec->api_key);
	if (sec->tls_key)
		memset(sec->tls_key, 0, strlen(sec->tls_key));
	free(sec->tls_key);
	free(sec->tls_cert);
	for (size_t i = 0; i < sec->cors_count; i++)
		free(sec->cors[i]);
	free(sec->cors);
	mkd_ratelimit_free(d->rl);
	d->rl = NULL;
	d->tls = 0;
	free(sec);
	d->sec = NULL;
}

/* ------------------------------------------------------------------------ */
/* Security: per-request checks                                             */
/* ------------------------------------------------------------------------ */

/* The client's address: the socket's peer, or with --trust-proxy what
 * the proxy says (X-Real-IP, else the last X-Forwarded-For entry: the one
 * the proxy itself appended; earlier entries are the client's to forge). */
static const char *client_address(mkd_request *r, char *buf, size_t size)
{
	if (r->d->cfg.trust_proxy) {
		const char *v = mkd_req_header(r, "X-Real-IP");
		const char *xff = mkd_req_header(r, "X-Forwarded-For");
		if (!(v && *v) && xff) {
			const char *comma = strrchr(xff, ',');
			v = comma ? comma + 1 : xff;
		}
		if (v) {
			while (*v == ' ' || *v == '\t')
				v++;
			size_t n = strcspn(v, " \t,");
			if (n > 0) {
				if (n >= size)
					n = size - 1;
				memcpy(buf, v, n);
				buf[n] = 0;
				return buf;
			}
		}
	}
	const union MHD_ConnectionInfo *ci =
	    MHD_get_connection_info(r->conn, MHD_CONNECTION_INFO_CLIENT_ADDRESS);
	snprintf(buf, size, "?");
	if (ci && ci->client_addr) {
		const struct sockaddr *sa = ci->client_addr;
		if (sa->sa_family == AF_INET)
			inet_ntop(AF_INET, &((const struct sockaddr_in *)sa)->sin_addr, buf, (socklen_t)size);
		else if (sa->sa_family == AF_INET6)
			inet_ntop(AF_INET6, &((const struct sockaddr_in6 *)sa)->sin6_addr, buf,
			          (socklen_t)size);
	}
	return buf;
}

static int origin_listed(const struct mkd_security *sec, const char *origin)
{
	if (!sec || !sec->cors_configured || !origin)
		return 0;
	if (sec->cors_any)
		return 1;
	for (size_t i = 0; i < sec->cors_count; i++)
		if (!strcasecmp(sec->cors[i], origin))
			return 1;
	return 0;
}

/* host[:port] without the scheme's default port, lowercased. */
static void normal_host(const char *hostport, int https, char *out, size_t size)
{
	size_t n = 0;
	for (; hostport[n] && n + 1 < size; n++)
		out[n] = (char)tolower((unsigned char)hostport[n]);
	out[n] = 0;
	const char *def = https ? ":443" : ":80";
	size_t dl = strlen(def);
	if (n > dl && !strcmp(out + n - dl, def))
		out[n - dl] = 0;
}

/* The host name of "host[:port]" / "[v6]:port" (drops the port). */
static void host_name(char *hp)
{
	char *colon = strrchr(hp, ':');
	if (colon && (hp[0] != '[' || colon > strchr(hp, ']')))
		*colon = 0;
}

/* 1 if Origin names the host this request was sent to (Host header).
 * The scheme is not compared: behind a TLS-terminating proxy the page is
 * https and this daemon plain http. Behind a trusted proxy (--trust-proxy)
 * that passes Host without the port (nginx's $host), only the names can be
 * compared; $http_host keeps the port and the comparison exact. */
static int same_origin(mkd_request *r, const char *origin)
{
	const char *host = mkd_req_header(r, "Host");
	if (!host)
		return 0;
	int https = !strncasecmp(origin, "https://", 8);
	const char *sep = strstr(origin, "://");
	if (!sep)
		return 0;
	char a[300], b[300];
	normal_host(sep + 3, https, a, sizeof a);
	normal_host(host, https, b, sizeof b);
	if (a[0] && !strcmp(a, b))
		return 1;
	/* Does Host carry a port? (An IPv6 "[...]" has colons of its own.) */
	const char *after = b[0] == '[' ? strchr(b, ']') : b;
	int host_has_port = after && strchr(after, ':');
	if (r->d->cfg.trust_proxy && !host_has_port) {
		host_name(a);
		return a[0] && !strcmp(a, b);
	}
	return 0;
}

/* Constant time in the key's length: 1 if `given` is the key. */
static int key_equal(const char *key, size_t key_len, const char *given)
{
	size_t gl = strlen(given);
	unsigned char diff = gl != key_len;
	for (size_t i = 0; i < key_len; i++)
		diff |= (unsigned char)key[i] ^ (unsigned char)(i < gl ? given[i] : 0);
	return diff == 0;
}

static int api_key_ok(mkd_request *r, int *given)
{
	const struct mkd_security *sec = r->d->sec;
	const char *x = mkd_req_header(r, "X-Meshik-Api-Key");
	const char *auth = mkd_req_header(r, "Authorization");
	const char *bearer = NULL;
	if (auth) {
		while (*auth == ' ')
			auth++;
		if (!strncasecmp(auth, "Bearer ", 7)) {
			bearer = auth + 7;
			while (*bearer == ' ')
				bearer++;
		}
	}
	*given = x || bearer;
	int ok = 0;
	if (x && key_equal(sec->api_key, sec->api_key_len, x))
		ok = 1;
	if (bearer && key_equal(sec->api_key, sec->api_key_len, bearer))
		ok = 1;
	return ok;
}

/* OPTIONS on /v1/...: a CORS preflight. Answered after the (empty) body
 * rather than on the headers, so that the connection stays open for the
 * request that follows. No CORS headers for an Origin not allowed: the
 * browser then refuses the request itself. */
static int is_preflight(const mkd_request *r)
{
	return !strcmp(r->method, "OPTIONS") && (!strncmp(r->url, "/v1/", 4) || !strcmp(r->url, "/v1"));
}

static enum MHD_Result preflight(mkd_request *r)
{
	mkd_reply_header(r, "Allow", "GET, POST, PUT, DELETE, OPTIONS");
	if (r->cors_origin) {
		mkd_reply_header(r, "Access-Control-Allow-Methods", "GET, POST, PUT, DELETE, OPTIONS");
		mkd_reply_header(r, "Access-Control-Allow-Headers",
		                 "Authorization, Content-Type, X-Meshik-Api-Key");
		mkd_reply_header(r, "Access-Control-Max-Age", "600");
	}
	return mkd_reply_empty(r, 204);
}

/* Runs the checks of the top comment on a new request. Returns 1 with an
 * answer queued in *rv when the request is refused or answered here. */
static int security_checks(mkd_request *r, enum MHD_Result *rv)
{
	mkd_daemon *d = r->d;
	struct mkd_security *sec = d->sec;
	if (!sec)
		return 0;
	const char *origin = mkd_req_header(r, "Origin");

	if (d->rl && !(r->route->rules & MKD_ROUTE_UNLIMITED)) {
		char addr[64];
		unsigned retry = 1;
		if (!mkd_ratelimit_take(d->rl, client_address(r, addr, sizeof addr), mkd_now_ms(),
		                        &retry)) {
			char v[16];
			snprintf(v, sizeof v, "%u", retry);
			mkd_reply_header(r, "Retry-After", v);
			*rv = mkd_reply_error(r, 429, "rate_limited",
			                      "over the rate limit of %d requests/s (burst %lld) for %s; "
			                      "retry in %u s",
			                      d->cfg.rate_limit,
			                      d->cfg.rate_burst > 0 ? (long long)d->cfg.rate_burst
			                                            : 2LL * d->cfg.rate_limit,
			                      addr, retry);
			return 1;
		}
	}

	if ((r->route->rules & MKD_ROUTE_SAME_ORIGIN) && origin && !r->cors_origin && !same_origin(r, origin)) {
		*rv = mkd_reply_error(r, 403, "forbidden",
		                      "WebSocket from Origin '%.200s' refused: only the same origin%s",
		                      origin,
		                      sec->cors_configured ? " or one listed in --cors-origin"
		                                           : " (the server has no --cors-origin)");
		return 1;
	}

	if (sec->api_key && (r->route->rules & MKD_ROUTE_KEY)) {
		int given;
		if (!api_key_ok(r, &given)) {
			mkd_reply_header(r, "WWW-Authenticate", "Bearer realm=\"meshik\"");
			*rv = mkd_reply_error(r, 401, "unauthorized",
			                      given ? "wrong API key for %s %s"
			                            : "%s %s needs the server's API key: send "
			                              "'Authorization: Bearer KEY' or 'X-Meshik-Api-Key: KEY'",
			                      r->method, r->url);
			return 1;
		}
	}
	return 0;
}

/* ------------------------------------------------------------------------ */
/* libmicrohttpd callbacks                                                  */
/* ------------------------------------------------------------------------ */

/* The first call of a request, on its headers alone: routing, the caps,
 * the security checks, a Content-Length over the body cap. */
static enum MHD_Result begin_request(mkd_daemon *d, mkd_request *r, size_t cap)
{
	r->t0 = mkd_now_ms();
	atomic_fetch_add(&d->metrics.http_in_flight, 1);
	r->route = mkd_route_find(r);
	r->family = mkd_route_family(r->route);
	if (d->sec) {
		const char *origin = mkd_req_header(r, "Origin");
		if (origin_listed(d->sec, origin))
			r->cors_origin = origin; /* every answer to it gets the CORS headers */
	}
	if (atomic_load(&mkd_connections) > (long)d->cfg.max_connections)
		return mkd_reply_error(r, 503, "too_many", "over the connection cap (%zu)",
		                       d->cfg.max_connections);
	if (atomic_load(&d->shutting_down))
		return mkd_reply_error(r, 503, "unavailable", "the server is shutting down");
	enum MHD_Result rv;
	if (security_checks(r, &rv))
		return rv;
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

/* Appends a piece of the body; one over the cap is dropped (answered 413
 * once the upload ends: libmicrohttpd cannot answer in its middle). */
static enum MHD_Result take_body(mkd_request *r, const char *upload_data, size_t n, size_t cap)
{
	if (r->too_large || r->body_len + n > cap) {
		/* swallow the rest (up to as much again, then close) */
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
		r->d = d, r->conn = conn, r->method = method, r->url = url;
		*con_cls = r;
		return begin_request(d, r, cap);
	}
	if (r->answered) {
		/* An early answer (413 ...) was queued: swallow what still comes. */
		*upload_data_size = 0;
		return MHD_YES;
	}
	if (*upload_data_size > 0) {
		size_t n = *upload_data_size;
		*upload_data_size = 0;
		return take_body(r, upload_data, n, cap);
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
	if (is_preflight(r))
		return preflight(r);
	return r->route->handler(r);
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
	mkd_metrics_request(&d->metrics, r->family, r->route->family, status);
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
	/* TLS: libmicrohttpd's GnuTLS, with the PEM text read at start. */
	struct MHD_OptionItem tls[3] = {{MHD_OPTION_END, 0, NULL}, {MHD_OPTION_END, 0, NULL},
	                                {MHD_OPTION_END, 0, NULL}};
	if (d->tls) {
		flags |= MHD_USE_TLS;
		tls[0] = (struct MHD_OptionItem){MHD_OPTION_HTTPS_MEM_CERT, 0, d->sec->tls_cert};
		tls[1] = (struct MHD_OptionItem){MHD_OPTION_HTTPS_MEM_KEY, 0, d->sec->tls_key};
	}
	d->mhd = MHD_start_daemon(
	    flags, (uint16_t)d->cfg.port, NULL, NULL, on_request, d,
	    MHD_OPTION_EXTERNAL_LOGGER, on_mhd_log, d,
	    MHD_OPTION_ARRAY, tls,
	    MHD_OPTION_SOCK_ADDR, sa,
	    MHD_OPTION_NOTIFY_COMPLETED, on_completed, d,
	    MHD_OPTION_NOTIFY_CONNECTION, on_connection, d,
	    MHD_OPTION_CONNECTION_LIMIT, (unsigned)(d->cfg.max_connections + 16),
	    MHD_OPTION_CONNECTION_TIMEOUT, (unsigned)d->cfg.http_timeout_s,
	    MHD_OPTION_CONNECTION_MEMORY_LIMIT, (size_t)(128 * 1024),
	    MHD_OPTION_LISTENING_ADDRESS_REUSE, (unsigned)1,
	    MHD_OPTION_END);
	if (!d->mhd) {
		if (d->tls)
			mkd_log("cannot start HTTPS with --tls-cert %s and --tls-key %s: a certificate and "
			        "key that do not match or do not parse? (libmicrohttpd's message above)",
			        d->cfg.tls_cert, d->cfg.tls_key);
		return -1;
	}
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
	/* TLS WebSockets run in threads of their own (ws.c): wait (at most
	 * 3 s) for them to let go of their sessions before anything is freed. */
	for (int i = 0; d->sec && i < 600 && atomic_load(&d->upgraded_threads) > 0; i++) {
		struct timespec ts = {0, 5 * 1000 * 1000};
		nanosleep(&ts, NULL);
	}
}
