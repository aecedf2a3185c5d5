/*
 * http.c - requests through the client's libcurl easy handle.
 *
 * One easy handle per client, made on first use and kept: libcurl keeps
 * its connection (TLS session included) alive between requests and, when a
 * reused connection turns out closed, makes a new one. Before each request
 * the handle is reset (curl_easy_reset keeps the live connection, the TLS
 * session cache and the DNS cache) so that no option of one request leaks
 * into the next. A client is used by one thread at a time; a stream has its
 * own handle (stream.c), so nothing here is shared with a stream thread.
 *
 * Answers: the status from CURLINFO_RESPONSE_CODE, headers through
 * curl_easy_header, the body collected by the write callback under
 * MKC_HTTP_MAX_BODY (CURLOPT_MAXFILESIZE refuses a larger Content-Length
 * before any byte of it arrives; a body without one is cut at the cap).
 * libcurl does all the HTTP framing: Content-Length, chunked, close-
 * delimited, 100 Continue (which this client does not ask for: "Expect:"),
 * and multipart/form-data bodies (mkc_form, curl's MIME API).
 */
#include "mkc_internal.h"

#include <curl/curl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void mkc_http_response_free(mkc_http_response *r)
{
	free(r->body);
	memset(r, 0, sizeof *r);
}

int mkc_http_header(const mkc_http_response *resp, const char *name, char *out, size_t size)
{
	struct curl_header *h = NULL;
	if (resp->curl && curl_easy_header(resp->curl, name, 0, CURLH_HEADER, -1, &h) == CURLHE_OK && h) {
		if (size)
			snprintf(out, size, "%s", h->value);
		return 1;
	}
	if (size)
		out[0] = '\0';
	return 0;
}

/* The body being received: grows by doubling, capped. */
typedef struct body_sink {
	mkc_http_response *resp;
	size_t cap;
	int over_cap, no_memory;
} body_sink;

static size_t on_body(char *data, size_t size, size_t nmemb, void *user)
{
	body_sink *s = user;
	size_t n = size * nmemb, need = s->resp->body_len + n;
	if (need > MKC_HTTP_MAX_BODY) {
		s->over_cap = 1;
		return 0;
	}
	if (need + 1 > s->cap) {
		size_t ncap = s->cap ? s->cap : 4096;
		while (ncap < need + 1)
			ncap *= 2;
		char *nb = realloc(s->resp->body, ncap);
		if (!nb) {
			s->no_memory = 1;
			return 0;
		}
		s->resp->body = nb;
		s->cap = ncap;
	}
	memcpy(s->resp->body + s->resp->body_len, data, n);
	s->resp->body_len = need;
	s->resp->body[need] = '\0';
	return n;
}

/* The request's header lines; NULL on allocation failure. */
static struct curl_slist *request_headers(const mkc_client *cl, unsigned flags, const char *content_type,
                                          const char *accept, const char *token)
{
	char line[64 + MKC_TOKEN_MAX + MKC_API_KEY_MAX];
	const char *tok = token ? token : (cl->token[0] ? cl->token : NULL);
	const char *key = (flags & MKC_REQ_API_KEY) && cl->api_key[0] ? cl->api_key : NULL;
	struct curl_slist *h = curl_slist_append(NULL, "Expect:"), *t;
#define ADD(...) do { snprintf(line, sizeof line, __VA_ARGS__); \
	if (h && !(t = curl_slist_append(h, line))) { curl_slist_free_all(h); h = NULL; } else if (h) h = t; } while (0)
	if (tok)
		ADD("Authorization: Bearer %s", tok);
	if (key)
		ADD("X-Meshik-Api-Key: %s", key);
	ADD("Accept: %s", accept ? accept : "*/*");
	if (content_type && strlen(content_type) < 200)
		ADD("Content-Type: %s", content_type);
#undef ADD
	return h;
}

/* The easy handle of the client, made on first use. */
static CURL *client_handle(mkc_client *cl, mkc_error *err)
{
	if (cl->curl)
		return cl->curl;
	if (mkc_net_global_init(err))
		return NULL;
	cl->curl = curl_easy_init();
	if (!cl->curl)
		mkc_fail(err, MKC_ENOMEM, "cannot make a libcurl handle");
	return cl->curl;
}

struct mkc_form {
	curl_mime *mime;
};

mkc_form *mkc_form_new(mkc_client *c, mkc_error *err)
{
	CURL *h = client_handle(c, err);
	mkc_form *f = h ? calloc(1, sizeof *f) : NULL;
	if (f && !(f->mime = curl_mime_init(h))) {
		free(f);
		f = NULL;
	}
	if (h && !f)
		mkc_fail(err, MKC_ENOMEM, "out of memory for a form");
	return f;
}

int mkc_form_add(mkc_form *f, const char *name, const char *filename, const char *type,
                 const void *data, size_t len, mkc_error *err)
{
	curl_mimepart *p = curl_mime_addpart(f->mime);
	if (!p || curl_mime_name(p, name) || curl_mime_data(p, data, len) || (filename && curl_mime_filename(p, filename)) ||
	    (type && curl_mime_type(p, type)))
		return mkc_fail(err, MKC_ENOMEM, "out of memory adding the form part %s", name);
	return MKC_OK;
}

void mkc_form_free(mkc_form *f)
{
	if (f) {
		curl_mime_free(f->mime);
		free(f);
	}
}

/* One request: a body (content_type, body, body_len), a form, or neither. */
int mkc_http_request(mkc_client *cl, const mkc_http_req *req, mkc_http_response *resp, mkc_error *err)
{
	const char *content_type = req->content_type;
	size_t body_len = req->body_len;
	const mkc_form *form = req->form;
	char url[4096];
	memset(resp, 0, sizeof *resp);
	int rc = mkc_url_full(&cl->url, req->path, url, sizeof url, err);
	if (rc)
		return rc;
	CURL *h = client_handle(cl, err);
	if (!h)
		return err ? err->code : MKC_ENOMEM;
	curl_easy_reset(h);
	struct curl_slist *hdrs = request_headers(cl, req->flags, content_type, req->accept, req->token);
	body_sink sink = { .resp = resp };
	CURLcode cr = hdrs ? (CURLcode)mkc_net_setup(h, url, &cl->tls, cl->timeout_ms, cl->errbuf) : CURLE_OUT_OF_MEMORY;
#define SET(opt, val) do { if (cr == CURLE_OK) cr = curl_easy_setopt(h, opt, val); } while (0)
	SET(CURLOPT_HTTPHEADER, hdrs);
	SET(CURLOPT_WRITEFUNCTION, on_body);
	SET(CURLOPT_WRITEDATA, &sink);
	SET(CURLOPT_MAXFILESIZE_LARGE, (curl_off_t)MKC_HTTP_MAX_BODY);
	if (form) {
		SET(CURLOPT_MIMEPOST, form->mime);
	} else if (content_type || body_len) {
		SET(CURLOPT_POSTFIELDSIZE_LARGE, (curl_off_t)body_len);
		SET(CURLOPT_POSTFIELDS, body_len ? req->body : "");
	}
	if (strcmp(req->method, form || content_type || body_len ? "POST" : "GET"))
		SET(CURLOPT_CUSTOMREQUEST, req->method);
#undef SET
	if (cr == CURLE_OK)
		cr = curl_easy_perform(h);
	curl_slist_free_all(hdrs);
	if (cr == CURLE_WRITE_ERROR && sink.over_cap)
		rc = mkc_fail(err, MKC_EPROTOCOL, "answer body over %zu bytes", (size_t)MKC_HTTP_MAX_BODY);
	else if (cr == CURLE_WRITE_ERROR && sink.no_memory)
		rc = mkc_fail(err, MKC_ENOMEM, "out of memory for an answer of over %zu bytes", resp->body_len);
	else if (cr == CURLE_FILESIZE_EXCEEDED)
		rc = mkc_fail(err, MKC_EPROTOCOL, "answer body over %zu bytes", (size_t)MKC_HTTP_MAX_BODY);
	else if (cr != CURLE_OK)
		rc = mkc_net_fail(err, h, cr, cl->errbuf, &cl->url);
	if (rc) {
		mkc_http_response_free(resp);
		return rc;
	}
	long status = 0;
	curl_easy_getinfo(h, CURLINFO_RESPONSE_CODE, &status);
	resp->status = (int)status;
	resp->curl = h;
	if (!resp->body && !(resp->body = calloc(1, 1)))
		return mkc_fail(err, MKC_ENOMEM, "out of memory");
	return MKC_OK;
}

/* An answer status >= 400 becomes an error, one other than expect a protocol error. */
static int expect_status(const mkc_http_req *req, mkc_http_response *resp, mkc_error *err)
{
	if (resp->status >= 400) {
		int rc = mkc_fail_http(err, resp->status, resp->body, resp->body_len);
		mkc_http_response_free(resp);
		return rc;
	}
	if (resp->status != req->expect) {
		int st = resp->status;
		mkc_http_response_free(resp);
		return mkc_fail(err, MKC_EPROTOCOL, "%s %s: expected HTTP %d, got %d", req->method, req->path, req->expect,
		                st);
	}
	return MKC_OK;
}

int mkc_http_expect(mkc_client *c, const mkc_http_req *req, mkc_http_response *resp, mkc_error *err)
{
	int rc = mkc_http_request(c, req, resp, err);
	return rc ? rc : expect_status(req, resp, err);
}
