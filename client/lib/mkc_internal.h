/*
 * mkc_internal.h - what the client library's files share and the public
 * header does not promise: URL parsing, the socket layer with deadlines,
 * the minimal HTTP/1.1 client, the error helpers. Unit tests include it
 * to test these parts against a fake server on a socket pair.
 */
#ifndef MKC_INTERNAL_H
#define MKC_INTERNAL_H

#include <stddef.h>
#include <stdint.h>
#include "meshik_client.h"

/* ---- errors (error.c) ---- */

/* Fills *err (may be NULL) with code and a printf-formatted message, clears
 * http_status and server_code, and returns code. */
int mkc_fail(mkc_error *err, int code, const char *fmt, ...)
	__attribute__((format(printf, 3, 4)));

/* Maps an HTTP error status and the server's error code to an mkc_status. */
int mkc_status_from_http(int http_status, const char *server_code);

/* Fills *err from an error answer: status, the body's
 * {"error":{"code","message"}} when present. Returns the mapped code. */
int mkc_fail_http(mkc_error *err, int http_status, const char *body, size_t body_len);

/* ---- URLs (url.c) ---- */

typedef struct mkc_url {
	char host[256];   /* without brackets for IPv6 */
	char port[8];     /* decimal */
	char prefix[256]; /* path prefix without trailing '/', "" if none */
	char hostport[272]; /* the Host header value as given: "host:port" or "[::1]:port" */
} mkc_url;

/* Parses "http://HOST[:PORT][/PREFIX]". Returns MKC_OK or MKC_EINVAL. */
int mkc_url_parse(const char *url, mkc_url *out, mkc_error *err);

/* Percent-encodes s (unreserved characters pass) into out (capacity size).
 * Returns MKC_OK or MKC_EINVAL if it does not fit. */
int mkc_url_escape(const char *s, char *out, size_t size);

/* ---- sockets with deadlines (net.c) ---- */

/* Monotonic clock in milliseconds. */
int64_t mkc_now_ms(void);

/* Connects to host:port (TCP, TCP_NODELAY), giving up at deadline_ms
 * (mkc_now_ms() scale). Returns the fd (blocking mode is left off: the fd
 * is non-blocking) or a negative mkc_status (MKC_ECONNECT, MKC_ETIMEOUT). */
int mkc_net_connect(const char *host, const char *port, int64_t deadline_ms, mkc_error *err);

/* Writes all n bytes to the non-blocking fd before the deadline.
 * MKC_OK, MKC_ETIMEOUT or MKC_ECLOSED. */
int mkc_net_write_all(int fd, const void *data, size_t n, int64_t deadline_ms, mkc_error *err);

/* Reads at most n bytes (at least one) before the deadline. Returns the
 * count, 0 at end of stream, or a negative mkc_status. */
long mkc_net_read(int fd, void *buf, size_t n, int64_t deadline_ms, mkc_error *err);

/* Fills buf with n cryptographically random bytes (getrandom). */
void mkc_random(void *buf, size_t n);

/* ---- HTTP/1.1 client (http.c) ---- */

/* A connection with its read buffer (bytes received past the last answer
 * stay here: they belong to the next one, or to the WebSocket). */
typedef struct mkc_conn {
	int fd;            /* -1 when closed */
	char *rbuf;
	size_t rlen, rcap;
} mkc_conn;

#define MKC_HTTP_MAX_HEAD (64 * 1024)
#define MKC_HTTP_MAX_BODY ((size_t)1 << 30)

typedef struct mkc_http_response {
	int status;
	char *head;        /* the status line and headers, NUL-terminated (owned) */
	size_t head_len;
	char *body;        /* NUL-terminated (owned), body_len bytes before the NUL */
	size_t body_len;
	int keep_alive;    /* 1 if the connection may be reused */
} mkc_http_response;

void mkc_conn_init(mkc_conn *c);
void mkc_conn_close(mkc_conn *c);

/* Reads one HTTP/1.1 answer head from c, up to the blank line, keeping any
 * later bytes in c->rbuf. On success the head is in resp->head and the
 * status in resp->status. MKC_EPROTOCOL for a malformed or oversize head. */
int mkc_http_read_head(mkc_conn *c, int64_t deadline_ms, mkc_http_response *resp, mkc_error *err);

/* Reads the body that follows a head read by mkc_http_read_head
 * (Content-Length, chunked, or until close) into resp->body. */
int mkc_http_read_body(mkc_conn *c, int64_t deadline, mkc_http_response *resp, mkc_error *err);

/* Reads a whole answer (head and body: Content-Length, chunked, or until
 * close) from c. Fills *resp (free with mkc_http_response_free). */
int mkc_http_read_response(mkc_conn *c, int64_t deadline_ms, mkc_http_response *resp, mkc_error *err);

/* Copies the value of header `name` (case-insensitive) into out (capacity
 * size, NUL-terminated, truncated). Returns 1 if present, 0 if not. */
int mkc_http_header(const mkc_http_response *resp, const char *name, char *out, size_t size);

void mkc_http_response_free(mkc_http_response *resp);

/* Request flags. MKC_REQ_API_KEY: send the client's API key (if it has
 * one, mkc_client_set_api_key) as "X-Meshik-Api-Key"; only the requests
 * the daemon guards with --api-key-file (model create and delete) carry it,
 * so it is not spread over every request and log line. */
#define MKC_REQ_API_KEY 1u

/* One request on the client's kept-alive connection (reconnecting once if a
 * reused connection turns out closed). path excludes the URL prefix.
 * content_type NULL: no body. token NULL: the client's token. accept may be
 * NULL. flags: MKC_REQ_* bits. Any answer status is returned in resp
 * (MKC_OK); transport failures give a negative code. */
int mkc_http_request(mkc_client *c, unsigned flags, const char *method, const char *path,
                     const char *content_type, const void *body, size_t body_len,
                     const char *accept, const char *token,
                     mkc_http_response *resp, mkc_error *err);

/* Like mkc_http_request but turns an answer status >= 400 into an error
 * (mkc_fail_http, resp freed) and one other than `expect` into
 * MKC_EPROTOCOL. */
int mkc_http_expect(mkc_client *c, unsigned flags, const char *method, const char *path,
                    const char *content_type, const void *body, size_t body_len,
                    const char *accept, const char *token, int expect,
                    mkc_http_response *resp, mkc_error *err);

/* ---- the client object (client.c) ---- */

struct mkc_client {
	mkc_url url;
	char token[MKC_TOKEN_MAX]; /* "" if none */
	char api_key[MKC_API_KEY_MAX]; /* "" if none (mkc_client_set_api_key) */
	int timeout_ms;
	mkc_conn conn;             /* the kept-alive connection */
	uint64_t seq;              /* last pose request's seq */
};

/* 1 if s is a usable token: printable ASCII without spaces, shorter than
 * MKC_TOKEN_MAX (it goes into a header and a query string). */
int mkc_token_valid(const char *s);

/* "owner", "editor", "viewer" -> the role; anything else (NULL too):
 * MKC_ROLE_UNKNOWN. */
mkc_role mkc_role_parse(const char *s);

#endif
