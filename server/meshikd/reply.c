/*
 * reply.c - the one place where answers are queued: JSON, bytes, empty,
 * and the error body of PROTOCOL.md, {"error":{"code":...,"message":...}}.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <cjson/cJSON.h>

#include "endpoints.h"
#include "mmsg.h"

void mkd_reply_header(mkd_request *r, const char *name, const char *value)
{
	if (r->extra_count >= 8)
		return;
	snprintf(r->extra_names[r->extra_count], sizeof r->extra_names[0], "%s", name);
	snprintf(r->extra_values[r->extra_count], sizeof r->extra_values[0], "%s", value);
	r->extra_count++;
}

/* The headers the client can read from a cross-origin answer (beyond
 * the CORS-safelisted ones). */
#define MKD_EXPOSE_HEADERS                                                                 \
	"X-Meshik-Replica, X-Meshik-Seq, X-Meshik-Pose, X-Meshik-Iterations, X-Meshik-Solve-Ms, " \
	"X-Meshik-Factor, X-Meshik-Weights, X-Meshik-Vertices, X-Meshik-Bits, Retry-After"

void mkd_reply_common_headers(mkd_request *r, struct MHD_Response *resp)
{
	const char *replica = mkd_replica(r->d);
	if (replica)
		MHD_add_response_header(resp, "X-Meshik-Replica", replica);
	if (r->d->cfg.cors_origin[0])
		MHD_add_response_header(resp, "Vary", "Origin");
	if (r->cors_origin) {
		MHD_add_response_header(resp, "Access-Control-Allow-Origin", r->cors_origin);
		MHD_add_response_header(resp, "Access-Control-Expose-Headers", MKD_EXPOSE_HEADERS);
	}
}

static enum MHD_Result queue(mkd_request *r, unsigned status, struct MHD_Response *resp,
                             const char *content_type, size_t len)
{
	if (!resp)
		return MHD_NO;
	mkd_reply_common_headers(r, resp);
	if (content_type)
		MHD_add_response_header(resp, "Content-Type", content_type);
	if (!r->cache_ok)
		MHD_add_response_header(resp, "Cache-Control", "no-store");
	for (int i = 0; i < r->extra_count; i++)
		MHD_add_response_header(resp, r->extra_names[i], r->extra_values[i]);
	r->extra_count = 0;
	enum MHD_Result rv = MHD_queue_response(r->conn, status, resp);
	MHD_destroy_response(resp);
	if (rv == MHD_YES) {
		r->answered = 1;
		r->status = status;
		r->bytes_out = len;
	}
	return rv;
}

enum MHD_Result mkd_reply_bytes(mkd_request *r, unsigned status, const char *content_type,
                                void *data, size_t len)
{
	struct MHD_Response *resp =
	    MHD_create_response_from_buffer(len, data ? data : (void *)"", data ? MHD_RESPMEM_MUST_FREE
	                                                                        : MHD_RESPMEM_PERSISTENT);
	if (!resp) {
		free(data);
		return MHD_NO;
	}
	return queue(r, status, resp, content_type, len);
}

enum MHD_Result mkd_reply_json(mkd_request *r, unsigned status, char *json)
{
	if (!json)
		return mkd_reply_error(r, 503, "too_many", "out of memory");
	return mkd_reply_bytes(r, status, "application/json", json, strlen(json));
}

enum MHD_Result mkd_reply_cjson(mkd_request *r, unsigned status, cJSON *obj)
{
	if (!obj)
		return mkd_reply_error(r, 503, "too_many", "out of memory");
	char *s = cJSON_PrintUnformatted(obj);
	cJSON_Delete(obj);
	if (!s)
		return mkd_reply_error(r, 503, "too_many", "out of memory");
	/* cJSON allocates with malloc by default, so MHD may free() it. */
	return mkd_reply_json(r, status, s);
}

enum MHD_Result mkd_reply_fd(mkd_request *r, unsigned status, const char *content_type, int fd,
                             size_t size)
{
	struct MHD_Response *resp = MHD_create_response_from_fd((uint64_t)size, fd);
	if (!resp) {
		close(fd);
		return MHD_NO;
	}
	return queue(r, status, resp, content_type, size);
}

enum MHD_Result mkd_reply_empty(mkd_request *r, unsigned status)
{
	struct MHD_Response *resp =
	    MHD_create_response_from_buffer(0, (void *)"", MHD_RESPMEM_PERSISTENT);
	return queue(r, status, resp, NULL, 0);
}

char *mkd_error_body(const char *code, const char *message)
{
	/* proto's builder: escapes control characters and replaces invalid
	 * UTF-8 (a parser's message may quote the client's bytes). */
	mmsg_buf b = {0};
	if (mmsg_build_http_error(&b, code, message) != 0) {
		mmsg_buf_free(&b);
		return NULL;
	}
	return b.data;
}

enum MHD_Result mkd_reply_error(mkd_request *r, unsigned status, const char *code,
                                const char *fmt, ...)
{
	char msg[512];
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(msg, sizeof msg, fmt, ap);
	va_end(ap);
	char *body = mkd_error_body(code, msg);
	if (!body)
		return MHD_NO;
	if (status == 405) {
		/* RFC 9110: a 405 names the allowed methods; ours vary per path,
		 * the message says which. */
	}
	return mkd_reply_bytes(r, status, "application/json", body, strlen(body));
}

int mkd_json_uint(const cJSON *item, uint64_t max, uint64_t *out)
{
	if (!cJSON_IsNumber(item))
		return -1;
	double v = item->valuedouble;
	if (!(v >= 0) || v > (double)max || v != floor(v))
		return -1;
	*out = (uint64_t)v;
	return 0;
}
