/*
 * ep_export.c - GET /v1/sessions/{id}/export.glb?from=&to=&fps=&interpolation=
 * (viewer and up): poses from..to of the history as a binary glTF 2.0
 * animation (gltf.c): the reference mesh, one morph target per pose,
 * and an animation that holds each pose for one frame (interpolation=step,
 * the default) or blends between them (linear).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "endpoints.h"

#define EXPORT_MAX_BYTES ((size_t)256 << 20)

static enum MHD_Result export_range(mkd_request *r, mkd_session *s, uint64_t from, uint64_t to,
                                    double fps, int linear)
{
	size_t frames = (size_t)(to - from + 1), nv = mkd_session_model(s)->vertex_count;
	/* float32 at once: the doubles of 1000 poses would take twice the file */
	float **poses = calloc(frames, sizeof *poses);
	uint64_t *numbers = calloc(frames, sizeof *numbers);
	enum MHD_Result rv = MHD_NO;
	int failed = 0;
	char msg[300] = "";
	meshik_error err = {0, ""};
	if (!poses || !numbers) {
		rv = mkd_reply_error(r, 503, "too_many", "out of memory");
		failed = 1;
	}
	for (size_t f = 0; f < frames && !failed; f++) {
		double *w = NULL, *pos = NULL;
		const char *how;
		numbers[f] = from + f;
		int rc = mkd_history_positions(mkd_session_history(s), from + f, &pos, &w, &how, msg, sizeof msg);
		if (rc == 0 && !(poses[f] = malloc(12 * nv + 4)))
			rc = -3;
		for (size_t i = 0; rc == 0 && i < 3 * nv; i++)
			poses[f][i] = (float)pos[i];
		free(pos);
		free(w);
		if (rc) {
			failed = 1;
			rv = rc == -2 ? mkd_reply_error(r, 410, "gone", "pose %llu is no longer kept "
			                                "(--history-poses)", (unsigned long long)(from + f))
			     : rc == -1 ? mkd_reply_error(r, 404, "not_found", "pose %llu is not in the "
			                                  "history", (unsigned long long)(from + f))
			     : rc == -3 ? mkd_reply_error(r, 503, "too_many", "out of memory")
			                : mkd_reply_error(r, 500, "numeric", "%s", msg);
		}
	}
	if (!failed && mkd_model_ensure(r->d, mkd_session_model(s), &err)) {
		unsigned st;
		const char *code;
		mkd_status_of_meshik(err.code, &st, &code);
		rv = mkd_reply_error(r, st, code, "%s", err.message);
		failed = 1;
	}
	if (!failed) {
		size_t len;
		void *glb = mkd_gltf_animation(meshik_model_reference(mkd_session_model(s)->model), nv,
		                               meshik_model_triangles(mkd_session_model(s)->model),
		                               mkd_session_model(s)->triangle_count, (const float *const *)poses,
		                               numbers, frames, fps, linear, &len);
		if (!glb) {
			rv = mkd_reply_error(r, 503, "too_many", "out of memory");
		} else {
			char v[200];
			snprintf(v, sizeof v, "attachment; filename=\"%s-%llu-%llu.glb\"", mkd_session_id(s),
			         (unsigned long long)from, (unsigned long long)to);
			mkd_reply_header(r, "Content-Disposition", v);
			rv = mkd_reply_bytes(r, 200, "model/gltf-binary", glb, len);
		}
	}
	for (size_t f = 0; poses && f < frames; f++)
		free(poses[f]);
	free(poses);
	free(numbers);
	return rv;
}

enum MHD_Result mkd_ep_export(mkd_request *r)
{
	if (strcmp(r->method, "GET"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s %s: use GET", r->method, r->url);
	uint64_t from, to, fps;
	const char *interp = mkd_req_arg(r, "interpolation");
	int linear = interp && !strcmp(interp, "linear");
	if (interp && !linear && strcmp(interp, "step"))
		return mkd_reply_error(r, 400, "bad_request", "interpolation must be step or linear");
	if (mkd_req_uint_arg(r, "from", 0, 1, UINT64_MAX >> 12, &from) ||
	    mkd_req_uint_arg(r, "to", 0, 1, UINT64_MAX >> 12, &to))
		return mkd_reply_error(r, 400, "bad_request", "from and to must be pose numbers >= 1");
	if (mkd_req_uint_arg(r, "fps", 30, 1, 240, &fps))
		return mkd_reply_error(r, 400, "bad_request", "fps must be an integer 1..240");
	enum MHD_Result rv;
	mkd_session *s = mkd_ep_session(r, NULL, &rv);
	if (!s)
		return rv;
	uint64_t first, last;
	size_t count, nv = mkd_session_model(s)->vertex_count;
	mkd_history_range(mkd_session_history(s), &first, &last, &count);
	if (!from)
		from = first;
	if (!to)
		to = last;
	size_t cap = r->d->cfg.export_max_poses;
	if (!count)
		rv = mkd_reply_error(r, 404, "not_found", "session %s has no pose in its history", mkd_session_id(s));
	else if (from > to)
		rv = mkd_reply_error(r, 400, "bad_request", "from (%llu) is after to (%llu)",
		                     (unsigned long long)from, (unsigned long long)to);
	else if (to > last || from < first)
		rv = mkd_reply_error(r, 404, "not_found", "the history holds poses %llu..%llu",
		                     (unsigned long long)first, (unsigned long long)last);
	else if (to - from + 1 > cap)
		rv = mkd_reply_error(r, 422, "limit_exceeded", "%llu poses is over --export-max-poses "
		                     "(%zu)", (unsigned long long)(to - from + 1), cap);
	else if (mkd_gltf_size(nv, mkd_session_model(s)->triangle_count, (size_t)(to - from + 1)) > EXPORT_MAX_BYTES)
		rv = mkd_reply_error(r, 422, "limit_exceeded", "%llu poses of %zu vertices is over the "
		                     "256 MiB an export may take", (unsigned long long)(to - from + 1), nv);
	else
		rv = export_range(r, s, from, to, (double)fps, linear);
	mkd_session_release(s);
	return rv;
}
