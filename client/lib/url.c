/*
 * url.c - the server URL: "http[s]://HOST[:PORT][/PREFIX]".
 *
 * Only what a client of meshikd needs: http or https, a host name or an
 * IPv4/IPv6 literal, a port, an optional path prefix. No userinfo, query
 * or fragment (they are rejected rather than silently ignored). The parts
 * are kept apart because the stream writes its own upgrade request (Host,
 * path); libcurl gets the URL rebuilt from them (mkc_url_full).
 */
#include "mkc_internal.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

int mkc_url_parse(const char *url, mkc_url *out, mkc_error *err)
{
	memset(out, 0, sizeof *out);
	if (!url)
		return mkc_fail(err, MKC_EINVAL, "no URL");
	if (!strncasecmp(url, "https://", 8))
		out->tls = 1;
	else if (strncasecmp(url, "http://", 7))
		return mkc_fail(err, MKC_EINVAL, "URL %.100s: must start with http:// or https://", url);
	const char *p = url + (out->tls ? 8 : 7), *host, *host_end, *port = NULL, *port_end = NULL;
	if (*p == '[') {
		host = p + 1;
		host_end = strchr(host, ']');
		if (!host_end)
			return mkc_fail(err, MKC_EINVAL, "URL %.100s: unterminated [IPv6] host", url);
		p = host_end + 1;
	} else {
		host = p;
		while (*p && *p != ':' && *p != '/' && *p != '?' && *p != '#' && *p != '@')
			p++;
		host_end = p;
	}
	if (*p == '@')
		return mkc_fail(err, MKC_EINVAL, "URL %.100s: user info is not supported", url);
	if (host_end == host)
		return mkc_fail(err, MKC_EINVAL, "URL %.100s: no host", url);
	if ((size_t)(host_end - host) >= sizeof out->host)
		return mkc_fail(err, MKC_EINVAL, "URL: host name too long");
	if (*p == ':') {
		port = ++p;
		while (*p >= '0' && *p <= '9')
			p++;
		port_end = p;
		if (port_end == port || port_end - port > 5 || (*p && *p != '/'))
			return mkc_fail(err, MKC_EINVAL, "URL %.100s: bad port", url);
	}
	if (*p && *p != '/')
		return mkc_fail(err, MKC_EINVAL, "URL %.100s: unexpected '%c'", url, *p);
	if (strpbrk(p, "?#"))
		return mkc_fail(err, MKC_EINVAL, "URL %.100s: query and fragment are not supported", url);
	for (const char *q = host; q < host_end; q++)
		if ((unsigned char)*q <= ' ' || *q == '/' || *q == '\\')
			return mkc_fail(err, MKC_EINVAL, "URL %.100s: bad character in host", url);
	for (const char *q = p; *q; q++)
		if ((unsigned char)*q <= ' ' || (unsigned char)*q >= 0x7f)
			return mkc_fail(err, MKC_EINVAL, "URL %.100s: bad character in path", url);
	memcpy(out->host, host, (size_t)(host_end - host));
	if (port) {
		long v = strtol(port, NULL, 10);
		if (v < 1 || v > 65535)
			return mkc_fail(err, MKC_EINVAL, "URL %.100s: port out of range", url);
		snprintf(out->port, sizeof out->port, "%ld", v);
	} else {
		strcpy(out->port, out->tls ? "443" : "80");
	}
	size_t plen = strlen(p);
	while (plen > 0 && p[plen - 1] == '/')
		plen--;
	if (plen >= sizeof out->prefix)
		return mkc_fail(err, MKC_EINVAL, "URL: path prefix too long");
	memcpy(out->prefix, p, plen);
	out->prefix[plen] = '\0';
	int ipv6 = strchr(out->host, ':') != NULL;
	snprintf(out->hostport, sizeof out->hostport, ipv6 ? "[%s]:%s" : "%s:%s", out->host, out->port);
	return MKC_OK;
}

int mkc_url_full(const mkc_url *u, const char *path, char *out, size_t size, mkc_error *err)
{
	int n = snprintf(out, size, "%s://%s%s%s", u->tls ? "https" : "http", u->hostport, u->prefix, path);
	if (n < 0 || (size_t)n >= size)
		return mkc_fail(err, MKC_EINVAL, "URL of %s too long", path);
	return MKC_OK;
}

int mkc_url_escape(const char *s, char *out, size_t size)
{
	static const char hex[] = "0123456789ABCDEF";
	size_t o = 0;
	for (; *s; s++) {
		unsigned char ch = (unsigned char)*s;
		int plain = (ch >= 'A' && ch <= 'Z') || (ch >= 'a' && ch <= 'z') ||
		            (ch >= '0' && ch <= '9') || ch == '-' || ch == '_' || ch == '.' || ch == '~';
		if (o + (plain ? 1 : 3) >= size)
			return MKC_EINVAL;
		if (plain) {
			out[o++] = (char)ch;
		} else {
			out[o++] = '%';
			out[o++] = hex[ch >> 4];
			out[o++] = hex[ch & 15];
		}
	}
	if (o >= size)
		return MKC_EINVAL;
	out[o] = '\0';
	return MKC_OK;
}
