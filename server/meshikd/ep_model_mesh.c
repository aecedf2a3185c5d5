/*
 * ep_model_mesh.c - GET /v1/models/{id}/mesh: the reference mesh (positions
 * with 17 significant digits, triangles), as a viewer draws it.
 */
#include <stdio.h>
#include <string.h>

#include "endpoints.h"
#include "mmsg.h"

static enum MHD_Result model_mesh(mkd_request *r, mkd_model *m)
{
	meshik_error err = {0, ""};
	if (mkd_model_ensure(r->d, m, &err)) {
		unsigned st;
		const char *code;
		mkd_status_of_meshik(err.code, &st, &code);
		return mkd_reply_error(r, st, code, "%s", err.message);
	}
	mmsg_buf b = {0};
	mmsg_buf_append_lit(&b, "{\"id\":");
	mmsg_json_string(&b, m->id);
	mmsg_buf_append_lit(&b, ",\"positions\":");
	mmsg_json_doubles(&b, meshik_model_reference(m->model), 3 * m->vertex_count, MMSG_PREC_DOUBLE);
	mmsg_buf_append_lit(&b, ",\"triangles\":[");
	const uint32_t *t = meshik_model_triangles(m->model);
	char num[16];
	for (size_t i = 0; i < 3 * m->triangle_count; i++) {
		int n = snprintf(num, sizeof num, i ? ",%u" : "%u", t[i]);
		mmsg_buf_append(&b, num, (size_t)n);
	}
	mmsg_buf_append_lit(&b, "]}");
	if (b.failed) {
		mmsg_buf_free(&b);
		return mkd_reply_error(r, 503, "too_many", "out of memory");
	}
	return mkd_reply_bytes(r, 200, "application/json", b.data, b.len);
}

enum MHD_Result mkd_ep_model_mesh(mkd_request *r)
{
	mkd_model *m = mkd_registry_find_model(r->d, r->id);
	if (!m)
		return mkd_reply_error(r, 404, "not_found", "no model '%s'", r->id);
	enum MHD_Result rv = strcmp(r->method, "GET") ? mkd_reply_error(r, 405, "method_not_allowed",
	                                                                "%s %s: use GET", r->method, r->url)
	                                              : model_mesh(r, m);
	mkd_model_release(m);
	return rv;
}
