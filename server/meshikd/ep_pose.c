/*
 * ep_pose.c - GET /v1/sessions/{id}/poses/{n}: a past pose, in every
 * answer format of GET .../mesh (JSON, float32, Draco; mkd_reply_pose),
 * with the bytes it had when it was live (viewer and up).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "endpoints.h"

enum MHD_Result mkd_ep_pose(mkd_request *r)
{
	if (strcmp(r->method, "GET"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s %s: use GET", r->method, r->url);
	uint64_t n = 0;
	const char *p = r->sub;
	int ok = *p && strlen(p) <= 16;
	for (; ok && *p; p++)
		if (*p < '0' || *p > '9')
			ok = 0;
		else
			n = 10 * n + (uint64_t)(*p - '0');
	if (!ok || n == 0)
		return mkd_reply_error(r, 400, "bad_request",
		                       "poses/{n}: n must be a pose number 1 .. 10^16 (pose 0 is the "
		                       "reference: GET /v1/models/{id}/mesh)");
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
	mkd_result res;
	memset(&res, 0, sizeof res);
	const char *how = NULL;
	char msg[300] = "";
	int rc = mkd_history_positions(mkd_session_history(s), n, &res.positions, &res.weights, &how, msg, sizeof msg);
	size_t keep;
	if (rc == 0) {
		res.pose = n;
		res.status = 200;
		mkd_reply_header(r, "X-Meshik-Rebuilt", how);
		rv = mkd_reply_pose(r, mkd_session_model(s), &res, 0);
	} else if (rc == -2) {
		mkd_history_storage(mkd_session_history(s), &keep);
		rv = mkd_reply_error(r, 410, "gone", "pose %llu is no longer kept: without --data-dir "
		                     "only the last %zu poses are (--history-poses)",
		                     (unsigned long long)n, keep);
	} else if (rc == -1) {
		rv = mkd_reply_error(r, 404, "not_found", "session %s has no pose %llu in its history "
		                     "(its pose is %llu)", mkd_session_id(s), (unsigned long long)n,
		                     (unsigned long long)mkd_session_pose(s));
	} else if (rc == -3) {
		rv = mkd_reply_error(r, 503, "too_many", "out of memory");
	} else {
		rv = mkd_reply_error(r, 500, "numeric", "%s", msg);
	}
	mkd_result_free(&res);
	mkd_session_release(s);
	return rv;
}
