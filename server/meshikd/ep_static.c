/*
 * ep_static.c - the browser front-end: GET / (index.html) and GET
 * /web/<file> from --web-root (default <dir of the binary>/web).
 */
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

#include "endpoints.h"

static const char *content_type_of(const char *path)
{
	const char *dot = strrchr(path, '.');
	if (!dot)
		return "application/octet-stream";
	static const char *const map[][2] = {
	    {".html", "text/html; charset=utf-8"}, {".js", "text/javascript; charset=utf-8"},
	    {".mjs", "text/javascript; charset=utf-8"}, {".css", "text/css; charset=utf-8"},
	    {".json", "application/json"}, {".png", "image/png"}, {".svg", "image/svg+xml"},
	    {".ico", "image/x-icon"}, {".wasm", "application/wasm"}, {".obj", "text/plain"},
	    {".txt", "text/plain; charset=utf-8"}, {".map", "application/json"},
	    {".drc", "application/x-draco"}};
	for (size_t i = 0; i < sizeof map / sizeof map[0]; i++)
		if (!strcasecmp(dot, map[i][0]))
			return map[i][1];
	return "application/octet-stream";
}

static int safe_path(const char *p)
{
	if (strlen(p) > 512)
		return 0;
	if (strstr(p, ".."))
		return 0;
	for (const char *c = p; *c; c++) {
		int ok = (*c >= 'a' && *c <= 'z') || (*c >= 'A' && *c <= 'Z') || (*c >= '0' && *c <= '9') ||
		         *c == '.' || *c == '_' || *c == '-' || *c == '/';
		if (!ok)
			return 0;
		if (*c == '.' && (c == p || c[-1] == '/'))
			return 0;
	}
	return 1;
}

enum MHD_Result mkd_ep_static(mkd_request *r)
{
	if (strcmp(r->method, "GET") && strcmp(r->method, "HEAD"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s %s: use GET", r->method, r->url);
	const char *rel;
	if (!strcmp(r->url, "/") || !strcmp(r->url, "/index.html") || !strcmp(r->url, "/web") ||
	    !strcmp(r->url, "/web/"))
		rel = "index.html";
	else if (!strncmp(r->url, "/web/", 5))
		rel = r->url + 5;
	else
		rel = r->url + 1; /* /app.js and the like, relative to the web root */
	if (!safe_path(rel))
		return mkd_reply_error(r, 404, "not_found", "no such path: %s", r->url);
	char path[2048];
	snprintf(path, sizeof path, "%s/%s", r->d->cfg.web_root, rel);
	int fd = open(path, O_RDONLY | O_CLOEXEC);
	struct stat st;
	if (fd >= 0 && fstat(fd, &st) == 0 && S_ISDIR(st.st_mode)) {
		close(fd);
		snprintf(path, sizeof path, "%s/%s/index.html", r->d->cfg.web_root, rel);
		fd = open(path, O_RDONLY | O_CLOEXEC);
	}
	if (fd < 0 || fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
		if (fd >= 0)
			close(fd);
		return mkd_reply_error(r, 404, "not_found", "no such file: %s", r->url);
	}
	r->cache_ok = 1;
	mkd_reply_header(r, "Cache-Control", "no-cache");
	return mkd_reply_fd(r, 200, content_type_of(path), fd, (size_t)st.st_size);
}
