/*
 * session.c - posing sessions: state, edits, coalescing and the worker pool.
 *
 * State. A session has a COMMITTED state (the handle set of its last
 * successful solve, the pose, weights) and a FIFO of pending OPERATIONS.
 * The handle set to solve next is always "committed state + the next
 * operation", never stored half-edited, so a failed solve simply drops the
 * operation: the previous pose and handles stay, and nothing needs undoing.
 *
 * Operations. An operation is a set of per-vertex edits (set a target,
 * remove a handle) sorted by vertex, optionally "from empty" (a replace).
 * WebSocket edits COALESCE: a new edit is merged into the last pending
 * operation if that one is a WebSocket operation, latest wins per vertex,
 * so a client sending at 120 Hz while a solve takes 20 ms finds at most
 * one operation waiting, never a queue. The operation remembers, per
 * client, the latest seq it includes, which is what each "solved" message
 * answers. An HTTP PUT is an operation of its own that is never merged
 * (each request gets the pose of exactly its handle set), with a waiter
 * that the connection thread blocks on.
 *
 * Workers. --threads threads take sessions from one FIFO. A session is in
 * the FIFO at most once and is run by at most one worker at a time (the
 * `queued` / `running` flags, under the session lock), so one session's
 * operations run in order while different sessions solve in parallel.
 * A worker runs ONE operation and then puts the session back at the tail
 * if more are pending, so a busy session cannot starve the others.
 * The solver object is touched only by the running worker, outside the
 * session lock; the lock guards the committed state, the operations and
 * the client list, and is held only for copying and for queueing messages.
 *
 * Factors. Before a solve whose handle vertex set changed, the worker asks
 * the cache (cache.c) for the factor of (model, vertex set, soft weight):
 * a hit is handed to the solver; on a miss the solver derives one (CHOLMOD
 * Modify, or a full factorization) and the result is inserted in the cache
 * for every other session with the same key.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "daemon.h"
#include "mmsg.h"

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
} mkd_op;

static void note_memory(mkd_session *s);

static void op_free(mkd_op *op)
{
	if (!op)
		return;
	free(op->entries);
	free(op->answers);
	free(op);
}

int mkd_handle_view_init(mkd_handle_view *v, const mkd_handle *h, size_t n)
{
	memset(v, 0, sizeof *v);
	v->vertices = malloc((n + 1) * sizeof *v->vertices);
	v->positions = malloc((3 * n + 1) * sizeof *v->positions);
	v->owners = malloc((n + 1) * sizeof *v->owners);
	if (!v->vertices || !v->positions || !v->owners) {
		mkd_handle_view_free(v);
		return -1;
	}
	for (size_t i = 0; i < n; i++) {
		v->vertices[i] = h[i].vertex;
		memcpy(v->positions + 3 * i, h[i].pos, sizeof h[i].pos);
		v->owners[i] = h[i].owner;
	}
	v->list = (mmsg_handle_list){n, v->vertices, v->positions, (const char *const *)v->owners};
	return 0;
}

void mkd_handle_view_free(mkd_handle_view *v)
{
	free(v->vertices);
	free(v->positions);
	free(v->owners);
	memset(v, 0, sizeof *v);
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

static const char *const role_names[MKD_ROLE_COUNT] = {"owner", "editor", "viewer"};

const char *mkd_role_name(int role)
{
	return role >= 0 && role < MKD_ROLE_COUNT ? role_names[role] : "none";
}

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
	pthread_mutex_init(&s->jlock, NULL);
	s->hist = mkd_history_new(d);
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

mkd_session *mkd_session_restore(mkd_daemon *d, mkd_model *model, meshik_mode mode,
                                 double soft_weight, int regions, size_t bones, const char *id,
                                 unsigned char token_hash[MKD_ROLE_COUNT][32], uint64_t pose,
                                 mkd_handle *handles, size_t handle_count, double *weights)
{
	mkd_session *s = session_alloc(d, model, mode, soft_weight, regions, bones);
	if (!s)
		return NULL;
	snprintf(s->id, sizeof s->id, "%s", id);
	memcpy(s->token_hash, token_hash, sizeof s->token_hash);
	s->pose = pose;
	s->handles = handles;
	s->handle_count = handle_count;
	s->weights = weights;
	s->last_factor = "restored";
	return s;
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
		if (!pos) {
			err.code = MESHIK_ENOMEM;
			snprintf(err.message, sizeof err.message, "out of memory");
		} else if (make_solver(s, &err) == 0) {
			/* The pose: the pose cache when it holds this very pose; the
			 * reference when there is no handle; else solved again from
			 * the journaled handles, warm-started at the journaled weights. */
			if (nh == 0) {
				memcpy(pos, meshik_solver_positions(s->solver), 3 * nv * sizeof *pos);
				rc = 0;
			} else if (mkd_store_load_pose(s->d, s, pos) == 0) {
				rc = meshik_solver_set_warm_start(s->solver, pos, s->weights, &err);
				how = "pose cache";
			} else {
				mkd_handle_view hv;
				how = "solved again";
				if (mkd_handle_view_init(&hv, s->handles, nh)) {
					err.code = MESHIK_ENOMEM;
					snprintf(err.message, sizeof err.message, "out of memory");
				} else {
					memcpy(pos, meshik_solver_positions(s->solver), 3 * nv * sizeof *pos);
					/* The session keeps its journaled weights (what it
					 * reported before); the pose is solved again from them,
					 * so it matches them within the solver's tolerance. */
					meshik_solve_stats st;
					/* (a work space for this one solve: it runs on the
					 * requesting thread, not on a worker) */
					meshik_workspace *ws = meshik_workspace_create(1, &err);
					if (ws && meshik_solver_set_warm_start(s->solver, pos, s->weights, &err) == 0 &&
					    meshik_solver_set_handles(s->solver, hv.vertices, hv.positions, nh,
					                              &err) == 0 &&
					    meshik_solver_solve_with(s->solver, ws, pos, NULL, &st, &err) == 0)
						rc = 0;
					meshik_workspace_destroy(ws);
				}
				mkd_handle_view_free(&hv);
			}
		}
		if (rc == 0) {
			pthread_mutex_lock(&s->lock);
			s->positions = pos;
			pos = NULL;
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
	free(s->clients);
	mkd_history_free(s->hist);
	pthread_mutex_destroy(&s->lock);
	pthread_cond_destroy(&s->cond);
	pthread_mutex_destroy(&s->ready_lock);
	pthread_mutex_destroy(&s->jlock);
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
		mkd_ws_close(s->clients[i], code, reason);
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
		mkd_ws *ws = s->clients[i];
		for (size_t k = 0; k < op->answer_count; k++)
			if (!strcmp(op->answers[k].client, mkd_ws_client_id(ws))) {
				uint64_t *inc = mkd_ws_seq_included(ws);
				if (op->answers[k].seq > *inc)
					*inc = op->answers[k].seq;
			}
		solved_message(s, &b, (uint32_t)*mkd_ws_seq_included(ws), op->answers, op->answer_count);
		if (!b.failed)
			mkd_ws_send_pose(ws, b.data, b.len, s->positions, *mkd_ws_seq_included(ws), 1);
	}
	mmsg_buf_free(&b);
}

/* Call with s->lock held: tells the clients of a failed operation why. */
static void broadcast_error(mkd_session *s, const mkd_op *op, const char *code, const char *msg)
{
	mmsg_buf b = {0};
	for (size_t i = 0; i < s->client_count; i++) {
		mkd_ws *ws = s->clients[i];
		for (size_t k = 0; k < op->answer_count; k++)
			if (!strcmp(op->answers[k].client, mkd_ws_client_id(ws))) {
				mmsg_build_ws_error(&b, op->answers[k].seq, code, msg);
				if (!b.failed)
					mkd_ws_send_text(ws, b.data, b.len);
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
	snprintf(id, idsz, "%s", op->http || !op->answer_count ? "http" : op->answers[0].client);
	name[0] = 0;
	for (size_t i = 0; i < s->client_count && !op->http; i++)
		if (!strcmp(mkd_ws_client_id(s->clients[i]), id))
			snprintf(name, namesz, "%s", mkd_ws_client_name(s->clients[i]));
}

/* Runs one operation of s (s->running is ours). */
static void run_one(mkd_daemon *d, mkd_session *s, meshik_workspace *ws, long long *ws_reported)
{
	pthread_mutex_lock(&s->lock);
	mkd_op *op = s->ops_head;
	if (!op || s->closed) {
		s->running = 0;
		pthread_mutex_unlock(&s->lock);
		return;
	}
	s->ops_head = op->next;
	if (!s->ops_head)
		s->ops_tail = NULL;
	s->ops_count--;
	size_t nset = 0;
	mkd_handle *set = op->from_empty ? merge(NULL, 0, op->entries, op->count, 1, &nset)
	                                 : merge(s->handles, s->handle_count, op->entries, op->count,
	                                         1, &nset);
	char client[48], client_name[64];
	op_client(s, op, client, sizeof client, client_name, sizeof client_name);
	pthread_mutex_unlock(&s->lock);

	size_t nv = s->model->vertex_count, ne = s->model->example_count;
	mkd_handle_view hv = {0};
	int hv_failed = set ? mkd_handle_view_init(&hv, set, nset) : -1;
	double *pos = malloc(3 * nv * sizeof *pos);
	double *w = malloc((ne + 1) * sizeof *w);
	meshik_error err = {0, ""};
	meshik_solve_stats st;
	memset(&st, 0, sizeof st);
	const char *factor = "reused";
	int rc;
	double t0 = mkd_now_ms();
	if (hv_failed || !pos || !w) {
		rc = MESHIK_ENOMEM;
		snprintf(err.message, sizeof err.message, "out of memory");
	} else {
		rc = meshik_solver_set_handles(s->solver, hv.vertices, hv.positions, nset, &err);
		if (rc == MESHIK_OK && s->mode == MESHIK_REDUCED && !meshik_solver_reduced(s->solver)) {
			/* the model's cached reduced model, built by the first session that needs it */
			meshik_reduced *red = mkd_model_reduced(d, s->model, s->bones, &err);
			rc = red ? meshik_solver_use_reduced(s->solver, red, &err) : err.code;
			meshik_reduced_release(red);
		}
		if (rc == MESHIK_OK && meshik_solver_needs_factor(s->solver)) {
			meshik_factor *f =
			    mkd_cache_get(d->cache, s->model->serial, hv.vertices, nset, s->soft_weight);
			if (f) {
				if (meshik_solver_use_factor(s->solver, f, NULL) == MESHIK_OK)
					factor = "cached";
				meshik_factor_release(f);
			}
		}
		if (rc == MESHIK_OK)
			rc = meshik_solver_solve_with(s->solver, ws, pos, w, &st, &err);
		if (rc == MESHIK_OK && s->mode == MESHIK_REDUCED) {
			/* no sparse factor: the handle set's subspace projector, new or kept */
			factor = st.factor_action ? "subspace" : "reused";
		} else if (rc == MESHIK_OK && st.factor_action != 0) {
			factor = st.factor_action == 1 ? "modified" : "full";
			atomic_fetch_add(st.factor_action == 1 ? &d->metrics.factor_modified
			                                       : &d->metrics.factor_full, 1);
			meshik_factor *f = meshik_solver_factor(s->solver);
			/* (not for a model deleted meanwhile: its entries were dropped) */
			if (f && !atomic_load(&s->model->deleted))
				mkd_cache_put(d->cache, s->model->serial, f);
		}
		if (rc == MESHIK_OK)
			note_memory(s);
		/* the worker's work space as it is now, before anyone sees the
		 * answer (a client reading /metrics next must find it counted) */
		long long now = (long long)meshik_workspace_memory_bytes(ws);
		atomic_fetch_add(&d->metrics.workspace_bytes, now - *ws_reported);
		*ws_reported = now;
	}
	double ms = mkd_now_ms() - t0;
	mkd_metrics_solve(&d->metrics, ms, rc == MESHIK_OK);
	mkd_handle_view_free(&hv);
	int storage_failed = 0;
	if (rc == MESHIK_OK && d->store) {
		/* Accepted only once journaled: s->pose is written by the running
		 * worker alone (us), so reading it here is safe. */
		int src = mkd_store_session_commit(d, s, s->pose + 1, set, nset, w, pos, err.message,
		                                   sizeof err.message);
		if (src) {
			if (src == -1)
				atomic_fetch_add(&d->metrics.store_errors, 1);
			mkd_log("session %s: update refused: %s", s->id, err.message);
			storage_failed = src == -2 ? 2 : 1;
			rc = MESHIK_EIO;
		}
	}
	if (rc == MESHIK_OK) {
		/* After the journal: what history lacks after a crash between the
		 * two was never answered. A history that cannot be written does not
		 * refuse an update the journal already holds: it is logged. */
		char hmsg[256];
		if (mkd_history_commit(s, s->pose + 1, s->handles, s->handle_count, set, nset, w, pos,
		                       client, client_name, hmsg, sizeof hmsg)) {
			atomic_fetch_add(&d->metrics.store_errors, 1);
			mkd_log("session %s: pose %llu not in the history: %s", s->id,
			        (unsigned long long)s->pose + 1, hmsg);
		}
	}

	pthread_mutex_lock(&s->lock);
	if (rc == MESHIK_OK) {
		free(s->handles);
		s->handles = set;
		s->handle_count = nset;
		set = NULL;
		double *tmp = s->positions;
		s->positions = pos;
		pos = tmp;
		memcpy(s->weights, w, ne * sizeof *w);
		keep_region_weights(s);
		s->last_stats = st;
		s->last_factor = factor;
		s->pose++;
		if (op->waiter) {
			mkd_result *res = op->waiter;
			res->positions = malloc(3 * nv * sizeof(double));
			res->weights = malloc((ne + 1) * sizeof(double));
			if (!res->positions || !res->weights) {
				mkd_result_free(res);
				fail_result(res, 503, "too_many", "out of memory");
			} else {
				memcpy(res->positions, s->positions, 3 * nv * sizeof(double));
				memcpy(res->weights, s->weights, ne * sizeof(double));
				if (s->region_count) {
					res->region_weights = malloc(s->region_count * ne * sizeof(double));
					if (res->region_weights) {
						memcpy(res->region_weights, s->region_weights, s->region_count * ne * sizeof(double));
						res->region_count = s->region_count;
					}
				}
				res->stats = st;
				res->factor = factor;
				res->pose = s->pose;
				res->seq = op->seq;
				res->status = 200;
				res->done = 1;
			}
		}
		broadcast_pose(s, op);
	} else {
		unsigned status;
		const char *code;
		mkd_status_of_meshik(rc, &status, &code);
		if (storage_failed) {
			status = 503;
			code = storage_failed == 2 ? "unavailable" : "storage";
		}
		if (storage_failed == 2)
			snprintf(err.message, sizeof err.message,
			         "session %s moved to another replica: retry (through the load balancer)",
			         s->id);
		if (op->waiter)
			fail_result(op->waiter, (int)status, code, err.message);
		broadcast_error(s, op, code, err.message);
		if (!op->waiter && !s->closed)
			mkd_log("session %s: update rejected: %s: %s", s->id, code, err.message);
	}
	pthread_cond_broadcast(&s->cond);
	s->running = 0;
	schedule(s);
	pthread_mutex_unlock(&s->lock);
	free(set);
	free(pos);
	free(w);
	op_free(op);
	if (storage_failed == 2) {
		/* Stale here: the next lookup loads the current state from the
		 * store, and the WebSocket clients reconnect to where the load
		 * balancer sends them now. */
		mkd_registry_forget_session(d, s);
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
	pthread_mutex_init(&d->pool_lock, NULL);
	pthread_cond_init(&d->pool_cond, NULL);
	pthread_cond_init(&d->pool_idle, NULL);
	d->workers = calloc((size_t)threads, sizeof *d->workers);
	if (!d->workers)
		return -1;
	for (int i = 0; i < threads; i++) {
		if (pthread_create(&d->workers[i], NULL, worker_main, d) != 0)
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
	size_t nv = s->model->vertex_count, ne = s->model->example_count;
	res->positions = malloc(3 * nv * sizeof(double));
	res->weights = malloc((ne + 1) * sizeof(double));
	if (!res->positions || !res->weights) {
		mkd_result_free(res);
		fail_result(res, 503, "too_many", "out of memory");
		return;
	}
	pthread_mutex_lock(&s->lock);
	memcpy(res->positions, s->positions, 3 * nv * sizeof(double));
	memcpy(res->weights, s->weights, ne * sizeof(double));
	res->pose = s->pose;
	res->stats = s->last_stats;
	res->factor = s->last_factor;
	pthread_mutex_unlock(&s->lock);
	res->status = 200;
	res->done = 1;
}

int mkd_session_edit(mkd_session *s, mkd_ws *ws, const mkd_handle *entries, size_t count,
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
	*mkd_ws_seq_latest(ws) = seq;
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
	const char *cid = mkd_ws_client_id(ws);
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

int mkd_session_join(mkd_session *s, mkd_ws *ws)
{
	pthread_mutex_lock(&s->lock);
	if (!s->closed && s->client_count == s->client_cap) {
		size_t nc = s->client_cap ? s->client_cap * 2 : 4;
		mkd_ws **na = realloc(s->clients, nc * sizeof *na);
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
	mkd_ws_set_client_id(ws, id);
	s->clients[s->client_count++] = ws;

	mmsg_buf b = {0};
	mmsg_build_join(&b, id, mkd_ws_client_name(ws));
	for (size_t i = 0; i + 1 < s->client_count; i++)
		if (!b.failed)
			mkd_ws_send_text(s->clients[i], b.data, b.len);

	/* The full state for the newcomer: welcome + a positions frame. */
	mkd_handle_view hv;
	int hv_failed = mkd_handle_view_init(&hv, s->handles, s->handle_count);
	mmsg_client_info *infos = malloc(s->client_count * sizeof *infos);
	int rc = -1;
	if (!hv_failed && infos) {
		for (size_t i = 0; i < s->client_count; i++) {
			infos[i].id = mkd_ws_client_id(s->clients[i]);
			infos[i].name = mkd_ws_client_name(s->clients[i]);
		}
		mmsg_welcome w = {.client = id, .session = s->id, .model = s->model->id,
		                  .mode = meshik_mode_name(s->mode), .pose = s->pose,
		                  .handles = hv.list,
		                  .weights = s->weights, .weight_count = s->model->example_count,
		                  .clients = infos, .client_count = s->client_count,
		                  .quant_min = s->model->has_qbox ? s->model->qbox.min : NULL,
		                  .quant_max = s->model->has_qbox ? s->model->qbox.max : NULL,
		                  .role = mkd_role_name(mkd_ws_role(ws)),
		                  .replica = s->d->cfg.replica[0] ? s->d->cfg.replica : NULL};
		if (mmsg_build_welcome(&b, &w) == 0) {
			mkd_ws_send_pose(ws, b.data, b.len, s->positions, 0, 0);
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

void mkd_session_leave(mkd_session *s, mkd_ws *ws)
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
		if (mmsg_build_leave(&b, mkd_ws_client_id(ws)) == 0)
			for (size_t k = 0; k < s->client_count; k++)
				mkd_ws_send_text(s->clients[k], b.data, b.len);
		mmsg_buf_free(&b);
	}
	pthread_mutex_unlock(&s->lock);
}
