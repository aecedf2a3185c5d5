/*
 * ep_handles.c - PUT /v1/sessions/{id}/handles: replace the handle set,
 * solve, answer the pose.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cjson/cJSON.h>

#include "endpoints.h"
#include "mmsg.h"
#include "mreq.h"

enum MHD_Result mkd_ep_handles(mkd_request *r)
{
	if (strcmp(r->method, "PUT") && strcmp(r->method, "POST"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s %s: use PUT", r->method, r->url);
	enum MHD_Result rv;
	mkd_session *s = mkd_ep_session(r, NULL, &rv);
	if (!s)
		return rv;
	if (!mkd_req_pose_acceptable(r)) {
		mkd_session_release(s);
		return mkd_reply_error(r, 406, "not_acceptable",
		                       "Accept '%s': use application/json, application/octet-stream or "
		                       "application/x-draco", mkd_req_header(r, "Accept"));
	}
	char ct[128];
	mkd_req_content_type(r, ct, sizeof ct);
	mkd_handle *h = NULL;
	size_t n = 0;
	uint64_t seq = 0;
	char msg[300];
	if (!strcmp(ct, "application/x-draco")) {
		int rc = mkd_handles_from_draco(mkd_session_model(s), r->body, r->body_len, &h, &n, msg, sizeof msg);
		if (rc) {
			rv = rc == -3 ? mkd_reply_error(r, 422, "invalid_handles", "%s", msg)
			     : rc == -2 ? mkd_reply_error(r, 422, "limit_exceeded", "%s", msg)
			                : mkd_reply_error(r, 422, "invalid_mesh", "%s", msg);
			goto done;
		}
		const char *qs = mkd_req_arg(r, "seq");
		if (qs)
			seq = strtoull(qs, NULL, 10);
	} else if (!strcmp(ct, "application/json") || !ct[0] ||
	           !strcmp(ct, "application/x-www-form-urlencoded")) {
		mmsg_limits lim = {r->d->cfg.max_handles, (uint32_t)mkd_session_model(s)->vertex_count};
		mreq_handles_body body;
		mreq_error e;
		if (mreq_parse_handles_body(r->body, r->body_len, &lim, &body, &e)) {
			rv = mkd_reply_error(r, (unsigned)e.status, e.code, "%s", e.message);
			goto done;
		}
		seq = body.seq;
		mmsg_handles mh = body.handles; /* freed below through mh */
		n = mh.count;
		h = calloc(n + 1, sizeof *h);
		if (!h) {
			mmsg_handles_free(&mh);
			rv = mkd_reply_error(r, 503, "too_many", "out of memory");
			goto done;
		}
		for (size_t i = 0; i < n; i++) {
			h[i].vertex = mh.vertices[i];
			memcpy(h[i].pos, mh.positions + 3 * i, sizeof h[i].pos);
			snprintf(h[i].owner, sizeof h[i].owner, "http");
		}
		mmsg_handles_free(&mh);
	} else {
		rv = mkd_reply_error(r, 415, "unsupported_media_type",
		                     "Content-Type '%s': use application/json or application/x-draco", ct);
		goto done;
	}
	if (n == 0) {
		rv = mkd_reply_error(r, 422, "invalid_handles", "the handle set is empty");
		goto done;
	}
	if (n > r->d->cfg.max_handles) {
		rv = mkd_reply_error(r, 422, "limit_exceeded", "%zu handles is over the cap of %zu", n,
		                     r->d->cfg.max_handles);
		goto done;
	}
	mkd_result res;
	mkd_session_replace_and_wait(s, h, n, seq, &res);
	if (res.status != 200)
		rv = mkd_reply_error(r, (unsigned)res.status, res.code, "%s", res.message);
	else
		rv = mkd_reply_pose(r, mkd_session_model(s), &res, 1);
	mkd_result_free(&res);
done:
	free(h);
	mkd_session_release(s);
	return rv;
}
