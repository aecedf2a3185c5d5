/*
 * ep_history.c - GET /v1/sessions/{id}/history?from=&limit=: the committed
 * poses, paged by pose number (viewer and up).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "endpoints.h"
#include "mmsg.h"

#define HISTORY_LIMIT_MAX 1000

enum MHD_Result mkd_ep_history(mkd_request *r)
{
	if (strcmp(r->method, "GET"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s %s: use GET", r->method, r->url);
	uint64_t from, limit;
	if (mkd_req_uint_arg(r, "from", 1, 0, UINT64_MAX >> 12, &from))
		return mkd_reply_error(r, 400, "bad_request", "from must be a pose number (0 .. 2^52)");
	if (mkd_req_uint_arg(r, "limit", 100, 1, HISTORY_LIMIT_MAX, &limit))
		return mkd_reply_error(r, 400, "bad_request", "limit must be an integer 1..%d",
		                       HISTORY_LIMIT_MAX);
	enum MHD_Result rv;
	mkd_session *s = mkd_ep_session(r, NULL, &rv);
	if (!s)
		return rv;
	uint64_t first, last, next;
	size_t count, keep;
	mkd_history_range(mkd_session_history(s), &first, &last, &count);
	const char *storage = mkd_history_storage(mkd_session_history(s), &keep);
	mmsg_buf b = {0};
	char num[256];
	int k = snprintf(num, sizeof num,
	                 "{\"session\":\"%s\",\"pose\":%llu,\"first\":%llu,\"last\":%llu,"
	                 "\"count\":%zu,\"storage\":\"%s\",\"poses\":",
	                 mkd_session_id(s), (unsigned long long)mkd_session_pose(s), (unsigned long long)first,
	                 (unsigned long long)last, count, storage);
	mmsg_buf_append(&b, num, (size_t)k);
	mkd_history_list_json(mkd_session_history(s), from, (size_t)limit, &b, &next);
	if (next)
		k = snprintf(num, sizeof num, ",\"next\":%llu}", (unsigned long long)next);
	else
		k = snprintf(num, sizeof num, ",\"next\":null}");
	mmsg_buf_append(&b, num, (size_t)k);
	mkd_session_release(s);
	if (b.failed) {
		mmsg_buf_free(&b);
		return mkd_reply_error(r, 503, "too_many", "out of memory");
	}
	return mkd_reply_bytes(r, 200, "application/json", b.data, b.len);
}
