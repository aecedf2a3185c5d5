/*
 * test_client_http.c - the client library's parts that need no daemon: URL
 * parsing, answers as libcurl hands them to the library (Content-Length,
 * chunked, close-delimited, malformed and hostile answers, timeouts) from
 * a fake server thread on a loopback port, error mapping from a server
 * error body, and whole requests (keep-alive reuse, retry on a stale
 * connection, connection refused, https on a plain port).
 */
#include "check.h"
#include "mkc_internal.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <pthread.h>
#include <string.h>
#include <errno.h>
#include <sys/socket.h>
#include <unistd.h>

static void test_urls(void)
{
	mkc_url u;
	CHECK("url_basic", mkc_url_parse("http://127.0.0.1:8080", &u, NULL) == MKC_OK &&
	      !strcmp(u.host, "127.0.0.1") && !strcmp(u.port, "8080") && !strcmp(u.prefix, "") &&
	      !strcmp(u.hostport, "127.0.0.1:8080"), "host %s port %s prefix %s", u.host, u.port, u.prefix);
	CHECK("url_default_port_prefix", mkc_url_parse("http://example/api/", &u, NULL) == MKC_OK &&
	      !strcmp(u.port, "80") && !strcmp(u.prefix, "/api"), "port %s prefix %s", u.port, u.prefix);
	CHECK("url_ipv6", mkc_url_parse("http://[::1]:9", &u, NULL) == MKC_OK && !strcmp(u.host, "::1") &&
	      !strcmp(u.hostport, "[::1]:9"), "host %s hostport %s", u.host, u.hostport);
	CHECK("url_https", mkc_url_parse("https://example.org/p", &u, NULL) == MKC_OK && u.tls &&
	      !strcmp(u.port, "443") && !strcmp(u.prefix, "/p"), "tls %d port %s", u.tls, u.port);
	char full[128];
	CHECK("url_full", mkc_url_parse("https://[::1]:9/a/", &u, NULL) == MKC_OK &&
	      mkc_url_full(&u, "/healthz", full, sizeof full, NULL) == MKC_OK && !strcmp(full, "https://[::1]:9/a/healthz"),
	      "%s", full);
	static const char *bad[] = { "https://", "ftp://x", "http://", "http://:80", "http://x:", "http://x:99999",
	                             "http://x:12a", "http://u@x", "http://x/?q", "http://[::1", "127.0.0.1:80",
	                             "http://x y", NULL };
	for (int i = 0; bad[i]; i++) {
		mkc_error e;
		char name[64];
		snprintf(name, sizeof name, "url_rejects_%d", i);
		int rc = mkc_url_parse(bad[i], &u, &e);
		CHECK(name, rc == MKC_EINVAL && e.message[0], "\"%s\" gave %d", bad[i], rc);
	}
	char esc[32];
	CHECK("url_escape", mkc_url_escape("a b/ü", esc, sizeof esc) == MKC_OK && !strcmp(esc, "a%20b%2F%C3%BC"), "%s", esc);
	CHECK("url_escape_overflow", mkc_url_escape("abcdefgh", esc, 8) == MKC_EINVAL, "fits?");
}

static void test_errors(void)
{
	mkc_error e;
	const char *body = "{\"error\":{\"code\":\"invalid_mesh\",\"message\":\"triangle 3 is degenerate\"}}";
	int rc = mkc_fail_http(&e, 422, body, strlen(body));
	CHECK("error_body_mapped", rc == MKC_EBADMODEL && e.http_status == 422 && !strcmp(e.server_code, "invalid_mesh") &&
	      !strcmp(e.message, "triangle 3 is degenerate"), "rc %d %s %s", rc, e.server_code, e.message);
	CHECK("error_map_401", mkc_status_from_http(401, "unauthorized") == MKC_EUNAUTHORIZED, "no");
	CHECK("error_map_403", mkc_status_from_http(403, "forbidden") == MKC_EFORBIDDEN, "no");
	CHECK("error_map_ws_forbidden", mkc_status_from_http(0, "forbidden") == MKC_EFORBIDDEN, "no");
	CHECK("error_map_404", mkc_status_from_http(404, "not_found") == MKC_ENOTFOUND, "no");
	CHECK("error_map_handles", mkc_status_from_http(422, "invalid_handles") == MKC_EBADHANDLES, "no");
	CHECK("error_map_mismatch", mkc_status_from_http(422, "mismatch") == MKC_EBADMODEL, "no");
	CHECK("error_map_503", mkc_status_from_http(503, "too_many") == MKC_EUNAVAILABLE, "no");
	CHECK("error_map_other", mkc_status_from_http(500, "internal") == MKC_EHTTP, "no");
	rc = mkc_fail_http(&e, 500, "<html>", 6);
	CHECK("error_body_not_json", rc == MKC_EHTTP && e.http_status == 500 && e.server_code[0] == 0 && e.message[0],
	      "rc %d", rc);
	CHECK("status_names", !strcmp(mkc_status_name(MKC_ECONNECT), "connect") &&
	      !strcmp(mkc_status_name(MKC_EUNAUTHORIZED), "unauthorized") && !strcmp(mkc_status_name(MKC_ETLS), "tls") &&
	      !strcmp(mkc_status_name(12345), "unknown"),
	      "names");
}

/* A fake server: answers each request on a connection with the next canned
 * answer; closes the connection after `per_conn` answers. */
struct fake {
	int lfd, port;
	const char *answers[4];
	int silent;     /* accept, read the request, never answer (until the client hangs up) */
	int eager;      /* answer after the first bytes, whatever they are (a TLS hello) */
	int per_conn;
	int requests, connections;
	char first_request[2048];
};

static void *fake_main(void *arg)
{
	struct fake *f = arg;
	int served = 0;
	while (f->answers[served]) {
		int fd = accept(f->lfd, NULL, NULL);
		if (fd < 0)
			break;
		f->connections++;
		for (int k = 0; k < f->per_conn && f->answers[served]; k++) {
			char buf[4096];
			size_t n = 0;
			/* read one request head (our test requests have small bodies; read them too) */
			while (n < sizeof buf - 1) {
				ssize_t r = read(fd, buf + n, sizeof buf - 1 - n);
				if (r <= 0)
					break;
				n += (size_t)r;
				buf[n] = 0;
				if (f->eager)
					break;
				char *end = strstr(buf, "\r\n\r\n");
				if (end) {
					char *cl = strcasestr(buf, "Content-Length: ");
					size_t body = cl ? strtoul(cl + 16, NULL, 10) : 0;
					if ((size_t)(end + 4 - buf) + body <= n)
						break;
				}
			}
			if (!n)
				break;
			if (!f->requests)
				snprintf(f->first_request, sizeof f->first_request, "%.2000s", buf);
			f->requests++;
			if (f->silent) {
				while (read(fd, buf, sizeof buf) > 0) {
				}
				served++;
				break;
			}
			ssize_t w = write(fd, f->answers[served], strlen(f->answers[served]));
			(void)w;
			served++;
		}
		close(fd);
	}
	return NULL;
}

static int fake_start(struct fake *f, pthread_t *th)
{
	struct sockaddr_in a = { .sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK) };
	socklen_t al = sizeof a;
	f->lfd = socket(AF_INET, SOCK_STREAM, 0);
	if (bind(f->lfd, (struct sockaddr *)&a, sizeof a) || listen(f->lfd, 4) ||
	    getsockname(f->lfd, (struct sockaddr *)&a, &al))
		return -1;
	f->port = ntohs(a.sin_port);
	return pthread_create(th, NULL, fake_main, f);
}

/* One canned answer on a fresh fake server, through mkc_http_request. */
static int answer_with(const char *answer, int timeout_ms, mkc_http_response *r, mkc_error *e)
{
	struct fake f;
	pthread_t th;
	char url[64];
	memset(&f, 0, sizeof f);
	f.answers[0] = answer[0] ? answer : "-";
	f.silent = !answer[0];
	f.per_conn = 1;
	if (fake_start(&f, &th))
		return -100;
	snprintf(url, sizeof url, "http://127.0.0.1:%d", f.port);
	mkc_client *c = mkc_client_new(url, NULL, e);
	mkc_client_set_timeout(c, timeout_ms);
	int rc = mkc_http_request(c, &(mkc_http_req){ .method = "GET", .path = "/healthz" }, r, e);
	char v[32];
	if (!rc && mkc_http_header(r, "X-Meshik-Seq", v, sizeof v))
		snprintf(e->server_code, sizeof e->server_code, "%s", v); /* read before the client goes */
	mkc_client_free(c);
	pthread_join(th, NULL);
	close(f.lfd);
	return rc;
}

static void test_answers(void)
{
	mkc_http_response r;
	mkc_error e;
	int rc = answer_with("HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 5\r\n"
	                     "X-Meshik-Seq:  42 \r\n\r\nhelloNEXT", 1000, &r, &e);
	CHECK("http_content_length", rc == MKC_OK && r.status == 200 && r.body_len == 5 && !memcmp(r.body, "hello", 6),
	      "rc %d status %d len %zu", rc, r.status, r.body_len);
	CHECK("http_header_trimmed", rc == MKC_OK && !strcmp(e.server_code, "42"), "\"%s\"", e.server_code);
	mkc_http_response_free(&r);

	rc = answer_with("HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\n"
	                 "4;ext=1\r\nWiki\r\n5\r\npedia\r\nE\r\n in\r\n\r\nchunks.\r\n0\r\nTrailer: x\r\n\r\n",
	                 1000, &r, &e);
	CHECK("http_chunked", rc == MKC_OK && r.body_len == 23 && !strcmp(r.body, "Wikipedia in\r\n\r\nchunks."),
	      "rc %d len %zu body %s", rc, r.body_len, r.body ? r.body : "(null)");
	mkc_http_response_free(&r);

	rc = answer_with("HTTP/1.0 200 OK\r\n\r\nuntil the end", 1000, &r, &e);
	CHECK("http_close_delimited", rc == MKC_OK && !strcmp(r.body, "until the end"), "rc %d", rc);
	mkc_http_response_free(&r);

	rc = answer_with("HTTP/1.1 204 No Content\r\nConnection: close\r\n\r\n", 1000, &r, &e);
	CHECK("http_204_no_body", rc == MKC_OK && r.status == 204 && r.body_len == 0 && r.body && !r.body[0], "rc %d", rc);
	mkc_http_response_free(&r);

	rc = answer_with("HTTP/1.1 100 Continue\r\n\r\nHTTP/1.1 201 Created\r\nContent-Length: 2\r\n\r\n{}", 1000, &r, &e);
	CHECK("http_skips_100", rc == MKC_OK && r.status == 201 && r.body_len == 2, "rc %d status %d", rc, r.status);
	mkc_http_response_free(&r);

	/* Malformed and hostile answers: an error code with a message, never a
	 * crash, an unbounded allocation or a hang. 0 in `want`: any error
	 * (libcurl decides which), or an answer that mkc_health then refuses. */
	struct { const char *name, *text; int want; } bad[] = {
		{ "http_bad_status_line", "HTTP/2 200 OK\r\n\r\n", 0 },
		{ "http_bad_status_digits", "HTTP/1.1 2x0 OK\r\n\r\n", 0 },
		{ "http_bad_content_length", "HTTP/1.1 200 OK\r\nContent-Length: -1\r\n\r\n", 0 },
		{ "http_huge_content_length", "HTTP/1.1 200 OK\r\nContent-Length: 99999999999999999999\r\n\r\n", 0 },
		{ "http_oversize_body", "HTTP/1.1 200 OK\r\nContent-Length: 2147483648\r\n\r\n", MKC_EPROTOCOL },
		{ "http_bad_chunk_size", "HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n", 0 },
		{ "http_huge_chunk", "HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\nFFFFFFFFFFFFFFFF\r\n", 0 },
		{ "http_chunk_no_crlf", "HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\n2\r\nabX\r\n0\r\n\r\n", 0 },
		{ "http_unknown_coding", "HTTP/1.1 200 OK\r\nTransfer-Encoding: gzip\r\n\r\n", 0 },
		{ "http_truncated_body", "HTTP/1.1 200 OK\r\nContent-Length: 10\r\n\r\nabc", MKC_ECLOSED },
		{ "http_truncated_head", "HTTP/1.1 200 OK\r\nContent-Le", 0 },
		{ "http_no_answer", "\r\n", 0 },
	};
	for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
		rc = answer_with(bad[i].text, 1000, &r, &e);
		if (!rc) { /* libcurl took it: the library must still refuse it as a health answer */
			int st = r.status;
			rc = st == 200 && r.body_len == 15 && !memcmp(r.body, "{\"status\":\"ok\"}", 15) ? MKC_OK :
			     mkc_fail(&e, MKC_EPROTOCOL, "status %d, %zu-byte body", st, r.body_len);
			mkc_http_response_free(&r);
		}
		CHECK(bad[i].name, rc < 0 && rc != -100 && e.code == rc && e.message[0] && (!bad[i].want || rc == bad[i].want),
		      "rc %d (%s), want %d", rc, rc ? e.message : "", bad[i].want);
	}

	/* A head that never ends is cut off, not buffered forever. */
	size_t big = 1024 * 1024;
	char *junk = malloc(big + 1);
	memcpy(junk, "HTTP/1.1 200 OK\r\nX: ", 21);
	memset(junk + 21, 'a', big - 21);
	junk[big] = '\0';
	rc = answer_with(junk, 2000, &r, &e);
	if (!rc) {
		rc = r.body_len ? MKC_OK : mkc_fail(&e, MKC_EPROTOCOL, "status %d, no body", r.status);
		mkc_http_response_free(&r);
	}
	CHECK("http_head_cap", rc < 0 && rc != -100 && rc != MKC_ETIMEOUT, "rc %d %s", rc, e.message);
	free(junk);

	/* A server that says nothing: the deadline holds. */
	int64_t t0 = mkc_now_ms();
	rc = answer_with("", 150, &r, &e);
	int64_t dt = mkc_now_ms() - t0;
	CHECK("http_timeout", rc == MKC_ETIMEOUT && dt >= 150 - 10 && dt < 10 * 150, "rc %d after %lld ms (%s)", rc,
	      (long long)dt, e.message); /* not before the 150 ms set, within 10x of it */
}

static void test_requests(void)
{
	struct fake f;
	pthread_t th;
	memset(&f, 0, sizeof f);
	f.answers[0] = "HTTP/1.1 200 OK\r\nContent-Length: 15\r\n\r\n{\"status\":\"ok\"}";
	f.answers[1] = "HTTP/1.1 200 OK\r\nContent-Length: 15\r\n\r\n{\"status\":\"ok\"}";
	f.answers[2] = "HTTP/1.1 200 OK\r\nContent-Length: 15\r\n\r\n{\"status\":\"ok\"}";
	f.per_conn = 2; /* after two answers the server drops the kept-alive connection */
	if (fake_start(&f, &th)) { /* the suite needs loopback everywhere: no listener is a failure */
		CHECK("http_requests", 0, "cannot listen on loopback: %s", strerror(errno));
		return;
	}
	char url[64];
	snprintf(url, sizeof url, "http://127.0.0.1:%d", f.port);
	mkc_error e;
	mkc_client *c = mkc_client_new(url, "tok123", &e);
	int r1 = mkc_health(c, &e), r2 = mkc_health(c, &e);
	usleep(50000); /* let the server close the connection */
	int r3 = mkc_health(c, &e);
	CHECK("http_keepalive_and_retry", r1 == 0 && r2 == 0 && r3 == 0 && f.requests == 3 && f.connections == 2,
	      "rc %d %d %d (%s), %d requests on %d connections", r1, r2, r3, e.message, f.requests, f.connections);
	CHECK("http_request_head", strstr(f.first_request, "GET /healthz HTTP/1.1\r\n") &&
	      strstr(f.first_request, "Authorization: Bearer tok123\r\n") &&
	      strstr(f.first_request, "Host: 127.0.0.1:"), "%s", f.first_request);
	pthread_join(th, NULL);
	close(f.lfd);
	mkc_client_free(c);

	/* an error answer maps to the server's code */
	memset(&f, 0, sizeof f);
	f.answers[0] = "HTTP/1.1 404 Not Found\r\nContent-Type: application/json\r\nContent-Length: 63\r\n\r\n"
	               "{\"error\":{\"code\":\"not_found\",\"message\":\"no model named zzz\"}}  ";
	f.per_conn = 1;
	fake_start(&f, &th);
	snprintf(url, sizeof url, "http://127.0.0.1:%d", f.port);
	c = mkc_client_new(url, NULL, &e);
	mkc_model_info m;
	int rc = mkc_model_get(c, "zzz", &m, &e);
	CHECK("http_error_answer", rc == MKC_ENOTFOUND && e.http_status == 404 && !strcmp(e.server_code, "not_found") &&
	      !strcmp(e.message, "no model named zzz"), "rc %d %d %s %s", rc, e.http_status, e.server_code, e.message);
	pthread_join(th, NULL);
	close(f.lfd);
	mkc_client_free(c);

	/* nobody listening: connection refused */
	int port = f.port; /* just closed */
	snprintf(url, sizeof url, "http://127.0.0.1:%d", port);
	c = mkc_client_new(url, NULL, &e);
	rc = mkc_health(c, &e);
	CHECK("http_connection_refused", rc == MKC_ECONNECT && strstr(e.message, "refused"), "rc %d %s", rc, e.message);
	mkc_client_free(c);
	/* https on a port that speaks plain HTTP: a TLS error, not a hang */
	memset(&f, 0, sizeof f);
	f.answers[0] = "HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n";
	f.per_conn = 1;
	f.eager = 1;
	fake_start(&f, &th);
	snprintf(url, sizeof url, "https://127.0.0.1:%d", f.port);
	c = mkc_client_new(url, NULL, &e);
	rc = mkc_health(c, &e);
	CHECK("https_on_plain_port", rc == MKC_ETLS && e.message[0], "rc %d %s", rc, e.message);
	shutdown(f.lfd, SHUT_RDWR);
	pthread_join(th, NULL);
	close(f.lfd);
	mkc_client_free(c);
	CHECK("client_bad_token", mkc_client_new("http://127.0.0.1:1", "bad token", &e) == NULL && e.code == MKC_EINVAL,
	      "accepted");
}

int main(void)
{
	test_urls();
	test_answers();
	test_errors();
	test_requests();
	return CHECK_DONE();
}
