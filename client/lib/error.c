/*
 * error.c - status names and the error helpers.
 *
 * Server errors keep three things: the HTTP status, the server's code and
 * its message (PROTOCOL.md "Errors"), and map to one mkc_status so that a
 * caller can switch on a small set of cases (wrong token, unknown session,
 * bad model, a role that may not do this...) without string compares.
 */
#include "mkc_internal.h"

#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include <cjson/cJSON.h>

const char *mkc_status_name(int code)
{
	switch (code) {
	case MKC_OK: return "ok";
	case MKC_EINVAL: return "invalid_argument";
	case MKC_ENOMEM: return "out_of_memory";
	case MKC_ECONNECT: return "connect";
	case MKC_ETIMEOUT: return "timeout";
	case MKC_ECLOSED: return "closed";
	case MKC_EPROTOCOL: return "protocol";
	case MKC_EHTTP: return "http";
	case MKC_EUNAUTHORIZED: return "unauthorized";
	case MKC_ENOTFOUND: return "not_found";
	case MKC_EBADMODEL: return "bad_model";
	case MKC_EBADHANDLES: return "bad_handles";
	case MKC_EIO: return "io";
	case MKC_ESIZE: return "size";
	case MKC_EUNAVAILABLE: return "unavailable";
	case MKC_ESTATE: return "state";
	case MKC_EFORBIDDEN: return "forbidden";
	case MKC_ETLS: return "tls";
	default: return "unknown";
	}
}

int mkc_fail(mkc_error *err, int code, const char *fmt, ...)
{
	if (err) {
		va_list ap;
		err->code = code;
		err->http_status = 0;
		err->server_code[0] = '\0';
		va_start(ap, fmt);
		vsnprintf(err->message, sizeof err->message, fmt, ap);
		va_end(ap);
	}
	return code;
}

int mkc_status_from_http(int st, const char *code)
{
	if (!code)
		code = "";
	if (st == 401 || !strcmp(code, "unauthorized"))
		return MKC_EUNAUTHORIZED;
	if (st == 403 || !strcmp(code, "forbidden"))
		return MKC_EFORBIDDEN;
	if (st == 404 || !strcmp(code, "not_found"))
		return MKC_ENOTFOUND;
	if (!strcmp(code, "invalid_handles"))
		return MKC_EBADHANDLES;
	if (!strcmp(code, "invalid_mesh") || !strcmp(code, "mismatch") ||
	    !strcmp(code, "vertex_order") || !strcmp(code, "limit_exceeded"))
		return MKC_EBADMODEL;
	if (st == 503)
		return MKC_EUNAVAILABLE;
	return MKC_EHTTP;
}

/* Copies src into dst (capacity n) keeping it on one line. */
static void copy_line(char *dst, size_t n, const char *src)
{
	size_t i = 0;
	for (; src && src[i] && i + 1 < n; i++)
		dst[i] = (src[i] == '\n' || src[i] == '\r') ? ' ' : src[i];
	dst[i] = '\0';
}

int mkc_fail_http(mkc_error *err, int st, const char *body, size_t len)
{
	char code[MKC_SERVER_CODE_MAX] = "", msg[MKC_MESSAGE_MAX] = "";
	cJSON *j = body ? cJSON_ParseWithLength(body, len) : NULL;
	const cJSON *e = cJSON_GetObjectItemCaseSensitive(j, "error");
	const cJSON *jc = cJSON_GetObjectItemCaseSensitive(e, "code");
	const cJSON *jm = cJSON_GetObjectItemCaseSensitive(e, "message");
	if (cJSON_IsString(jc))
		copy_line(code, sizeof code, jc->valuestring);
	if (cJSON_IsString(jm))
		copy_line(msg, sizeof msg, jm->valuestring);
	cJSON_Delete(j);
	int rc = mkc_status_from_http(st, code);
	if (err) {
		err->code = rc;
		err->http_status = st;
		memcpy(err->server_code, code, sizeof code);
		if (msg[0])
			snprintf(err->message, sizeof err->message, "%s", msg);
		else
			snprintf(err->message, sizeof err->message, "HTTP %d without an error body", st);
	}
	return rc;
}
