/*
 * session.h - the session layer: a session's state, edits, coalescing and
 * worker pool (session.c), and its history of poses and notes
 * (history.c). mkd_session is opaque outside session.c. Poses and messages
 * go out to subscribers (mkd_subscriber: ws.c implements one per
 * WebSocket client), so the session never calls up into the endpoints.
 */
#ifndef MESHIKD_SESSION_H
#define MESHIKD_SESSION_H

#include "model.h"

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

/* A client of a session's updates. The endpoint that owns it fills ops,
 * name and role; the session sets id and the seq fields, under its lock. */
typedef struct mkd_subscriber mkd_subscriber;
typedef struct mkd_subscriber_ops {
	/* Queues a text message (JSON). Thread-safe. */
	void (*send_text)(mkd_subscriber *sub, const char *json, size_t len);
	/* Queues a pose: the JSON text then the positions frame; an unsent
	 * older coalescable pose is replaced (latest wins). */
	void (*send_pose)(mkd_subscriber *sub, const char *json, size_t len,
	                  const double *positions, uint64_t seq, int coalescable);
	void (*close)(mkd_subscriber *sub, unsigned code, const char *reason);
} mkd_subscriber_ops;
struct mkd_subscriber {
	const mkd_subscriber_ops *ops;
	char id[16];             /* "c3", set by mkd_session_join */
	char name[64];
	int role;                /* MKD_ROLE_* of its token */
	uint64_t seq_latest;     /* latest seq received */
	uint64_t seq_included;   /* latest seq in a solved pose */
};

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
	/* a region session's solver state at this pose (mkd_region_state; 0: none) */
	double *region_weights;
	size_t region_count;
	double region_scale;
} mkd_hist_pose;
typedef struct mkd_note {
	uint64_t id, pose;
	long long vertex;        /* -1: none */
	double time_ms;
	char author[64];
	char *text;
} mkd_note;
/* The history of the session whose journal is j (its id, its dims): NULL
 * out of memory. The model (not retained) and settings re-solve past poses. */
mkd_history *mkd_history_new(mkd_daemon *d, mkd_journal *j, mkd_model *model, meshik_mode mode,
                             double soft_weight, int regions);
void mkd_history_free(mkd_history *h);
/* Records a committed pose (called by the worker after the journal). The
 * previous handle set tells what changed; rs (NULL or K 0: none) is a
 * region session's solver state, kept to solve the pose again. 0, or -1
 * with msg (store). */
int mkd_history_commit(mkd_history *hist, uint64_t pose, const mkd_handle *prev, size_t nprev,
                       const mkd_handle *h, size_t n, const double *w, const mkd_region_state *rs,
                       const double *positions, const char *client, const char *client_name, char *msg,
                       size_t msz);
/* Copies pose n's record (deep: free with mkd_hist_pose_free). 0; -1
 * unknown; -2 no longer kept (memory mode); -3 out of memory. */
int mkd_history_get(mkd_history *h, uint64_t n, mkd_hist_pose *out);
void mkd_hist_pose_free(mkd_hist_pose *p);
/* Pose n's positions (3 V, malloc'd into *pos) and weights: the cache,
 * the store's copy, or one solve of its handles warm-started at its
 * weights. *how: "memory" | "stored" | "solved". 0, or <0 as
 * mkd_history_get, or -4 when the solve failed (msg). */
int mkd_history_positions(mkd_history *h, uint64_t n, double **pos, double **w, const char **how,
                          char *msg, size_t msz);
/* Poses kept: first and last pose number and count (0 when none). */
void mkd_history_range(mkd_history *h, uint64_t *first, uint64_t *last, size_t *count);
/* "data-dir" or "memory", and the number of poses kept in memory mode. */
const char *mkd_history_storage(const mkd_history *h, size_t *keep);
/* Lists poses from..from+limit-1 as a JSON array (appended to b). */
struct mmsg_buf;
void mkd_history_list_json(mkd_history *h, uint64_t from, size_t limit, struct mmsg_buf *b,
                           uint64_t *next);
/* Adds a note (checked by the caller) and journals it. 0; -1 store error
 * (msg); -2 at the cap. The note's JSON object is appended to out
 * (mkd_session_add_note also broadcasts it). */
int mkd_history_add_note(mkd_history *h, uint64_t pose, long long vertex, const char *text,
                         const char *author, struct mmsg_buf *out, char *msg, size_t msz);
/* Notes from id `from`, at most limit, as a JSON array. */
void mkd_history_notes_json(mkd_history *h, uint64_t from, size_t limit, struct mmsg_buf *b,
                            size_t *total, uint64_t *next);
/* One note as the JSON object of the "note" message's "note" field. */
void mkd_note_json(const mkd_note *n, struct mmsg_buf *b);

/* Starts `threads` more workers (0: only sets the pool up; sessions then
 * queue until workers are added). 0, or -1. */
int mkd_pool_start(mkd_daemon *d, int threads);
/* Waits until no session is queued or running, then stops the workers. */
void mkd_pool_stop(mkd_daemon *d);
/* A new session with a fresh id and one fresh token per role (written
 * into tokens, 33 bytes each). */
mkd_session *mkd_session_new(mkd_daemon *d, mkd_model *model, meshik_mode mode,
                             double soft_weight, int regions, size_t bones, char tokens[MKD_ROLE_COUNT][40],
                             meshik_error *err);
/* A session restored from the store (model: its model), not ready; takes
 * over ss->handles and ss->weights (also on failure). */
mkd_session *mkd_session_restore(mkd_daemon *d, mkd_model *model, mkd_stored_session *ss);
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
int mkd_session_edit(mkd_session *s, mkd_subscriber *ws, const mkd_handle *entries, size_t count,
                     int replace, uint64_t seq);
/* Adds/removes a WebSocket client; add sends welcome + state. */
int mkd_session_join(mkd_session *s, mkd_subscriber *ws);
void mkd_session_leave(mkd_session *s, mkd_subscriber *ws);

/* Accessors (the session's id and model never change). */
const char *mkd_session_id(const mkd_session *s);
mkd_model *mkd_session_model(const mkd_session *s);
uint64_t mkd_session_pose(mkd_session *s);
mkd_history *mkd_session_history(mkd_session *s);
/* What s keeps between solves (bytes, for /metrics). */
size_t mkd_session_kept_bytes(const mkd_session *s);
/* Workers solving now, and sessions waiting for one. */
void mkd_pool_load(mkd_daemon *d, int *busy, size_t *queued);
/* The settings the store keeps of s. */
void mkd_session_record_of(const mkd_session *s, mkd_session_record *rec);
/* Appends the session's state as GET /v1/sessions/{id} answers it to a
 * token of `role` (b->failed out of memory). */
void mkd_session_json(mkd_session *s, int role, mmsg_buf *b);
/* Adds a note (mkd_history_add_note) and broadcasts it to the clients. */
int mkd_session_add_note(mkd_session *s, uint64_t pose, long long vertex, const char *text,
                         const char *author, mmsg_buf *note_out, char *msg, size_t msz);
/* Journals a new session (its create); 0 or -1 with msg. */
int mkd_session_store(mkd_session *s, char *msg, size_t msz);
/* Deletes the session's files from the store. */
void mkd_session_unstore(mkd_session *s);
/* 0 unchanged in the store, 1 written by another replica since, -1 gone;
 * 1 also once a commit found this copy stale. */
int mkd_session_store_changed(mkd_session *s);

#endif /* MESHIKD_SESSION_H */
