/*
 * daemon.h - the private interface between the files of meshikd.
 *
 * meshikd glues three libraries together: libmeshik (the solver), proto/
 * (WebSocket framing, positions frames, Draco) and libmicrohttpd. Every
 * subsystem lives in its own file with a prefix:
 *
 *   main.c       mkd_config_*   flags, config file, signals, start/stop
 *   http.c       mkd_http_*     libmicrohttpd glue, routing, bodies, logs
 *   reply.c      mkd_reply_*    the one helper for answers and JSON errors
 *   metrics.c    mkd_metrics_*  counters, histogram, Prometheus text
 *   cache.c      mkd_cache_*    LRU cache of shared factorizations
 *   registry.c   mkd_registry_* models and sessions by id
 *   session.c    mkd_session_*  session state, edits, worker pool
 *   ws.c         mkd_ws_*       WebSocket connections after the upgrade
 *   multipart.c  mkd_multipart_* multipart/form-data parser
 *   meshin.c     mkd_meshin_*   meshes from JSON/OBJ/OFF/Draco, answer encoders
 *   history.c    mkd_history_*  a session's past poses and notes (review sessions)
 *   mirror.c     mkd_mirror_*   the mirror map across a mesh's symmetry plane
 *   gltf.c       mkd_gltf_*     a pose sequence as a glTF 2.0 animation (.glb)
 *   ep_*.c       one file per endpoint family, mkd_ep_*
 *
 * There is no global state but the signal self-pipe in main.c: every
 * function takes the daemon context (mkd_daemon) or an object of it.
 */
#ifndef MESHIKD_DAEMON_H
#define MESHIKD_DAEMON_H

#include <pthread.h>
#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>

#include <microhttpd.h>

#include "meshik.h"
#include "mframe.h"
#include "mmsg.h"

#if defined(__GNUC__)
#define MKD_PRINTF(f, a) __attribute__((format(printf, f, a)))
#else
#define MKD_PRINTF(f, a)
#endif

/* ------------------------------------------------------------------------ */
/* Configuration (main.c)                                                   */
/* ------------------------------------------------------------------------ */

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

/* ------------------------------------------------------------------------ */
/* Metrics (metrics.c)                                                      */
/* ------------------------------------------------------------------------ */

/* Endpoint families for the request counters. */
typedef enum mkd_endpoint {
	MKD_EP_MODELS = 0, MKD_EP_MODEL, MKD_EP_MODEL_MESH, MKD_EP_SESSIONS,
	MKD_EP_SESSION, MKD_EP_HANDLES, MKD_EP_SESSION_MESH, MKD_EP_WS,
	MKD_EP_HEALTHZ, MKD_EP_METRICS, MKD_EP_STATIC, MKD_EP_OTHER,
	MKD_EP_HISTORY, MKD_EP_POSE, MKD_EP_RESTORE, MKD_EP_NOTES, MKD_EP_EXPORT,
	MKD_EP_MODEL_MIRROR,
	MKD_EP_COUNT
} mkd_endpoint;

#define MKD_STATUS_SLOTS 19
#define MKD_HIST_BUCKETS 16

typedef struct mkd_metrics {
	atomic_ullong requests[MKD_EP_COUNT][MKD_STATUS_SLOTS];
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
void mkd_metrics_request(mkd_metrics *m, mkd_endpoint ep, unsigned status);
void mkd_metrics_solve(mkd_metrics *m, double ms, int ok);
const char *mkd_endpoint_name(mkd_endpoint ep);
/* The HTTP status counted in slot i (0: unknown / none). */
unsigned mkd_metrics_status_at(int slot);
/* Upper bounds (ms) of the solve latency buckets. */
extern const double mkd_hist_bounds_ms[MKD_HIST_BUCKETS];

/* ------------------------------------------------------------------------ */
/* Factor cache (cache.c)                                                   */
/* ------------------------------------------------------------------------ */

typedef struct mkd_cache mkd_cache;

mkd_cache *mkd_cache_new(size_t cap_bytes, mkd_metrics *metrics);
void mkd_cache_free(mkd_cache *c);
/* Looks up the factor for (model_serial, vertex set, soft weight); the
 * vertices need not be sorted. Returns a retained factor or NULL. Counts a
 * hit or a miss. */
meshik_factor *mkd_cache_get(mkd_cache *c, uint64_t model_serial, const uint32_t *vertices,
                             size_t count, double soft_weight);
/* Inserts (retains) a factor under its own handle set; a present key keeps
 * the existing entry. Evicts least recently used entries beyond the cap. */
void mkd_cache_put(mkd_cache *c, uint64_t model_serial, meshik_factor *factor);
/* Drops every entry of a model (on model deletion). */
void mkd_cache_drop_model(mkd_cache *c, uint64_t model_serial);
void mkd_cache_stats(mkd_cache *c, size_t *entries, size_t *bytes, size_t *cap);

/* ------------------------------------------------------------------------ */
/* Models and sessions                                                      */
/* ------------------------------------------------------------------------ */

typedef struct mkd_daemon mkd_daemon;
typedef struct mkd_session mkd_session;
typedef struct mkd_ws mkd_ws;

#define MKD_REDUCED_KINDS 8

typedef struct mkd_model {
	atomic_int refcount;
	char id[24];
	char *name;
	uint64_t serial;         /* unique for the daemon's life (cache key) */
	/* The solver's model: NULL for a model restored from the store until
	 * its first use (mkd_model_ensure, under load_lock). */
	meshik_model *model;
	pthread_mutex_t load_lock;
	char blob[65];           /* SHA-256 of its stored content ("" unstored) */
	double stored_preprocess_ms; /* summary values kept for unloaded models */
	size_t stored_memory_bytes;
	size_t vertex_count, triangle_count, example_count, component_count;
	size_t collapsed_count;  /* triangles collapsed to zero area, summed over the examples */
	double bmin[3], bmax[3];
	/* quant16 session box (mframe_session_box of bmin..bmax): announced in
	 * every session's welcome; frames of poses inside it carry no box.
	 * has_qbox 0 (a box beyond float32 range): frames always carry theirs. */
	mframe_box qbox;
	int has_qbox;
	atomic_int deleted;
	/* last seen by a solve (0 before the first): one factor's bytes, and
	 * what one session keeps between solves (factor and work space aside) */
	atomic_size_t factor_bytes, session_bytes;
	/* Reduced models ("mode": "reduced"), built on a session's first solve,
	 * one per B asked for (up to MKD_REDUCED_KINDS; beyond, a session builds
	 * its own), kept as long as the model (reduced.c), under reduced_lock. */
	pthread_mutex_t reduced_lock;
	meshik_reduced *reduced[MKD_REDUCED_KINDS];
	size_t reduced_count;
	/* The last mirror map answered (ep_mirror.c), for its tolerance: every
	 * client of a review asks for the same one, and the elephant's takes
	 * 0.4 s to find. Under mirror_lock; NULL before the first request. */
	pthread_mutex_t mirror_lock;
	double mirror_rel;
	char *mirror_json;
	size_t mirror_len;
} mkd_model;

/* reduced.c: the reduced model of m with `bones` bones (0: the default),
 * built on first use and cached with m; retained (release it), or NULL
 * with err. Builds are counted in d's metrics. */
meshik_reduced *mkd_model_reduced(mkd_daemon *d, mkd_model *m, size_t bones, meshik_error *err);
/* The infos of m's cached reduced models (at most max); returns the count. */
size_t mkd_model_reduced_infos(mkd_model *m, meshik_reduced_info *out, size_t max);
/* Releases m's cached reduced models (when m goes). */
void mkd_model_reduced_free(mkd_model *m);

mkd_model *mkd_model_retain(mkd_model *m);
void mkd_model_release(mkd_model *m);
/* Loads a restored model's solver data on first use. 0, or -1 with err. */
int mkd_model_ensure(mkd_daemon *d, mkd_model *m, meshik_error *err);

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

/* Answer of one solve, for HTTP waiters. */
typedef struct mkd_result {
	int done;
	int status;              /* HTTP status, 200 on success */
	char code[32];
	char message[256];
	uint64_t pose;
	uint64_t seq;
	meshik_solve_stats stats;
	const char *factor;      /* "reused" | "cached" | "modified" | "full" */
	double *positions;       /* 3 V, malloc'd (success) */
	double *weights;         /* E */
	double *region_weights;  /* region_count x E, malloc'd (NULL: no regions) */
	size_t region_count;
} mkd_result;

/* A file as stat() saw it: a different version means someone wrote it. */
typedef struct mkd_file_version {
	uint64_t ino, size;
	int64_t mtime_ns;
} mkd_file_version;

/* Session roles, by decreasing power; index into token_hash. */
enum { MKD_ROLE_OWNER = 0, MKD_ROLE_EDITOR = 1, MKD_ROLE_VIEWER = 2, MKD_ROLE_COUNT = 3 };
const char *mkd_role_name(int role);

struct mkd_session {
	atomic_int refcount;
	char id[24];
	/* SHA-256 of each role's token: the tokens themselves are handed out
	 * once, at creation, and neither kept nor stored. */
	unsigned char token_hash[MKD_ROLE_COUNT][32];
	mkd_model *model;
	meshik_mode mode;
	double soft_weight;
	int regions;             /* requested region count (0/1: one weight vector); the
	                            regions themselves are derived by the solver, never stored */
	size_t bones;            /* "reduced": B asked for (0: the default) */
	mkd_daemon *d;

	pthread_mutex_t lock;
	pthread_cond_t cond;     /* signalled when a solve finishes */

	/* Touched only by the worker that holds `running`. NULL (and positions
	 * NULL) for a session restored from the store until mkd_session_ready. */
	meshik_solver *solver;
	atomic_size_t kept_bytes; /* what the session keeps between solves */
	pthread_mutex_t ready_lock;
	atomic_int ready;

	/* The journal as this process last wrote or read it (store.c), under
	 * jlock: a different stat means another replica wrote it since. */
	pthread_mutex_t jlock;
	mkd_file_version jver;
	size_t j_records;

	/* Committed state (the last successful solve), under lock. */
	uint64_t pose;
	mkd_handle *handles;     /* sorted by vertex */
	size_t handle_count;
	double *positions;       /* 3 V */
	double *weights;         /* E (with regions: their area-weighted mean) */
	double *region_weights;  /* region_count x E, region-major (NULL: none) */
	size_t region_count;
	uint32_t *region_labels; /* V: each vertex's dominant region (with region_weights) */
	meshik_solve_stats last_stats;
	const char *last_factor;

	/* Pending operations (session.c), under lock. */
	struct mkd_op *ops_head, *ops_tail;
	size_t ops_count;
	int queued, running, closed;

	/* WebSocket clients, under lock. */
	mkd_ws **clients;
	size_t client_count, client_cap;
	unsigned next_client;

	struct mkd_session *pool_next; /* worker queue link (pool lock) */

	/* Poses and notes (history.c), under its own lock. */
	struct mkd_history *hist;
};

/* ------------------------------------------------------------------------ */
/* The daemon context                                                       */
/* ------------------------------------------------------------------------ */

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

	/* WebSocket connections (ws.c), under ws_lock. */
	pthread_mutex_t ws_lock;
	pthread_cond_t ws_cond;
	mkd_ws **ws_all;
	size_t ws_count, ws_cap;

	/* Security (http.c), set up by mkd_http_security_init. */
	struct mkd_security *sec;

	struct mkd_store *store; /* NULL without --data-dir */
};

/* store.c: the durable store (see the comment at its top). */
typedef struct mkd_store mkd_store;
int mkd_store_open(mkd_daemon *d);  /* 0 (also without --data-dir), -1 with a message */
void mkd_store_close(mkd_daemon *d);
/* Registers every stored model and session (lazily rebuilt on first use). */
void mkd_store_scan(mkd_daemon *d);
/* Loads model records not yet registered (another replica's uploads). */
void mkd_store_scan_models(mkd_daemon *d);
void mkd_store_token_hash(const char *token, unsigned char out[32]);
/* Writes the model's blob (fills m->blob) and record, durably. 0 or -1. */
int mkd_store_put_model(mkd_daemon *d, mkd_model *m, const meshik_model_desc *desc, char *msg,
                        size_t msz);
/* A stored model's record as an unloaded, unregistered mkd_model (NULL:
 * absent, or corrupt and reported). */
mkd_model *mkd_store_load_model(mkd_daemon *d, const char *id, int quiet_missing);
/* Reads and checks the blob, and preprocesses it. */
meshik_model *mkd_store_model_data(mkd_daemon *d, const mkd_model *m, meshik_error *err);
int mkd_store_model_exists(mkd_daemon *d, const char *id);
void mkd_store_delete_model(mkd_daemon *d, const mkd_model *m);
/* Journals a new session (open + state records). 0 or -1. */
int mkd_store_session_create(mkd_daemon *d, mkd_session *s, char *msg, size_t msz);
/* Journals a committed state (and its pose in the pose cache). 0; -1 (a
 * write failed); -2 (another replica wrote or deleted the journal since
 * this process did: this copy is stale and must not write). */
int mkd_store_session_commit(mkd_daemon *d, mkd_session *s, uint64_t pose, const mkd_handle *h,
                             size_t n, const double *w, const double *positions, char *msg,
                             size_t msz);
void mkd_store_session_delete(mkd_daemon *d, mkd_session *s);
/* 0 unchanged, 1 written by someone else since, -1 gone. */
int mkd_store_session_changed(mkd_daemon *d, mkd_session *s);
/* A stored session, unregistered and not ready (NULL: absent/corrupt). */
mkd_session *mkd_store_load_session(mkd_daemon *d, const char *id, int quiet_missing);
/* The cached positions of the session's pose: 0, or -1 (absent, stale, corrupt). */
int mkd_store_load_pose(mkd_daemon *d, const mkd_session *s, double *positions);

/* History records: the session's <id>.hist file (every pose and note,
 * never compacted) and <id>.hpos (every pose's positions). See store.c. */
/* Appends one JSON record (framed like the journal's) to <id>.hist and,
 * with positions, pose's positions to <id>.hpos. 0, or -1 with msg. */
int mkd_store_history_append(mkd_daemon *d, const mkd_session *s, const char *json, size_t len,
                             uint64_t pose, const double *positions, char *msg, size_t msz);
/* Calls fn(arg, json, len) for every good record of <id>.hist, in order
 * (a torn tail ends it). 0 (also for no file). */
int mkd_store_history_read(mkd_daemon *d, const mkd_session *s,
                           void (*fn)(void *arg, const char *json, size_t len), void *arg);
/* Pose `pose`'s positions from <id>.hpos: 0, or -1 (absent or corrupt). */
int mkd_store_history_pose(mkd_daemon *d, const mkd_session *s, uint64_t pose, double *positions);

/* history.c: every committed pose (pose number, time, client, handles,
 * weights, what changed) and every note of a session. With --data-dir
 * they live in the store and are loaded on first use; without it the last
 * --history-poses poses are kept in memory (positions too). */
typedef struct mkd_history mkd_history;
typedef struct mkd_hist_pose {
	uint64_t pose;
	double time_ms;          /* Unix time, ms */
	char client[48];         /* "c2" / "http" */
	char client_name[64];
	mkd_handle *handles;     /* the whole set, sorted by vertex */
	size_t handle_count;
	uint32_t *changed;       /* vertices set, moved or removed by this pose */
	size_t changed_count;
	double *weights;
} mkd_hist_pose;
typedef struct mkd_note {
	uint64_t id, pose;
	long long vertex;        /* -1: none */
	double time_ms;
	char author[64];
	char *text;
} mkd_note;
mkd_history *mkd_history_new(mkd_daemon *d); /* NULL out of memory */
void mkd_history_free(mkd_history *h);
/* Records a committed pose (called by the worker after the journal). The
 * previous handle set tells what changed. 0, or -1 with msg (store). */
int mkd_history_commit(mkd_session *s, uint64_t pose, const mkd_handle *prev, size_t nprev,
                       const mkd_handle *h, size_t n, const double *w, const double *positions,
                       const char *client, const char *client_name, char *msg, size_t msz);
/* Copies pose n's record (deep: free with mkd_hist_pose_free). 0; -1
 * unknown; -2 no longer kept (memory mode); -3 out of memory. */
int mkd_history_get(mkd_session *s, uint64_t n, mkd_hist_pose *out);
void mkd_hist_pose_free(mkd_hist_pose *p);
/* Pose n's positions (3 V, malloc'd into *pos) and weights: the cache,
 * the store's copy, or one solve of its handles warm-started at its
 * weights. *how: "memory" | "stored" | "solved". 0, or <0 as
 * mkd_history_get, or -4 when the solve failed (msg). */
int mkd_history_positions(mkd_session *s, uint64_t n, double **pos, double **w, const char **how,
                          char *msg, size_t msz);
/* Poses kept: first and last pose number and count (0 when none). */
void mkd_history_range(mkd_session *s, uint64_t *first, uint64_t *last, size_t *count);
/* "data-dir" or "memory", and the number of poses kept in memory mode. */
const char *mkd_history_storage(const mkd_session *s, size_t *keep);
/* Lists poses from..from+limit-1 as a JSON array (appended to b). */
struct mmsg_buf;
void mkd_history_list_json(mkd_session *s, uint64_t from, size_t limit, struct mmsg_buf *b,
                           uint64_t *next);
/* Adds a note (checked by the caller): journals it and broadcasts a
 * "note" message to the session's WebSocket clients. 0; -1 store error
 * (msg); -2 at the cap. The note's JSON object is appended to out. */
int mkd_history_add_note(mkd_session *s, uint64_t pose, long long vertex, const char *text,
                         const char *author, struct mmsg_buf *out, char *msg, size_t msz);
/* Notes from id `from`, at most limit, as a JSON array. */
void mkd_history_notes_json(mkd_session *s, uint64_t from, size_t limit, struct mmsg_buf *b,
                            size_t *total, uint64_t *next);
size_t mkd_history_note_count(mkd_session *s);
/* One note as the JSON object of the "note" message's "note" field. */
void mkd_note_json(const mkd_note *n, struct mmsg_buf *b);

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

/* registry.c */
int mkd_registry_init(mkd_daemon *d);
void mkd_registry_destroy(mkd_daemon *d);
/* Adds a model (takes over the meshik_model reference). On a cap error
 * returns NULL with *status 503. Returns a retained mkd_model. */
mkd_model *mkd_registry_add_model(mkd_daemon *d, meshik_model *model, const char *name,
                                  int *status);
mkd_model *mkd_registry_find_model(mkd_daemon *d, const char *id); /* retained */
/* A model with a fresh random id, not registered (takes over `model`). */
mkd_model *mkd_model_new(mkd_daemon *d, meshik_model *model, const char *name);
/* Logs one warning line per example of m (loaded) with triangles collapsed
 * to zero area: how many, and the first. */
void mkd_log_collapsed(const mkd_model *m);
/* Registers m (the registry retains it). 0, or -1 at the cap / a taken id. */
int mkd_registry_insert_model(mkd_daemon *d, mkd_model *m);
/* Removes the model and closes its sessions. Returns 0 or -1 if unknown. */
int mkd_registry_delete_model(mkd_daemon *d, const char *id);
/* Snapshot of the models (each retained); free with mkd_registry_models_free. */
mkd_model **mkd_registry_models(mkd_daemon *d, size_t *count);
void mkd_registry_models_free(mkd_model **list, size_t count);
/* Sessions. */
int mkd_registry_add_session(mkd_daemon *d, mkd_session *s); /* 0, or -1 at the cap */
mkd_session *mkd_registry_find_session(mkd_daemon *d, const char *id); /* retained */
int mkd_registry_delete_session(mkd_daemon *d, const char *id);
/* Takes exactly s out of the registry (if it is there), store untouched. */
void mkd_registry_forget_session(mkd_daemon *d, mkd_session *s);
size_t mkd_registry_session_count(mkd_daemon *d);
size_t mkd_registry_model_count(mkd_daemon *d);
/* Every session, retained (for shutdown). */
mkd_session **mkd_registry_sessions(mkd_daemon *d, size_t *count);

/* session.c */
int mkd_pool_start(mkd_daemon *d, int threads);
/* Waits until no session is queued or running, then stops the workers. */
void mkd_pool_stop(mkd_daemon *d);
/* A new session with a fresh id and one fresh token per role (written
 * into tokens, 33 bytes each). */
mkd_session *mkd_session_new(mkd_daemon *d, mkd_model *model, meshik_mode mode,
                             double soft_weight, int regions, size_t bones, char tokens[MKD_ROLE_COUNT][40],
                             meshik_error *err);
/* A session restored from the store, not ready; takes over handles and
 * weights (malloc'd). */
mkd_session *mkd_session_restore(mkd_daemon *d, mkd_model *model, meshik_mode mode,
                                 double soft_weight, int regions, size_t bones, const char *id,
                                 unsigned char token_hash[MKD_ROLE_COUNT][32], uint64_t pose,
                                 mkd_handle *handles, size_t handle_count, double *weights);
/* Makes a restored session usable: loads its model, makes its solver, and
 * takes its pose from the pose cache, or solves it again. 0, or -1 with
 * *status/code/msg. */
int mkd_session_ready(mkd_session *s, unsigned *status, const char **code, char *msg,
                      size_t msz);
mkd_session *mkd_session_retain(mkd_session *s);
void mkd_session_release(mkd_session *s);
/* Marks the session closed and closes its WebSocket clients with `code`. */
void mkd_session_close(mkd_session *s, unsigned code, const char *reason);
/* The role a token gives (MKD_ROLE_*), or -1 (constant time per role). */
int mkd_session_role(const mkd_session *s, const char *token);
/*
 * HTTP: replaces the handle set, solves it alone (never coalesced with
 * other requests) and waits for the answer. handles are validated by the
 * caller (range, finite, no duplicates). Fills *res (free with
 * mkd_result_free).
 */
void mkd_session_replace_and_wait(mkd_session *s, const mkd_handle *handles, size_t count,
                                  uint64_t seq, mkd_result *res);
/* Copies the committed pose into *res (success result). */
void mkd_session_snapshot(mkd_session *s, mkd_result *res);
void mkd_result_free(mkd_result *res);
/*
 * WebSocket: queues an edit from client `ws` (set/remove entries; replace
 * = start from an empty set). Coalesced with the pending edits, latest wins
 * per vertex. Returns 0, or -1 if the session is closed.
 */
int mkd_session_edit(mkd_session *s, mkd_ws *ws, const mkd_handle *entries, size_t count,
                     int replace, uint64_t seq);
/* Adds/removes a WebSocket client; add sends welcome + state. */
int mkd_session_join(mkd_session *s, mkd_ws *ws);
void mkd_session_leave(mkd_session *s, mkd_ws *ws);

/* ws.c */
void mkd_ws_init(mkd_daemon *d);
/* The upgrade handler's work (runs in the connection thread until the
 * connection ends). */
void mkd_ws_run(mkd_daemon *d, mkd_session *s, int role, const char *name, int format, int bits,
                const char *extra_in, size_t extra_in_size, MHD_socket sock,
                struct MHD_UpgradeResponseHandle *urh);
/* Queues a text message (JSON) / a solved pose for a client. Thread-safe. */
void mkd_ws_send_text(mkd_ws *ws, const char *json, size_t len);
/* Queues a pose: the "solved"/"welcome" JSON text then the positions
 * frame; an unsent older pose of the same client is replaced (latest wins). */
void mkd_ws_send_pose(mkd_ws *ws, const char *json, size_t len, const double *positions,
                      uint64_t seq, int coalescable);
void mkd_ws_close(mkd_ws *ws, unsigned code, const char *reason);
/* Closes every WebSocket with 1001 and waits (bounded) for them to end. */
void mkd_ws_shutdown(mkd_daemon *d, int wait_ms);
/* Per-client accessors for session.c (under the session lock). */
const char *mkd_ws_client_id(const mkd_ws *ws);
const char *mkd_ws_client_name(const mkd_ws *ws);
void mkd_ws_set_client_id(mkd_ws *ws, const char *id);
uint64_t *mkd_ws_seq_latest(mkd_ws *ws);   /* latest seq received */
int mkd_ws_role(const mkd_ws *ws);         /* MKD_ROLE_* of its token */
uint64_t *mkd_ws_seq_included(mkd_ws *ws); /* latest seq in a solved pose */

/* ratelimit.c: token buckets per client in a fixed-size table (see the
 * file's top comment). */
typedef struct mkd_ratelimit mkd_ratelimit;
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

/* ------------------------------------------------------------------------ */
/* Replies (reply.c)                                                        */
/* ------------------------------------------------------------------------ */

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
/* The PROTOCOL.md error code and HTTP status of a libmeshik status. */
void mkd_status_of_meshik(int meshik_code, unsigned *status, const char **code);
/* JSON text of the standard error body (malloc'd). */
char *mkd_error_body(const char *code, const char *message);
/* Adds the headers every answer carries (X-Meshik-Replica, the CORS
 * headers of an allowed Origin) to a response built elsewhere (the 101 of
 * a WebSocket upgrade); reply.c's own answers get them already. */
void mkd_reply_common_headers(mkd_request *r, struct MHD_Response *resp);

/* ------------------------------------------------------------------------ */
/* HTTP requests (http.c)                                                   */
/* ------------------------------------------------------------------------ */

struct mkd_request {
	mkd_daemon *d;
	struct MHD_Connection *conn;
	const char *method;
	const char *url;          /* path without the query */
	mkd_endpoint ep;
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

/*
 * Security set-up, before mkd_http_start: reads --api-key-file and the
 * --tls-cert/--tls-key PEM files, parses --cors-origin, builds the rate
 * limiter. On any problem logs a clear message and returns -1 (the daemon
 * must not start). mkd_http_security_free releases it (after stop).
 */
int mkd_http_security_init(mkd_daemon *d);
void mkd_http_security_free(mkd_daemon *d);
/* 1 when serving HTTPS/WSS. */
int mkd_http_tls(const mkd_daemon *d);
/* Publishes d->cfg.replica (after main.c set it once the port is bound):
 * from then on every answer carries X-Meshik-Replica. */
void mkd_http_replica_ready(mkd_daemon *d);
/* The replica name once published, else NULL. */
const char *mkd_http_replica(const mkd_daemon *d);
/* Requests refused with 429 so far (for /metrics). */
unsigned long long mkd_http_rate_limited(const mkd_daemon *d);
/* ws.c: +1 when a TLS WebSocket thread starts, -1 as its last act;
 * mkd_http_stop waits (bounded) until none is left. */
void mkd_http_upgraded_thread(mkd_daemon *d, int delta);
int mkd_http_start(mkd_daemon *d, int *bound_port);
void mkd_http_quiesce(mkd_daemon *d);
void mkd_http_stop(mkd_daemon *d);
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
double mkd_now_ms(void);

/* ------------------------------------------------------------------------ */
/* Endpoints (ep_*.c)                                                       */
/* ------------------------------------------------------------------------ */

enum MHD_Result mkd_ep_models(mkd_request *r);        /* /v1/models[/{id}[/mesh]] */
enum MHD_Result mkd_ep_sessions(mkd_request *r);      /* /v1/sessions[/{id}] */
enum MHD_Result mkd_ep_handles(mkd_request *r);       /* /v1/sessions/{id}/handles */
enum MHD_Result mkd_ep_mesh(mkd_request *r);          /* /v1/sessions/{id}/mesh */
enum MHD_Result mkd_ep_ws(mkd_request *r);            /* /v1/sessions/{id}/ws */
enum MHD_Result mkd_ep_healthz(mkd_request *r);
enum MHD_Result mkd_ep_metrics(mkd_request *r);
enum MHD_Result mkd_ep_static(mkd_request *r);
enum MHD_Result mkd_ep_history(mkd_request *r);      /* /v1/sessions/{id}/history */
enum MHD_Result mkd_ep_pose(mkd_request *r);         /* /v1/sessions/{id}/poses/{n} */
enum MHD_Result mkd_ep_restore(mkd_request *r);      /* /v1/sessions/{id}/restore */
enum MHD_Result mkd_ep_notes(mkd_request *r);        /* /v1/sessions/{id}/notes */
enum MHD_Result mkd_ep_export(mkd_request *r);       /* /v1/sessions/{id}/export.glb */
enum MHD_Result mkd_ep_mirror(mkd_request *r);       /* /v1/models/{id}/mirror */

/* Answers a pose (PUT handles, GET mesh) as JSON, float32 or Draco per
 * Accept; with_solve adds the solve fields (seq, iterations, ...). */
enum MHD_Result mkd_reply_pose(mkd_request *r, const mkd_model *m, const mkd_result *res,
                               int with_solve);
/* 1 if the Accept header admits one of the pose formats (checked before
 * a solve, so that a 406 never changes the session). */
int mkd_req_pose_acceptable(mkd_request *r);

/* Common session lookup for session endpoints: finds r->id (loading it
 * from the store if need be), checks that the token's role is at least
 * `need` (MKD_ROLE_*: 401 without a valid token, 403 below the role), and
 * makes a restored session ready. On failure queues the error and returns
 * NULL (*rv holds the MHD result). Returns a retained session; *role (may
 * be NULL) gets the token's role. */
mkd_session *mkd_ep_session_auth(mkd_request *r, int need, int *role, enum MHD_Result *rv);
#define MKD_AUTH_NO_READY 0x100 /* or'ed into need: do not make it ready (DELETE) */

/* ------------------------------------------------------------------------ */
/* Meshes in and positions out (meshin.c)                                   */
/* ------------------------------------------------------------------------ */

typedef struct mkd_meshbuf {
	size_t vertex_count, triangle_count;
	double *positions;       /* 3 V */
	uint32_t *triangles;     /* 3 T, NULL for an example that gives none */
	int32_t *point_ids;      /* Draco point-id attribute, or NULL */
	int from_draco;
	int draco_is_mesh;
} mkd_meshbuf;

void mkd_meshbuf_free(mkd_meshbuf *m);
/* Parses OBJ / OFF / Draco bytes by kind ("obj", "off", "draco"). On error
 * fills status/code/message and returns -1. */
int mkd_meshin_parse(mkd_daemon *d, const char *kind, const char *data, size_t len,
                     mkd_meshbuf *out, unsigned *status, const char **code, char *msg,
                     size_t msg_size);
/* Guesses the kind of a part from its content type, filename and bytes. */
const char *mkd_meshin_kind(const char *content_type, const char *filename, const char *data,
                            size_t len);
/*
 * Puts a Draco example into the reference's vertex order (point ids, or
 * identical connectivity); otherwise fails with vertex_order.
 */
int mkd_meshin_align(const mkd_meshbuf *ref, mkd_meshbuf *ex, size_t index, unsigned *status,
                     const char **code, char *msg, size_t msg_size);
/* A Draco reference with point ids is put into point-id order. */
int mkd_meshin_reference_order(mkd_meshbuf *ref, unsigned *status, const char **code, char *msg,
                               size_t msg_size);
/* float32 LE positions (malloc'd, 12 V bytes). */
void *mkd_positions_f32(const double *positions, size_t vertex_count, size_t *len);
/* Draco mesh of the pose with the model's triangles (malloc'd via
 * malloc, copy of the shim's buffer). NULL on error with msg. */
void *mkd_positions_draco(const mkd_model *m, const double *positions, int bits, size_t *len,
                          char *msg, size_t msg_size);
/* Decodes a Draco point-cloud handle update. */
int mkd_handles_from_draco(const mkd_model *m, const void *data, size_t len,
                           mkd_handle **out, size_t *count, char *msg, size_t msg_size);

/* Positions-frame formats for WebSocket (PROTOCOL.md). */
enum { MKD_FMT_FLOAT32 = 0, MKD_FMT_QUANT16 = 1, MKD_FMT_DRACO = 2 };
/* Builds the binary positions frame payload (malloc'd). */
void *mkd_positions_frame(const mkd_model *m, const double *positions, int format, int bits,
                          uint32_t seq, size_t *len);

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

/* main.c helpers */
void mkd_log(const char *fmt, ...) MKD_PRINTF(1, 2);
int mkd_random_bytes(void *buf, size_t n);
/* nbytes (at most 64) random bytes as 2 * nbytes lowercase hex digits and a
 * NUL into out: ids ("m"/"s" + 16 digits) and tokens (32). 0, or -1. */
int mkd_random_hex(char *out, size_t nbytes);

#endif /* MESHIKD_DAEMON_H */
