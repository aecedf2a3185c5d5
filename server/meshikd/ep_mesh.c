/*
 * ep_mesh.c - GET /v1/sessions/{id}/mesh (the current pose) and the pose
 * answer shared with PUT .../handles, in the three formats of PROTOCOL.md.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "endpoints.h"
#include "mmsg.h"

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

enum MHD_Result mkd_reply_pose(mkd_request *r, const mkd_model *m, const mkd_result *res,
                               int with_solve)
{
	const char *acc = mkd_req_header(r, "Accept");
	if (mkd_req_accepts(r, "application/x-draco")) {
		int bits = 14;
		const char *b = mkd_req_arg(r, "bits");
		if (b) {
			char *end;
			long v = strtol(b, &end, 10);
			if (end == b || *end || v < 1 || v > 30)
				return mkd_reply_error(r, 400, "bad_request", "bits must be an integer 1..30");
			bits = (int)v;
		}
		char msg[256];
		size_t len;
		void *buf = mkd_positions_draco(m, res->positions, bits, &len, msg, sizeof msg);
		if (!buf)
			return mkd_reply_error(r, 500, "internal", "Draco encoding failed: %s", msg);
		pose_headers(r, m, res, with_solve);
		char v[16];
		snprintf(v, sizeof v, "%d", bits);
		mkd_reply_header(r, "X-Meshik-Bits", v);
		return mkd_reply_bytes(r, 200, "application/x-draco", buf, len);
	}
	if (mkd_req_accepts(r, "application/octet-stream")) {
		size_t len;
		void *buf = mkd_positions_f32(res->positions, m->vertex_count, &len);
		if (!buf)
			return mkd_reply_error(r, 503, "too_many", "out of memory");
		pose_headers(r, m, res, with_solve);
		return mkd_reply_bytes(r, 200, "application/octet-stream", buf, len);
	}
	if (acc && *acc && !mkd_req_accepts(r, "application/json") && !mkd_req_accepts(r, "*/*") &&
	    !mkd_req_accepts(r, "application/*"))
		return mkd_reply_error(r, 406, "not_acceptable",
		                       "Accept '%s': use application/json, application/octet-stream or "
		                       "application/x-draco", acc);
	mmsg_buf b = {0};
	char num[160];
	int k;
	if (with_solve) {
		k = snprintf(num, sizeof num,
		             "{\"seq\":%llu,\"pose\":%llu,\"iterations\":%d,\"converged\":%s,"
		             "\"residual\":%.17g,\"solve_ms\":%.3f,\"factor\":",
		             (unsigned long long)res->seq, (unsigned long long)res->pose,
		             res->stats.iterations, res->stats.converged ? "true" : "false",
		             res->stats.residual, res->stats.solve_ms);
		mmsg_buf_append(&b, num, (size_t)k);
		mmsg_json_string(&b, res->factor ? res->factor : "none");
	} else {
		k = snprintf(num, sizeof num, "{\"pose\":%llu", (unsigned long long)res->pose);
		mmsg_buf_append(&b, num, (size_t)k);
	}
	mmsg_buf_append_lit(&b, ",\"weights\":");
	mmsg_json_doubles(&b, res->weights, m->example_count, MMSG_PREC_DOUBLE);
	if (res->region_count) {
		mmsg_buf_append_lit(&b, ",\"region_weights\":");
		mmsg_json_region_weights(&b, res->region_weights, res->region_count, m->example_count);
	}
	mmsg_buf_append_lit(&b, ",\"positions\":");
	mmsg_json_doubles(&b, res->positions, 3 * m->vertex_count, MMSG_PREC_DOUBLE);
	mmsg_buf_append_lit(&b, "}");
	if (b.failed) {
		mmsg_buf_free(&b);
		return mkd_reply_error(r, 503, "too_many", "out of memory");
	}
	return mkd_reply_bytes(r, 200, "application/json", b.data, b.len);
}

enum MHD_Result mkd_ep_mesh(mkd_request *r)
{
	if (strcmp(r->method, "GET"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s %s: use GET", r->method, r->url);
	enum MHD_Result rv;
	mkd_session *s = mkd_ep_session(r, NULL, &rv);
	if (!s)
		return rv;
	mkd_result res;
	mkd_session_snapshot(s, &res);
	rv = res.status == 200 ? mkd_reply_pose(r, mkd_session_model(s), &res, 0)
	                       : mkd_reply_error(r, (unsigned)res.status, res.code, "%s", res.message);
	mkd_result_free(&res);
	mkd_session_release(s);
	return rv;
}
