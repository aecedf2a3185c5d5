/*
 * model.h - the model layer: a model as the daemon holds it (summary,
 * lazily loaded solver data, reduced models, mirror cache) in model.c;
 * the factor cache (cache.c), reduced models (reduced.c), and meshes in
 * and positions out (meshin.c). Calls util and store.
 */
#ifndef MESHIKD_MODEL_H
#define MESHIKD_MODEL_H

#include "store.h"

#define MKD_REDUCED_KINDS 8

struct mkd_model {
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
};

/* reduced.c: the reduced model of m with `bones` bones (0: the default),
 * built on first use and cached with m; retained (release it), or NULL
 * with err. Builds are counted in d's metrics. */
meshik_reduced *mkd_model_reduced(mkd_daemon *d, mkd_model *m, size_t bones, meshik_error *err);
/* The infos of m's cached reduced models (at most max); returns the count. */
size_t mkd_model_reduced_infos(mkd_model *m, meshik_reduced_info *out, size_t max);

mkd_model *mkd_model_retain(mkd_model *m);
void mkd_model_release(mkd_model *m);
/* Loads a restored model's solver data on first use. 0, or -1 with err. */
int mkd_model_ensure(mkd_daemon *d, mkd_model *m, meshik_error *err);

/* A model with a fresh random id, not registered (takes over `model`). */
mkd_model *mkd_model_new(mkd_daemon *d, meshik_model *model, const char *name);
/* A stored model's record as an unloaded, unregistered model (takes over
 * rec->name); NULL out of memory. */
mkd_model *mkd_model_from_record(mkd_model_record *rec);
/* The record the store keeps of m (name borrowed from m). */
void mkd_model_record_of(const mkd_model *m, mkd_model_record *rec);
/* Writes m's blob (fills m->blob) and record to the store, durably. 0 or -1. */
int mkd_model_store(mkd_daemon *d, mkd_model *m, const meshik_model_desc *desc, char *msg,
                    size_t msz);
/* Logs one warning line per example of m (loaded) with triangles collapsed
 * to zero area: how many, and the first. */
void mkd_log_collapsed(const mkd_model *m);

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

#endif /* MESHIKD_MODEL_H */
