/*
 * http.c - a minimal HTTP/1.1 client over the sockets of net.c.
 *
 * Requests carry Content-Length bodies; answers may be framed by
 * Content-Length, by chunked transfer coding, or by the end of the
 * connection. The connection is kept alive between requests when the
 * server allows it; a request on a reused connection that finds it closed
 * before any byte of an answer arrived is retried once on a fresh one
 * (servers close idle connections at will). Heads are capped at
 * MKC_HTTP_MAX_HEAD and bodies at MKC_HTTP_MAX_BODY, and every number is
 * checked, so a hostile or broken server gives MKC_EPROTOCOL, never a
 * crash or an unbounded allocation.
 */
#include "mkc_internal.h"

#include <ctype.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>

void mkc_conn_init(mkc_conn *c)
{
	c->fd = -1;
	c->rbuf = NULL;
	c->rlen = c->rcap = 0;
}

void mkc_conn_close(mkc_conn *c)
{
	if (c->fd >= 0)
		close(c->fd);
	free(c->rbuf);
	mkc_conn_init(c);
}

void mkc_http_response_free(mkc_http_response *r)
{
	free(r->head);
	free(r->body);
	memset(r, 0, sizeof *r);
}

/* Reads more bytes into c->rbuf (growing it). Returns the count read
 * (> 0), 0 at end of stream, or a negative status. */
static long fill(mkc_conn *c, int64_t deadline, mkc_error *err)
{
	if (c->rcap - c->rlen < 4096) {
		size_t ncap = c->rcap ? c->rcap * 2 : 16384;
		char *nb = realloc(c->rbuf, ncap);
		if (!nb)
			return mkc_fail(err, MKC_ENOMEM, "out of memory");
		c->rbuf = nb;
		c->rcap = ncap;
	}
	return mkc_net_read(c->fd, c->rbuf + c->rlen, c->rcap - c->rlen, deadline, err);
}

static void consume(mkc_conn *c, size_t n)
{
	memmove(c->rbuf, c->rbuf + n, c->rlen - n);
	c->rlen -= n;
}

static const char *find_crlfcrlf(const char *b, size_t n)
{
	if (!b)
		return NULL;
	for (size_t i = 0; i + 3 < n; i++)
		if (b[i] == '\r' && b[i + 1] == '\n' && b[i + 2] == '\r' && b[i + 3] == '\n')
			return b + i;
	return NULL;
}

int mkc_http_read_head(mkc_conn *c, int64_t deadline, mkc_http_response *resp, mkc_error *err)
{
	memset(resp, 0, sizeof *resp);
	size_t scanned = 0;
	for (;;) {
		const char *end = find_crlfcrlf(c->rbuf + (scanned > 3 ? scanned - 3 : 0),
		                                c->rlen - (scanned > 3 ? scanned - 3 : 0));
		if (c->rlen && end) {
			size_t hl = (size_t)(end - c->rbuf) + 4;
			resp->head = malloc(hl + 1);
			if (!resp->head)
				return mkc_fail(err, MKC_ENOMEM, "out of memory");
			memcpy(resp->head, c->rbuf, hl);
			resp->head[hl] = '\0';
			resp->head_len = hl;
			consume(c, hl);
			break;
		}
		scanned = c->rlen;
		if (c->rlen > MKC_HTTP_MAX_HEAD)
			return mkc_fail(err, MKC_EPROTOCOL, "the server's answer head is over %d bytes", MKC_HTTP_MAX_HEAD);
		long r = fill(c, deadline, err);
		if (r < 0)
			return (int)r;
		if (r == 0)
			return mkc_fail(err, MKC_ECLOSED, c->rlen ? "connection closed in the middle of an answer head"
			                                          : "the server closed the connection without answering");
		c->rlen += (size_t)r;
	}
	const char *h = resp->head;
	int minor;
	if (strncmp(h, "HTTP/1.", 7) || !isdigit((unsigned char)h[7]) || h[8] != ' ' ||
	    !isdigit((unsigned char)h[9]) || !isdigit((unsigned char)h[10]) ||
	    !isdigit((unsigned char)h[11]) || (h[12] != ' ' && h[12] != '\r')) {
		mkc_http_response_free(resp);
		return mkc_fail(err, MKC_EPROTOCOL, "malformed HTTP status line");
	}
	minor = h[7] - '0';
	resp->status = (h[9] - '0') * 100 + (h[10] - '0') * 10 + (h[11] - '0');
	if (resp->status < 100) {
		mkc_http_response_free(resp);
		return mkc_fail(err, MKC_EPROTOCOL, "HTTP status %d out of range", resp->status);
	}
	char v[64];
	resp->keep_alive = minor >= 1;
	if (mkc_http_header(resp, "Connection", v, sizeof v)) {
		if (strcasestr(v, "close"))
			resp->keep_alive = 0;
		else if (strcasestr(v, "keep-alive"))
			resp->keep_alive = 1;
	}
	return MKC_OK;
}

int mkc_http_header(const mkc_http_response *resp, const char *name, char *out, size_t size)
{
	size_t nl = strlen(name);
	const char *p = resp->head ? strstr(resp->head, "\r\n") : NULL;
	while (p) {
		p += 2;
		const char *eol = strstr(p, "\r\n");
		if (!eol || eol == p)
			break;
		if ((size_t)(eol - p) > nl && p[nl] == ':' && !strncasecmp(p, name, nl)) {
			const char *a = p + nl + 1, *b = eol;
			while (a < b && (*a == ' ' || *a == '\t'))
				a++;
			while (b > a && (b[-1] == ' ' || b[-1] == '\t'))
				b--;
			size_t n = (size_t)(b - a);
			if (size) {
				if (n >= size)
					n = size - 1;
				memcpy(out, a, n);
				out[n] = '\0';
			}
			return 1;
		}
		p = eol;
	}
	if (size)
		out[0] = '\0';
	return 0;
}

/* Takes exactly n bytes from the connection (buffered ones first) into dst. */
static int read_exact(mkc_conn *c, char *dst, size_t n, int64_t deadline, mkc_error *err)
{
	while (n > 0) {
		if (c->rlen > 0) {
			size_t k = c->rlen < n ? c->rlen : n;
			memcpy(dst, c->rbuf, k);
			consume(c, k);
			dst += k;
			n -= k;
			continue;
		}
		long r = fill(c, deadline, err);
		if (r < 0)
			return (int)r;
		if (r == 0)
			return mkc_fail(err, MKC_ECLOSED, "connection closed in the middle of an answer body");
		c->rlen += (size_t)r;
	}
	return MKC_OK;
}

/* Reads one CRLF-terminated line (at most cap-1 chars) into line. */
static int read_line(mkc_conn *c, char *line, size_t cap, int64_t deadline, mkc_error *err)
{
	for (;;) {
		for (size_t i = 0; i + 1 < c->rlen; i++) {
			if (c->rbuf[i] == '\r' && c->rbuf[i + 1] == '\n') {
				if (i >= cap)
					return mkc_fail(err, MKC_EPROTOCOL, "chunked body: line too long");
				memcpy(line, c->rbuf, i);
				line[i] = '\0';
				consume(c, i + 2);
				return MKC_OK;
			}
		}
		if (c->rlen > cap)
			return mkc_fail(err, MKC_EPROTOCOL, "chunked body: line too long");
		long r = fill(c, deadline, err);
		if (r < 0)
			return (int)r;
		if (r == 0)
			return mkc_fail(err, MKC_ECLOSED, "connection closed in the middle of a chunked body");
		c->rlen += (size_t)r;
	}
}

static int grow_body(mkc_http_response *resp, size_t *cap, size_t need, mkc_error *err)
{
	if (need > MKC_HTTP_MAX_BODY)
		return mkc_fail(err, MKC_EPROTOCOL, "answer body over %zu bytes", (size_t)MKC_HTTP_MAX_BODY);
	if (need + 1 <= *cap)
		return MKC_OK;
	size_t ncap = *cap ? *cap : 4096;
	while (ncap < need + 1)
		ncap *= 2;
	char *nb = realloc(resp->body, ncap);
	if (!nb)
		return mkc_fail(err, MKC_ENOMEM, "out of memory for a %zu-byte answer", need);
	resp->body = nb;
	*cap = ncap;
	return MKC_OK;
}

int mkc_http_read_body(mkc_conn *c, int64_t deadline, mkc_http_response *resp, mkc_error *err)
{
	char v[128];
	size_t cap = 0;
	int rc;
	if ((rc = grow_body(resp, &cap, 0, err)))
		return rc;
	resp->body_len = 0;
	if (resp->status == 204 || resp->status == 304 || resp->status < 200)
		goto done;
	if (mkc_http_header(resp, "Transfer-Encoding", v, sizeof v) && strcasecmp(v, "identity")) {
		if (strcasecmp(v, "chunked"))
			return mkc_fail(err, MKC_EPROTOCOL, "unsupported Transfer-Encoding %s", v);
		for (;;) {
			char line[256], *end;
			if ((rc = read_line(c, line, sizeof line, deadline, err)))
				return rc;
			if (!isxdigit((unsigned char)line[0]))
				return mkc_fail(err, MKC_EPROTOCOL, "chunked body: bad chunk size line");
			errno = 0;
			unsigned long long n = strtoull(line, &end, 16);
			if (errno || (*end && *end != ';' && *end != ' ' && *end != '\t') || n > MKC_HTTP_MAX_BODY)
				return mkc_fail(err, MKC_EPROTOCOL, "chunked body: bad chunk size");
			if (n == 0) {
				do { /* trailers up to the blank line */
					if ((rc = read_line(c, line, sizeof line, deadline, err)))
						return rc;
				} while (line[0]);
				break;
			}
			if ((rc = grow_body(resp, &cap, resp->body_len + (size_t)n, err)))
				return rc;
			if ((rc = read_exact(c, resp->body + resp->body_len, (size_t)n, deadline, err)))
				return rc;
			resp->body_len += (size_t)n;
			if ((rc = read_line(c, line, sizeof line, deadline, err)))
				return rc;
			if (line[0])
				return mkc_fail(err, MKC_EPROTOCOL, "chunked body: missing CRLF after a chunk");
		}
	} else if (mkc_http_header(resp, "Content-Length", v, sizeof v)) {
		char *end;
		if (!isdigit((unsigned char)v[0]))
			return mkc_fail(err, MKC_EPROTOCOL, "bad Content-Length %s", v);
		errno = 0;
		unsigned long long n = strtoull(v, &end, 10);
		if (errno || *end || n > MKC_HTTP_MAX_BODY)
			return mkc_fail(err, MKC_EPROTOCOL, "bad Content-Length %s", v);
		if ((rc = grow_body(resp, &cap, (size_t)n, err)))
			return rc;
		if ((rc = read_exact(c, resp->body, (size_t)n, deadline, err)))
			return rc;
		resp->body_len = (size_t)n;
	} else {
		/* No framing: the body ends with the connection. */
		resp->keep_alive = 0;
		for (;;) {
			if (c->rlen) {
				if ((rc = grow_body(resp, &cap, resp->body_len + c->rlen, err)))
					return rc;
				memcpy(resp->body + resp->body_len, c->rbuf, c->rlen);
				resp->body_len += c->rlen;
				c->rlen = 0;
			}
			long r = fill(c, deadline, err);
			if (r < 0)
				return (int)r;
			if (r == 0)
				break;
			c->rlen += (size_t)r;
		}
	}
done:
	resp->body[resp->body_len] = '\0';
	return MKC_OK;
}

int mkc_http_read_response(mkc_conn *c, int64_t deadline, mkc_http_response *resp, mkc_error *err)
{
	int rc;
	for (;;) {
		if ((rc = mkc_http_read_head(c, deadline, resp, err)))
			return rc;
		if (resp->status != 100)
			break;
		mkc_http_response_free(resp); /* 100 Continue: the real answer follows */
	}
	if ((rc = mkc_http_read_body(c, deadline, resp, err))) {
		mkc_http_response_free(resp);
		return rc;
	}
	return MKC_OK;
}

int mkc_http_request(mkc_client *cl, unsigned flags, const char *method, const char *path,
                     const char *content_type, const void *body, size_t body_len,
                     const char *accept, const char *token,
                     mkc_http_response *resp, mkc_error *err)
{
	memset(resp, 0, sizeof *resp);
	int64_t deadline = mkc_now_ms() + cl->timeout_ms;
	const char *tok = token ? token : (cl->token[0] ? cl->token : NULL);
	const char *key = (flags & MKC_REQ_API_KEY) && cl->api_key[0] ? cl->api_key : NULL;
	char head[2048];
	int hl = snprintf(head, sizeof head,
	                  "%s %s%s HTTP/1.1\r\nHost: %s\r\nUser-Agent: meshik-client/" MKC_VERSION_STRING "\r\n"
	                  "%s%s%s" "%s%s%s" "%s%s%s" "%s%s%s",
	                  method, cl->url.prefix, path, cl->url.hostport,
	                  tok ? "Authorization: Bearer " : "", tok ? tok : "", tok ? "\r\n" : "",
	                  key ? "X-Meshik-Api-Key: " : "", key ? key : "", key ? "\r\n" : "",
	                  accept ? "Accept: " : "", accept ? accept : "", accept ? "\r\n" : "",
	                  content_type ? "Content-Type: " : "", content_type ? content_type : "",
	                  content_type ? "\r\n" : "");
	if (hl < 0 || (size_t)hl + 64 >= sizeof head)
		return mkc_fail(err, MKC_EINVAL, "request head too long");
	if (content_type || body_len)
		hl += snprintf(head + hl, sizeof head - (size_t)hl, "Content-Length: %zu\r\n", body_len);
	hl += snprintf(head + hl, sizeof head - (size_t)hl, "\r\n");

	for (int attempt = 0;; attempt++) {
		int reused = cl->conn.fd >= 0;
		int rc;
		if (!reused) {
			int fd = mkc_net_connect(cl->url.host, cl->url.port, deadline, err);
			if (fd < 0)
				return fd;
			mkc_conn_close(&cl->conn);
			cl->conn.fd = fd;
		}
		cl->conn.rlen = 0;
		if (body_len && body_len <= 65536) {
			/* One write for small requests: one segment on the wire. */
			char *one = malloc((size_t)hl + body_len);
			if (!one)
				return mkc_fail(err, MKC_ENOMEM, "out of memory");
			memcpy(one, head, (size_t)hl);
			memcpy(one + hl, body, body_len);
			rc = mkc_net_write_all(cl->conn.fd, one, (size_t)hl + body_len, deadline, err);
			free(one);
		} else {
			rc = mkc_net_write_all(cl->conn.fd, head, (size_t)hl, deadline, err);
			if (!rc && body_len)
				rc = mkc_net_write_all(cl->conn.fd, body, body_len, deadline, err);
		}
		if (!rc)
			rc = mkc_http_read_response(&cl->conn, deadline, resp, err);
		if (rc == MKC_ECLOSED && reused && attempt == 0 && !resp->head) {
			mkc_conn_close(&cl->conn); /* stale kept-alive connection: retry once */
			continue;
		}
		if (rc) {
			mkc_conn_close(&cl->conn);
			return rc;
		}
		if (!resp->keep_alive)
			mkc_conn_close(&cl->conn);
		return MKC_OK;
	}
}

int mkc_http_expect(mkc_client *c, unsigned flags, const char *method, const char *path,
                    const char *content_type, const void *body, size_t body_len,
                    const char *accept, const char *token, int expect,
                    mkc_http_response *resp, mkc_error *err)
{
	int rc = mkc_http_request(c, flags, method, path, content_type, body, body_len, accept, token, resp, err);
	if (rc)
		return rc;
	if (resp->status >= 400) {
		rc = mkc_fail_http(err, resp->status, resp->body, resp->body_len);
		mkc_http_response_free(resp);
		return rc;
	}
	if (resp->status != expect) {
		int st = resp->status;
		mkc_http_response_free(resp);
		return mkc_fail(err, MKC_EPROTOCOL, "%s %s: expected HTTP %d, got %d", method, path, expect, st);
	}
	return MKC_OK;
}
