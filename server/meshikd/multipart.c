/*
 * multipart.c - a multipart/form-data parser (RFC 7578 / RFC 2046) over a
 * whole body already in memory.
 */
#include <ctype.h>
#include <stdio.h>
#include <string.h>
#include <strings.h>

#include "util.h"

/* Extracts parameter `key` (e.g. boundary, name, filename) from a header
 * value like `form-data; name="x"; filename="a.obj"`. */
static int header_param(const char *v, size_t vlen, const char *key, char *out, size_t size)
{
	size_t klen = strlen(key);
	const char *end = v + vlen;
	const char *p = v;
	while (p < end) {
		const char *semi = memchr(p, ';', (size_t)(end - p));
		if (!semi)
			return -1;
		p = semi + 1;
		while (p < end && (*p == ' ' || *p == '\t'))
			p++;
		if ((size_t)(end - p) > klen && !strncasecmp(p, key, klen) && p[klen] == '=') {
			p += klen + 1;
			size_t n = 0;
			if (p < end && *p == '"') {
				p++;
				while (p < end && *p != '"') {
					if (*p == '\\' && p + 1 < end)
						p++;
					if (n + 1 < size)
						out[n++] = *p;
					p++;
				}
			} else {
				while (p < end && *p != ';' && *p != ' ' && *p != '\t' && *p != '\r') {
					if (n + 1 < size)
						out[n++] = *p;
					p++;
				}
			}
			out[n] = 0;
			return 0;
		}
	}
	return -1;
}

/* A part's headers, from p up to the blank line: Content-Disposition's name
 * and filename, Content-Type's media type. Returns where its data starts,
 * or NULL if the headers are not terminated. */
static const char *part_headers(const char *p, const char *end, mkd_part *part)
{
	for (;;) {
		const char *eol = memmem(p, (size_t)(end - p), "\r\n", 2);
		if (!eol || eol == p)
			return eol ? p + 2 : NULL;
		const char *colon = memchr(p, ':', (size_t)(eol - p));
		if (colon) {
			size_t nlen = (size_t)(colon - p), n = 0;
			const char *v = colon + 1;
			while (v < eol && (*v == ' ' || *v == '\t'))
				v++;
			size_t vlen = (size_t)(eol - v);
			if (nlen == 19 && !strncasecmp(p, "Content-Disposition", 19)) {
				header_param(v, vlen, "name", part->name, sizeof part->name);
				header_param(v, vlen, "filename", part->filename, sizeof part->filename);
			} else if (nlen == 12 && !strncasecmp(p, "Content-Type", 12)) {
				for (; n < vlen && v[n] != ';' && v[n] != ' ' && n + 1 < sizeof part->content_type; n++)
					part->content_type[n] = (char)tolower((unsigned char)v[n]);
				part->content_type[n] = 0;
			}
		}
		p = eol + 2;
	}
}

#define FAIL(...) return (snprintf(msg, msg_size, __VA_ARGS__), -1)

int mkd_multipart_parse(const char *content_type, const char *body, size_t len,
                        mkd_part *parts, int max_parts, char *msg, size_t msg_size)
{
	char boundary[80], delim[84], inner[88];
	if (!content_type ||
	    header_param(content_type, strlen(content_type), "boundary", boundary, sizeof boundary))
		FAIL("multipart/form-data without a boundary parameter");
	size_t blen = strlen(boundary);
	if (blen == 0 || blen > 70)
		FAIL("multipart boundary must have 1 to 70 characters");
	int dl = snprintf(delim, sizeof delim, "--%s", boundary);
	/* The first delimiter: at the start or after a preamble ending in CRLF. */
	const char *p = memmem(body, len, delim, (size_t)dl);
	if (!p || (p != body && (p - body < 2 || p[-1] != '\n')))
		FAIL("multipart body does not start with its boundary");
	const char *end = body + len;
	int il = snprintf(inner, sizeof inner, "\r\n--%s", boundary);
	int count = 0;
	p += dl;
	for (;;) {
		/* After a delimiter: "--" ends the body, else CRLF then a part. */
		if (end - p >= 2 && p[0] == '-' && p[1] == '-')
			return count;
		while (p < end && (*p == ' ' || *p == '\t'))
			p++;
		if (end - p < 2 || p[0] != '\r' || p[1] != '\n')
			FAIL("multipart: malformed boundary line");
		p += 2;
		if (count >= max_parts)
			FAIL("multipart: more than %d parts", max_parts);
		mkd_part *part = &parts[count];
		memset(part, 0, sizeof *part);
		if (!(p = part_headers(p, end, part)))
			FAIL("multipart: part %d headers are not terminated", count);
		const char *next = memmem(p, (size_t)(end - p), inner, (size_t)il);
		if (!next)
			FAIL("multipart: part %d is not terminated by the boundary", count);
		part->data = p;
		part->len = (size_t)(next - p);
		count++;
		p = next + il;
	}
}
#undef FAIL
