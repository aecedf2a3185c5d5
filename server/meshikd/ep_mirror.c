/*
 * ep_mirror.c - GET /v1/models/{id}/mirror?tolerance=: the mirror map of
 * a model's reference (mirror.c), so that every client mirrors a handle
 * onto the same vertex.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "endpoints.h"
#include "mmsg.h"

/* The answer's JSON for m at tolerance rel into *b (mirror.c finds the
 * map); -1 when out of memory. */
static int mirror_json(const mkd_model *m, double rel, mmsg_buf *b)
{
	mkd_mirror mm;
	if (mkd_mirror_map(meshik_model_reference(m->model), m->vertex_count, rel, &mm))
		return -1;
	char num[256];
	mmsg_buf_append_lit(b, "{\"model\":");
	mmsg_json_string(b, m->id);
	mmsg_buf_append_lit(b, ",\"plane\":{\"point\":");
	mmsg_json_doubles(b, mm.point, 3, MMSG_PREC_DOUBLE);
	mmsg_buf_append_lit(b, ",\"normal\":");
	mmsg_json_doubles(b, mm.normal, 3, MMSG_PREC_DOUBLE);
	int k = snprintf(num, sizeof num,
	                 "},\"relative_tolerance\":%.17g,\"tolerance\":%.17g,\"diagonal\":%.17g,"
	                 "\"vertices\":%zu,\"matched\":%zu,\"max_error\":%.17g,\"map\":[",
	                 rel, mm.tolerance, mm.diagonal, m->vertex_count, mm.matched, mm.max_error);
	mmsg_buf_append(b, num, (size_t)k);
	for (size_t v = 0; v < m->vertex_count; v++) {
		k = snprintf(num, sizeof num, v ? ",%d" : "%d", mm.map[v]);
		mmsg_buf_append(b, num, (size_t)k);
	}
	mmsg_buf_append_lit(b, "],\"unmatched\":[");
	for (size_t v = 0, c = 0; v < m->vertex_count; v++)
		if (mm.map[v] < 0) {
			k = snprintf(num, sizeof num, c++ ? ",%zu" : "%zu", v);
			mmsg_buf_append(b, num, (size_t)k);
		}
	mmsg_buf_append_lit(b, "]}");
	free(mm.map);
	return b->failed ? -1 : 0;
}

/* A copy of m's answer at rel into *b: the cached one, or a new one that
 * replaces it. -1 when out of memory. */
static int cached_mirror_json(mkd_model *m, double rel, mmsg_buf *b)
{
	pthread_mutex_lock(&m->mirror_lock);
	int rc = 0;
	if (!m->mirror_json || m->mirror_rel != rel) {
		mmsg_buf fresh = {0};
		rc = mirror_json(m, rel, &fresh);
		if (rc == 0) {
			free(m->mirror_json);
			m->mirror_json = fresh.data; /* the buffer is taken over */
			m->mirror_len = fresh.len;
			m->mirror_rel = rel;
		} else {
			mmsg_buf_free(&fresh);
		}
	}
	if (rc == 0) mmsg_buf_append(b, m->mirror_json, m->mirror_len);
	pthread_mutex_unlock(&m->mirror_lock);
	return rc == 0 && !b->failed ? 0 : -1;
}

enum MHD_Result mkd_ep_mirror(mkd_request *r)
{
	if (strcmp(r->method, "GET"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s %s: use GET", r->method, r->url);
	double rel = 0.01;
	const char *t = mkd_req_arg(r, "tolerance");
	if (t) {
		char *end;
		rel = strtod(t, &end);
		if (end == t || *end || !(rel >= 1e-6 && rel <= 0.1))
			return mkd_reply_error(r, 400, "bad_request",
			                       "tolerance must be a number 1e-6 .. 0.1 (of the diagonal)");
	}
	mkd_model *m = mkd_registry_find_model(r->d, r->id);
	if (!m)
		return mkd_reply_error(r, 404, "not_found", "no model '%s'", r->id);
	meshik_error err = {0, ""};
	enum MHD_Result rv;
	mmsg_buf b = {0};
	if (mkd_model_ensure(r->d, m, &err)) {
		unsigned st;
		const char *code;
		mkd_status_of_meshik(err.code, &st, &code);
		rv = mkd_reply_error(r, st, code, "%s", err.message);
	} else if (cached_mirror_json(m, rel, &b)) {
		mmsg_buf_free(&b);
		rv = mkd_reply_error(r, 503, "too_many", "out of memory");
	} else {
		rv = mkd_reply_bytes(r, 200, "application/json", b.data, b.len);
	}
	mkd_model_release(m);
	return rv;
}
