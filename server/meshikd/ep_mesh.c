/*
 * ep_mesh.c - GET /v1/sessions/{id}/mesh: the current pose, in the three
 * formats of PROTOCOL.md (mkd_reply_pose, reply.c).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "endpoints.h"
#include "mmsg.h"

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
