/*
 * mreq.h - the JSON bodies of the HTTP requests of PROTOCOL.md, decoded
 * into plain C structs:
 *   POST /v1/models              (application/json)  mreq_parse_model
 *   POST /v1/sessions                                mreq_parse_session
 *   PUT  /v1/sessions/{id}/handles (application/json) mreq_parse_handles_body
 *
 * These decoders are the only code that reads an untrusted HTTP body as
 * JSON; the daemon calls them and only then looks up models, sessions and
 * the solver. They know nothing of the daemon, libmicrohttpd or CHOLMOD:
 * input is a byte range, output is caller-visible arrays and numbers, so
 * they can be unit tested and fuzzed alone (tests/unit/test_proto_req.c,
 * tests/fuzz/fuzz_mreq.c).
 *
 * Errors are PROTOCOL.md error codes with their HTTP status and a one-line
 * message, exactly the ones the endpoints answered before the decoding
 * moved here (tests/integration/test_daemon_http.py checks them). The body
 * is parsed with cJSON_ParseWithLength, which (as before) needs no NUL
 * terminator and ignores bytes after the first complete JSON value.
 * No global state; every function is reentrant.
 */
#ifndef MREQ_H
#define MREQ_H

#include <stddef.h>
#include <stdint.h>

#include "mmsg.h"

#ifdef __cplusplus
extern "C" {
#endif

/* An error: code and status as in mmsg_error; the message buffer is as
 * large as the daemon's reply buffer, so no message is cut shorter than
 * the endpoint's own formatting would cut it. */
typedef struct mreq_error {
	const char *code;  /* "invalid_json", "bad_request", "invalid_mesh",
	                      "mismatch", "invalid_handles", "limit_exceeded",
	                      "too_many" (out of memory, 503), "internal" */
	int status;        /* 400, 400, 422, 422, 422, 422, 503, 500 */
	char message[512];
} mreq_error;

/* ------------------------------------------------------------------------ */
/* POST /v1/models, JSON body                                               */
/* ------------------------------------------------------------------------ */

/* Caps applied while decoding (the daemon's --max-* flags). A cap is taken
 * literally: 0 allows nothing; pass SIZE_MAX for no cap. */
typedef struct mreq_model_limits {
	size_t max_vertices;  /* per mesh (reference and every example) */
	size_t max_triangles; /* reference triangles */
	size_t max_examples;  /* entries of "examples" */
} mreq_model_limits;

/* A decoded model upload. Every array is owned by the struct (free with
 * mreq_model_free). */
typedef struct mreq_model {
	char *name;             /* "name" (NUL-terminated copy), or NULL when
	                           absent; not checked further (the daemon
	                           checks length and UTF-8 for every upload) */
	size_t vertex_count;    /* reference vertices, >= 1 */
	double *positions;      /* 3 * vertex_count, all finite */
	size_t triangle_count;  /* >= 1 */
	uint32_t *triangles;    /* 3 * triangle_count, every index < vertex_count
	                           (degenerate triangles are not checked here) */
	size_t example_count;   /* 0 when "examples" is absent or [] */
	double **examples;      /* example_count arrays of 3 * vertex_count
	                           finite doubles; NULL when example_count is 0 */
} mreq_model;

/*
 * Decodes {"name": s, "reference": {"positions": [x,y,z,...],
 * "triangles": [i,j,k,...]}, "examples": [{"positions": [...]}, ...]}
 * from body[0..len) (body may be NULL when len is 0). Unknown members are
 * ignored. Checks, in this order (the first failure is reported):
 *   invalid_json 400     not JSON;
 *   bad_request 400      not an object; "name" present and not a string;
 *                        "reference" not an object; "examples" present
 *                        and not an array;
 *   reference.positions  (see below);
 *   bad_request 400      reference.triangles not an array of a positive
 *                        multiple of 3 entries;
 *   limit_exceeded 422   more than max_triangles triangles;
 *   bad_request 400      a triangle entry not a non-negative integer;
 *   invalid_mesh 422     a triangle index >= the vertex count;
 *   limit_exceeded 422   more than max_examples examples;
 *   per example:         bad_request if not an object, then its
 *                        "positions" (see below), then mismatch 422 when
 *                        its vertex count differs from the reference's.
 * A positions array ("reference.positions", "examples[i].positions"):
 *   bad_request 400      not an array, or not a positive multiple of 3
 *                        entries, or an entry not a number;
 *   limit_exceeded 422   more than max_vertices vertices;
 *   invalid_mesh 422     an entry not finite (e.g. 1e999).
 * too_many 503 "out of memory" when an allocation fails.
 * Returns 0 and fills *out, or -1 and fills *err (err may be NULL) with
 * *out zeroed. lim must not be NULL.
 */
int mreq_parse_model(const char *body, size_t len, const mreq_model_limits *lim,
                     mreq_model *out, mreq_error *err);

/* Frees what mreq_parse_model allocated and zeroes *m. NULL is fine. */
void mreq_model_free(mreq_model *m);

/* ------------------------------------------------------------------------ */
/* POST /v1/sessions                                                        */
/* ------------------------------------------------------------------------ */

typedef enum mreq_mode {
	MREQ_MODE_NONLINEAR = 0, /* "nonlinear", the default */
	MREQ_MODE_LINEAR = 1,    /* "linear" */
	MREQ_MODE_REDUCED = 2    /* "reduced" */
} mreq_mode;

/* The largest "bones" a session may ask for (the solver's
 * MESHIK_REDUCED_MAX_BONES; the daemon checks the two agree). */
#define MREQ_MAX_BONES 128

typedef struct mreq_session {
	char *model;        /* "model", NUL-terminated copy, owned; never NULL
	                       after success. Not checked against any id
	                       format (an unknown id is the daemon's 404) */
	mreq_mode mode;     /* "mode", default MREQ_MODE_NONLINEAR */
	double soft_weight; /* "soft_weight", finite and >= 0; default 0 */
	int regions;        /* "regions", an integer 0..256 (0 or 1: the paper's
	                       one weight vector; >= 2 nonlinear mode only); default 0 */
	size_t bones;       /* "bones" (reduced mode only): 1 .. MREQ_MAX_BONES;
	                       0 when absent (the solver's default) */
} mreq_session;

/*
 * Decodes {"model": id, "mode": "nonlinear"|"linear"|"reduced",
 * "soft_weight": w, "regions": K, "bones": B}.
 * Errors, in this order:
 *   invalid_json 400   not JSON;
 *   bad_request 400    not an object, or "model" missing / not a string;
 *                      "mode" present and not one of the three names;
 *                      "soft_weight" present and not a finite number >= 0;
 *   invalid_regions 422  "regions" present and not an integer 0..256, or
 *                      >= 2 with a mode other than "nonlinear";
 *   invalid_bones 422  "bones" present and not an integer in
 *                      1 .. MREQ_MAX_BONES, or given with a mode other than
 *                      "reduced", or "soft_weight" > 0 with "reduced"
 *                      (its handles are hard constraints);
 *   too_many 503       out of memory.
 * Returns 0 and fills *out (free with mreq_session_free), or -1 and fills
 * *err (err may be NULL) with *out zeroed.
 */
int mreq_parse_session(const char *body, size_t len, mreq_session *out, mreq_error *err);

/* Frees out->model and zeroes *s. NULL is fine. */
void mreq_session_free(mreq_session *s);

/* ------------------------------------------------------------------------ */
/* PUT /v1/sessions/{id}/handles, JSON body                                 */
/* ------------------------------------------------------------------------ */

typedef struct mreq_handles_body {
	uint32_t seq;         /* "seq", 0 when absent */
	mmsg_handles handles; /* "handles" (mmsg_parse_handles rules); owned:
	                         free with mreq_handles_body_free */
} mreq_handles_body;

/*
 * Decodes {"seq": n, "handles": [{"vertex": i, "position": [x,y,z]}, ...]}.
 * Errors, in this order:
 *   invalid_json 400   not JSON;
 *   bad_request 400    not an object, or no "handles" member (a null
 *                      "handles" goes on to the handle list rules, which
 *                      refuse it as not an array);
 *   bad_request 400    "seq" present and not an integer 0..4294967295;
 *   then every error of mmsg_parse_handles with lim (bad_request,
 *   invalid_handles, limit_exceeded, internal 500 out of memory).
 * An empty handle list is valid here (the endpoint refuses it, for Draco
 * bodies too). lim may be NULL (no limits).
 * Returns 0 and fills *out, or -1 and fills *err (err may be NULL) with
 * *out zeroed.
 */
int mreq_parse_handles_body(const char *body, size_t len, const mmsg_limits *lim,
                            mreq_handles_body *out, mreq_error *err);

/* Frees the handle arrays and zeroes *b. NULL is fine. */
void mreq_handles_body_free(mreq_handles_body *b);

#ifdef __cplusplus
}
#endif

#endif
