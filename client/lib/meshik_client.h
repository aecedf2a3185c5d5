/*
 * meshik_client.h - C client library for the meshik solver daemon (meshikd).
 *
 * One public header. The library talks to meshikd over HTTP(S) and
 * WebSocket (RFC 6455, ws or wss) as described in proto/PROTOCOL.md; it
 * carries no solver code. It is meant to be embedded in game-engine plugins
 * and tools: small, caller-owned buffers, explicit context objects. HTTP
 * and TLS are libcurl's (GnuTLS build); the WebSocket framing is
 * proto/mws's, carried over a libcurl connection (CURLOPT_CONNECT_ONLY).
 * The only process-wide state is libcurl's, initialised once on first use
 * (curl_global_init, thread-safe in libcurl >= 7.84).
 *
 * Objects:
 *
 *   mkc_client   the server address (a URL "http://host:port" or
 *                "https://host:port") and an optional bearer token, a
 *                timeout, TLS options, and one libcurl easy handle that
 *                keeps the connection alive. Synchronous calls (upload, list, create or join
 *                a session, pose) go through it. NOT thread-safe: use one
 *                client per thread (they are cheap).
 *   mkc_session  plain data: a session id, the token used with it and that
 *                token's role (owner, editor or viewer), the three role
 *                tokens when this client created the session, the model
 *                and its sizes. Filled by mkc_session_create or
 *                mkc_session_join; may be copied freely.
 *   mkc_stream   a WebSocket connection to one session, owned by a
 *                background thread (one thread per stream). The caller sets
 *                handles with mkc_stream_update (never blocks on the
 *                network) and receives solved positions either through a
 *                callback (called on the stream thread) or by polling
 *                (mkc_stream_poll copies the latest positions). The stream
 *                reconnects by itself with exponential backoff after a
 *                dropped connection and then resends this client's latest
 *                handle state; state changes are reported by callback and
 *                by mkc_stream_state.
 *
 * Conventions:
 *   - Positions are float, xyz interleaved: 3 * vertex_count values.
 *     Triangles are uint32_t, 3 * triangle_count 0-based vertex indices.
 *   - Output buffers are owned by the caller; their sizes are stated per
 *     function and checked (MKC_ESIZE when a count does not match).
 *   - Functions that can fail take an mkc_error * (may be NULL) and return
 *     MKC_OK (0) or a negative mkc_status; constructors return NULL on
 *     failure and fill *err. On failure the output arguments are
 *     unspecified unless stated otherwise.
 *   - When the server answers with an error, err->http_status is the HTTP
 *     status (or 0 when there was no HTTP answer), err->server_code the
 *     server's error code ("invalid_mesh", "unauthorized", ...) and
 *     err->message the server's message.
 *   - Strings are NUL-terminated UTF-8. Ids and tokens are short (see the
 *     MKC_*_MAX sizes); longer ones from a server are a protocol error.
 *   - Every blocking call is bounded by the client's timeout
 *     (mkc_client_set_timeout, default 10 s); exceeding it gives
 *     MKC_ETIMEOUT.
 *   - The library installs no signal handlers and has libcurl use none
 *     (CURLOPT_NOSIGNAL); libcurl ignores SIGPIPE during its calls.
 *   - TLS: https URLs are checked against the system's CA store
 *     (certificate and host name) unless mkc_client_set_tls says
 *     otherwise; a refused certificate or a failed handshake is MKC_ETLS.
 *     The environment's https_proxy / http_proxy / no_proxy are honoured
 *     (libcurl's rules), by requests and streams alike.
 *
 * Building against it: #include "meshik_client.h" and link
 *   build/libmeshikclient.a $(pkg-config --libs libcurl)
 *   -lcjson -lnettle -ldraco -lstdc++ -lm -pthread
 * (or -lmeshikclient for the shared library). It includes proto/'s
 * WebSocket, message, frame and Draco code; no solver.
 *
 * Minimal use:
 *   mkc_client *c = mkc_client_new("http://127.0.0.1:8080", NULL, &err);
 *   mkc_session s;  mkc_session_create(c, "mdemobar", MKC_MODE_NONLINEAR, &s, &err);
 *   mkc_stream *st = mkc_stream_open(c, &s, NULL, &err);
 *   each frame:  mkc_stream_update(st, &handle, 1, NULL, 0, &seq, &err);
 *                if (mkc_stream_poll(st, positions, s.vertex_count, &info, 0) == 1) draw(positions);
 *   mkc_stream_close(st); mkc_client_free(c);
 * (client/examples/engine_loop.c is a complete program.)
 */
#ifndef MESHIK_CLIENT_H
#define MESHIK_CLIENT_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define MKC_VERSION_STRING "0.1.0"

/* ------------------------------------------------------------------------ */
/* Errors                                                                   */
/* ------------------------------------------------------------------------ */

typedef enum mkc_status {
	MKC_OK = 0,
	MKC_EINVAL = -1,        /* a bad argument (NULL pointer, bad URL, bad option) */
	MKC_ENOMEM = -2,        /* an allocation failed */
	MKC_ECONNECT = -3,      /* could not connect: refused (server down),
	                           unreachable, or the host does not resolve */
	MKC_ETIMEOUT = -4,      /* the server did not answer within the timeout */
	MKC_ECLOSED = -5,       /* the connection was dropped mid-exchange */
	MKC_EPROTOCOL = -6,     /* the server's answer is malformed (HTTP,
	                           WebSocket, JSON or binary frame) */
	MKC_EHTTP = -7,         /* the server answered with an error status not
	                           covered by a more specific code below */
	MKC_EUNAUTHORIZED = -8, /* 401: missing or wrong session token */
	MKC_ENOTFOUND = -9,     /* 404: unknown model or session */
	MKC_EBADMODEL = -10,    /* 422 invalid_mesh / mismatch / vertex_order /
	                           limit_exceeded: the uploaded model was rejected */
	MKC_EBADHANDLES = -11,  /* 422 invalid_handles: the handle set was rejected */
	MKC_EIO = -12,          /* a local file could not be read or written */
	MKC_ESIZE = -13,        /* a caller buffer's count does not match the
	                           model (e.g. vertex_count) */
	MKC_EUNAVAILABLE = -14, /* 503: server shutting down or over a cap */
	MKC_ESTATE = -15,       /* the object is in the wrong state (a failed or
	                           closed stream) */
	MKC_EFORBIDDEN = -16,   /* 403 forbidden (or a WebSocket "error" message
	                           with code forbidden): the token is valid but
	                           its role may not do this, e.g. a viewer token
	                           moving handles or an editor token deleting
	                           the session; nothing was changed */
	MKC_ETLS = -17          /* TLS failed: the server's certificate was
	                           refused (unknown CA, wrong host name,
	                           expired) or the handshake failed (e.g. an
	                           https URL on a plain-HTTP port); see
	                           mkc_client_set_tls */
} mkc_status;

#define MKC_SERVER_CODE_MAX 32
#define MKC_MESSAGE_MAX 256

typedef struct mkc_error {
	int code;                              /* an mkc_status */
	int http_status;                       /* HTTP status, 0 if none */
	char server_code[MKC_SERVER_CODE_MAX]; /* the server's error code, "" if none */
	char message[MKC_MESSAGE_MAX];         /* one line, no trailing newline */
} mkc_error;

/* Short stable name of a status: "ok", "invalid_argument", "out_of_memory",
 * "connect", "timeout", "closed", "protocol", "http", "unauthorized",
 * "not_found", "bad_model", "bad_handles", "io", "size", "unavailable",
 * "state", "forbidden", "tls". Never NULL; unknown codes give "unknown". */
const char *mkc_status_name(int code);

/* ------------------------------------------------------------------------ */
/* Client                                                                   */
/* ------------------------------------------------------------------------ */

typedef struct mkc_client mkc_client;

/*
 * Creates a client for the server at `url`: "http[s]://HOST[:PORT][/PREFIX]"
 * (HOST a name, an IPv4 address or a bracketed IPv6 address; PORT defaults
 * to 80 for http, 443 for https; a PREFIX path is prepended to every
 * request path). Streams opened through it use ws:// or wss:// alike. `token` (may be NULL) is sent as
 * "Authorization: Bearer TOKEN" on requests that have no session token of
 * their own. Does not touch the network (see mkc_health).
 * Returns NULL with MKC_EINVAL (bad URL) or MKC_ENOMEM.
 */
mkc_client *mkc_client_new(const char *url, const char *token, mkc_error *err);

/* Closes the kept-alive connection and frees the client. NULL is fine. */
void mkc_client_free(mkc_client *c);

/* Sets the bound of every blocking call of this client, in milliseconds
 * (connect plus the whole request and answer). ms <= 0 restores 10000. */
void mkc_client_set_timeout(mkc_client *c, int ms);

/*
 * TLS options for https URLs (and the streams opened later through c).
 * ca_file (NULL or "": the system's store) is a PEM file of the CAs to
 * trust instead of the system's; insecure = 1 skips the certificate and
 * host-name checks altogether (testing only: anyone on the path can then
 * read and change the traffic). Checked when a connection is made: an
 * unreadable ca_file or a certificate it does not vouch for is MKC_ETLS
 * then. Here: MKC_EINVAL for a path too long (1023 bytes), else MKC_OK.
 * Does not touch the network; no effect on http URLs.
 */
int mkc_client_set_tls(mkc_client *c, const char *ca_file, int insecure, mkc_error *err);

#define MKC_API_KEY_MAX 256

/*
 * Sets the server's API key (meshikd --api-key-file): sent as
 * "X-Meshik-Api-Key: KEY" with the requests the daemon guards with it,
 * model uploads (mkc_model_upload_*) and mkc_model_delete, and with no
 * other request. key NULL or "" removes it. A key must be printable ASCII
 * without spaces, shorter than MKC_API_KEY_MAX bytes (else MKC_EINVAL, the
 * previous key is kept). Against a daemon with --api-key-file, those calls
 * without the key or with a wrong one fail with MKC_EUNAUTHORIZED; a daemon
 * without it ignores the header. Does not touch the network.
 */
int mkc_client_set_api_key(mkc_client *c, const char *key, mkc_error *err);

/* GET /healthz. MKC_OK if the server answers {"status":"ok"}; else
 * MKC_ECONNECT (server down), MKC_ETIMEOUT, MKC_EPROTOCOL, MKC_EHTTP... */
int mkc_health(mkc_client *c, mkc_error *err);

/* ------------------------------------------------------------------------ */
/* Models                                                                   */
/* ------------------------------------------------------------------------ */

#define MKC_ID_MAX 64
#define MKC_NAME_MAX 128
#define MKC_TOKEN_MAX 128

/* A model summary as the server reports it. */
typedef struct mkc_model_info {
	char id[MKC_ID_MAX];
	char name[MKC_NAME_MAX];
	uint32_t vertex_count;
	uint32_t triangle_count;
	uint32_t example_count;
	uint32_t component_count;
	double preprocess_ms;
	float bounds_min[3], bounds_max[3];
} mkc_model_info;

/*
 * Uploads a model from arrays (POST /v1/models, JSON): the reference mesh
 * (`positions`: 3 * vertex_count floats, `triangles`: 3 * triangle_count
 * indices) and `example_count` >= 1 example poses (`examples[k]`: 3 *
 * vertex_count floats each, same vertex order and connectivity). `name`
 * may be NULL. On success fills *out (may be NULL) with the new model.
 * Errors: MKC_EINVAL (NULL arrays, zero counts, non-finite coordinates),
 * MKC_EBADMODEL with the server's code ("invalid_mesh", "mismatch",
 * "limit_exceeded") and message, MKC_EUNAUTHORIZED (the daemon wants an
 * API key: mkc_client_set_api_key), transport errors (MKC_ECONNECT...).
 */
int mkc_model_upload_arrays(mkc_client *c, const char *name,
                            const float *positions, uint32_t vertex_count,
                            const uint32_t *triangles, uint32_t triangle_count,
                            const float *const *examples, uint32_t example_count,
                            mkc_model_info *out, mkc_error *err);

/*
 * Uploads a model from files (POST /v1/models, multipart/form-data): a
 * reference file and `example_count` >= 0 example files, in order. Each
 * file is sent as it is, typed by its extension: ".drc" as
 * application/x-draco, ".off" as model/off, anything else as OBJ
 * (model/obj); the server parses them. `name` may be NULL.
 * Errors: MKC_EINVAL, MKC_EIO (a file cannot be read; message names it),
 * MKC_EBADMODEL (the server's code and message), transport errors.
 */
int mkc_model_upload_files(mkc_client *c, const char *name,
                           const char *reference_path,
                           const char *const *example_paths, uint32_t example_count,
                           mkc_model_info *out, mkc_error *err);

/*
 * Uploads a model from arrays as Draco (POST /v1/models, multipart/form-
 * data, every part application/x-draco): the reference and each example
 * are encoded with Draco's sequential mesh encoding (which keeps vertex i
 * as point i, so the server needs no matching; see PROTOCOL.md "Draco")
 * with positions quantized to `bits` (1..30; 0: 14). The server then holds
 * the quantized positions: per axis within R / (2^bits - 1) / 2 (plus float
 * rounding) of the given ones, R the largest extent of each mesh's box.
 * Arguments, result and errors as mkc_model_upload_arrays, plus
 * MKC_EINVAL for bits out of range and MKC_EBADMODEL if Draco refuses the
 * geometry locally.
 */
int mkc_model_upload_draco(mkc_client *c, const char *name,
                           const float *positions, uint32_t vertex_count,
                           const uint32_t *triangles, uint32_t triangle_count,
                           const float *const *examples, uint32_t example_count,
                           int bits, mkc_model_info *out, mkc_error *err);

/*
 * Lists the server's models (GET /v1/models) into out[0 .. capacity-1] and
 * sets *count (required) to the number the server has, which may exceed
 * capacity (then only the first `capacity` are written). out may be NULL
 * when capacity is 0.
 */
int mkc_model_list(mkc_client *c, mkc_model_info *out, size_t capacity,
                   size_t *count, mkc_error *err);

/* GET /v1/models/{id} into *out. MKC_ENOTFOUND for an unknown id. */
int mkc_model_get(mkc_client *c, const char *id, mkc_model_info *out, mkc_error *err);

/*
 * GET /v1/models/{id}/mesh: the reference mesh. positions (3 * vertex_count
 * floats) and triangles (3 * triangle_count) must match the model's counts
 * (from mkc_model_get), else MKC_ESIZE; either may be NULL to skip it.
 */
int mkc_model_mesh(mkc_client *c, const char *id,
                   float *positions, uint32_t vertex_count,
                   uint32_t *triangles, uint32_t triangle_count, mkc_error *err);

/* DELETE /v1/models/{id}. Its sessions are closed by the server.
 * MKC_ENOTFOUND for an unknown id, MKC_EUNAUTHORIZED without the API key
 * the daemon wants (mkc_client_set_api_key). */
int mkc_model_delete(mkc_client *c, const char *id, mkc_error *err);

/* ------------------------------------------------------------------------ */
/* Sessions and synchronous posing                                          */
/* ------------------------------------------------------------------------ */

typedef enum mkc_mode { MKC_MODE_NONLINEAR = 0, MKC_MODE_LINEAR = 1 } mkc_mode;

/* What a session token may do (PROTOCOL.md, "Sessions"): the owner
 * everything, including deleting the session; an editor pose (PUT handles,
 * stream updates); a viewer only read and watch. */
typedef enum mkc_role {
	MKC_ROLE_UNKNOWN = 0, /* the server did not say (an older daemon) */
	MKC_ROLE_OWNER = 1,
	MKC_ROLE_EDITOR = 2,
	MKC_ROLE_VIEWER = 3
} mkc_role;

/* "owner", "editor", "viewer"; "unknown" for anything else. Never NULL. */
const char *mkc_role_name(mkc_role role);

/* Ids are opaque strings (PROTOCOL.md: "m"/"s" + 16 hex digits, the demo
 * model "mdemobar"); compare them with strcmp, never parse them. */
typedef struct mkc_session {
	char id[MKC_ID_MAX];
	char token[MKC_TOKEN_MAX]; /* the token this client uses for the session */
	char model[MKC_ID_MAX];
	mkc_mode mode;
	uint32_t vertex_count;   /* of the model */
	uint32_t triangle_count;
	uint32_t example_count;
	/* Added with roles (fields appended, so older fields keep their offsets). */
	mkc_role role;           /* the role of `token`, as the server said */
	char owner_token[MKC_TOKEN_MAX];  /* the tokens per role, "" when unknown: */
	char editor_token[MKC_TOKEN_MAX]; /* mkc_session_create fills all three */
	char viewer_token[MKC_TOKEN_MAX]; /* (token = owner_token); a join only its own */
} mkc_session;

/* The token of `role` in s (owner_token, editor_token or viewer_token), or
 * "" when s does not know it (a joined session knows only the one it was
 * joined with, also in s->token). NULL s or MKC_ROLE_UNKNOWN: "". Never
 * NULL; the string lives in *s. To act as another role, copy the session
 * and put that token in `token` (and the role in `role`). */
const char *mkc_session_token(const mkc_session *s, mkc_role role);

/* One handle: a vertex index and the position it is pinned to. */
typedef struct mkc_handle {
	uint32_t vertex;
	float position[3];
} mkc_handle;

/*
 * Creates a session on model `model_id` (POST /v1/sessions) and fills *out
 * with its id, its three tokens (owner_token, editor_token, viewer_token;
 * token = owner_token, role = MKC_ROLE_OWNER) and the model's sizes (a
 * second request, GET /v1/models/{id}). The server hands the tokens out
 * only here: keep the editor token for collaborators and the viewer token
 * for people who only watch. A server that sends no "tokens" (an older
 * daemon) leaves editor_token and viewer_token "" and, without "role", role
 * MKC_ROLE_UNKNOWN. Errors: MKC_ENOTFOUND (unknown model), MKC_EPROTOCOL (a
 * missing or malformed id or token), transport errors.
 */
int mkc_session_create(mkc_client *c, const char *model_id, mkc_mode mode,
                       mkc_session *out, mkc_error *err);

/*
 * Joins an existing session given its id and token (token NULL: the
 * client's token): checks them with GET /v1/sessions/{id} and fills *out,
 * with the token's role as the server reports it (the token is also put
 * in the field of that role; the other roles' tokens stay "").
 * Errors: MKC_EUNAUTHORIZED (wrong token), MKC_ENOTFOUND (unknown session),
 * MKC_EINVAL (id or token too long), transport errors.
 */
int mkc_session_join(mkc_client *c, const char *session_id, const char *token,
                     mkc_session *out, mkc_error *err);

/*
 * The session's current handle set (GET /v1/sessions/{id}): writes up to
 * `capacity` handles to out (may be NULL when capacity is 0) and sets
 * *count (required) to the number the session has. Errors as
 * mkc_session_join.
 */
int mkc_session_handles(mkc_client *c, const mkc_session *s, mkc_handle *out, size_t capacity,
                        size_t *count, mkc_error *err);

/* DELETE /v1/sessions/{id}: needs the owner token (s->token); an editor's
 * or viewer's is MKC_EFORBIDDEN (the session stays). */
int mkc_session_delete(mkc_client *c, const mkc_session *s, mkc_error *err);

#define MKC_MAX_WEIGHTS 64

/* What a solve reports besides the positions. */
typedef struct mkc_pose_info {
	uint64_t seq;          /* the request's sequence number (pose calls) */
	uint64_t pose;         /* the session's pose counter */
	int iterations;        /* Gauss-Newton iterations (0 for linear) */
	double solve_ms;       /* server-side solve time */
	uint32_t weight_count; /* how many example weights the server sent */
	double weights[MKC_MAX_WEIGHTS]; /* the first min(weight_count, MKC_MAX_WEIGHTS) */
} mkc_pose_info;

/*
 * Replaces the session's whole handle set with handles[0 .. handle_count-1]
 * and solves (PUT /v1/sessions/{id}/handles, Accept: application/octet-
 * stream). The solved positions are written to `positions` (3 *
 * vertex_count floats; vertex_count must equal s->vertex_count, else
 * MKC_ESIZE). info may be NULL. The sequence number sent is the client's
 * own counter (1, 2, ...), reported in info->seq.
 * Errors: MKC_EBADHANDLES (the server's message names the bad handle),
 * MKC_EFORBIDDEN (a viewer token), MKC_EUNAUTHORIZED, MKC_ENOTFOUND,
 * MKC_EPROTOCOL (wrong body size), transport errors. The session is
 * unchanged on MKC_EBADHANDLES and MKC_EFORBIDDEN.
 */
int mkc_session_pose(mkc_client *c, const mkc_session *s,
                     const mkc_handle *handles, size_t handle_count,
                     float *positions, uint32_t vertex_count,
                     mkc_pose_info *info, mkc_error *err);

/* GET /v1/sessions/{id}/mesh (binary): the session's current pose into
 * positions (3 * vertex_count floats, vertex_count == s->vertex_count).
 * info may be NULL (its seq is 0). */
int mkc_session_mesh(mkc_client *c, const mkc_session *s,
                     float *positions, uint32_t vertex_count,
                     mkc_pose_info *info, mkc_error *err);

/* ------------------------------------------------------------------------ */
/* Streaming over WebSocket                                                 */
/* ------------------------------------------------------------------------ */

typedef struct mkc_stream mkc_stream;

typedef enum mkc_stream_state {
	MKC_STREAM_CONNECTING = 0,   /* first connection in progress (inside open) */
	MKC_STREAM_OPEN = 1,         /* connected, welcome received */
	MKC_STREAM_RECONNECTING = 2, /* the connection dropped; retrying with backoff */
	MKC_STREAM_FAILED = 3,       /* gave up (permanent error such as a deleted
	                                session or a wrong token, or max_attempts
	                                reached); see mkc_stream_state's err */
	MKC_STREAM_CLOSED = 4        /* reserved: a closed stream is freed */
} mkc_stream_state;

/* Wire format for positions frames (the server's `format=` parameter).
 * float32 is exact; quant16 is within (max - min) / 131070 per axis of the
 * box the frame used (the session box the welcome announced, or for a pose
 * outside it the pose's own box); draco within R / (2^bits - 1) / 2 plus float rounding (R the
 * box's largest extent, bits from mkc_stream_options.draco_bits). The
 * library decodes all three into the same float positions. */
typedef enum mkc_format {
	MKC_FORMAT_FLOAT32 = 0,
	MKC_FORMAT_QUANT16 = 1,
	MKC_FORMAT_DRACO = 2
} mkc_format;

/* What came with one positions frame. */
typedef struct mkc_frame_info {
	uint32_t seq;          /* this client's latest update seq the pose includes (0: none) */
	uint64_t pose;         /* the session's pose counter */
	int iterations;
	double solve_ms;
	int welcome;           /* 1: the current pose sent on (re)connect, not a solve */
	uint32_t vertex_count;
	uint32_t weight_count;
	double weights[MKC_MAX_WEIGHTS];
} mkc_frame_info;

/* Callbacks run on the stream thread, except those for the first
 * connection's welcome, which run inside mkc_stream_open on the caller's
 * thread. The initial OPEN state is not reported by on_state (open's
 * return value reports it); every later change is. A callback must not
 * call mkc_stream_close on its own stream; it may call mkc_stream_update.
 *
 * Called for every positions frame. `positions` (3 *
 * vertex_count floats) is valid only during the call. */
typedef void (*mkc_positions_fn)(void *user, const float *positions,
                                 uint32_t vertex_count, const mkc_frame_info *info);
/* Called on the stream thread on every state change; `why` is the error
 * that caused RECONNECTING or FAILED (code MKC_OK otherwise). */
typedef void (*mkc_state_fn)(void *user, mkc_stream_state state, const mkc_error *why);
/* Called on the stream thread with every JSON text message from the server
 * (welcome, solved, join, leave, error), `json` NUL-terminated. */
typedef void (*mkc_message_fn)(void *user, const char *json, size_t length);

typedef struct mkc_stream_options {
	const char *name;        /* shown to other clients; NULL: none */
	mkc_format format;       /* default MKC_FORMAT_FLOAT32 */
	int draco_bits;          /* MKC_FORMAT_DRACO quantization, 1..30; 0: the server's (14) */
	mkc_positions_fn on_positions; /* each may be NULL */
	mkc_state_fn on_state;
	mkc_message_fn on_message;
	void *user;              /* passed to the callbacks */
	int reconnect;           /* 1 (default): reconnect after a drop; 0: FAILED */
	int backoff_min_ms;      /* first retry delay, default 50 */
	int backoff_max_ms;      /* the delay doubles up to this, default 2000 */
	int max_attempts;        /* consecutive failed attempts before FAILED; 0: forever (default) */
	int ping_interval_ms;    /* idle pings keep the server's idle timeout away and
	                            detect dead links; default 15000 */
	int pong_timeout_ms;     /* no answer to a ping for this long: the link is
	                            treated as dropped; default 10000 */
} mkc_stream_options;

/* Fills *opt with the defaults above and no callbacks. */
void mkc_stream_options_default(mkc_stream_options *opt);

/*
 * Opens a WebSocket stream to session s (GET /v1/sessions/{id}/ws) using
 * the client's URL, timeout and TLS options: ws:// for an http URL, wss://
 * for https, through https_proxy if set (the client is not used afterwards
 * and may be freed; the stream has its own libcurl connection). Blocks until the server's welcome and first positions frame
 * have arrived (the on_positions callback, if any, has then been called
 * once with info->welcome = 1) or the client's timeout expires, then
 * starts the stream thread. opt may be NULL (defaults).
 * A viewer token opens a watch-only stream (mkc_stream_info_get tells the
 * role): it receives every pose, and its updates are refused.
 * Errors: MKC_EUNAUTHORIZED (wrong token), MKC_ENOTFOUND (unknown
 * session), MKC_EFORBIDDEN (the server refused the upgrade, e.g. a
 * disallowed Origin), MKC_ECONNECT, MKC_ETIMEOUT, MKC_ETLS (the server's
 * certificate refused, see mkc_client_set_tls), MKC_EPROTOCOL (bad
 * handshake). Reconnections check the certificate again.
 */
mkc_stream *mkc_stream_open(const mkc_client *c, const mkc_session *s,
                            const mkc_stream_options *opt, mkc_error *err);

/*
 * Edits the session's shared handle set: set[0 .. set_count-1] adds or
 * moves handles (they become this client's), remove[0 .. remove_count-1]
 * deletes handles, whoever set them (either may be NULL with count 0;
 * within one call removals apply after sets). Never blocks on the network: the edit is merged into the
 * pending update (latest wins per vertex) that the stream thread sends as
 * soon as it can, so a caller that updates faster than the link or solver
 * builds no queue. While disconnected, edits accumulate and are sent after
 * the reconnection together with this client's whole handle state (its
 * handles that no other client has since removed or taken over).
 * *seq (may be NULL) gets the update's sequence number (1, 2, ...), which
 * frames report back in mkc_frame_info.seq once their pose includes it.
 * Errors: MKC_EINVAL (vertex >= vertex_count, non-finite position),
 * MKC_EFORBIDDEN (the latest welcome said this stream's token is a
 * viewer's: nothing is queued or sent), MKC_ESTATE (the stream has FAILED
 * or is closed), MKC_ENOMEM.
 * Thread-safe with respect to the stream thread and the poll calls.
 */
int mkc_stream_update(mkc_stream *st, const mkc_handle *set, size_t set_count,
                      const uint32_t *remove, size_t remove_count,
                      uint32_t *seq, mkc_error *err);

/*
 * Copies the latest positions frame into positions (3 * vertex_count
 * floats, vertex_count == the session's) and *info (may be NULL).
 * Returns 1 if a frame newer than the last poll was copied, 0 if there is
 * none (buffers untouched), MKC_ESIZE on a count mismatch.
 * Waits up to timeout_ms for a new frame (0: do not wait; < 0: wait
 * until one arrives or the stream fails or is closed).
 */
int mkc_stream_poll(mkc_stream *st, float *positions, uint32_t vertex_count,
                    mkc_frame_info *info, int timeout_ms);

/*
 * The latest {"type":"error"} message the server sent on this stream (an
 * update it rejected, e.g. invalid_handles for a connected component left
 * without a handle; the session keeps its previous pose). Returns 1 and
 * fills *out (code mapped as for HTTP errors, e.g. MKC_EFORBIDDEN for code
 * "forbidden"; http_status 0, server_code and message the server's) and *seq (may be NULL: the rejected update's
 * seq) if one arrived since the last call, else 0. Errors are also passed
 * to on_message as they arrive.
 */
int mkc_stream_server_error(mkc_stream *st, mkc_error *out, uint32_t *seq);

/* What the latest welcome said (refreshed on every reconnection: behind a
 * load balancer another replica may answer the new connection). */
typedef struct mkc_stream_info {
	char client[MKC_ID_MAX];   /* this connection's client id ("c3") */
	mkc_role role;             /* the token's role; MKC_ROLE_UNKNOWN if the welcome had none */
	char replica[MKC_NAME_MAX];/* the serving meshikd's --replica name, "" if none
	                              (truncated to MKC_NAME_MAX - 1 bytes) */
} mkc_stream_info;

/* Copies the latest welcome's client id, role and replica name into *out.
 * Valid from mkc_stream_open's return on. MKC_OK, or MKC_EINVAL for NULL
 * arguments. Thread-safe with respect to the stream thread. */
int mkc_stream_info_get(mkc_stream *st, mkc_stream_info *out);

/*
 * The stream's current state; *why (may be NULL) gets the error behind
 * RECONNECTING or FAILED; *reconnects (may be NULL) the number of
 * successful reconnections so far.
 */
mkc_stream_state mkc_stream_state_get(mkc_stream *st, mkc_error *why,
                                      unsigned *reconnects);

/* Sends a close frame (1000), stops and joins the stream thread, frees the
 * stream. Callbacks are not called after it returns. No other thread may
 * be inside a call on this stream (e.g. a waiting mkc_stream_poll) when it
 * is called. Returns promptly even during a reconnection attempt. NULL is
 * fine. */
void mkc_stream_close(mkc_stream *st);

#ifdef __cplusplus
}
#endif

#endif /* MESHIK_CLIENT_H */
