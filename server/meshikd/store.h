/*
 * store.h - the durable store under --data-dir (store.c): model records
 * and blobs, session journals, pose caches and histories, as plain records
 * in and out. It calls only util; building models and sessions out of the
 * records is the registry's work (registry.c).
 */
#ifndef MESHIKD_STORE_H
#define MESHIKD_STORE_H

#include "util.h"

typedef struct mkd_store mkd_store;

/* What a model's record holds (models/<id>.json). */
typedef struct mkd_model_record {
	char id[24];
	char *name;              /* malloc'd (load: the caller's to free) */
	char blob[65];           /* SHA-256 of its stored content ("" unstored) */
	double preprocess_ms;
	size_t memory_bytes;
	size_t vertex_count, triangle_count, example_count, component_count;
	size_t collapsed_count;  /* triangles collapsed to zero area, summed over the examples */
	double bmin[3], bmax[3];
} mkd_model_record;

/* A session's settings: the journal's open record. */
typedef struct mkd_session_record {
	char id[24];
	char model[24];
	meshik_mode mode;
	double soft_weight;
	int regions;             /* 0/1: one weight vector */
	size_t bones;            /* "reduced": B asked for (0: the default) */
	unsigned char token_hash[MKD_ROLE_COUNT][32];
} mkd_session_record;

/* A session's journal as this process last wrote or read it, under lock:
 * a different stat means another replica wrote it since. */
typedef struct mkd_journal {
	pthread_mutex_t lock;
	const char *id;          /* the session's id (its buffer outlives the journal) */
	size_t vertex_count, example_count;
	mkd_file_version ver;
	size_t records;
} mkd_journal;

/* A stored session as read back: settings, the last good state, and the
 * journal's stat. handles and weights are malloc'd (the caller's). */
typedef struct mkd_stored_session {
	mkd_session_record rec;
	uint64_t pose;
	mkd_handle *handles;     /* sorted by vertex */
	size_t handle_count;
	double *weights;
	size_t weight_count;
	size_t records;          /* journal records read (compaction is due past a torn tail) */
	mkd_file_version ver;
	const char *torn;        /* why the replay stopped early, or NULL */
	size_t good_bytes;       /* where it stopped */
	size_t good_records;
	/* a region session's solver state at that pose (mkd_region_state;
	 * region_count 0: none journaled). region_weights malloc'd (the caller's). */
	double *region_weights;  /* region_count x weight_count, region-major */
	size_t region_count;
	double region_scale;
} mkd_stored_session;

/* What a region session's journal keeps beside the mean weights, so that a
 * restored session resumes where it was (meshik_solver_region_weights and
 * meshik_solver_region_scale after the solve): K x E weights, region-major,
 * and the regularisation's unit. K 0: none (the paper, or no solve yet). */
typedef struct mkd_region_state {
	const double *W;
	size_t K;
	double scale;
} mkd_region_state;

int mkd_store_open(mkd_daemon *d);  /* 0 (also without --data-dir), -1 with a message */
void mkd_store_close(mkd_daemon *d);
/* Calls fn(arg, id) for every stored model (sessions = 0) or session (1). */
void mkd_store_each(mkd_daemon *d, int sessions, void (*fn)(void *arg, const char *id), void *arg);
void mkd_store_token_hash(const char *token, unsigned char out[32]);
/* Reports a corrupt file once per version: a "store: skipped" line and a
 * count (session_id: remembers that session's journal as bad). */
void mkd_store_skipped(mkd_daemon *d, const char *session_id, const char *fmt, ...)
	MKD_PRINTF(3, 4);

/* A session's region state in a journal or history record: appends
 * ,"region_weights":[count x ne],"region_scale":scale to b (17 digits:
 * bit for bit). */
void mkd_region_state_json(mmsg_buf *b, const double *W, size_t count, size_t ne, double scale);
/* Reads it back from record o: 0 with *W NULL and *count 0 when both
 * fields are absent; 0 with *W malloc'd (the caller's) when both are
 * valid (count x ne finite numbers, count <= 256, scale finite and
 * >= 0); -1 otherwise, with nothing allocated. */
int mkd_region_state_parse(const struct cJSON *o, size_t ne, double **W, size_t *count, double *scale);

/* The record's fields as JSON: the stored record (plus "blob") and the
 * model summary of GET /v1/models (plus what ep_models.c adds). */
struct cJSON *mkd_model_record_json(const mkd_model_record *rec);
/* Writes the model's blob (fills rec->blob) and record, durably. 0 or -1. */
int mkd_store_put_model(mkd_daemon *d, mkd_model_record *rec, const meshik_model_desc *desc,
                        char *msg, size_t msz);
/* A stored model's record into *out (0), or -1 (absent, or corrupt and reported). */
int mkd_store_load_model(mkd_daemon *d, const char *id, int quiet_missing, mkd_model_record *out);
/* Reads and checks the blob, and preprocesses it. */
meshik_model *mkd_store_model_data(mkd_daemon *d, const char *id, const char *blob,
                                   meshik_error *err);
int mkd_store_model_exists(mkd_daemon *d, const char *id);
void mkd_store_delete_model(mkd_daemon *d, const char *id, const char *blob);

/* Journals a new session (open + state records). 0 or -1. */
int mkd_store_session_create(mkd_daemon *d, mkd_journal *j, const mkd_session_record *rec,
                             uint64_t pose, const mkd_handle *h, size_t n, const double *w,
                             char *msg, size_t msz);
/* The outcome of journaling a commit. */
typedef enum mkd_commit_status {
	MKD_COMMIT_OK = 0,
	MKD_COMMIT_FAILED = -1,  /* a write failed: the update is refused */
	MKD_COMMIT_STALE = -2,   /* another replica wrote or deleted the journal since: this copy
	                            is stale and must not write */
} mkd_commit_status;
/* Journals a committed state (and its pose in the pose cache). */
mkd_commit_status mkd_store_session_commit(mkd_daemon *d, mkd_journal *j,
                                           const mkd_session_record *rec, uint64_t pose,
                                           const mkd_handle *h, size_t n, const double *w,
                                           const double *positions, char *msg, size_t msz);
/* mkd_store_session_commit with a region session's state (rs NULL or K 0:
 * none), journaled in the state record beside the weights. */
mkd_commit_status mkd_store_session_commit_regions(mkd_daemon *d, mkd_journal *j,
                                                   const mkd_session_record *rec, uint64_t pose,
                                                   const mkd_handle *h, size_t n, const double *w,
                                                   const mkd_region_state *rs, const double *positions,
                                                   char *msg, size_t msz);
/* Removes every file of the session (j NULL: no journal state to reset). */
void mkd_store_session_delete(mkd_daemon *d, const char *id, mkd_journal *j);
/* 0 unchanged, 1 written by someone else since, -1 gone. */
int mkd_store_session_changed(mkd_daemon *d, mkd_journal *j);
/* A stored session into *out: 0, or -1 (absent, or corrupt and reported). */
int mkd_store_load_session(mkd_daemon *d, const char *id, int quiet_missing,
                           mkd_stored_session *out);
/* The cached positions of pose `pose`: 0, or -1 (absent, stale, corrupt). */
int mkd_store_load_pose(mkd_daemon *d, const mkd_journal *j, uint64_t pose, double *positions);

/* History: <id>.hist (every pose and note, never compacted) and <id>.hpos
 * (every pose's positions). Appends one JSON record (framed like the
 * journal's) and, with positions, pose's positions. 0, or -1 with msg. */
int mkd_store_history_append(mkd_daemon *d, const mkd_journal *j, const char *json, size_t len,
                             uint64_t pose, const double *positions, char *msg, size_t msz);
/* Calls fn(arg, json, len) for every good record of <id>.hist, in order
 * (a torn tail ends it). 0 (also for no file). */
int mkd_store_history_read(mkd_daemon *d, const mkd_journal *j,
                           void (*fn)(void *arg, const char *json, size_t len), void *arg);
/* Pose `pose`'s positions from <id>.hpos: 0, or -1 (absent or corrupt). */
int mkd_store_history_pose(mkd_daemon *d, const mkd_journal *j, uint64_t pose,
                           double *positions);

#endif /* MESHIKD_STORE_H */
