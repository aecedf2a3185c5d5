/*
 * ep_notes.c - /v1/sessions/{id}/notes: review notes on poses (every
 * role, viewers included: reviewing is their job).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cjson/cJSON.h>

#include "endpoints.h"
#include "mmsg.h"
#include "mws.h"

#define NOTES_LIMIT_MAX 1000

static int utf8_ok(const char *s)
{
	return mws_utf8_valid((const uint8_t *)s, strlen(s));
}

static enum MHD_Result list_notes(mkd_request *r, mkd_session *s)
{
	uint64_t from, limit, next;
	size_t total;
	if (mkd_req_uint_arg(r, "from", 1, 0, UINT64_MAX >> 12, &from))
		return mkd_reply_error(r, 400, "bad_request", "from must be a note id (0 .. 2^52)");
	if (mkd_req_uint_arg(r, "limit", 100, 1, NOTES_LIMIT_MAX, &limit))
		return mkd_reply_error(r, 400, "bad_request", "limit must be an integer 1..%d",
		                       NOTES_LIMIT_MAX);
	mmsg_buf b = {0};
	mmsg_buf_append_lit(&b, "{\"notes\":");
	mkd_history_notes_json(mkd_session_history(s), from, (size_t)limit, &b, &total, &next);
	char num[96];
	int k = next ? snprintf(num, sizeof num, ",\"total\":%zu,\"next\":%llu}", total,
	                        (unsigned long long)next)
	             : snprintf(num, sizeof num, ",\"total\":%zu,\"next\":null}", total);
	mmsg_buf_append(&b, num, (size_t)k);
	if (b.failed) {
		mmsg_buf_free(&b);
		return mkd_reply_error(r, 503, "too_many", "out of memory");
	}
	return mkd_reply_bytes(r, 200, "application/json", b.data, b.len);
}

/* Checks the body into pose/vertex/text/author; NULL, or the error. */
static const char *check_note(mkd_request *r, mkd_session *s, const cJSON *o, uint64_t *pose,
                              long long *vertex, const char **text, const char **author,
                              unsigned *status, const char **code)
{
	const cJSON *jp = cJSON_GetObjectItemCaseSensitive(o, "pose");
	const cJSON *jv = cJSON_GetObjectItemCaseSensitive(o, "vertex");
	const cJSON *jt = cJSON_GetObjectItemCaseSensitive(o, "text");
	const cJSON *ja = cJSON_GetObjectItemCaseSensitive(o, "author");
	uint64_t v;
	*status = 400;
	*code = "bad_request";
	if (!cJSON_IsObject(o))
		return "the body must be a JSON object {\"pose\", \"vertex\", \"text\"}";
	if (mkd_json_uint(jp, UINT64_MAX >> 12, pose))
		return "\"pose\" must be a pose number";
	if (*pose > mkd_session_pose(s)) {
		*status = 422;
		*code = "invalid_note";
		return "\"pose\" is beyond the session's current pose";
	}
	*vertex = -1;
	if (jv && !cJSON_IsNull(jv)) {
		if (mkd_json_uint(jv, UINT32_MAX, &v))
			return "\"vertex\" must be a vertex index or null";
		if (v >= mkd_session_model(s)->vertex_count) {
			*status = 422;
			*code = "invalid_note";
			return "\"vertex\" is out of range";
		}
		*vertex = (long long)v;
	}
	if (!cJSON_IsString(jt))
		return "\"text\" must be a string";
	*text = jt->valuestring;
	*status = 422;
	*code = "invalid_note";
	if (!**text)
		return "\"text\" is empty";
	if (strlen(*text) > r->d->cfg.note_max_bytes) {
		*code = "limit_exceeded";
		return "\"text\" is over --note-max-bytes";
	}
	if (!utf8_ok(*text))
		return "\"text\" is not valid UTF-8";
	*author = mkd_role_name(MKD_ROLE_VIEWER);
	if (ja && !cJSON_IsNull(ja)) {
		if (!cJSON_IsString(ja) || strlen(ja->valuestring) > 63 || !utf8_ok(ja->valuestring)) {
			*status = 400;
			*code = "bad_request";
			return "\"author\" must be a string of at most 63 bytes of UTF-8";
		}
		*author = ja->valuestring;
	}
	return NULL;
}

static enum MHD_Result add_note(mkd_request *r, mkd_session *s, int role)
{
	char ct[128];
	mkd_req_content_type(r, ct, sizeof ct);
	if (ct[0] && strcmp(ct, "application/json"))
		return mkd_reply_error(r, 415, "unsupported_media_type",
		                       "Content-Type '%s': use application/json", ct);
	cJSON *o = cJSON_ParseWithLength(r->body ? r->body : "", r->body_len);
	if (!o)
		return mkd_reply_error(r, 400, "invalid_json", "the body is not JSON");
	uint64_t pose;
	long long vertex;
	const char *text = NULL, *author = NULL, *code;
	unsigned status;
	const char *bad = check_note(r, s, o, &pose, &vertex, &text, &author, &status, &code);
	enum MHD_Result rv;
	char msg[300];
	if (bad) {
		rv = mkd_reply_error(r, status, code, "%s", bad);
	} else {
		if (!cJSON_GetObjectItemCaseSensitive(o, "author") ||
		    cJSON_IsNull(cJSON_GetObjectItemCaseSensitive(o, "author")))
			author = mkd_role_name(role);
		mmsg_buf b = {0};
		int rc = mkd_session_add_note(s, pose, vertex, text, author, &b, msg, sizeof msg);
		if (rc == -2) {
			rv = mkd_reply_error(r, 422, "limit_exceeded", "%s", msg);
		} else if (rc) {
			atomic_fetch_add(&r->d->metrics.store_errors, 1);
			rv = mkd_reply_error(r, 503, "storage", "the note was not stored: %s", msg);
		} else if (b.failed) {
			rv = mkd_reply_error(r, 503, "too_many", "out of memory");
		} else {
			rv = mkd_reply_bytes(r, 201, "application/json", b.data, b.len);
			b.data = NULL;
		}
		mmsg_buf_free(&b);
	}
	cJSON_Delete(o);
	return rv;
}

enum MHD_Result mkd_ep_notes(mkd_request *r)
{
	int get = !strcmp(r->method, "GET");
	if (!get && strcmp(r->method, "POST"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s %s: use GET or POST", r->method,
		                       r->url);
	enum MHD_Result rv;
	int role;
	mkd_session *s = mkd_ep_session(r, &role, &rv);
	if (!s)
		return rv;
	rv = get ? list_notes(r, s) : add_note(r, s, role);
	mkd_session_release(s);
	return rv;
}
