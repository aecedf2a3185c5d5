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

/* The handles of a Draco body (a point cloud; ?seq= numbers it). On failure
 * *rv holds the answer and -1 is returned (as handles_json does). */
static int handles_draco(mkd_request *r, mkd_session *s, mkd_handle **h, size_t *n, uint64_t *seq,
                         enum MHD_Result *rv)
{
	char msg[300];
	int rc = mkd_handles_from_draco(mkd_session_model(s), r->body, r->body_len, h, n, msg, sizeof msg);
	if (rc) {
		*rv = mkd_reply_error(r, 422, rc == -3 ? "invalid_handles" : rc == -2 ? "limit_exceeded" : "invalid_mesh",
		                      "%s", msg);
		return -1;
	}
	const char *qs = mkd_req_arg(r, "seq");
	if (qs)
		*seq = strtoull(qs, NULL, 10);
	return 0;
}

/* The handles of a JSON body (mreq_parse_handles_body), owned by "http". */
static int handles_json(mkd_request *r, mkd_session *s, mkd_handle **h, size_t *n, uint64_t *seq,
                        enum MHD_Result *rv)
{
	mmsg_limits lim = {r->d->cfg.max_handles, (uint32_t)mkd_session_model(s)->vertex_count};
	mreq_handles_body body;
	mreq_error e;
	if (mreq_parse_handles_body(r->body, r->body_len, &lim, &body, &e)) {
		*rv = mkd_reply_error(r, (unsigned)e.status, e.code, "%s", e.message);
		return -1;
	}
	*seq = body.seq;
	mmsg_handles mh = body.handles; /* freed below through mh */
	*n = mh.count;
	*h = calloc(*n + 1, sizeof **h);
	for (size_t i = 0; *h && i < *n; i++) {
		(*h)[i].vertex = mh.vertices[i];
		memcpy((*h)[i].pos, mh.positions + 3 * i, sizeof (*h)[i].pos);
		snprintf((*h)[i].owner, sizeof (*h)[i].owner, "http");
	}
	mmsg_handles_free(&mh);
	if (!*h)
		*rv = mkd_reply_error(r, 503, "too_many", "out of memory");
	return *h ? 0 : -1;
}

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
	if (!strcmp(ct, "application/x-draco")) {
		if (handles_draco(r, s, &h, &n, &seq, &rv))
			goto done;
	} else if (!strcmp(ct, "application/json") || !ct[0] || !strcmp(ct, "application/x-www-form-urlencoded")) {
		if (handles_json(r, s, &h, &n, &seq, &rv))
			goto done;
	} else {
		rv = mkd_reply_error(r, 415, "unsupported_media_type",
		                     "Content-Type '%s': use application/json or application/x-draco", ct);
		goto done;
	}
	if (n == 0 || n > r->d->cfg.max_handles) {
		rv = n ? mkd_reply_error(r, 422, "limit_exceeded", "%zu handles is over the cap of %zu", n,
		                         r->d->cfg.max_handles)
		       : mkd_reply_error(r, 422, "invalid_handles", "the handle set is empty");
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
