/*
 * session.c - posing sessions: state, edits, coalescing (latest wins per
 * vertex) and the worker pool; poses go to subscribers (DESIGN.md,
 * "Sessions").
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "session.h"
#include "mmsg.h"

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

	mkd_journal j;           /* its journal in the store (store.c) */
	atomic_int stale;        /* a commit found another replica wrote the journal */

	/* Committed state (the last successful solve), under lock. */
	uint64_t pose;
	mkd_handle *handles;     /* sorted by vertex */
	size_t handle_count;
	double *positions;       /* 3 V */
	double *weights;         /* E (with regions: their area-weighted mean) */
	double *region_weights;  /* region_count x E, region-major (NULL: none) */
	size_t region_count;
	uint32_t *region_labels; /* V: each vertex's dominant region (with region_weights) */
	/* A restored region session's journaled solver state (mkd_region_state),
	 * given to the solver by mkd_session_ready, then freed. */
	double *restored_W;
	size_t restored_K;
	double restored_scale;
	meshik_solve_stats last_stats;
	const char *last_factor;

	/* Pending operations (session.c), under lock. */
	struct mkd_op *ops_head, *ops_tail;
	size_t ops_count;
	int queued, running, closed;

	/* WebSocket clients, under lock. */
	mkd_subscriber **clients;
	size_t client_count, client_cap;
	unsigned next_client;

	struct mkd_session *pool_next; /* worker queue link (pool lock) */

	/* Poses and notes (history.c), under its own lock. */
	struct mkd_history *hist;
};

typedef struct mkd_answer {
	char client[16];
	uint32_t seq;
} mkd_answer;

typedef struct mkd_op {
	struct mkd_op *next;
	int from_empty;
	int http;
	mkd_handle *entries;   /* sorted by vertex, one per vertex */
	size_t count;
	mkd_answer *answers;   /* WebSocket clients included and their latest seq */
	size_t answer_count;
	mkd_result *waiter;    /* HTTP */
	uint64_t seq;
	int settle;            /* queued by settle_after: no edit, the same handles */
} mkd_op;

static void note_memory(mkd_session *s);
static void append_op(mkd_session *s, mkd_op *op);

static void op_free(mkd_op *op)
{
	if (!op)
		return;
	free(op->entries);
	free(op->answers);
	free(op);
}

static int cmp_handle(const void *a, const void *b)
{
	uint32_t x = ((const mkd_handle *)a)->vertex, y = ((const mkd_handle *)b)->vertex;
	return x < y ? -1 : x > y;
}

/*
 * Merges sorted `add` into sorted `base` (latest wins per vertex). With
 * drop_removes, entries that say "remove" are applied (deleted from the
 * result) instead of kept as edits. Returns a malloc'd array (count in
 * *out_count) or NULL on out of memory.
 */
static mkd_handle *merge(const mkd_handle *base, size_t nb, const mkd_handle *add, size_t na,
                         int drop_removes, size_t *out_count)
{
	mkd_handle *out = malloc((nb + na + 1) * sizeof *out);
	if (!out)
		return NULL;
	size_t i = 0, j = 0, k = 0;
	while (i < nb || j < na) {
		const mkd_handle *h;
		if (j >= na || (i < nb && base[i].vertex < add[j].vertex)) {
			h = &base[i++];
		} else if (i >= nb || add[j].vertex < base[i].vertex) {
			h = &add[j++];
		} else {
			h = &add[j++];
			i++;
		}
		if (drop_removes && h->remove)
			continue;
		out[k++] = *h;
	}
	*out_count = k;
	return out;
}

/* ------------------------------------------------------------------------ */
/* Lifetime                                                                 */
/* ------------------------------------------------------------------------ */

/* The parts every session has, ready or not. */
static mkd_session *session_alloc(mkd_daemon *d, mkd_model *model, meshik_mode mode,
                                  double soft_weight, int regions, size_t bones)
{
	mkd_session *s = calloc(1, sizeof *s);
	if (!s)
		return NULL;
	s->model = mkd_model_retain(model);
	s->mode = mode;
	s->soft_weight = soft_weight;
	s->regions = regions;
	s->bones = bones;
	s->d = d;
	s->last_factor = "none";
	atomic_store(&s->refcount, 1);
	pthread_mutex_init(&s->lock, NULL);
	pthread_cond_init(&s->cond, NULL);
	pthread_mutex_init(&s->ready_lock, NULL);
	pthread_mutex_init(&s->j.lock, NULL);
	s->j.id = s->id;
	s->j.vertex_count = model->vertex_count;
	s->j.example_count = model->example_count;
	s->hist = mkd_history_new(d, &s->j, model, mode, soft_weight, regions);
	if (!s->hist) {
		mkd_session_release(s);
		return NULL;
	}
	return s;
}

/* Makes the solver (s->ready_lock held or s not yet shared). */
static int make_solver(mkd_session *s, meshik_error *err)
{
	meshik_solver_options opt;
	meshik_solver_options_default(&opt);
	opt.mode = s->mode;
	opt.soft_weight = s->soft_weight;
	opt.regions = s->regions;
	opt.bones = s->bones;
	if (mkd_model_ensure(s->d, s->model, err))
		return -1;
	s->solver = meshik_solver_create(s->model->model, &opt, err);
	return s->solver ? 0 : -1;
}

mkd_session *mkd_session_new(mkd_daemon *d, mkd_model *model, meshik_mode mode,
                             double soft_weight, int regions, size_t bones, char tokens[MKD_ROLE_COUNT][40],
                             meshik_error *err)
{
	mkd_session *s = session_alloc(d, model, mode, soft_weight, regions, bones);
	if (!s) {
		snprintf(err->message, sizeof err->message, "out of memory");
		err->code = MESHIK_ENOMEM;
		return NULL;
	}
	size_t nv = model->vertex_count, ne = model->example_count;
	if (make_solver(s, err)) {
		mkd_session_release(s);
		return NULL;
	}
	s->positions = malloc(3 * nv * sizeof(double));
	s->weights = calloc(ne ? ne : 1, sizeof(double));
	/* 64 random bits of id (unique across replicas sharing a store) and
	 * 128 per token. */
	s->id[0] = 's';
	int rnd_failed = mkd_random_hex(s->id + 1, 8);
	for (int r = 0; r < MKD_ROLE_COUNT && !rnd_failed; r++)
		rnd_failed = mkd_random_hex(tokens[r], 16);
	if (!s->positions || !s->weights || rnd_failed) {
		err->code = MESHIK_ENOMEM;
		snprintf(err->message, sizeof err->message, "out of memory");
		mkd_session_release(s);
		return NULL;
	}
	for (int r = 0; r < MKD_ROLE_COUNT; r++)
		mkd_store_token_hash(tokens[r], s->token_hash[r]);
	memcpy(s->positions, meshik_solver_positions(s->solver), 3 * nv * sizeof(double));
	memcpy(s->weights, meshik_solver_weights(s->solver), ne * sizeof(double));
	note_memory(s);
	atomic_store(&s->ready, 1);
	return s;
}

mkd_session *mkd_session_restore(mkd_daemon *d, mkd_model *model, mkd_stored_session *ss)
{
	const mkd_session_record *rec = &ss->rec;
	mkd_session *s = session_alloc(d, model, rec->mode, rec->soft_weight, rec->regions, rec->bones);
	if (!s) {
		free(ss->handles);
		free(ss->weights);
		free(ss->region_weights);
		return NULL;
	}
	snprintf(s->id, sizeof s->id, "%s", rec->id);
	memcpy(s->token_hash, rec->token_hash, sizeof s->token_hash);
	s->pose = ss->pose;
	s->handles = ss->handles;
	s->handle_count = ss->handle_count;
	s->weights = ss->weights;
	s->restored_W = ss->region_weights;
	s->restored_K = ss->region_count;
	s->restored_scale = ss->region_scale;
	s->j.records = ss->records;
	s->j.ver = ss->ver;
	s->last_factor = "restored";
	return s;
}

/* The solver at the journaled state: positions pos, the journaled weights, and for a region
 * session its journaled region weights and unit (for the journaled handles, set first). Then
 * meshik_solver_weights are what the session reported before. */
static int warm_start(mkd_session *s, const mkd_handle_view *hv, const double *pos, meshik_error *err)
{
	if (!s->restored_K)
		return meshik_solver_set_warm_start(s->solver, pos, s->weights, err);
	int rc = meshik_solver_set_handles(s->solver, hv->vertices, hv->positions, s->handle_count, err);
	if (rc == 0)
		rc = meshik_solver_set_region_warm_start(s->solver, pos, s->restored_W, s->restored_K,
		                                         s->restored_scale, err);
	if (rc == MESHIK_EINVAL) /* not this handle set's regions: start them from the mean, as before */
		rc = meshik_solver_set_warm_start(s->solver, pos, s->weights, err);
	return rc;
}

/* The pose solved again from the journaled handles, warm-started at the journaled weights (which the
 * session keeps: what it reported before), on its own work space: on the requesting thread. */
static int solve_again(mkd_session *s, const mkd_handle_view *hv, double *pos, meshik_error *err)
{
	meshik_solve_stats st;
	int rc = -1;
	memcpy(pos, meshik_solver_positions(s->solver), 3 * s->model->vertex_count * sizeof *pos);
	meshik_workspace *ws = meshik_workspace_create(1, err);
	if (ws && warm_start(s, hv, pos, err) == 0 &&
	    meshik_solver_set_handles(s->solver, hv->vertices, hv->positions, s->handle_count, err) == 0 &&
	    meshik_solver_solve_with(s->solver, ws, pos, NULL, &st, err) == 0)
		rc = 0;
	meshik_workspace_destroy(ws);
	return rc;
}

static void keep_region_weights(mkd_session *s);

/* The pose of a restored session: the pose cache when it holds this very pose; the reference when
 * there is no handle; else solve_again. */
static int restored_pose(mkd_session *s, double *pos, const char **how, meshik_error *err)
{
	size_t nv = s->model->vertex_count;
	if (s->handle_count == 0) {
		memcpy(pos, meshik_solver_positions(s->solver), 3 * nv * sizeof *pos);
		return 0;
	}
	mkd_handle_view hv;
	if (mkd_handle_view_init(&hv, s->handles, s->handle_count)) {
		*err = (meshik_error){MESHIK_ENOMEM, "out of memory"};
		return -1;
	}
	int rc;
	if (mkd_store_load_pose(s->d, &s->j, s->pose, pos) == 0) {
		rc = warm_start(s, &hv, pos, err);
		*how = "pose cache";
	} else {
		*how = "solved again";
		rc = solve_again(s, &hv, pos, err);
	}
	mkd_handle_view_free(&hv);
	return rc;
}

int mkd_session_ready(mkd_session *s, unsigned *status, const char **code, char *msg,
                      size_t msz)
{
	if (atomic_load(&s->ready))
		return 0;
	pthread_mutex_lock(&s->ready_lock);
	int rc = 0;
	if (!atomic_load(&s->ready)) {
		meshik_error err = {0, ""};
		double t0 = mkd_now_ms();
		size_t nv = s->model->vertex_count, nh = s->handle_count;
		double *pos = malloc(3 * nv * sizeof *pos);
		const char *how = "reference";
		rc = -1;
		if (!pos)
			err = (meshik_error){MESHIK_ENOMEM, "out of memory"};
		else if (make_solver(s, &err) == 0)
			rc = restored_pose(s, pos, &how, &err);
		if (rc == 0) {
			pthread_mutex_lock(&s->lock);
			s->positions = pos;
			pos = NULL;
			keep_region_weights(s);
			free(s->restored_W);
			s->restored_W = NULL;
			s->restored_K = 0;
			pthread_mutex_unlock(&s->lock);
			atomic_store(&s->ready, 1);
			atomic_fetch_add(&s->d->metrics.store_loads, 1);
			mkd_log("session %s: restored at pose %llu with %zu handles (%s) in %.1f ms", s->id,
			        (unsigned long long)s->pose, nh, how, mkd_now_ms() - t0);
		} else {
			meshik_solver_destroy(s->solver);
			s->solver = NULL;
			mkd_status_of_meshik(err.code, status, code);
			snprintf(msg, msz, "session %s could not be restored: %s", s->id, err.message);
		}
		free(pos);
	}
	pthread_mutex_unlock(&s->ready_lock);
	return rc;
}

mkd_session *mkd_session_retain(mkd_session *s)
{
	if (s)
		atomic_fetch_add(&s->refcount, 1);
	return s;
}

void mkd_session_release(mkd_session *s)
{
	if (!s || atomic_fetch_sub(&s->refcount, 1) != 1)
		return;
	while (s->ops_head) {
		mkd_op *op = s->ops_head;
		s->ops_head = op->next;
		op_free(op);
	}
	meshik_solver_destroy(s->solver);
	mkd_model_release(s->model);
	free(s->handles);
	free(s->positions);
	free(s->weights);
	free(s->region_weights);
	free(s->region_labels);
	free(s->restored_W);
	free(s->clients);
	mkd_history_free(s->hist);
	pthread_mutex_destroy(&s->lock);
	pthread_cond_destroy(&s->cond);
	pthread_mutex_destroy(&s->ready_lock);
	pthread_mutex_destroy(&s->j.lock);
	free(s);
}

int mkd_session_role(const mkd_session *s, const char *token)
{
	if (!token || strlen(token) > 256)
		return -1;
	unsigned char h[32];
	mkd_store_token_hash(token, h);
	int role = -1;
	/* Every role is compared in full, whatever matches: the time does not
	 * tell which role (or how much of a hash) a guess hit. */
	for (int r = MKD_ROLE_COUNT - 1; r >= 0; r--) {
		unsigned char diff = 0;
		for (int i = 0; i < 32; i++)
			diff |= (unsigned char)(s->token_hash[r][i] ^ h[i]);
		if (diff == 0)
			role = r;
	}
	return role;
}

static void fail_result(mkd_result *res, int status, const char *code, const char *msg)
{
	res->status = status;
	snprintf(res->code, sizeof res->code, "%s", code);
	snprintf(res->message, sizeof res->message, "%s", msg);
	res->done = 1;
}

void mkd_session_close(mkd_session *s, unsigned code, const char *reason)
{
	pthread_mutex_lock(&s->lock);
	s->closed = 1;
	/* Pending operations that no worker has taken: answer their waiters. */
	mkd_op *op = s->ops_head;
	s->ops_head = s->ops_tail = NULL;
	s->ops_count = 0;
	while (op) {
		mkd_op *next = op->next;
		if (op->waiter)
			fail_result(op->waiter, 404, "not_found", "the session was closed");
		op_free(op);
		op = next;
	}
	for (size_t i = 0; i < s->client_count; i++)
		s->clients[i]->ops->close(s->clients[i], code, reason);
	pthread_cond_broadcast(&s->cond);
	pthread_mutex_unlock(&s->lock);
}

void mkd_result_free(mkd_result *res)
{
	free(res->positions);
	free(res->weights);
	free(res->region_weights);
	res->positions = res->weights = res->region_weights = NULL;
	res->region_count = 0;
}

/* ------------------------------------------------------------------------ */
/* Worker pool                                                              */
/* ------------------------------------------------------------------------ */

/* Call with s->lock held. */
static void schedule(mkd_session *s)
{
	if (s->queued || s->running || !s->ops_head)
		return;
	mkd_daemon *d = s->d;
	s->queued = 1;
	mkd_session_retain(s);
	pthread_mutex_lock(&d->pool_lock);
	s->pool_next = NULL;
	if (d->pool_tail)
		d->pool_tail->pool_next = s;
	else
		d->pool_head = s;
	d->pool_tail = s;
	pthread_cond_signal(&d->pool_cond);
	pthread_mutex_unlock(&d->pool_lock);
}

/* The solver's per-region weights into the committed state (s->lock held,
 * by the worker that ran the solve). Out of memory: none are reported
 * (the mean in s->weights still is). */
static void keep_region_weights(mkd_session *s)
{
	size_t K = meshik_solver_region_count(s->solver), ne = s->model->example_count;
	if (K != s->region_count) {
		free(s->region_weights);
		s->region_weights = K ? malloc(K * ne * sizeof(double)) : NULL;
		s->region_count = s->region_weights ? K : 0;
	}
	if (s->region_count && !s->region_labels)
		s->region_labels = malloc(s->model->vertex_count * sizeof(uint32_t));
	if (s->region_count && !s->region_labels)
		s->region_count = 0;
	if (s->region_count) {
		memcpy(s->region_weights, meshik_solver_region_weights(s->solver), K * ne * sizeof(double));
		meshik_solver_region_labels(s->solver, s->region_labels, NULL);
	}
}

static void solved_message(mkd_session *s, mmsg_buf *b, uint32_t seq, const mkd_answer *answers,
                           size_t nanswers)
{
	mkd_handle_view hv;
	int hv_failed = mkd_handle_view_init(&hv, s->handles, s->handle_count);
	mmsg_answer *ans = malloc((nanswers + 1) * sizeof *ans);
	if (hv_failed || !ans) {
		b->failed = 1;
	} else {
		for (size_t i = 0; i < nanswers; i++) {
			ans[i].client = answers[i].client;
			ans[i].seq = answers[i].seq;
		}
		mmsg_solved m = {
		    .pose = s->pose, .seq = seq, .answers = ans, .answer_count = nanswers,
		    .iterations = s->last_stats.iterations, .converged = s->last_stats.converged,
		    .residual = s->last_stats.residual, .weights = s->weights,
		    .weight_count = s->model->example_count, .solve_ms = s->last_stats.solve_ms,
		    .factor = s->last_factor,
		    .handles = hv.list};
		mmsg_build_solved_regions(b, &m, s->region_weights, s->region_count);
	}
	mkd_handle_view_free(&hv);
	free(ans);
}

/* Sends the pose just committed to every client. Call with s->lock held. */
static void broadcast_pose(mkd_session *s, const mkd_op *op)
{
	mmsg_buf b = {0};
	for (size_t i = 0; i < s->client_count; i++) {
		mkd_subscriber *ws = s->clients[i];
		for (size_t k = 0; k < op->answer_count; k++)
			if (!strcmp(op->answers[k].client, ws->id) && op->answers[k].seq > ws->seq_included)
				ws->seq_included = op->answers[k].seq;
		solved_message(s, &b, (uint32_t)ws->seq_included, op->answers, op->answer_count);
		if (!b.failed)
			ws->ops->send_pose(ws, b.data, b.len, s->positions, ws->seq_included, 1);
	}
	mmsg_buf_free(&b);
}

/* Call with s->lock held: tells the clients of a failed operation why. */
static void broadcast_error(mkd_session *s, const mkd_op *op, const char *code, const char *msg)
{
	mmsg_buf b = {0};
	for (size_t i = 0; i < s->client_count; i++) {
		mkd_subscriber *ws = s->clients[i];
		for (size_t k = 0; k < op->answer_count; k++)
			if (!strcmp(op->answers[k].client, ws->id)) {
				mmsg_build_ws_error(&b, op->answers[k].seq, code, msg);
				if (!b.failed)
					ws->ops->send_text(ws, b.data, b.len);
			}
	}
	mmsg_buf_free(&b);
}

/* What a session keeps between solves (its solver's state, its committed
 * pose, weights and handles), and one factor's bytes, for /metrics and the
 * model summary. */
static void note_memory(mkd_session *s)
{
	size_t nv = s->model->vertex_count, ne = s->model->example_count;
	size_t bytes = sizeof *s + meshik_solver_memory_bytes(s->solver) + (3 * nv + ne) * sizeof(double) +
	               s->handle_count * sizeof(mkd_handle);
	atomic_store(&s->kept_bytes, bytes);
	atomic_store(&s->model->session_bytes, bytes);
	meshik_factor *f = meshik_solver_factor(s->solver);
	if (f) {
		meshik_factor_info info;
		meshik_factor_get_info(f, &info);
		atomic_store(&s->model->factor_bytes, info.memory_bytes);
	}
}

/* Who an operation is from, for the history: "http", or the first
 * WebSocket client it answers and that client's name. s->lock held. */
static void op_client(mkd_session *s, const mkd_op *op, char *id, size_t idsz, char *name,
                      size_t namesz)
{
	snprintf(id, idsz, "%s", op->settle ? "settle" : op->http || !op->answer_count ? "http" : op->answers[0].client);
	name[0] = 0;
	for (size_t i = 0; i < s->client_count && !op->http; i++)
		if (!strcmp(s->clients[i]->id, id))
			snprintf(name, namesz, "%s", s->clients[i]->name);
}

/* One operation on its way through a worker: the handle set it makes,
 * the solve's outputs and how it went. */
typedef struct mkd_job {
	mkd_op *op;
	mkd_handle *set;         /* committed handles + the operation */
	size_t nset;
	double *pos, *w;
	meshik_solve_stats st;
	meshik_error err;
	const char *factor;      /* "reused" | "cached" | "modified" | "full" | "subspace" */
	int rc;                  /* MESHIK_* */
	mkd_commit_status stored;
	char client[48], client_name[64];
} mkd_job;

/* Takes the next operation of s and merges it into the committed set. 0,
 * or -1 when there is none (or s is closed): s->running is then cleared. */
static int take_op(mkd_session *s, mkd_job *j)
{
	pthread_mutex_lock(&s->lock);
	mkd_op *op = s->ops_head;
	if (!op || s->closed) {
		s->running = 0;
		pthread_mutex_unlock(&s->lock);
		return -1;
	}
	s->ops_head = op->next;
	if (!s->ops_head)
		s->ops_tail = NULL;
	s->ops_count--;
	j->op = op;
	j->set = op->from_empty ? merge(NULL, 0, op->entries, op->count, 1, &j->nset)
	                        : merge(s->handles, s->handle_count, op->entries, op->count, 1, &j->nset);
	op_client(s, op, j->client, sizeof j->client, j->client_name, sizeof j->client_name);
	pthread_mutex_unlock(&s->lock);
	return 0;
}

/* The factor for the handle set: the solver's own, the model's reduced
 * model ("reduced"), or one from the cache. */
static int prepare_factor(mkd_daemon *d, mkd_session *s, const mkd_handle_view *hv, mkd_job *j)
{
	int rc = MESHIK_OK;
	if (s->mode == MESHIK_REDUCED && !meshik_solver_reduced(s->solver)) {
		/* the model's cached reduced model, built by the first session that needs it */
		meshik_reduced *red = mkd_model_reduced(d, s->model, s->bones, &j->err);
		rc = red ? meshik_solver_use_reduced(s->solver, red, &j->err) : j->err.code;
		meshik_reduced_release(red);
	}
	if (rc == MESHIK_OK && meshik_solver_needs_factor(s->solver)) {
		meshik_factor *f = mkd_cache_get(d->cache, s->model->serial, hv->vertices, j->nset,
		                                 s->soft_weight);
		if (f) {
			if (meshik_solver_use_factor(s->solver, f, NULL) == MESHIK_OK)
				j->factor = "cached";
			meshik_factor_release(f);
		}
	}
	return rc;
}

/* What the solve did with the factor; a new one goes to the cache. */
static void note_factor(mkd_daemon *d, mkd_session *s, mkd_job *j)
{
	if (s->mode == MESHIK_REDUCED) {
		/* no sparse factor: the handle set's subspace projector, new or kept */
		j->factor = j->st.factor_action != MESHIK_ACTION_REUSED ? "subspace" : "reused";
	} else if (j->st.factor_action != MESHIK_ACTION_REUSED) {
		int modified = j->st.factor_action == MESHIK_ACTION_MODIFIED;
		j->factor = modified ? "modified" : "full";
		atomic_fetch_add(modified ? &d->metrics.factor_modified : &d->metrics.factor_full, 1);
		meshik_factor *f = meshik_solver_factor(s->solver);
		/* (not for a model deleted meanwhile: its entries were dropped) */
		if (f && !atomic_load(&s->model->deleted))
			mkd_cache_put(d->cache, s->model->serial, f);
	}
}

/* Solves the job's handle set (s->running is ours: the solver is too). */
static void solve_job(mkd_daemon *d, mkd_session *s, meshik_workspace *ws, long long *ws_reported,
                      mkd_job *j)
{
	size_t nv = s->model->vertex_count, ne = s->model->example_count;
	mkd_handle_view hv = {0};
	int hv_failed = j->set ? mkd_handle_view_init(&hv, j->set, j->nset) : -1;
	j->pos = malloc(3 * nv * sizeof *j->pos);
	j->w = malloc((ne + 1) * sizeof *j->w);
	j->factor = "reused";
	double t0 = mkd_now_ms();
	if (hv_failed || !j->pos || !j->w) {
		j->rc = MESHIK_ENOMEM;
		snprintf(j->err.message, sizeof j->err.message, "out of memory");
	} else {
		j->rc = meshik_solver_set_handles(s->solver, hv.vertices, hv.positions, j->nset, &j->err);
		if (j->rc == MESHIK_OK)
			j->rc = prepare_factor(d, s, &hv, j);
		if (j->rc == MESHIK_OK)
			j->rc = meshik_solver_solve_with(s->solver, ws, j->pos, j->w, &j->st, &j->err);
		if (j->rc == MESHIK_OK) {
			note_factor(d, s, j);
			note_memory(s);
		}
		/* the worker's work space as it is now, before anyone sees the
		 * answer (a client reading /metrics next must find it counted) */
		long long now = (long long)meshik_workspace_memory_bytes(ws);
		atomic_fetch_add(&d->metrics.workspace_bytes, now - *ws_reported);
		*ws_reported = now;
	}
	mkd_metrics_solve(&d->metrics, mkd_now_ms() - t0, j->rc == MESHIK_OK);
	mkd_handle_view_free(&hv);
}

/* Journals a solved job (accepted only once journaled), then adds it to
 * the history: what history lacks after a crash between the two was never
 * answered, and a history that cannot be written does not refuse an update
 * the journal already holds (it is logged). */
static void store_job(mkd_daemon *d, mkd_session *s, mkd_job *j)
{
	j->stored = MKD_COMMIT_OK;
	/* a region session's solver state too (the solver is ours until the job ends) */
	mkd_region_state rs = {meshik_solver_region_weights(s->solver), meshik_solver_region_count(s->solver),
	                       meshik_solver_region_scale(s->solver)};
	if (j->rc == MESHIK_OK && d->store) {
		/* s->pose is written by the running worker alone (us): safe to read */
		mkd_session_record rec;
		mkd_session_record_of(s, &rec);
		j->stored = mkd_store_session_commit_regions(d, &s->j, &rec, s->pose + 1, j->set, j->nset, j->w,
		                                             &rs, j->pos, j->err.message, sizeof j->err.message);
		if (j->stored != MKD_COMMIT_OK) {
			if (j->stored == MKD_COMMIT_FAILED)
				atomic_fetch_add(&d->metrics.store_errors, 1);
			mkd_log("session %s: update refused: %s", s->id, j->err.message);
			j->rc = MESHIK_EIO;
		}
	}
	char hmsg[256];
	if (j->rc == MESHIK_OK &&
	    mkd_history_commit(s->hist, s->pose + 1, s->handles, s->handle_count, j->set, j->nset, j->w, &rs,
	                       j->pos, j->client, j->client_name, hmsg, sizeof hmsg)) {
		atomic_fetch_add(&d->metrics.store_errors, 1);
		mkd_log("session %s: pose %llu not in the history: %s", s->id,
		        (unsigned long long)s->pose + 1, hmsg);
	}
}

/* Copies the committed positions and weights into res: 0, or -1 with res
 * a 503 answer. s->lock held. */
static int copy_pose(const mkd_session *s, mkd_result *res)
{
	size_t nv = s->model->vertex_count, ne = s->model->example_count;
	res->positions = malloc(3 * nv * sizeof(double));
	res->weights = malloc((ne + 1) * sizeof(double));
	if (!res->positions || !res->weights) {
		mkd_result_free(res);
		fail_result(res, 503, "too_many", "out of memory");
		return -1;
	}
	memcpy(res->positions, s->positions, 3 * nv * sizeof(double));
	memcpy(res->weights, s->weights, ne * sizeof(double));
	return 0;
}

/* The HTTP waiter's copy of the pose just committed. s->lock held. */
static void answer_waiter(mkd_session *s, const mkd_job *j, mkd_result *res)
{
	size_t ne = s->model->example_count;
	if (copy_pose(s, res))
		return;
	if (s->region_count) {
		res->region_weights = malloc(s->region_count * ne * sizeof(double));
		if (res->region_weights) {
			memcpy(res->region_weights, s->region_weights, s->region_count * ne * sizeof(double));
			res->region_count = s->region_count;
		}
	}
	res->stats = j->st;
	res->factor = j->factor;
	res->pose = s->pose;
	res->seq = j->op->seq;
	res->status = 200;
	res->done = 1;
}

/* Makes the job the committed state and tells everyone. s->lock held. */
static void commit_job(mkd_session *s, mkd_job *j)
{
	free(s->handles);
	s->handles = j->set;
	s->handle_count = j->nset;
	j->set = NULL;
	double *tmp = s->positions;
	s->positions = j->pos;
	j->pos = tmp;
	memcpy(s->weights, j->w, s->model->example_count * sizeof *j->w);
	keep_region_weights(s);
	s->last_stats = j->st;
	s->last_factor = j->factor;
	s->pose++;
	if (j->op->waiter)
		answer_waiter(s, j, j->op->waiter);
	broadcast_pose(s, j->op);
}

/* Tells the waiter and the clients why the job failed. s->lock held. */
static void fail_job(mkd_session *s, mkd_job *j)
{
	unsigned status;
	const char *code;
	mkd_status_of_meshik(j->rc, &status, &code);
	if (j->stored != MKD_COMMIT_OK) {
		status = 503;
		code = j->stored == MKD_COMMIT_STALE ? "unavailable" : "storage";
	}
	if (j->stored == MKD_COMMIT_STALE)
		snprintf(j->err.message, sizeof j->err.message,
		         "session %s moved to another replica: retry (through the load balancer)", s->id);
	if (j->op->waiter)
		fail_result(j->op->waiter, (int)status, code, j->err.message);
	broadcast_error(s, j->op, code, j->err.message);
	if (!j->op->waiter && !s->closed)
		mkd_log("session %s: update rejected: %s: %s", s->id, code, j->err.message);
}

/*
 * A region drag frame may stop short of W's optimum (the solver's
 * region_drag_lag) and leave the rest to the next frame. When no next
 * frame is queued, the pose would stay where the drag left it, so the
 * session solves its handles once more, to convergence (a solve whose
 * handles did not move converges), and publishes that pose: one settle per
 * unconverged frame, never one after a settle. s->lock held.
 */
static void settle_after(mkd_session *s, const mkd_job *j)
{
	if (j->rc != MESHIK_OK || j->st.converged || j->op->settle || !s->region_count || s->ops_head || s->closed)
		return;
	mkd_op *op = calloc(1, sizeof *op);
	if (!op)
		return; /* the unconverged pose stays: it is exact for its weights */
	op->settle = 1;
	append_op(s, op);
}

/* Runs one operation of s (s->running is ours). */
static void run_one(mkd_daemon *d, mkd_session *s, meshik_workspace *ws, long long *ws_reported)
{
	mkd_job j = {.err = {0, ""}};
	if (take_op(s, &j))
		return;
	solve_job(d, s, ws, ws_reported, &j);
	store_job(d, s, &j);
	pthread_mutex_lock(&s->lock);
	if (j.rc == MESHIK_OK)
		commit_job(s, &j);
	else
		fail_job(s, &j);
	settle_after(s, &j);
	pthread_cond_broadcast(&s->cond);
	s->running = 0;
	schedule(s);
	pthread_mutex_unlock(&s->lock);
	free(j.set);
	free(j.pos);
	free(j.w);
	op_free(j.op);
	if (j.stored == MKD_COMMIT_STALE) {
		/* Stale here: the registry's next lookup drops this copy and loads
		 * the current state from the store, and the WebSocket clients
		 * reconnect to where the load balancer sends them now. */
		atomic_store(&s->stale, 1);
		mkd_session_close(s, 1001, "session moved to another replica");
	}
}

/* Threads a solve may use now: the cores no other worker is solving on
 * (pool_lock held; pool_busy counts this worker). A queue means the
 * daemon is saturated: one each. */
static int solve_threads(const mkd_daemon *d)
{
	long ncpu = sysconf(_SC_NPROCESSORS_ONLN);
	int cores = ncpu > 0 ? (int)ncpu : 1;
	if (d->cfg.solve_threads > 0 && d->cfg.solve_threads < cores)
		cores = d->cfg.solve_threads;
	int idle = cores - d->pool_busy + 1;
	return d->pool_head || idle < 1 ? 1 : idle;
}

static void *worker_main(void *arg)
{
	mkd_daemon *d = arg;
	long ncpu = sysconf(_SC_NPROCESSORS_ONLN);
	int most = d->cfg.solve_threads > 0 ? d->cfg.solve_threads : (ncpu > 0 ? (int)ncpu : 1);
	/* the worker's own work space: every session it serves solves in it */
	meshik_workspace *ws = meshik_workspace_create(most > 256 ? 256 : most, NULL);
	long long ws_bytes = 0;
	pthread_mutex_lock(&d->pool_lock);
	for (;;) {
		while (!d->pool_head && !d->pool_stop)
			pthread_cond_wait(&d->pool_cond, &d->pool_lock);
		if (!d->pool_head && d->pool_stop)
			break;
		mkd_session *s = d->pool_head;
		d->pool_head = s->pool_next;
		if (!d->pool_head)
			d->pool_tail = NULL;
		d->pool_busy++;
		meshik_workspace_set_threads(ws, solve_threads(d));
		pthread_mutex_unlock(&d->pool_lock);

		pthread_mutex_lock(&s->lock);
		s->queued = 0;
		s->running = 1;
		pthread_mutex_unlock(&s->lock);
		if (ws)
			run_one(d, s, ws, &ws_bytes);
		else
			mkd_session_close(s, 1011, "out of memory for a solve");
		mkd_session_release(s);

		pthread_mutex_lock(&d->pool_lock);
		d->pool_busy--;
		if (!d->pool_head && d->pool_busy == 0)
			pthread_cond_broadcast(&d->pool_idle);
	}
	pthread_mutex_unlock(&d->pool_lock);
	atomic_fetch_add(&d->metrics.workspace_bytes, -ws_bytes);
	meshik_workspace_destroy(ws);
	return NULL;
}

int mkd_pool_start(mkd_daemon *d, int threads)
{
	if (!d->pool_started) {
		pthread_mutex_init(&d->pool_lock, NULL);
		pthread_cond_init(&d->pool_cond, NULL);
		pthread_cond_init(&d->pool_idle, NULL);
		d->pool_started = 1;
	}
	pthread_t *nw = realloc(d->workers, (size_t)(d->worker_count + threads + 1) * sizeof *nw);
	if (!nw)
		return -1;
	d->workers = nw;
	for (int i = 0; i < threads; i++) {
		if (pthread_create(&d->workers[d->worker_count], NULL, worker_main, d) != 0)
			return -1;
		d->worker_count++;
	}
	return 0;
}

void mkd_pool_stop(mkd_daemon *d)
{
	pthread_mutex_lock(&d->pool_lock);
	while (d->pool_head || d->pool_busy > 0)
		pthread_cond_wait(&d->pool_idle, &d->pool_lock);
	d->pool_stop = 1;
	pthread_cond_broadcast(&d->pool_cond);
	pthread_mutex_unlock(&d->pool_lock);
	for (int i = 0; i < d->worker_count; i++)
		pthread_join(d->workers[i], NULL);
	free(d->workers);
	d->workers = NULL;
	d->worker_count = 0;
}

/* ------------------------------------------------------------------------ */
/* Requests                                                                 */
/* ------------------------------------------------------------------------ */

static void append_op(mkd_session *s, mkd_op *op)
{
	op->next = NULL;
	if (s->ops_tail)
		s->ops_tail->next = op;
	else
		s->ops_head = op;
	s->ops_tail = op;
	s->ops_count++;
}

void mkd_session_replace_and_wait(mkd_session *s, const mkd_handle *handles, size_t count,
                                  uint64_t seq, mkd_result *res)
{
	memset(res, 0, sizeof *res);
	mkd_op *op = calloc(1, sizeof *op);
	mkd_handle *copy = malloc((count + 1) * sizeof *copy);
	if (!op || !copy) {
		free(op);
		free(copy);
		fail_result(res, 503, "too_many", "out of memory");
		return;
	}
	memcpy(copy, handles, count * sizeof *copy);
	qsort(copy, count, sizeof *copy, cmp_handle);
	op->entries = copy;
	op->count = count;
	op->from_empty = 1;
	op->http = 1;
	op->waiter = res;
	op->seq = seq;
	pthread_mutex_lock(&s->lock);
	if (s->closed || atomic_load(&s->d->shutting_down)) {
		pthread_mutex_unlock(&s->lock);
		op_free(op);
		fail_result(res, s->closed ? 404 : 503, s->closed ? "not_found" : "unavailable",
		            s->closed ? "the session was closed" : "the server is shutting down");
		return;
	}
	append_op(s, op);
	schedule(s);
	while (!res->done)
		pthread_cond_wait(&s->cond, &s->lock);
	pthread_mutex_unlock(&s->lock);
}

void mkd_session_snapshot(mkd_session *s, mkd_result *res)
{
	memset(res, 0, sizeof *res);
	pthread_mutex_lock(&s->lock);
	if (copy_pose(s, res)) {
		pthread_mutex_unlock(&s->lock);
		return;
	}
	res->pose = s->pose;
	res->stats = s->last_stats;
	res->factor = s->last_factor;
	pthread_mutex_unlock(&s->lock);
	res->status = 200;
	res->done = 1;
}

int mkd_session_edit(mkd_session *s, mkd_subscriber *ws, const mkd_handle *entries, size_t count,
                     int replace, uint64_t seq)
{
	mkd_handle *sorted = malloc((count + 1) * sizeof *sorted);
	if (!sorted)
		return -1;
	memcpy(sorted, entries, count * sizeof *sorted);
	qsort(sorted, count, sizeof *sorted, cmp_handle);
	pthread_mutex_lock(&s->lock);
	if (s->closed) {
		pthread_mutex_unlock(&s->lock);
		free(sorted);
		return -1;
	}
	ws->seq_latest = seq;
	mkd_op *op = s->ops_tail;
	int merged = 0;
	if (op && !op->http) {
		/* Coalesce into the waiting operation: latest wins per vertex. */
		size_t n;
		mkd_handle *m = replace ? merge(NULL, 0, sorted, count, 0, &n)
		                        : merge(op->entries, op->count, sorted, count, 0, &n);
		if (m) {
			free(op->entries);
			op->entries = m;
			op->count = n;
			if (replace)
				op->from_empty = 1;
			op->settle = 0; /* an edit now: it may be settled in turn */
			merged = 1;
			atomic_fetch_add(&s->d->metrics.ws_coalesced, 1);
		}
		free(sorted);
		sorted = NULL;
		if (!merged) {
			pthread_mutex_unlock(&s->lock);
			return -1;
		}
	} else {
		op = calloc(1, sizeof *op);
		if (!op) {
			pthread_mutex_unlock(&s->lock);
			free(sorted);
			return -1;
		}
		op->entries = sorted;
		op->count = count;
		op->from_empty = replace;
		append_op(s, op);
	}
	/* Record the client's latest seq in the operation. */
	const char *cid = ws->id;
	size_t k;
	for (k = 0; k < op->answer_count; k++)
		if (!strcmp(op->answers[k].client, cid))
			break;
	if (k == op->answer_count) {
		mkd_answer *na = realloc(op->answers, (op->answer_count + 1) * sizeof *na);
		if (na) {
			op->answers = na;
			snprintf(na[k].client, sizeof na[k].client, "%s", cid);
			op->answer_count++;
		}
	}
	if (k < op->answer_count)
		op->answers[k].seq = (uint32_t)seq;
	schedule(s);
	pthread_mutex_unlock(&s->lock);
	return 0;
}

/* ------------------------------------------------------------------------ */
/* Shared sessions: join and leave                                          */
/* ------------------------------------------------------------------------ */

int mkd_session_join(mkd_session *s, mkd_subscriber *ws)
{
	pthread_mutex_lock(&s->lock);
	if (!s->closed && s->client_count == s->client_cap) {
		size_t nc = s->client_cap ? s->client_cap * 2 : 4;
		mkd_subscriber **na = realloc(s->clients, nc * sizeof *na);
		if (na) {
			s->clients = na;
			s->client_cap = nc;
		}
	}
	if (s->closed || s->client_count == s->client_cap) {
		pthread_mutex_unlock(&s->lock);
		return -1;
	}
	char id[16];
	snprintf(id, sizeof id, "c%u", ++s->next_client);
	snprintf(ws->id, sizeof ws->id, "%s", id);
	s->clients[s->client_count++] = ws;

	mmsg_buf b = {0};
	mmsg_build_join(&b, id, ws->name);
	for (size_t i = 0; i + 1 < s->client_count; i++)
		if (!b.failed)
			s->clients[i]->ops->send_text(s->clients[i], b.data, b.len);

	/* The full state for the newcomer: welcome + a positions frame. */
	mkd_handle_view hv;
	int hv_failed = mkd_handle_view_init(&hv, s->handles, s->handle_count);
	mmsg_client_info *infos = malloc(s->client_count * sizeof *infos);
	int rc = -1;
	if (!hv_failed && infos) {
		for (size_t i = 0; i < s->client_count; i++) {
			infos[i].id = s->clients[i]->id;
			infos[i].name = s->clients[i]->name;
		}
		mmsg_welcome w = {.client = id, .session = s->id, .model = s->model->id,
		                  .mode = meshik_mode_name(s->mode), .pose = s->pose,
		                  .handles = hv.list,
		                  .weights = s->weights, .weight_count = s->model->example_count,
		                  .clients = infos, .client_count = s->client_count,
		                  .quant_min = s->model->has_qbox ? s->model->qbox.min : NULL,
		                  .quant_max = s->model->has_qbox ? s->model->qbox.max : NULL,
		                  .role = mkd_role_name(ws->role),
		                  .replica = s->d->cfg.replica[0] ? s->d->cfg.replica : NULL};
		if (mmsg_build_welcome(&b, &w) == 0) {
			ws->ops->send_pose(ws, b.data, b.len, s->positions, 0, 0);
			rc = 0;
		}
	}
	mkd_handle_view_free(&hv);
	free(infos);
	mmsg_buf_free(&b);
	if (rc) {
		s->client_count--;
	}
	pthread_mutex_unlock(&s->lock);
	return rc;
}

void mkd_session_leave(mkd_session *s, mkd_subscriber *ws)
{
	pthread_mutex_lock(&s->lock);
	size_t i;
	for (i = 0; i < s->client_count; i++)
		if (s->clients[i] == ws)
			break;
	if (i < s->client_count) {
		memmove(s->clients + i, s->clients + i + 1, (s->client_count - i - 1) * sizeof *s->clients);
		s->client_count--;
		mmsg_buf b = {0};
		if (mmsg_build_leave(&b, ws->id) == 0)
			for (size_t k = 0; k < s->client_count; k++)
				s->clients[k]->ops->send_text(s->clients[k], b.data, b.len);
		mmsg_buf_free(&b);
	}
	pthread_mutex_unlock(&s->lock);
}

/* ------------------------------------------------------------------------ */
/* What the endpoints read                                                  */
/* ------------------------------------------------------------------------ */

const char *mkd_session_id(const mkd_session *s) { return s->id; }
mkd_model *mkd_session_model(const mkd_session *s) { return s->model; }
mkd_history *mkd_session_history(mkd_session *s) { return s->hist; }

uint64_t mkd_session_pose(mkd_session *s)
{
	pthread_mutex_lock(&s->lock);
	uint64_t pose = s->pose;
	pthread_mutex_unlock(&s->lock);
	return pose;
}

void mkd_session_record_of(const mkd_session *s, mkd_session_record *rec)
{
	memset(rec, 0, sizeof *rec);
	snprintf(rec->id, sizeof rec->id, "%s", s->id);
	snprintf(rec->model, sizeof rec->model, "%s", s->model->id);
	rec->mode = s->mode;
	rec->soft_weight = s->soft_weight;
	rec->regions = s->regions;
	rec->bones = s->bones;
	memcpy(rec->token_hash, s->token_hash, sizeof rec->token_hash);
}

void mkd_session_json(mkd_session *s, int role, mmsg_buf *b)
{
	pthread_mutex_lock(&s->lock);
	mkd_handle_view hv;
	if (mkd_handle_view_init(&hv, s->handles, s->handle_count) == 0) {
		char num[64];
		mmsg_buf_append_lit(b, "{\"id\":");
		mmsg_json_string(b, s->id);
		mmsg_buf_append_lit(b, ",\"model\":");
		mmsg_json_string(b, s->model->id);
		mmsg_buf_append_lit(b, ",\"mode\":");
		mmsg_json_string(b, meshik_mode_name(s->mode));
		if (s->mode == MESHIK_REDUCED) {
			int k = snprintf(num, sizeof num, ",\"bones\":%zu", s->bones ? s->bones : (size_t)MESHIK_REDUCED_DEFAULT_BONES);
			mmsg_buf_append(b, num, (size_t)k);
		}
		mmsg_buf_append_lit(b, ",\"role\":");
		mmsg_json_string(b, mkd_role_name(role));
		int k = snprintf(num, sizeof num, ",\"soft_weight\":%.17g,\"pose\":%llu", s->soft_weight,
		                 (unsigned long long)s->pose);
		mmsg_buf_append(b, num, (size_t)k);
		mmsg_buf_append_lit(b, ",\"handles\":");
		mmsg_json_handles(b, &hv.list);
		mmsg_buf_append_lit(b, ",\"weights\":");
		mmsg_json_doubles(b, s->weights, s->model->example_count, MMSG_PREC_DOUBLE);
		k = snprintf(num, sizeof num, ",\"regions\":%d", s->regions);
		mmsg_buf_append(b, num, (size_t)k);
		if (s->region_count) {
			mmsg_buf_append_lit(b, ",\"region_weights\":");
			mmsg_json_region_weights(b, s->region_weights, s->region_count, s->model->example_count);
			/* what a viewer colours by: each vertex's dominant region */
			mmsg_buf_append_lit(b, ",\"region_labels\":[");
			for (size_t v = 0; v < s->model->vertex_count; v++) {
				uint32_t l = s->region_labels[v];
				k = l == UINT32_MAX ? snprintf(num, sizeof num, v ? ",-1" : "-1")
				                    : snprintf(num, sizeof num, v ? ",%u" : "%u", l);
				mmsg_buf_append(b, num, (size_t)k);
			}
			mmsg_buf_append_lit(b, "]");
		}
		mmsg_buf_append_lit(b, ",\"clients\":[");
		for (size_t i = 0; i < s->client_count; i++) {
			if (i)
				mmsg_buf_append_lit(b, ",");
			mmsg_buf_append_lit(b, "{\"id\":");
			mmsg_json_string(b, s->clients[i]->id);
			mmsg_buf_append_lit(b, ",\"name\":");
			mmsg_json_string(b, s->clients[i]->name);
			mmsg_buf_append_lit(b, "}");
		}
		mmsg_buf_append_lit(b, "]");
		size_t keep;
		const char *storage = mkd_history_storage(s->hist, &keep);
		k = keep ? snprintf(num, sizeof num, ",\"history\":{\"storage\":\"%s\",\"keep\":%zu}",
		                    storage, keep)
		         : snprintf(num, sizeof num, ",\"history\":{\"storage\":\"%s\"}", storage);
		mmsg_buf_append(b, num, (size_t)k);
		if (s->model->has_qbox) {
			mmsg_buf_append_lit(b, ",\"quant_box\":");
			mmsg_json_quant_box(b, s->model->qbox.min, s->model->qbox.max);
		}
		mmsg_buf_append_lit(b, "}");
	} else {
		b->failed = 1;
	}
	pthread_mutex_unlock(&s->lock);
	mkd_handle_view_free(&hv);
}

int mkd_session_add_note(mkd_session *s, uint64_t pose, long long vertex, const char *text,
                         const char *author, mmsg_buf *note_out, char *msg, size_t msz)
{
	size_t at = note_out->len;
	int rc = mkd_history_add_note(s->hist, pose, vertex, text, author, note_out, msg, msz);
	if (rc)
		return rc;
	mmsg_buf out = {0};
	mmsg_buf_append_lit(&out, "{\"type\":\"note\",\"note\":");
	mmsg_buf_append(&out, note_out->data + at, note_out->len - at);
	mmsg_buf_append_lit(&out, "}");
	pthread_mutex_lock(&s->lock);
	for (size_t i = 0; i < s->client_count && !out.failed && !note_out->failed; i++)
		s->clients[i]->ops->send_text(s->clients[i], out.data, out.len);
	pthread_mutex_unlock(&s->lock);
	mmsg_buf_free(&out);
	return 0;
}

/* ------------------------------------------------------------------------ */
/* The session in the store                                                 */
/* ------------------------------------------------------------------------ */

int mkd_session_store(mkd_session *s, char *msg, size_t msz)
{
	mkd_session_record rec;
	mkd_session_record_of(s, &rec);
	return mkd_store_session_create(s->d, &s->j, &rec, s->pose, s->handles, s->handle_count,
	                                s->weights, msg, msz);
}

void mkd_session_unstore(mkd_session *s)
{
	mkd_store_session_delete(s->d, s->id, &s->j);
}

int mkd_session_store_changed(mkd_session *s)
{
	int changed = mkd_store_session_changed(s->d, &s->j);
	return changed == 0 && atomic_load(&s->stale) ? 1 : changed;
}

size_t mkd_session_kept_bytes(const mkd_session *s)
{
	return atomic_load(&((mkd_session *)s)->kept_bytes);
}

void mkd_pool_load(mkd_daemon *d, int *busy, size_t *queued)
{
	pthread_mutex_lock(&d->pool_lock);
	*busy = d->pool_busy;
	*queued = 0;
	for (mkd_session *q = d->pool_head; q; q = q->pool_next)
		(*queued)++;
	pthread_mutex_unlock(&d->pool_lock);
}
