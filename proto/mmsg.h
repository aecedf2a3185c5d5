/*
 * mmsg.h - the JSON messages of PROTOCOL.md: parsing and validating what
 * clients send (handle lists, the WebSocket "update" and "replace"
 * messages), and building what the server sends (welcome / join / leave /
 * solved / error WebSocket messages and the HTTP error body).
 *
 * Parsing uses cJSON (pkg-config libcjson). Building writes JSON text
 * directly into a growable buffer (mmsg_buf) so that number formatting is
 * under our control:
 *   - handle positions, weights, residuals (MMSG_PREC_DOUBLE): the
 *     shortest of "%.15g", "%.16g", "%.17g" that reads back as the same
 *     double, so a client reads back bit-for-bit what it set and 0.1 is
 *     written "0.1";
 *   - pose positions meant for display (mmsg_json_doubles with
 *     MMSG_PREC_FLOAT): the shortest of "%.6g" .. "%.9g" that reads back as
 *     the same float32 (9 digits round-trip any float32);
 *   - timings (solve_ms): "%.3f".
 * Non-finite numbers are written as null (JSON has no NaN/Inf).
 * Strings are escaped by one helper (mmsg_json_string): quote, backslash and
 * control characters are escaped, invalid UTF-8 bytes become U+FFFD, so the
 * output is always valid JSON and valid UTF-8.
 *
 * Errors carry the PROTOCOL.md error code and HTTP status, so the daemon
 * can answer with them directly.
 * No global state; every function is reentrant.
 */
#ifndef MMSG_H
#define MMSG_H

#include <stddef.h>
#include <stdint.h>
#include <cjson/cJSON.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ------------------------------------------------------------------------ */
/* Errors                                                                   */
/* ------------------------------------------------------------------------ */

typedef struct mmsg_error {
	const char *code;  /* PROTOCOL.md code: "bad_request", "invalid_json",
	                      "invalid_handles", "limit_exceeded", "internal" */
	int status;        /* its HTTP status: 400, 400, 422, 422, 500 */
	char message[256]; /* one line, names the offending element, e.g.
	                      "handles[3]: vertex 9001 is out of range (model has 5000 vertices)" */
} mmsg_error;

/* ------------------------------------------------------------------------ */
/* Handle lists                                                             */
/* ------------------------------------------------------------------------ */

/* A parsed handle list. Arrays are owned by the struct (free with
 * mmsg_handles_free); both are NULL when count is 0. */
typedef struct mmsg_handles {
	size_t count;
	uint32_t *vertices; /* count entries, pairwise distinct */
	double *positions;  /* 3 * count, xyz interleaved, all finite */
} mmsg_handles;

typedef struct mmsg_limits {
	size_t max_handles;    /* more entries -> limit_exceeded; 0: no limit */
	uint32_t vertex_count; /* vertices must be < vertex_count (the model's
	                          size); 0: only 0 <= vertex <= 4294967295 */
} mmsg_limits;

/*
 * Parses and validates a handle list `[{"vertex": i, "position": [x,y,z]}, ...]`
 * (an already-parsed cJSON value, e.g. the "handles" member of a request
 * body). An empty array is valid (count 0). Other members of an entry
 * (such as "owner") are ignored. Errors (message names the entry index):
 *   bad_request 400:      not an array; an entry not an object; "vertex"
 *                         missing or not a number; "position" missing, not
 *                         an array of exactly 3 numbers;
 *   invalid_handles 422:  vertex negative, not an integer, > 4294967295 or
 *                         >= lim->vertex_count; a position component not
 *                         finite (e.g. 1e999); the same vertex twice;
 *   limit_exceeded 422:   more than lim->max_handles entries;
 *   internal 500:         out of memory.
 * lim may be NULL (no limits). Returns 0 and fills *out, or -1 and fills
 * *err (err may be NULL) with *out zeroed.
 */
int mmsg_parse_handles(const cJSON *array, const mmsg_limits *lim,
                       mmsg_handles *out, mmsg_error *err);

/* Frees the arrays and zeroes *h. NULL and zeroed structs are fine. */
void mmsg_handles_free(mmsg_handles *h);

/* ------------------------------------------------------------------------ */
/* WebSocket client -> server messages                                      */
/* ------------------------------------------------------------------------ */

typedef enum mmsg_client_type {
	MMSG_UPDATE = 1,  /* {"type":"update","seq":n,"set":[...],"remove":[i,...]} */
	MMSG_REPLACE = 2  /* {"type":"replace","seq":n,"handles":[...]} */
} mmsg_client_type;

typedef struct mmsg_client_msg {
	mmsg_client_type type;
	uint32_t seq;         /* 0 if absent */
	mmsg_handles set;     /* UPDATE: "set" (may be empty); REPLACE: "handles" */
	uint32_t *remove;     /* UPDATE: "remove" vertices, pairwise distinct;
	                         NULL if none. Owned by the struct. */
	size_t remove_count;
} mmsg_client_msg;

/*
 * Parses one text message of len bytes (need not be NUL-terminated).
 * Rules:
 *   - the text must be one JSON value, whitespace around it allowed,
 *     nothing else after it (invalid_json 400), and an object with a
 *     string "type" of "update" or "replace" (bad_request 400 otherwise);
 *   - "seq", if present, is an integer 0..4294967295 (bad_request);
 *   - update: "set" and "remove" are both optional (absent or null =
 *     empty); "set"
 *     is a handle list (mmsg_parse_handles rules, limits apply to it);
 *     "remove" an array of vertices (same integer/range rules as handle
 *     vertices, no duplicates, at most lim->max_handles); a vertex in both
 *     "set" and "remove" is invalid_handles;
 *   - replace: "handles" is required (bad_request if missing) and is a
 *     handle list.
 * Unknown members are ignored (forward compatibility).
 * Returns 0 and fills *out (free with mmsg_client_msg_free), or -1 and
 * fills *err; on error out->seq still holds the message's seq if it could
 * be read (else 0) so the error reply can carry it, and nothing else needs
 * freeing. lim may be NULL.
 */
int mmsg_parse_client(const char *text, size_t len, const mmsg_limits *lim,
                      mmsg_client_msg *out, mmsg_error *err);

/* Frees what mmsg_parse_client allocated and zeroes *m. NULL is fine. */
void mmsg_client_msg_free(mmsg_client_msg *m);

/* ------------------------------------------------------------------------ */
/* JSON output buffer and writers                                           */
/* ------------------------------------------------------------------------ */

/* A growable NUL-terminated text buffer. Zero-initialise it ({0}).
 * Writers never fail midway visibly: on out of memory they set `failed`,
 * later writes do nothing, and the mmsg_build_* functions return -1. */
typedef struct mmsg_buf {
	char *data;      /* NUL-terminated once anything was written; owned */
	size_t len;      /* bytes, excluding the NUL */
	size_t capacity;
	int failed;      /* 1 after an allocation failure */
} mmsg_buf;

/* Empties the buffer (keeps its memory, clears failed). */
void mmsg_buf_reset(mmsg_buf *b);
/* Frees the memory and zeroes *b. */
void mmsg_buf_free(mmsg_buf *b);

/* Appends raw text (no escaping). */
void mmsg_buf_append(mmsg_buf *b, const char *s, size_t n);
/* Appends a string literal, its length counted by the compiler. */
#define mmsg_buf_append_lit(b, lit) mmsg_buf_append((b), "" lit "", sizeof("" lit "") - 1)

/* Appends s (NUL-terminated; NULL writes null) as a JSON string literal
 * with quotes: escapes " \ and U+0000..U+001F (\n \r \t \b \f or \u00XX),
 * copies valid UTF-8 as is and replaces each invalid byte with U+FFFD. */
void mmsg_json_string(mmsg_buf *b, const char *s);

/* Precision arguments of mmsg_json_doubles. */
#define MMSG_PREC_FLOAT 9   /* shortest of %.6g..%.9g giving the same float32 */
#define MMSG_PREC_DOUBLE 17 /* shortest of %.15g..%.17g giving the same double */

/* Appends a JSON array of n numbers ("[]" if n == 0); non-finite values
 * become null. precision MMSG_PREC_DOUBLE or MMSG_PREC_FLOAT as above; any
 * other value 1..16 is used as "%.<precision>g" (e.g. 6 for compact
 * display values); out-of-range values mean MMSG_PREC_DOUBLE. */
void mmsg_json_doubles(mmsg_buf *b, const double *v, size_t n, int precision);

/* ------------------------------------------------------------------------ */
/* Server -> client messages and the HTTP error body                        */
/* ------------------------------------------------------------------------ */

/* A handle set to report: positions and vertices as in mmsg_handles, plus
 * optional owners (the client id that last set each handle). owners may be
 * NULL, and entries may be NULL: "owner" is then omitted. Written as
 * [{"vertex":i,"position":[x,y,z],"owner":"c3"},...], positions with
 * MMSG_PREC_DOUBLE. */
typedef struct mmsg_handle_list {
	size_t count;
	const uint32_t *vertices;
	const double *positions;
	const char *const *owners;
} mmsg_handle_list;

/* A connected client: {"id": "c3", "name": "alice"}. */
typedef struct mmsg_client_info {
	const char *id;
	const char *name; /* may be NULL: "name" is then "" */
} mmsg_client_info;

typedef struct mmsg_welcome {
	const char *client;  /* this connection's client id, e.g. "c3" */
	const char *session;
	const char *model;
	const char *mode;    /* "nonlinear" or "linear" */
	uint64_t pose;
	mmsg_handle_list handles;
	const double *weights; /* weight_count entries (MMSG_PREC_DOUBLE) */
	size_t weight_count;
	const mmsg_client_info *clients; /* everyone connected, this one included */
	size_t client_count;
	/* The session's quant16 box (mframe.h mframe_box), 3 floats each,
	 * written as "quant_box":{"min":[..],"max":[..]} with each float's
	 * exact double (MMSG_PREC_DOUBLE: reads back bit for bit). Both NULL:
	 * "quant_box" is omitted (only one NULL: an error). */
	const float *quant_min, *quant_max;
	/* Optional (NULL: omitted): the role this connection's token gives
	 * ("owner", "editor", "viewer") and the replica serving it. */
	const char *role, *replica;
} mmsg_welcome;

/* One client whose update a pose answers. */
typedef struct mmsg_answer {
	const char *client;
	uint32_t seq;
} mmsg_answer;

typedef struct mmsg_solved {
	uint64_t pose;
	uint32_t seq;        /* the receiving client's latest seq included (0 if none) */
	const mmsg_answer *answers;
	size_t answer_count;
	int iterations;
	int converged;       /* 1 / 0 written as true / false; -1: omitted
	                        (with residual). Note a zeroed struct says false */
	double residual;     /* written unless converged == -1 (MMSG_PREC_DOUBLE) */
	const double *weights;
	size_t weight_count;
	double solve_ms;     /* %.3f */
	const char *factor;  /* "reused" | "cached" | "modified" | "full"; NULL: omitted */
	mmsg_handle_list handles;
} mmsg_solved;

/*
 * The builders below REPLACE the contents of *out (reset, then write) with
 * one complete JSON object, no trailing newline. String arguments are
 * NUL-terminated and may be NULL (written as null). Each returns 0, or -1
 * if out of memory (out->failed) or a required pointer is NULL (out, the
 * struct, or an array whose count is > 0).
 */

/* {"type":"welcome","client":..,"session":..,"model":..,"mode":..,"pose":p,
 *  "handles":[..],"weights":[..],"clients":[{"id":..,"name":..},..]
 *  [,"quant_box":{"min":[x,y,z],"max":[x,y,z]}]} */
int mmsg_build_welcome(mmsg_buf *out, const mmsg_welcome *w);

/* Appends {"min":[x,y,z],"max":[x,y,z]} for the float32 box min[3], max[3]
 * (each float's exact double, MMSG_PREC_DOUBLE): the "quant_box" of the
 * welcome and of GET /v1/sessions/{id}. */
void mmsg_json_quant_box(mmsg_buf *b, const float min[3], const float max[3]);

/* Appends [[w_00, ..], [w_10, ..], ..]: `regions` rows of `count` doubles
 * (MMSG_PREC_DOUBLE), the "region_weights" of a solved pose. */
void mmsg_json_region_weights(mmsg_buf *b, const double *w, size_t regions, size_t count);

/* {"type":"join","client":{"id":id,"name":name}} */
int mmsg_build_join(mmsg_buf *out, const char *id, const char *name);

/* {"type":"leave","client":id} */
int mmsg_build_leave(mmsg_buf *out, const char *id);

/* {"type":"solved","pose":p,"seq":n,"answers":[{"client":..,"seq":n},..],
 *  "iterations":k,["converged":b,"residual":r,]"weights":[..],
 *  ["region_weights":[[..],..],]"solve_ms":t,["factor":"..",]"handles":[..]} */
int mmsg_build_solved(mmsg_buf *out, const mmsg_solved *s);
/* The same with "region_weights" (after "weights") when region_count > 0:
 * region_count rows of s->weight_count doubles, region-major. */
int mmsg_build_solved_regions(mmsg_buf *out, const mmsg_solved *s, const double *region_weights,
                              size_t region_count);

/* {"type":"error","seq":n,"error":{"code":code,"message":message}} */
int mmsg_build_ws_error(mmsg_buf *out, uint32_t seq, const char *code,
                        const char *message);

/* The HTTP error body {"error":{"code":code,"message":message}}. */
int mmsg_build_http_error(mmsg_buf *out, const char *code, const char *message);

/* Appends {"code":code,"message":message} (the shared error object used by
 * both error builders) to b without resetting it. */
void mmsg_json_error_object(mmsg_buf *b, const char *code, const char *message);

/* Appends the handle list as a JSON array (as described at mmsg_handle_list). */
void mmsg_json_handles(mmsg_buf *b, const mmsg_handle_list *h);

#ifdef __cplusplus
}
#endif

#endif
