/*
 * mkc_internal.h - what the client library's files share and the public
 * header does not promise: URL parsing, the socket layer with deadlines,
 * the libcurl transport, HTTP requests, the error helpers. Unit tests
 * include it to test these parts against a fake server.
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
	int tls;          /* 1 for https:// (and wss:// for the stream), 0 for http:// */
	char host[256];   /* without brackets for IPv6 */
	char port[8];     /* decimal */
	char prefix[256]; /* path prefix without trailing '/', "" if none */
	char hostport[272]; /* the Host header value as given: "host:port" or "[::1]:port" */
} mkc_url;

/* Parses "http[s]://HOST[:PORT][/PREFIX]" (port 80 or 443 by default).
 * Returns MKC_OK or MKC_EINVAL. */
int mkc_url_parse(const char *url, mkc_url *out, mkc_error *err);

/* Writes "http[s]://HOSTPORT PREFIX path" (path starts with '/', already
 * escaped) into out (capacity size). MKC_OK or MKC_EINVAL if too long. */
int mkc_url_full(const mkc_url *u, const char *path, char *out, size_t size, mkc_error *err);

/* Percent-encodes s (unreserved characters pass) into out (capacity size).
 * Returns MKC_OK or MKC_EINVAL if it does not fit. */
int mkc_url_escape(const char *s, char *out, size_t size);

/* ---- the libcurl transport (net.c) ---- */

/* TLS settings of a client, copied into each stream it opens. */
typedef struct mkc_tls {
	char ca_file[1024]; /* PEM CA bundle to trust instead of the system store; "" none */
	int insecure;       /* 1: no certificate or host-name check */
} mkc_tls;

/* Monotonic clock in milliseconds. */
int64_t mkc_now_ms(void);

/* Fills buf with n cryptographically random bytes (getrandom). */
void mkc_random(void *buf, size_t n);

/* curl_global_init, once per process (thread-safe). MKC_OK or MKC_ENOMEM. */
int mkc_net_global_init(mkc_error *err);

/* Sets on a fresh (or reset) easy handle what every transfer of the
 * library shares: the URL, protocols http/https only, no signals, the
 * timeout (connect and whole transfer), TLS verification from *tls, and
 * `errbuf` (CURL_ERROR_SIZE bytes) for curl's message. Returns a CURLcode. */
int mkc_net_setup(void *curl, const char *url, const mkc_tls *tls, int timeout_ms, char *errbuf);

/* Maps a failed transfer (CURLcode rc, curl's message in errbuf) on host
 * u to an mkc_status with a one-line message: MKC_ECONNECT (refused,
 * unresolvable), MKC_ETIMEOUT, MKC_ETLS (handshake or certificate),
 * MKC_ECLOSED (dropped), MKC_EPROTOCOL (a malformed answer), MKC_ENOMEM. */
int mkc_net_fail(mkc_error *err, void *curl, int rc, const char *errbuf, const mkc_url *u);

/* A connection made with CURLOPT_CONNECT_ONLY (the stream's): raw bytes
 * through curl_easy_send / curl_easy_recv (TLS or not), fd its socket
 * (CURLINFO_ACTIVESOCKET) to poll on.
 * send_all: all n bytes before the deadline; MKC_OK, MKC_ETIMEOUT, MKC_ECLOSED.
 * recv: at most n bytes (at least one) before the deadline; the count, 0
 * at end of stream, or a negative status; with deadline_ms < 0 it does not
 * wait and gives MKC_NET_AGAIN (err untouched) when nothing is there. A
 * caller that polls fd must first read until MKC_NET_AGAIN: TLS may hold
 * decrypted bytes that the socket no longer shows. */
#define MKC_NET_AGAIN (-1000)
int mkc_net_send_all(void *curl, int fd, const void *data, size_t n, int64_t deadline_ms, mkc_error *err);
long mkc_net_recv(void *curl, int fd, void *buf, size_t n, int64_t deadline_ms, mkc_error *err);

/* ---- HTTP through libcurl (http.c) ---- */

#define MKC_HTTP_MAX_BODY ((size_t)1 << 30)

typedef struct mkc_http_response {
	int status;
	char *body;        /* NUL-terminated (owned), body_len bytes before the NUL */
	size_t body_len;
	void *curl;        /* the handle it came from: its headers, until the next request */
} mkc_http_response;

/* Copies the value of the answer's header `name` (case-insensitive) into
 * out (capacity size, NUL-terminated, truncated). Returns 1 if present, 0
 * if not. Valid until the next request on the same client. */
int mkc_http_header(const mkc_http_response *resp, const char *name, char *out, size_t size);

void mkc_http_response_free(mkc_http_response *resp);

/* Request flags. MKC_REQ_API_KEY: send the client's API key (if it has
 * one, mkc_client_set_api_key) as "X-Meshik-Api-Key"; only the requests
 * the daemon guards with --api-key-file (model create and delete) carry it,
 * so it is not spread over every request and log line. */
#define MKC_REQ_API_KEY 1u

/* One HTTP request, named field by field (a compound literal at the call:
 * unnamed fields are 0/NULL). path excludes the URL prefix. The body is
 * content_type + body/body_len, or form (a POST of multipart/form-data),
 * or neither (content_type NULL). accept may be NULL. token NULL: the
 * client's token. flags: MKC_REQ_* bits. expect: the status that
 * mkc_http_expect wants (mkc_http_request ignores it). */
typedef struct mkc_form mkc_form;
typedef struct mkc_http_req {
	unsigned flags;
	const char *method;
	const char *path;
	const char *content_type;
	const void *body;
	size_t body_len;
	const mkc_form *form;
	const char *accept;
	const char *token;
	int expect;
} mkc_http_req;

/* One request on the client's easy handle (libcurl keeps the connection
 * alive and reconnects when a reused one turns out closed). Any answer
 * status is returned in resp (MKC_OK); transport failures give a negative
 * code. */
int mkc_http_request(mkc_client *c, const mkc_http_req *req, mkc_http_response *resp, mkc_error *err);

/* Like mkc_http_request but turns an answer status >= 400 into an error
 * (mkc_fail_http, resp freed) and one other than req->expect into
 * MKC_EPROTOCOL. */
int mkc_http_expect(mkc_client *c, const mkc_http_req *req, mkc_http_response *resp, mkc_error *err);

/* A multipart/form-data body (libcurl's MIME API: curl builds the parts,
 * the boundary and the framing). Made for one client's handle. */

/* NULL with MKC_ENOMEM. */
mkc_form *mkc_form_new(mkc_client *c, mkc_error *err);

/* Adds a part named `name` holding len bytes of data (copied), with a
 * filename and a Content-Type when those are not NULL. */
int mkc_form_add(mkc_form *f, const char *name, const char *filename, const char *type,
                 const void *data, size_t len, mkc_error *err);

void mkc_form_free(mkc_form *f);

/* ---- the client object (client.c) ---- */

struct mkc_client {
	mkc_url url;
	char token[MKC_TOKEN_MAX]; /* "" if none */
	char api_key[MKC_API_KEY_MAX]; /* "" if none (mkc_client_set_api_key) */
	int timeout_ms;
	mkc_tls tls;               /* mkc_client_set_tls */
	void *curl;                /* the easy handle (kept-alive connection), NULL until first use */
	char errbuf[256];          /* CURL_ERROR_SIZE: curl's message of the last transfer */
	uint64_t seq;              /* last pose request's seq */
};

/* 1 if s is a usable token: printable ASCII without spaces, shorter than
 * MKC_TOKEN_MAX (it goes into a header and a query string). */
int mkc_token_valid(const char *s);

/* "owner", "editor", "viewer" -> the role; anything else (NULL too):
 * MKC_ROLE_UNKNOWN. */
mkc_role mkc_role_parse(const char *s);

#endif
