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

/* The pose answer of GET .../mesh, PUT .../handles, .../poses/{n} and
 * .../restore (formats: DESIGN.md, ep_mesh.c). */
static void pose_headers(mkd_request *r, const mkd_model *m, const mkd_result *res, int with_solve)
{
	char v[2048];
	snprintf(v, sizeof v, "%llu", (unsigned long long)res->pose);
	mkd_reply_header(r, "X-Meshik-Pose", v);
	if (with_solve) {
		snprintf(v, sizeof v, "%llu", (unsigned long long)res->seq);
		mkd_reply_header(r, "X-Meshik-Seq", v);
		snprintf(v, sizeof v, "%d", res->stats.iterations);
		mkd_reply_header(r, "X-Meshik-Iterations", v);
		snprintf(v, sizeof v, "%.3f", res->stats.solve_ms);
		mkd_reply_header(r, "X-Meshik-Solve-Ms", v);
		mkd_reply_header(r, "X-Meshik-Factor", res->factor ? res->factor : "none");
	}
	size_t k = 0;
	v[0] = 0;
	for (size_t i = 0; i < m->example_count && k + 32 < sizeof v; i++)
		k += (size_t)snprintf(v + k, sizeof v - k, i ? ",%.17g" : "%.17g", res->weights[i]);
	mkd_reply_header(r, "X-Meshik-Weights", v);
	snprintf(v, sizeof v, "%zu", m->vertex_count);
	mkd_reply_header(r, "X-Meshik-Vertices", v);
}

int mkd_req_pose_acceptable(mkd_request *r)
{
	const char *acc = mkd_req_header(r, "Accept");
	return !acc || !*acc || mkd_req_accepts(r, "application/x-draco") ||
	       mkd_req_accepts(r, "application/octet-stream") || mkd_req_accepts(r, "application/json") ||
	       mkd_req_accepts(r, "*/*") || mkd_req_accepts(r, "application/*");
}

/* The pose as Draco (?bits=, 14 by default; X-Meshik-Bits says which). */
static enum MHD_Result reply_pose_draco(mkd_request *r, const mkd_model *m, const mkd_result *res, int with_solve)
{
	char msg[256], v[16], *end = NULL;
	size_t len;
	long bits = 14;
	const char *b = mkd_req_arg(r, "bits");
	if (b)
		bits = strtol(b, &end, 10);
	if (b && (end == b || *end || bits < 1 || bits > 30))
		return mkd_reply_error(r, 400, "bad_request", "bits must be an integer 1..30");
	void *buf = mkd_positions_draco(m, res->positions, (int)bits, &len, msg, sizeof msg);
	if (!buf)
		return mkd_reply_error(r, 500, "internal", "Draco encoding failed: %s", msg);
	pose_headers(r, m, res, with_solve);
	snprintf(v, sizeof v, "%ld", bits);
	mkd_reply_header(r, "X-Meshik-Bits", v);
	return mkd_reply_bytes(r, 200, "application/x-draco", buf, len);
}

/* The pose as JSON: the solve's figures (with_solve), weights, positions. */
static void pose_json(mmsg_buf *b, const mkd_model *m, const mkd_result *res, int with_solve)
{
	char num[160];
	int k = with_solve ? snprintf(num, sizeof num,
	                              "{\"seq\":%llu,\"pose\":%llu,\"iterations\":%d,\"converged\":%s,"
	                              "\"residual\":%.17g,\"solve_ms\":%.3f,\"factor\":",
	                              (unsigned long long)res->seq, (unsigned long long)res->pose,
	                              res->stats.iterations, res->stats.converged ? "true" : "false",
	                              res->stats.residual, res->stats.solve_ms)
	                   : snprintf(num, sizeof num, "{\"pose\":%llu", (unsigned long long)res->pose);
	mmsg_buf_append(b, num, (size_t)k);
	if (with_solve)
		mmsg_json_string(b, res->factor ? res->factor : "none");
	mmsg_buf_append_lit(b, ",\"weights\":");
	mmsg_json_doubles(b, res->weights, m->example_count, MMSG_PREC_DOUBLE);
	if (res->region_count) {
		mmsg_buf_append_lit(b, ",\"region_weights\":");
		mmsg_json_region_weights(b, res->region_weights, res->region_count, m->example_count);
	}
	mmsg_buf_append_lit(b, ",\"positions\":");
	mmsg_json_doubles(b, res->positions, 3 * m->vertex_count, MMSG_PREC_DOUBLE);
	mmsg_buf_append_lit(b, "}");
}

enum MHD_Result mkd_reply_pose(mkd_request *r, const mkd_model *m, const mkd_result *res,
                               int with_solve)
{
	if (mkd_req_accepts(r, "application/x-draco"))
		return reply_pose_draco(r, m, res, with_solve);
	if (mkd_req_accepts(r, "application/octet-stream")) {
		size_t len;
		void *buf = mkd_positions_f32(res->positions, m->vertex_count, &len);
		if (!buf)
			return mkd_reply_error(r, 503, "too_many", "out of memory");
		pose_headers(r, m, res, with_solve);
		return mkd_reply_bytes(r, 200, "application/octet-stream", buf, len);
	}
	if (!mkd_req_pose_acceptable(r)) /* not JSON either */
		return mkd_reply_error(r, 406, "not_acceptable",
		                       "Accept '%s': use application/json, application/octet-stream or "
		                       "application/x-draco", mkd_req_header(r, "Accept"));
	mmsg_buf b = {0};
	pose_json(&b, m, res, with_solve);
	if (b.failed) {
		mmsg_buf_free(&b);
		return mkd_reply_error(r, 503, "too_many", "out of memory");
	}
	return mkd_reply_bytes(r, 200, "application/json", b.data, b.len);
}
