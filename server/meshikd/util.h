/*
 * util.h - meshikd's lowest layer: the daemon context, its configuration
 * and counters, and helpers that call nothing above them (log, clock,
 * random ids, hex, whole-file reads; rate limiting, multipart bodies,
 * mirror maps, glTF). Layers, lowest first (server/meshikd/DESIGN.md):
 * util < store < model < session < registry < endpoints < http < main;
 * each includes the header below it and calls only downward.
 */
#ifndef MESHIKD_UTIL_H
#define MESHIKD_UTIL_H

#include <pthread.h>
#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>

#include "meshik.h"
#include "mframe.h"
#include "mmsg.h"

#if defined(__GNUC__)
#define MKD_PRINTF(f, a) __attribute__((format(printf, f, a)))
#else
#define MKD_PRINTF(f, a)
#endif

typedef struct mkd_config {
	char bind[64];          /* --bind, default 127.0.0.1 */
	int port;               /* --port, default 8080; 0 = ephemeral */
	char port_file[1024];   /* --port-file: the bound port is written here */
	int threads;            /* --threads: solver workers (solves at once), default #cores */
	int solve_threads;      /* --solve-threads: cores one solve may use when others are idle
	                           (0: all; 1: none shared) */
	size_t cache_mb;        /* --cache-mb: factor cache cap, default 512 */
	size_t max_body_mb;     /* --max-body-mb, default 64 */
	size_t max_vertices;    /* --max-vertices, default 2,000,000 */
	size_t max_triangles;   /* --max-triangles, default 4,000,000 */
	size_t max_examples;    /* --max-examples, default 64 */
	size_t max_sessions;    /* --max-sessions, default 4096 */
	size_t max_connections; /* --max-connections, default 512 */
	size_t max_models;      /* --max-models, default 64 */
	size_t max_handles;     /* --max-handles per update, default 100,000 */
	size_t ws_max_message_mb; /* --ws-max-message-mb, default 16 */
	int ws_idle_s;          /* --ws-idle-s: WebSocket idle timeout, default 120 */
	int http_timeout_s;     /* --http-timeout-s: idle HTTP connection, default 60 */
	char web_root[1024];    /* --web-root, default <dir of binary>/web */
	int demo;               /* --demo: load the generated "demo-bar" model */
	int quiet;              /* --quiet: no request log lines */
	/* Persistence and scale-out (store.c). */
	char data_dir[1024];    /* --data-dir: durable store; "" = nothing persisted */
	char replica[128];      /* --replica: this replica's name, default <hostname>:<port> */
	char fsync[16];         /* --fsync always|never, default always */
	/* Security (http.c, reply.c, ratelimit.c). */
	char api_key_file[1024]; /* --api-key-file: key needed to create/delete models */
	char tls_cert[1024];    /* --tls-cert: PEM certificate (with --tls-key: HTTPS) */
	char tls_key[1024];     /* --tls-key: PEM private key */
	char cors_origin[1024]; /* --cors-origin: allowed Origins, comma-separated; "*" = any */
	int rate_limit;         /* --rate-limit: requests/s per client, 0 = off */
	int rate_burst;         /* --rate-burst: bucket size, default 2 x rate */
	int trust_proxy;        /* --trust-proxy: client address from X-Forwarded-For */
	/* Review sessions (history.c). */
	size_t history_poses;   /* --history-poses: poses kept in memory without --data-dir (256) */
	size_t history_cache_mb; /* --history-cache-mb: past poses' positions cached per session (64) */
	size_t max_notes;       /* --max-notes per session (1000) */
	size_t note_max_bytes;  /* --note-max-bytes: a note's text (4096) */
	size_t export_max_poses; /* --export-max-poses: morph targets in one export.glb (1000) */
} mkd_config;

/* Request counters are kept per route family: the index of the first
 * line of the route table with that family name (routes.c). */
#define MKD_ROUTES_MAX 32

#define MKD_STATUS_SLOTS 19
#define MKD_HIST_BUCKETS 16

typedef struct mkd_metrics {
	atomic_ullong requests[MKD_ROUTES_MAX][MKD_STATUS_SLOTS];
	_Atomic(const char *) family_names[MKD_ROUTES_MAX]; /* set by their first request */
	atomic_ullong solves, solve_errors;
	atomic_ullong solve_hist[MKD_HIST_BUCKETS + 1]; /* + Inf */
	atomic_ullong solve_sum_us;
	atomic_ullong cache_hits, cache_misses, cache_evictions, cache_inserts;
	atomic_ullong factor_full, factor_modified;
	atomic_ullong reduced_builds;     /* reduced models built (reduced.c) */
	atomic_ullong ws_messages_in, ws_frames_out, ws_coalesced, ws_dropped_frames;
	atomic_ullong ws_connections_total;
	atomic_llong ws_clients;       /* gauge */
	atomic_llong http_in_flight;   /* gauge */
	atomic_ullong sessions_created;
	atomic_ullong models_created;
	atomic_ullong store_skipped;    /* corrupt/partial files skipped (store.c) */
	atomic_ullong store_errors;     /* writes that failed (update refused) */
	atomic_ullong store_loads;      /* models/sessions loaded from the store */
	atomic_llong workspace_bytes;   /* gauge: the workers' solve work spaces */
} mkd_metrics;

void mkd_metrics_init(mkd_metrics *m);
void mkd_metrics_request(mkd_metrics *m, int family, const char *name, unsigned status);
void mkd_metrics_solve(mkd_metrics *m, double ms, int ok);
/* The HTTP status counted in slot i (0: unknown / none). */
unsigned mkd_metrics_status_at(int slot);
/* Upper bounds (ms) of the solve latency buckets. */
extern const double mkd_hist_bounds_ms[MKD_HIST_BUCKETS];

/* A file as stat() saw it: a different version means someone wrote it. */
typedef struct mkd_file_version {
	uint64_t ino, size;
	int64_t mtime_ns;
} mkd_file_version;

/* Session roles, by decreasing power; index into token_hash. */
enum { MKD_ROLE_OWNER = 0, MKD_ROLE_EDITOR = 1, MKD_ROLE_VIEWER = 2, MKD_ROLE_COUNT = 3 };
/* "owner" | "editor" | "viewer", "none" out of range. */
const char *mkd_role_name(int role);

/* One handle: a vertex, its target, and who set it. */
typedef struct mkd_handle {
	uint32_t vertex;
	int remove;              /* in an edit: 1 = remove this vertex */
	double pos[3];
	char owner[16];          /* "c3", "http" */
} mkd_handle;

/*
 * A handle array seen the way the solver and proto's writers take it:
 * vertices, positions (3 each) and owners in arrays of their own, and
 * `list` pointing at them. mkd_handle_view_init returns 0, or -1 out of
 * memory (the view is then empty; mkd_handle_view_free is safe either way).
 * The view borrows the owners' strings from h: keep h alive meanwhile.
 */
typedef struct mkd_handle_view {
	mmsg_handle_list list;
	uint32_t *vertices;
	double *positions;
	const char **owners;
} mkd_handle_view;
int mkd_handle_view_init(mkd_handle_view *v, const mkd_handle *h, size_t n);
void mkd_handle_view_free(mkd_handle_view *v);

/* The daemon context: every function takes it or an object of it. The
 * parts of higher layers are theirs to touch (named in the comments). */
typedef struct mkd_daemon mkd_daemon;
typedef struct mkd_session mkd_session;
typedef struct mkd_model mkd_model;
typedef struct mkd_cache mkd_cache;
typedef struct mkd_ratelimit mkd_ratelimit;
struct mkd_ws;

struct mkd_daemon {
	mkd_config cfg;
	mkd_metrics metrics;
	mkd_cache *cache;
	struct MHD_Daemon *mhd;
	atomic_int shutting_down;
	double start_time;

	/* Registry (registry.c), under reg_lock. */
	pthread_mutex_t reg_lock;
	mkd_model **models;
	size_t model_count, model_cap;
	mkd_session **sessions;
	size_t session_count, session_cap;
	uint64_t next_model, next_session, next_serial;

	/* Worker pool (session.c). */
	pthread_mutex_t pool_lock;
	pthread_cond_t pool_cond;
	pthread_cond_t pool_idle;
	mkd_session *pool_head, *pool_tail;
	int pool_busy;
	int pool_stop;
	pthread_t *workers;
	int worker_count;
	int pool_started;         /* its locks are set up (mkd_pool_start may add workers) */

	/* WebSocket connections (ws.c), under ws_lock. */
	pthread_mutex_t ws_lock;
	pthread_cond_t ws_cond;
	struct mkd_ws **ws_all;
	size_t ws_count, ws_cap;

	/* Security (http.c), set up by mkd_http_security_init. */
	struct mkd_security *sec;
	struct mkd_ratelimit *rl; /* NULL: no --rate-limit (http.c makes it, /metrics reads it) */
	int tls;                 /* serving HTTPS/WSS */
	atomic_int replica_ready; /* main.c published cfg.replica (mkd_replica) */
	atomic_int upgraded_threads; /* TLS WebSocket threads running (ws.c); http.c waits for 0 */

	struct mkd_store *store; /* NULL without --data-dir */
};


void mkd_log(const char *fmt, ...) MKD_PRINTF(1, 2);
/* Monotonic clock, ms. */
double mkd_now_ms(void);
int mkd_random_bytes(void *buf, size_t n);
/* nbytes (at most 64) random bytes as 2 * nbytes lowercase hex digits and a
 * NUL into out: ids ("m"/"s" + 16 digits) and tokens (32). 0, or -1. */
int mkd_random_hex(char *out, size_t nbytes);
/* n bytes as 2n lowercase hex digits + NUL; and back (0, or -1 unless
 * exactly 2n hex digits). */
void mkd_hex(const unsigned char *in, size_t n, char *out);
int mkd_unhex(const char *s, unsigned char *out, size_t n);
/* A whole file (at most max bytes), NUL-terminated, malloc'd; NULL with
 * *err = errno (EFBIG when larger than max). */
unsigned char *mkd_read_file(const char *path, size_t max, size_t *len, int *err);
/* The PROTOCOL.md error code and HTTP status of a libmeshik status. */
void mkd_status_of_meshik(int meshik_code, unsigned *status, const char **code);
/* d->cfg.replica once main.c published it (mkd_replica_publish), else NULL. */
const char *mkd_replica(const mkd_daemon *d);
void mkd_replica_publish(mkd_daemon *d);

/* ratelimit.c: token buckets per client in a fixed-size table (see the
 * file's top comment). */
/* rate: tokens per second (> 0); burst: bucket size (>= 1); slots: clients
 * tracked at once (rounded up to a power of two times 8). NULL on bad
 * arguments or out of memory. */
mkd_ratelimit *mkd_ratelimit_new(double rate, double burst, size_t slots);
void mkd_ratelimit_free(mkd_ratelimit *rl);
/* Takes one token from the bucket of `client` (an address string) at
 * monotonic time now_ms. Returns 1 if allowed; 0 if refused, with
 * *retry_after_s = whole seconds (>= 1) until a token is back. Thread-safe. */
int mkd_ratelimit_take(mkd_ratelimit *rl, const char *client, double now_ms,
                       unsigned *retry_after_s);
/* Requests refused / buckets evicted so far (0 for NULL). */
unsigned long long mkd_ratelimit_refused(mkd_ratelimit *rl);
unsigned long long mkd_ratelimit_evicted(mkd_ratelimit *rl);

/* multipart.c */
typedef struct mkd_part {
	char name[64];
	char filename[256];
	char content_type[128];
	const char *data;
	size_t len;
} mkd_part;

/*
 * Parses a multipart/form-data body with the boundary taken from the
 * Content-Type value. At most max_parts parts. Parts point into body.
 * Returns the number of parts, or -1 with a message.
 */
int mkd_multipart_parse(const char *content_type, const char *body, size_t len,
                        mkd_part *parts, int max_parts, char *msg, size_t msg_size);

/* mirror.c: the mirror map across the reference's symmetry plane (see the
 * file's top comment). */
typedef struct mkd_mirror {
	int32_t *map;            /* V entries: the mirror vertex, or -1 (malloc'd) */
	size_t matched;
	double point[3], normal[3]; /* the plane */
	double tolerance;        /* absolute: rel_tol x the bounding-box diagonal */
	double diagonal;
	double max_error;        /* largest distance of a match to the exact image */
} mkd_mirror;
/* 0, or -1 out of memory. rel_tol > 0. */
int mkd_mirror_map(const double *positions, size_t vertex_count, double rel_tol, mkd_mirror *out);

/* gltf.c: a .glb of the reference, one morph target per pose and an
 * animation through them (see the file's top comment). */
/* Bytes of the binary chunk for nv vertices, nt triangles, frames poses. */
size_t mkd_gltf_size(size_t nv, size_t nt, size_t frames);
/* The .glb (malloc'd, *len), or NULL out of memory. poses: frames arrays
 * of 3 nv float32 positions; frames >= 1, fps > 0; linear: blend between
 * poses (else each pose is held a frame). */
void *mkd_gltf_animation(const double *reference, size_t nv, const uint32_t *triangles,
                         size_t nt, const float *const *poses, const uint64_t *pose_numbers,
                         size_t frames, double fps, int linear, size_t *len_out);

#endif /* MESHIKD_UTIL_H */
