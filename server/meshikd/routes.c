/*
 * routes.c - the route table: every endpoint on one line (method, path
 * pattern, metrics family, handler, session role, API key). A new endpoint
 * is one file (ep_<name>.c with its handler) plus one line here. http.c
 * applies the API-key rule; the handler, after its own method and argument
 * checks, asks for the session with the line's role (mkd_ep_session).
 * First match wins.
 */
#include <ctype.h>
#include <string.h>

#include "endpoints.h"

enum { KEY = 1 };     /* needs the server's API key (--api-key-file) */
enum { NONE = -1, VIEWER = MKD_ROLE_VIEWER, EDITOR = MKD_ROLE_EDITOR,
       OWNER_AS_IS = MKD_ROLE_OWNER | MKD_AUTH_NO_READY }; /* the session token's role */

static const mkd_route routes[] = {
	/* method   path pattern                    metrics family       handler          role    key */
	{"*",      "/healthz",                    MKD_EP_HEALTHZ,      mkd_ep_healthz,  NONE,   0},
	{"*",      "/metrics",                    MKD_EP_METRICS,      mkd_ep_metrics,  NONE,   0},
	{"POST",   "/v1/models",                  MKD_EP_MODELS,       mkd_ep_models,   NONE,   KEY},
	{"*",      "/v1/models",                  MKD_EP_MODELS,       mkd_ep_models,   NONE,   0},
	{"DELETE", "/v1/models/{id}",             MKD_EP_MODEL,        mkd_ep_models,   NONE,   KEY},
	{"*",      "/v1/models/{id}",             MKD_EP_MODEL,        mkd_ep_models,   NONE,   0},
	{"*",      "/v1/models/{id}/mesh",        MKD_EP_MODEL_MESH,   mkd_ep_model_mesh, NONE, 0},
	{"*",      "/v1/models/{id}/mirror",      MKD_EP_MODEL_MIRROR, mkd_ep_mirror,   NONE,   0},
	{"*",      "/v1/sessions",                MKD_EP_SESSIONS,     mkd_ep_sessions, NONE,   0},
	{"GET",    "/v1/sessions/{id}",           MKD_EP_SESSION,      mkd_ep_sessions, VIEWER, 0},
	{"DELETE", "/v1/sessions/{id}",           MKD_EP_SESSION,      mkd_ep_sessions, OWNER_AS_IS, 0},
	{"*",      "/v1/sessions/{id}",           MKD_EP_SESSION,      mkd_ep_sessions, NONE,   0},
	{"*",      "/v1/sessions/{id}/handles",   MKD_EP_HANDLES,      mkd_ep_handles,  EDITOR, 0},
	{"*",      "/v1/sessions/{id}/mesh",      MKD_EP_SESSION_MESH, mkd_ep_mesh,     VIEWER, 0},
	{"*",      "/v1/sessions/{id}/ws",        MKD_EP_WS,           mkd_ep_ws,       VIEWER, 0},
	{"*",      "/v1/sessions/{id}/history",   MKD_EP_HISTORY,      mkd_ep_history,  VIEWER, 0},
	{"*",      "/v1/sessions/{id}/poses/{n}", MKD_EP_POSE,         mkd_ep_pose,     VIEWER, 0},
	{"*",      "/v1/sessions/{id}/restore",   MKD_EP_RESTORE,      mkd_ep_restore,  EDITOR, 0},
	{"*",      "/v1/sessions/{id}/notes",     MKD_EP_NOTES,        mkd_ep_notes,    VIEWER, 0},
	{"*",      "/v1/sessions/{id}/export.glb", MKD_EP_EXPORT,      mkd_ep_export,   VIEWER, 0},
	{"*",      "/v1/*",                       MKD_EP_OTHER,        NULL,            NONE,   0}, /* 404 */
	{"*",      "*",                           MKD_EP_STATIC,       mkd_ep_static,   NONE,   0},
};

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
