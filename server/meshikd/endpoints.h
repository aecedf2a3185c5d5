/*
 * endpoints.h - the endpoints layer: requests and replies (request.c,
 * reply.c), one file per endpoint (ep_*.c, ws.c) and the route table
 * (routes.c) that http.c dispatches through. Calls util .. registry.
 */
#ifndef MESHIKD_ENDPOINTS_H
#define MESHIKD_ENDPOINTS_H

#include <microhttpd.h>

#include "registry.h"

typedef struct mkd_request mkd_request;

/* Queues a JSON answer (takes the string, malloc'd). */
enum MHD_Result mkd_reply_json(mkd_request *r, unsigned status, char *json);
/* Queues a JSON answer from a cJSON tree (deletes it). */
struct cJSON;
enum MHD_Result mkd_reply_cjson(mkd_request *r, unsigned status, struct cJSON *obj);
/* Queues the error body {"error":{"code":code,"message":...}}. */
enum MHD_Result mkd_reply_error(mkd_request *r, unsigned status, const char *code,
                                const char *fmt, ...) MKD_PRINTF(4, 5);
/* Queues a binary answer (takes the malloc'd buffer). */
enum MHD_Result mkd_reply_bytes(mkd_request *r, unsigned status, const char *content_type,
                                void *data, size_t len);
/* Queues a file (takes the descriptor; closed by libmicrohttpd). */
enum MHD_Result mkd_reply_fd(mkd_request *r, unsigned status, const char *content_type, int fd,
                             size_t size);
/* Queues 204. */
enum MHD_Result mkd_reply_empty(mkd_request *r, unsigned status);
/* Adds a header to the next answer of r (up to 8; copied). */
void mkd_reply_header(mkd_request *r, const char *name, const char *value);
/* JSON text of the standard error body (malloc'd). */
char *mkd_error_body(const char *code, const char *message);
/* Adds the headers every answer carries (X-Meshik-Replica, the CORS
 * headers of an allowed Origin) to a response built elsewhere (the 101 of
 * a WebSocket upgrade); reply.c's own answers get them already. */
void mkd_reply_common_headers(mkd_request *r, struct MHD_Response *resp);

struct mkd_request {
	mkd_daemon *d;
	struct MHD_Connection *conn;
	const char *method;
	const char *url;          /* path without the query */
	const struct mkd_route *route; /* its line of the route table (routes.c) */
	int family;               /* its request counters (mkd_route_family) */
	char *body;               /* accumulated upload, NUL-terminated */
	size_t body_len, body_cap;
	int too_large;
	int answered;
	unsigned status;
	size_t bytes_out;
	double t0;
	char extra_names[8][64];
	char extra_values[8][2048];
	int extra_count;
	int cache_ok;             /* static files: no "Cache-Control: no-store" */
	const char *cors_origin;  /* an allowed Origin to echo in the CORS headers, or NULL */
	/* Route parameters. */
	char id[64];              /* {id} of /v1/models/{id} or /v1/sessions/{id} */
	char sub[32];             /* {n} of /v1/sessions/{id}/poses/{n} */
};

/* Request helpers. */
const char *mkd_req_header(mkd_request *r, const char *name);
const char *mkd_req_arg(mkd_request *r, const char *name);
/* ?name= as a decimal integer in lo..hi (def when absent): 0, or -1 when
 * malformed or out of range. */
int mkd_req_uint_arg(mkd_request *r, const char *name, uint64_t def, uint64_t lo, uint64_t hi,
                     uint64_t *out);
/* A JSON number that is an integer in 0..max: 0 (into *out), or -1. */
int mkd_json_uint(const struct cJSON *item, uint64_t max, uint64_t *out);
/* Bearer token from Authorization or ?token=. */
const char *mkd_req_token(mkd_request *r);
/* 1 if the Accept header accepts `type` more specifically than JSON. */
int mkd_req_accepts(mkd_request *r, const char *type);
/* Content-Type without parameters, lowercased into buf; "" if absent. */
const char *mkd_req_content_type(mkd_request *r, char *buf, size_t size);

/* Answers a pose (PUT handles, GET mesh) as JSON, float32 or Draco per
 * Accept; with_solve adds the solve fields (seq, iterations, ...). */
enum MHD_Result mkd_reply_pose(mkd_request *r, const mkd_model *m, const mkd_result *res,
                               int with_solve);
/* 1 if the Accept header admits one of the pose formats (checked before
 * a solve, so that a 406 never changes the session). */
int mkd_req_pose_acceptable(mkd_request *r);

/* Common session lookup for session endpoints: finds r->id (loading it
 * from the store if need be), checks that the token's role is at least the
 * route's (r->route->role, MKD_ROLE_*: 401 without a valid token, 403
 * below the role), and makes a restored session ready. On failure queues
 * the error and returns NULL (*rv holds the MHD result). Returns a
 * retained session; *role (may be NULL) gets the token's role. */
mkd_session *mkd_ep_session(mkd_request *r, int *role, enum MHD_Result *rv);
#define MKD_AUTH_NO_READY 0x100 /* or'ed into a route's role: do not make it ready (DELETE) */

/* ws.c: WebSocket connections after the upgrade (mkd_ep_ws). */
void mkd_ws_init(mkd_daemon *d);
/* Closes every WebSocket with 1001 and waits (bounded) for them to end. */
void mkd_ws_shutdown(mkd_daemon *d, int wait_ms);

/* One line of the route table (routes.c): the method ("*": the endpoint
 * checks it and answers 405 itself), the path pattern ("{id}": a model or
 * session id into r->id, "{n}": into r->sub; "/" then "*" matches any rest; a
 * NULL handler answers 404), the metrics family (the endpoint label of
 * meshikd_requests_total), the handler, the role a session endpoint's token
 * needs (mkd_ep_session; a method of its own line when it differs) and the
 * MKD_ROUTE_* rules. */
enum {
	MKD_ROUTE_KEY = 1,         /* needs the server's API key (--api-key-file) */
	MKD_ROUTE_UNLIMITED = 2,   /* not counted by --rate-limit (probes) */
	MKD_ROUTE_SAME_ORIGIN = 4  /* a browser's Origin must be ours or listed (WebSocket) */
};
typedef struct mkd_route {
	const char *method;
	const char *pattern;
	const char *family;
	enum MHD_Result (*handler)(mkd_request *r);
	int role;                /* MKD_ROLE_* (| MKD_AUTH_NO_READY) a session token needs; -1: none */
	int rules;               /* MKD_ROUTE_* */
} mkd_route;
/* The route of r's method and path (fills r->id, r->sub); the last line
 * (static files) when no other matches. */
const mkd_route *mkd_route_find(mkd_request *r);
/* The counter index of a route's family: its first line's (< MKD_ROUTES_MAX). */
int mkd_route_family(const mkd_route *route);

#endif /* MESHIKD_ENDPOINTS_H */
