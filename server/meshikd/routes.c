/*
 * routes.c - the route table: every endpoint on one line (method, path
 * pattern, metrics family, handler, session role, rules). A new endpoint is
 * one file (ep_<name>.c with its handler) plus one line here: the line also
 * declares the handler. http.c applies the rules; the handler, after its
 * own method and argument checks, asks for the session with the line's role
 * (mkd_ep_session). First match wins.
 */
#include <ctype.h>
#include <string.h>

#include "endpoints.h"

enum { KEY = MKD_ROUTE_KEY, FREE = MKD_ROUTE_UNLIMITED, ORIGIN = MKD_ROUTE_SAME_ORIGIN };
enum { NONE = -1, VIEWER = MKD_ROLE_VIEWER, EDITOR = MKD_ROLE_EDITOR,
       OWNER_AS_IS = MKD_ROLE_OWNER | MKD_AUTH_NO_READY }; /* the session token's role */

/*        method    path pattern                    family          handler            role    rules */
#define MKD_ROUTES(X) \
	X("*",      "/healthz",                    "healthz",      mkd_ep_healthz,    NONE,   FREE) \
	X("*",      "/metrics",                    "metrics",      mkd_ep_metrics,    NONE,   FREE) \
	X("POST",   "/v1/models",                  "models",       mkd_ep_models,     NONE,   KEY) \
	X("*",      "/v1/models",                  "models",       mkd_ep_models,     NONE,   0) \
	X("DELETE", "/v1/models/{id}",             "model",        mkd_ep_models,     NONE,   KEY) \
	X("*",      "/v1/models/{id}",             "model",        mkd_ep_models,     NONE,   0) \
	X("*",      "/v1/models/{id}/mesh",        "model_mesh",   mkd_ep_model_mesh, NONE,   0) \
	X("*",      "/v1/models/{id}/mirror",      "model_mirror", mkd_ep_mirror,     NONE,   0) \
	X("*",      "/v1/sessions",                "sessions",     mkd_ep_sessions,   NONE,   0) \
	X("GET",    "/v1/sessions/{id}",           "session",      mkd_ep_sessions,   VIEWER, 0) \
	X("DELETE", "/v1/sessions/{id}",           "session",      mkd_ep_sessions,   OWNER_AS_IS, 0) \
	X("*",      "/v1/sessions/{id}",           "session",      mkd_ep_sessions,   NONE,   0) \
	X("*",      "/v1/sessions/{id}/handles",   "handles",      mkd_ep_handles,    EDITOR, 0) \
	X("*",      "/v1/sessions/{id}/mesh",      "session_mesh", mkd_ep_mesh,       VIEWER, 0) \
	X("*",      "/v1/sessions/{id}/ws",        "ws",           mkd_ep_ws,         VIEWER, ORIGIN) \
	X("*",      "/v1/sessions/{id}/history",   "history",      mkd_ep_history,    VIEWER, 0) \
	X("*",      "/v1/sessions/{id}/poses/{n}", "pose",         mkd_ep_pose,       VIEWER, 0) \
	X("*",      "/v1/sessions/{id}/restore",   "restore",      mkd_ep_restore,    EDITOR, 0) \
	X("*",      "/v1/sessions/{id}/notes",     "notes",        mkd_ep_notes,      VIEWER, 0) \
	X("*",      "/v1/sessions/{id}/export.glb", "export",      mkd_ep_export,     VIEWER, 0) \
	X("*",      "/v1/*",                       "other",        mkd_ep_not_found,  NONE,   0) \
	X("*",      "*",                           "static",       mkd_ep_static,     NONE,   0)

#define MKD_ROUTE_DECLARE(m_, p_, f_, handler, r_, x_) enum MHD_Result handler(mkd_request *r);
#define MKD_ROUTE_LINE(m_, p_, f_, handler, r_, x_) {m_, p_, f_, handler, r_, x_},
MKD_ROUTES(MKD_ROUTE_DECLARE)
static const mkd_route routes[] = {MKD_ROUTES(MKD_ROUTE_LINE)};
_Static_assert(sizeof routes / sizeof *routes <= MKD_ROUTES_MAX, "MKD_ROUTES_MAX counters");

enum MHD_Result mkd_ep_not_found(mkd_request *r)
{
	return mkd_reply_error(r, 404, "not_found", "no such path: %s", r->url);
}

/* An id of the path: letters, digits, '-', '_'. */
static int valid_id(const char *s, size_t n)
{
	if (!n || n >= 64)
		return 0;
	for (size_t i = 0; i < n; i++)
		if (!isalnum((unsigned char)s[i]) && s[i] != '-' && s[i] != '_')
			return 0;
	return 1;
}

/* Matches path against pattern segment by segment (one trailing '/' of a
 * /v1 path ignored; a last segment "*" matches any rest); fills r->id
 * and r->sub. */
static int match(const char *pattern, const char *path, mkd_request *r)
{
	if (!strcmp(pattern, "*"))
		return 1;
	size_t pl = strlen(path);
	if (pl > 1 && path[pl - 1] == '/' && !strncmp(pattern, "/v1", 3))
		pl--;
	const char *p = pattern, *u = path, *end = path + pl;
	while (*p) {
		if (!strcmp(p, "/*"))
			return 1;
		if (*p != '/' || u >= end || *u != '/')
			return 0;
		p++, u++;
		size_t ps = strcspn(p, "/"), us = 0;
		while (u + us < end && u[us] != '/')
			us++;
		if (!strncmp(p, "{id}", ps) && ps == 4) {
			if (!valid_id(u, us))
				return 0;
			memcpy(r->id, u, us);
			r->id[us] = 0;
		} else if (!strncmp(p, "{n}", ps) && ps == 3) {
			if (us >= sizeof r->sub)
				return 0;
			memcpy(r->sub, u, us);
			r->sub[us] = 0;
		} else if (ps != us || strncmp(p, u, us)) {
			return 0;
		}
		p += ps, u += us;
	}
	return u == end;
}

const mkd_route *mkd_route_find(mkd_request *r)
{
	size_t n = sizeof routes / sizeof *routes;
	for (size_t i = 0; i < n; i++)
		if ((!strcmp(routes[i].method, "*") || !strcmp(routes[i].method, r->method)) &&
		    match(routes[i].pattern, r->url, r))
			return &routes[i];
	return &routes[n - 1];
}

int mkd_route_family(const mkd_route *route)
{
	int i = 0;
	while (strcmp(routes[i].family, route->family))
		i++;
	return i;
}
