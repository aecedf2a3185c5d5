/* request.c - what the endpoints read of a request: headers, query
 * arguments, the bearer token, the content type, Accept. */
#include <ctype.h>
#include <string.h>
#include <strings.h>

#include "endpoints.h"

const char *mkd_req_header(mkd_request *r, const char *name)
{
	return MHD_lookup_connection_value(r->conn, MHD_HEADER_KIND, name);
}

const char *mkd_req_arg(mkd_request *r, const char *name)
{
	return MHD_lookup_connection_value(r->conn, MHD_GET_ARGUMENT_KIND, name);
}

int mkd_req_uint_arg(mkd_request *r, const char *name, uint64_t def, uint64_t lo, uint64_t hi,
                     uint64_t *out)
{
	const char *v = mkd_req_arg(r, name);
	*out = def;
	if (!v)
		return 0;
	uint64_t x = 0;
	if (!*v || strlen(v) > 19)
		return -1;
	for (const char *p = v; *p; p++) {
		if (*p < '0' || *p > '9')
			return -1;
		x = 10 * x + (uint64_t)(*p - '0');
	}
	if (x < lo || x > hi)
		return -1;
	*out = x;
	return 0;
}

const char *mkd_req_token(mkd_request *r)
{
	const char *auth = mkd_req_header(r, "Authorization");
	if (auth) {
		while (*auth == ' ')
			auth++;
		if (!strncasecmp(auth, "Bearer ", 7)) {
			auth += 7;
			while (*auth == ' ')
				auth++;
			return auth;
		}
	}
	return mkd_req_arg(r, "token");
}

const char *mkd_req_content_type(mkd_request *r, char *buf, size_t size)
{
	const char *ct = mkd_req_header(r, "Content-Type");
	buf[0] = 0;
	if (!ct)
		return buf;
	size_t n = 0;
	while (*ct == ' ')
		ct++;
	while (ct[n] && ct[n] != ';' && ct[n] != ' ' && n + 1 < size) {
		buf[n] = (char)tolower((unsigned char)ct[n]);
		n++;
	}
	buf[n] = 0;
	return buf;
}

/* Accept: a comma-separated list of media ranges; we only care whether
 * `type` is named (we never do q-value negotiation beyond q=0). */
int mkd_req_accepts(mkd_request *r, const char *type)
{
	const char *acc = mkd_req_header(r, "Accept");
	if (!acc)
		return 0;
	size_t tl = strlen(type);
	const char *p = acc;
	while (*p) {
		while (*p == ' ' || *p == ',')
			p++;
		const char *start = p;
		while (*p && *p != ',' && *p != ';' && *p != ' ')
			p++;
		size_t len = (size_t)(p - start);
		int match = len == tl && !strncasecmp(start, type, tl);
		/* parameters up to the next comma */
		int q0 = 0;
		while (*p && *p != ',') {
			if (!strncmp(p, "q=0", 3) && (p[3] == 0 || p[3] == ',' || p[3] == ' ' ||
			                              (p[3] == '.' && strspn(p + 4, "0") > 0 &&
			                               (p[4 + strspn(p + 4, "0")] == 0 ||
			                                p[4 + strspn(p + 4, "0")] == ','))))
				q0 = 1;
			p++;
		}
		if (match && !q0)
			return 1;
	}
	return 0;
}
