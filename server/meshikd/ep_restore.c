/*
 * ep_restore.c - POST /v1/sessions/{id}/restore {"pose": n} (editor and
 * up): pose n's handles become the current ones.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cjson/cJSON.h>

#include "endpoints.h"

enum MHD_Result mkd_ep_restore(mkd_request *r)
{
	if (strcmp(r->method, "POST"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s %s: use POST", r->method, r->url);
	enum MHD_Result rv;
	mkd_session *s = mkd_ep_session(r, NULL, &rv);
	if (!s)
		return rv;
	cJSON *o = cJSON_ParseWithLength(r->body ? r->body : "", r->body_len);
	uint64_t n = 0;
	mkd_hist_pose p;
	memset(&p, 0, sizeof p);
	if (!o) {
		rv = mkd_reply_error(r, 400, "invalid_json", "the body is not JSON: use {\"pose\": n}");
	} else if (!cJSON_IsObject(o) ||
	           mkd_json_uint(cJSON_GetObjectItemCaseSensitive(o, "pose"), UINT64_MAX >> 12, &n) ||
	           n == 0) {
		rv = mkd_reply_error(r, 400, "bad_request", "\"pose\" must be a pose number >= 1");
	} else if (!mkd_req_pose_acceptable(r)) {
		rv = mkd_reply_error(r, 406, "not_acceptable", "Accept '%s': use application/json, "
		                     "application/octet-stream or application/x-draco",
		                     mkd_req_header(r, "Accept"));
	} else {
		int rc = mkd_history_get(mkd_session_history(s), n, &p);
		if (rc == -2)
			rv = mkd_reply_error(r, 410, "gone", "pose %llu is no longer kept (--history-poses)",
			                     (unsigned long long)n);
		else if (rc == -3)
			rv = mkd_reply_error(r, 503, "too_many", "out of memory");
		else if (rc)
			rv = mkd_reply_error(r, 404, "not_found", "session %s has no pose %llu in its "
			                     "history", mkd_session_id(s), (unsigned long long)n);
		else if (p.handle_count == 0)
			rv = mkd_reply_error(r, 422, "invalid_handles", "pose %llu has no handles",
			                     (unsigned long long)n);
		else {
			for (size_t i = 0; i < p.handle_count; i++)
				snprintf(p.handles[i].owner, sizeof p.handles[i].owner, "http");
			mkd_result res;
			mkd_session_replace_and_wait(s, p.handles, p.handle_count, 0, &res);
			if (res.status != 200) {
				rv = mkd_reply_error(r, (unsigned)res.status, res.code, "%s", res.message);
			} else {
				char v[32];
				snprintf(v, sizeof v, "%llu", (unsigned long long)n);
				mkd_reply_header(r, "X-Meshik-Restored-From", v);
				rv = mkd_reply_pose(r, mkd_session_model(s), &res, 1);
			}
			mkd_result_free(&res);
		}
	}
	mkd_hist_pose_free(&p);
	cJSON_Delete(o);
	mkd_session_release(s);
	return rv;
}
