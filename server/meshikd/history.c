/*
 * history.c - a session's past: every committed pose and every note, from
 * the store or kept in memory (DESIGN.md, "History"). Lock order: the
 * session's lock, then h->lock.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/time.h>

#include <cjson/cJSON.h>

#include "session.h"
#include "mmsg.h"

typedef struct hist_entry {
	mkd_hist_pose p;
	double *positions;      /* 3 V, or NULL (not cached) */
	uint64_t used;          /* LRU tick of the positions */
} hist_entry;

struct mkd_history {
	pthread_mutex_t lock;
	mkd_daemon *d;
	mkd_journal *j;         /* the session's: its id and dims, and where the store keeps it */
	mkd_model *model;       /* the session's (not retained: the session outlives this) */
	meshik_mode mode;
	double soft_weight;
	int regions;            /* the session's setting (0/1: one weight vector) */
	int memory;             /* no store: keep the last `keep` poses */
	size_t keep;
	int loaded;             /* the store's records were read */
	hist_entry *e;          /* by increasing pose */
	size_t count, cap;
	size_t cached_bytes, cache_cap;
	uint64_t tick;
	mkd_note *notes;
	size_t note_count, note_cap;
	uint64_t next_note;
};

static double unix_ms(void)
{
	struct timeval tv;
	gettimeofday(&tv, NULL);
	return (double)tv.tv_sec * 1e3 + (double)(tv.tv_usec / 1000);
}

mkd_history *mkd_history_new(mkd_daemon *d, mkd_journal *j, mkd_model *model, meshik_mode mode,
                             double soft_weight, int regions)
{
	mkd_history *h = calloc(1, sizeof *h);
	if (!h)
		return NULL;
	h->d = d;
	h->j = j;
	h->model = model;
	h->mode = mode;
	h->soft_weight = soft_weight;
	h->regions = regions;
	pthread_mutex_init(&h->lock, NULL);
	h->memory = d->store == NULL;
	h->keep = d->cfg.history_poses;
	h->cache_cap = d->cfg.history_cache_mb << 20;
	h->loaded = h->memory;
	h->next_note = 1;
	return h;
}

void mkd_hist_pose_free(mkd_hist_pose *p)
{
	free(p->handles);
	free(p->changed);
	free(p->weights);
	free(p->region_weights);
	memset(p, 0, sizeof *p);
}

/* (the caller accounts for cached_bytes) */
static void entry_free(hist_entry *e)
{
	free(e->positions);
	mkd_hist_pose_free(&e->p);
}

void mkd_history_free(mkd_history *h)
{
	if (!h)
		return;
	for (size_t i = 0; i < h->count; i++)
		entry_free(&h->e[i]);
	for (size_t i = 0; i < h->note_count; i++)
		free(h->notes[i].text);
	free(h->e);
	free(h->notes);
	pthread_mutex_destroy(&h->lock);
	free(h);
}

/* ------------------------------------------------------------------------ */
/* Records                                                                  */
/* ------------------------------------------------------------------------ */

/* The vertices in which two sorted handle sets differ (set, moved, removed). */
static uint32_t *changed_vertices(const mkd_handle *a, size_t na, const mkd_handle *b, size_t nb,
                                  size_t *count)
{
	uint32_t *out = malloc((na + nb + 1) * sizeof *out);
	size_t i = 0, j = 0, k = 0;
	if (!out)
		return NULL;
	while (i < na || j < nb) {
		if (j >= nb || (i < na && a[i].vertex < b[j].vertex)) {
			out[k++] = a[i++].vertex;
		} else if (i >= na || b[j].vertex < a[i].vertex) {
			out[k++] = b[j++].vertex;
		} else {
			if (memcmp(a[i].pos, b[j].pos, sizeof a[i].pos))
				out[k++] = a[i].vertex;
			i++;
			j++;
		}
	}
	*count = k;
	return out;
}

static void pose_record(mmsg_buf *b, const mkd_hist_pose *p, size_t ne)
{
	mkd_handle_view hv;
	if (mkd_handle_view_init(&hv, p->handles, p->handle_count)) {
		b->failed = 1;
		return;
	}
	char num[96];
	int k = snprintf(num, sizeof num, "{\"t\":\"pose\",\"pose\":%llu,\"time\":%.0f,\"client\":",
	                 (unsigned long long)p->pose, p->time_ms);
	mmsg_buf_append(b, num, (size_t)k);
	mmsg_json_string(b, p->client);
	mmsg_buf_append_lit(b, ",\"name\":");
	mmsg_json_string(b, p->client_name);
	mmsg_buf_append_lit(b, ",\"changed\":[");
	for (size_t i = 0; i < p->changed_count; i++) {
		k = snprintf(num, sizeof num, i ? ",%u" : "%u", p->changed[i]);
		mmsg_buf_append(b, num, (size_t)k);
	}
	mmsg_buf_append_lit(b, "],\"handles\":");
	mmsg_json_handles(b, &hv.list);
	mmsg_buf_append_lit(b, ",\"weights\":");
	mmsg_json_doubles(b, p->weights, ne, MMSG_PREC_DOUBLE);
	if (p->region_count) /* to solve the pose again as it was */
		mkd_region_state_json(b, p->region_weights, p->region_count, ne, p->region_scale);
	mmsg_buf_append_lit(b, "}");
	mkd_handle_view_free(&hv);
}

void mkd_note_json(const mkd_note *n, mmsg_buf *b)
{
	char num[96];
	int k = snprintf(num, sizeof num, "{\"id\":%llu,\"pose\":%llu,\"vertex\":",
	                 (unsigned long long)n->id, (unsigned long long)n->pose);
	mmsg_buf_append(b, num, (size_t)k);
	if (n->vertex < 0)
		mmsg_buf_append_lit(b, "null");
	else {
		k = snprintf(num, sizeof num, "%lld", n->vertex);
		mmsg_buf_append(b, num, (size_t)k);
	}
	k = snprintf(num, sizeof num, ",\"time\":%.0f,\"author\":", n->time_ms);
	mmsg_buf_append(b, num, (size_t)k);
	mmsg_json_string(b, n->author);
	mmsg_buf_append_lit(b, ",\"text\":");
	mmsg_json_string(b, n->text);
	mmsg_buf_append_lit(b, "}");
}

static void note_record(mmsg_buf *b, const mkd_note *n)
{
	mmsg_buf_append_lit(b, "{\"t\":\"note\",\"note\":");
	mkd_note_json(n, b);
	mmsg_buf_append_lit(b, "}");
}

/* ------------------------------------------------------------------------ */
/* Appending (h->lock held)                                                 */
/* ------------------------------------------------------------------------ */

static void drop_oldest(mkd_history *h, size_t pos_bytes)
{
	hist_entry *e = &h->e[0];
	if (e->positions)
		h->cached_bytes -= pos_bytes;
	entry_free(e);
	memmove(h->e, h->e + 1, (h->count - 1) * sizeof *h->e);
	h->count--;
}

/* Takes over p (and positions, may be NULL). A record with the number of
 * one already there replaces it (a pose journaled twice: the later one is
 * what was committed). 0, or -1 out of memory (p freed). */
static int push_pose(mkd_history *h, mkd_hist_pose *p, double *positions, size_t pos_bytes)
{
	if (h->count && h->e[h->count - 1].p.pose >= p->pose) {
		/* replace every record from p's number on */
		while (h->count && h->e[h->count - 1].p.pose >= p->pose) {
			hist_entry *e = &h->e[--h->count];
			if (e->positions)
				h->cached_bytes -= pos_bytes;
			entry_free(e);
		}
	}
	/* memory mode: the last `keep` poses, and no more positions than the
	 * cache cap holds (one pose at least) */
	while (h->memory && h->count &&
	       (h->count >= h->keep || h->cached_bytes + pos_bytes > h->cache_cap))
		drop_oldest(h, pos_bytes);
	if (h->count == h->cap) {
		size_t nc = h->cap ? 2 * h->cap : 64;
		hist_entry *ne = realloc(h->e, nc * sizeof *ne);
		if (!ne) {
			mkd_hist_pose_free(p);
			free(positions);
			return -1;
		}
		h->e = ne;
		h->cap = nc;
	}
	hist_entry *e = &h->e[h->count++];
	e->p = *p;
	e->positions = positions;
	e->used = ++h->tick;
	if (positions)
		h->cached_bytes += pos_bytes;
	memset(p, 0, sizeof *p);
	return 0;
}

/* Keeps the cached positions under the cap (data-dir mode), least recently
 * used first; `keep` is never evicted. */
static void evict(mkd_history *h, size_t pos_bytes, const hist_entry *keep)
{
	if (h->memory)
		return;
	while (h->cached_bytes > h->cache_cap) {
		hist_entry *lru = NULL;
		for (size_t i = 0; i < h->count; i++)
			if (h->e[i].positions && &h->e[i] != keep && (!lru || h->e[i].used < lru->used))
				lru = &h->e[i];
		if (!lru)
			break;
		free(lru->positions);
		lru->positions = NULL;
		h->cached_bytes -= pos_bytes;
	}
}

static int push_note(mkd_history *h, const mkd_note *n)
{
	if (h->note_count == h->note_cap) {
		size_t nc = h->note_cap ? 2 * h->note_cap : 16;
		mkd_note *nn = realloc(h->notes, nc * sizeof *nn);
		if (!nn)
			return -1;
		h->notes = nn;
		h->note_cap = nc;
	}
	h->notes[h->note_count++] = *n;
	if (n->id >= h->next_note)
		h->next_note = n->id + 1;
	return 0;
}

/* ------------------------------------------------------------------------ */
/* Loading the store's records                                              */
/* ------------------------------------------------------------------------ */

typedef struct load_ctx {
	mkd_history *h;
	size_t nv, ne;
} load_ctx;

static int parse_handles(const cJSON *jh, size_t nv, mkd_handle **out, size_t *count)
{
	size_t n = (size_t)cJSON_GetArraySize(jh);
	mkd_handle *hs = calloc(n + 1, sizeof *hs);
	if (!hs)
		return -1;
	size_t i = 0;
	const cJSON *e;
	cJSON_ArrayForEach(e, jh) {
		const cJSON *jv = cJSON_GetObjectItemCaseSensitive(e, "vertex");
		const cJSON *jp = cJSON_GetObjectItemCaseSensitive(e, "position");
		const cJSON *jo = cJSON_GetObjectItemCaseSensitive(e, "owner");
		if (!cJSON_IsNumber(jv) || jv->valuedouble < 0 || jv->valuedouble >= (double)nv ||
		    !cJSON_IsArray(jp) || cJSON_GetArraySize(jp) != 3) {
			free(hs);
			return -1;
		}
		hs[i].vertex = (uint32_t)jv->valuedouble;
		for (int r = 0; r < 3; r++) {
			const cJSON *x = cJSON_GetArrayItem(jp, r);
			if (!cJSON_IsNumber(x)) {
				free(hs);
				return -1;
			}
			hs[i].pos[r] = x->valuedouble;
		}
		snprintf(hs[i].owner, sizeof hs[i].owner, "%s", cJSON_IsString(jo) ? jo->valuestring : "");
		i++;
	}
	*out = hs;
	*count = n;
	return 0;
}

static int parse_pose(const cJSON *o, const load_ctx *c, mkd_hist_pose *p)
{
	const cJSON *jp = cJSON_GetObjectItemCaseSensitive(o, "pose");
	const cJSON *jt = cJSON_GetObjectItemCaseSensitive(o, "time");
	const cJSON *jc = cJSON_GetObjectItemCaseSensitive(o, "client");
	const cJSON *jn = cJSON_GetObjectItemCaseSensitive(o, "name");
	const cJSON *jch = cJSON_GetObjectItemCaseSensitive(o, "changed");
	const cJSON *jh = cJSON_GetObjectItemCaseSensitive(o, "handles");
	const cJSON *jw = cJSON_GetObjectItemCaseSensitive(o, "weights");
	memset(p, 0, sizeof *p);
	if (!cJSON_IsNumber(jp) || jp->valuedouble < 1 || !cJSON_IsArray(jch) || !cJSON_IsArray(jh) ||
	    !cJSON_IsArray(jw) || (size_t)cJSON_GetArraySize(jw) != c->ne)
		return -1;
	p->pose = (uint64_t)jp->valuedouble;
	p->time_ms = cJSON_IsNumber(jt) ? jt->valuedouble : 0;
	snprintf(p->client, sizeof p->client, "%s", cJSON_IsString(jc) ? jc->valuestring : "");
	snprintf(p->client_name, sizeof p->client_name, "%s",
	         cJSON_IsString(jn) ? jn->valuestring : "");
	p->weights = malloc((c->ne + 1) * sizeof *p->weights);
	p->changed = malloc(((size_t)cJSON_GetArraySize(jch) + 1) * sizeof *p->changed);
	if (!p->weights || !p->changed || parse_handles(jh, c->nv, &p->handles, &p->handle_count))
		goto bad;
	size_t k = 0;
	const cJSON *e;
	cJSON_ArrayForEach(e, jw) {
		if (!cJSON_IsNumber(e))
			goto bad;
		p->weights[k++] = e->valuedouble;
	}
	cJSON_ArrayForEach(e, jch) {
		if (!cJSON_IsNumber(e) || e->valuedouble < 0 || e->valuedouble >= (double)c->nv)
			goto bad;
		p->changed[p->changed_count++] = (uint32_t)e->valuedouble;
	}
	if (mkd_region_state_parse(o, c->ne, &p->region_weights, &p->region_count, &p->region_scale))
		goto bad;
	return 0;
bad:
	mkd_hist_pose_free(p);
	return -1;
}

static int parse_note(const cJSON *o, mkd_note *n)
{
	const cJSON *jn = cJSON_GetObjectItemCaseSensitive(o, "note");
	const cJSON *ji = cJSON_GetObjectItemCaseSensitive(jn, "id");
	const cJSON *jp = cJSON_GetObjectItemCaseSensitive(jn, "pose");
	const cJSON *jv = cJSON_GetObjectItemCaseSensitive(jn, "vertex");
	const cJSON *jt = cJSON_GetObjectItemCaseSensitive(jn, "time");
	const cJSON *ja = cJSON_GetObjectItemCaseSensitive(jn, "author");
	const cJSON *jx = cJSON_GetObjectItemCaseSensitive(jn, "text");
	memset(n, 0, sizeof *n);
	if (!cJSON_IsNumber(ji) || ji->valuedouble < 1 || !cJSON_IsNumber(jp) || !cJSON_IsString(jx))
		return -1;
	n->id = (uint64_t)ji->valuedouble;
	n->pose = (uint64_t)jp->valuedouble;
	n->vertex = cJSON_IsNumber(jv) ? (long long)jv->valuedouble : -1;
	n->time_ms = cJSON_IsNumber(jt) ? jt->valuedouble : 0;
	snprintf(n->author, sizeof n->author, "%s", cJSON_IsString(ja) ? ja->valuestring : "");
	n->text = strdup(jx->valuestring);
	return n->text ? 0 : -1;
}

static void load_record(void *arg, const char *json, size_t len)
{
	load_ctx *c = arg;
	cJSON *o = cJSON_ParseWithLength(json, len);
	const cJSON *t = cJSON_GetObjectItemCaseSensitive(o, "t");
	if (cJSON_IsString(t) && !strcmp(t->valuestring, "pose")) {
		mkd_hist_pose p;
		if (parse_pose(o, c, &p) == 0)
			push_pose(c->h, &p, NULL, 0);
	} else if (cJSON_IsString(t) && !strcmp(t->valuestring, "note")) {
		mkd_note n;
		if (parse_note(o, &n) == 0 && push_note(c->h, &n))
			free(n.text);
	}
	cJSON_Delete(o);
}

/* Reads the store's records on first use. Call with h->lock. */
static void ensure_loaded(mkd_history *h)
{
	if (h->loaded)
		return;
	load_ctx c = {h, h->model->vertex_count, h->model->example_count};
	mkd_store_history_read(h->d, h->j, load_record, &c);
	h->loaded = 1;
}

/* ------------------------------------------------------------------------ */
/* Commit                                                                   */
/* ------------------------------------------------------------------------ */

int mkd_history_commit(mkd_history *h, uint64_t pose, const mkd_handle *prev, size_t nprev,
                       const mkd_handle *hs, size_t n, const double *w, const mkd_region_state *rs,
                       const double *positions, const char *client, const char *client_name, char *msg,
                       size_t msz)
{
	if (!h)
		return 0;
	size_t nv = h->model->vertex_count, ne = h->model->example_count;
	mkd_hist_pose p = {.pose = pose, .time_ms = unix_ms()};
	snprintf(p.client, sizeof p.client, "%s", client ? client : "");
	snprintf(p.client_name, sizeof p.client_name, "%s", client_name ? client_name : "");
	p.handles = malloc((n + 1) * sizeof *p.handles);
	p.weights = malloc((ne + 1) * sizeof *p.weights);
	p.changed = changed_vertices(prev, nprev, hs, n, &p.changed_count);
	double *pos = malloc(24 * nv);
	if (rs && rs->K && (p.region_weights = malloc(rs->K * ne * sizeof *p.region_weights))) {
		memcpy(p.region_weights, rs->W, rs->K * ne * sizeof *p.region_weights);
		p.region_count = rs->K;
		p.region_scale = rs->scale;
	}
	if (!p.handles || !p.weights || !p.changed || !pos || (rs && rs->K && !p.region_weights)) {
		mkd_hist_pose_free(&p);
		free(pos);
		snprintf(msg, msz, "out of memory");
		return -1;
	}
	memcpy(p.handles, hs, n * sizeof *hs);
	p.handle_count = n;
	memcpy(p.weights, w, ne * sizeof *w);
	memcpy(pos, positions, 24 * nv);
	mmsg_buf rec = {0};
	int rc = 0;
	pthread_mutex_lock(&h->lock);
	if (!h->memory) {
		pose_record(&rec, &p, ne);
		rc = rec.failed ? -1 : mkd_store_history_append(h->d, h->j, rec.data, rec.len, pose,
		                                                positions, msg, msz);
		if (rec.failed)
			snprintf(msg, msz, "out of memory");
	}
	if (rc == 0 && h->loaded) {
		/* the newest pose is the likeliest asked for: cached (push_pose
		 * takes pos over, or frees it when out of memory) */
		int pushed = push_pose(h, &p, pos, 24 * nv) == 0;
		pos = NULL;
		if (pushed)
			evict(h, 24 * nv, &h->e[h->count - 1]);
	}
	pthread_mutex_unlock(&h->lock);
	mmsg_buf_free(&rec);
	mkd_hist_pose_free(&p);
	free(pos);
	return rc;
}

/* ------------------------------------------------------------------------ */
/* Reading                                                                  */
/* ------------------------------------------------------------------------ */

/* The entry of pose n, or NULL; *gone = 1 when n is older than the first
 * pose kept. Call with h->lock. */
static hist_entry *find(mkd_history *h, uint64_t n, int *gone)
{
	size_t lo = 0, hi = h->count;
	*gone = h->count && n < h->e[0].p.pose && h->memory;
	while (lo < hi) {
		size_t mid = lo + (hi - lo) / 2;
		if (h->e[mid].p.pose == n)
			return &h->e[mid];
		if (h->e[mid].p.pose < n)
			lo = mid + 1;
		else
			hi = mid;
	}
	return NULL;
}

static int copy_pose(const mkd_hist_pose *src, size_t ne, mkd_hist_pose *out)
{
	*out = *src;
	out->handles = malloc((src->handle_count + 1) * sizeof *out->handles);
	out->changed = malloc((src->changed_count + 1) * sizeof *out->changed);
	out->weights = malloc((ne + 1) * sizeof *out->weights);
	if (!out->handles || !out->changed || !out->weights) {
		mkd_hist_pose_free(out);
		return -3;
	}
	memcpy(out->handles, src->handles, src->handle_count * sizeof *out->handles);
	memcpy(out->changed, src->changed, src->changed_count * sizeof *out->changed);
	memcpy(out->weights, src->weights, ne * sizeof *out->weights);
	out->region_weights = NULL;
	if (src->region_count) {
		out->region_weights = malloc(src->region_count * ne * sizeof *out->region_weights);
		if (!out->region_weights) {
			mkd_hist_pose_free(out);
			return -3;
		}
		memcpy(out->region_weights, src->region_weights, src->region_count * ne * sizeof *out->region_weights);
	}
	return 0;
}

int mkd_history_get(mkd_history *h, uint64_t n, mkd_hist_pose *out)
{
	memset(out, 0, sizeof *out);
	if (!h)
		return -1;
	pthread_mutex_lock(&h->lock);
	ensure_loaded(h);
	int gone;
	hist_entry *e = find(h, n, &gone);
	int rc = e ? copy_pose(&e->p, h->model->example_count, out) : gone ? -2 : -1;
	pthread_mutex_unlock(&h->lock);
	return rc;
}

/* One solve of p's handles from its weights (see the top comment). */
static int solve_again(mkd_history *h, const mkd_hist_pose *p, double *pos, char *msg,
                       size_t msz)
{
	meshik_error err = {0, ""};
	if (mkd_model_ensure(h->d, h->model, &err)) {
		snprintf(msg, msz, "%s", err.message);
		return -1;
	}
	meshik_solver_options opt;
	meshik_solver_options_default(&opt);
	opt.mode = h->mode;
	opt.soft_weight = h->soft_weight;
	opt.regions = h->regions;
	meshik_solver *sv = meshik_solver_create(h->model->model, &opt, &err);
	meshik_workspace *ws = sv ? meshik_workspace_create(1, &err) : NULL;
	mkd_handle_view hv;
	int rc = -1;
	if (ws && mkd_handle_view_init(&hv, p->handles, p->handle_count) == 0) {
		const double *ref = meshik_model_reference(h->model->model);
		/* a region session's pose: from its own region weights and unit */
		int warm = p->region_count
		               ? meshik_solver_set_handles(sv, hv.vertices, hv.positions, p->handle_count, &err) ||
		                     meshik_solver_set_region_warm_start(sv, ref, p->region_weights, p->region_count,
		                                                         p->region_scale, &err)
		               : meshik_solver_set_warm_start(sv, ref, p->weights, &err);
		if (warm == 0 && meshik_solver_set_handles(sv, hv.vertices, hv.positions, p->handle_count, &err) == 0 &&
		    meshik_solver_solve_with(sv, ws, pos, NULL, NULL, &err) == 0)
			rc = 0;
		mkd_handle_view_free(&hv);
	}
	if (rc)
		snprintf(msg, msz, "pose %llu could not be rebuilt: %s", (unsigned long long)p->pose,
		         err.message[0] ? err.message : "out of memory");
	meshik_workspace_destroy(ws);
	meshik_solver_destroy(sv);
	return rc;
}

/* Caches a copy of pos as pose n's positions (if n is still there). */
static void cache_positions(mkd_history *h, uint64_t n, const double *pos, size_t bytes)
{
	int gone;
	hist_entry *e = find(h, n, &gone);
	if (!e || e->positions || h->memory)
		return;
	e->positions = malloc(bytes);
	if (!e->positions)
		return;
	memcpy(e->positions, pos, bytes);
	e->used = ++h->tick;
	h->cached_bytes += bytes;
	evict(h, bytes, e);
}

int mkd_history_positions(mkd_history *h, uint64_t n, double **pos_out, double **w_out,
                          const char **how, char *msg, size_t msz)
{
	size_t bytes = 24 * h->model->vertex_count;
	*pos_out = *w_out = NULL;
	if (!h)
		return -1;
	double *pos = malloc(bytes + 8);
	mkd_hist_pose p;
	pthread_mutex_lock(&h->lock);
	ensure_loaded(h);
	int gone, rc;
	hist_entry *e = find(h, n, &gone);
	rc = !pos ? -3 : e ? copy_pose(&e->p, h->model->example_count, &p) : gone ? -2 : -1;
	if (rc == 0 && e->positions) {
		memcpy(pos, e->positions, bytes);
		e->used = ++h->tick;
		*how = "memory";
	} else if (rc == 0) {
		*how = NULL;
	}
	pthread_mutex_unlock(&h->lock);
	if (rc) {
		free(pos);
		return rc;
	}
	if (!*how) {
		/* outside the lock: a disk read or a solve */
		if (mkd_store_history_pose(h->d, h->j, n, pos) == 0) {
			*how = "stored";
		} else if (solve_again(h, &p, pos, msg, msz) == 0) {
			*how = "solved";
		} else {
			mkd_hist_pose_free(&p);
			free(pos);
			return -4;
		}
		pthread_mutex_lock(&h->lock);
		cache_positions(h, n, pos, bytes);
		pthread_mutex_unlock(&h->lock);
	}
	*pos_out = pos;
	*w_out = p.weights;
	p.weights = NULL;
	mkd_hist_pose_free(&p);
	return 0;
}

void mkd_history_range(mkd_history *h, uint64_t *first, uint64_t *last, size_t *count)
{
	*first = *last = 0;
	*count = 0;
	if (!h)
		return;
	pthread_mutex_lock(&h->lock);
	ensure_loaded(h);
	if (h->count) {
		*first = h->e[0].p.pose;
		*last = h->e[h->count - 1].p.pose;
		*count = h->count;
	}
	pthread_mutex_unlock(&h->lock);
}

const char *mkd_history_storage(const mkd_history *h, size_t *keep)
{
	size_t fit = h ? h->cache_cap / (24 * h->model->vertex_count + 1) : 0;
	*keep = h && h->memory ? (fit < h->keep ? (fit ? fit : 1) : h->keep) : 0;
	return h && h->memory ? "memory" : "data-dir";
}

/* One pose of the listing: what changed (set/moved with the new target,
 * or removed) rather than the whole set. */
static void list_entry(mmsg_buf *b, const mkd_hist_pose *p, size_t ne)
{
	char num[160];
	int k = snprintf(num, sizeof num, "{\"pose\":%llu,\"time\":%.0f,\"client\":",
	                 (unsigned long long)p->pose, p->time_ms);
	mmsg_buf_append(b, num, (size_t)k);
	mmsg_json_string(b, p->client);
	mmsg_buf_append_lit(b, ",\"client_name\":");
	mmsg_json_string(b, p->client_name);
	k = snprintf(num, sizeof num, ",\"handle_count\":%zu,\"changed\":[", p->handle_count);
	mmsg_buf_append(b, num, (size_t)k);
	size_t j = 0;
	for (size_t i = 0; i < p->changed_count; i++) {
		uint32_t v = p->changed[i];
		while (j < p->handle_count && p->handles[j].vertex < v)
			j++;
		if (j < p->handle_count && p->handles[j].vertex == v)
			k = snprintf(num, sizeof num, "%s{\"vertex\":%u,\"position\":[%.17g,%.17g,%.17g]}",
			             i ? "," : "", v, p->handles[j].pos[0], p->handles[j].pos[1],
			             p->handles[j].pos[2]);
		else
			k = snprintf(num, sizeof num, "%s{\"vertex\":%u,\"removed\":true}", i ? "," : "", v);
		mmsg_buf_append(b, num, (size_t)k);
	}
	mmsg_buf_append_lit(b, "],\"weights\":");
	mmsg_json_doubles(b, p->weights, ne, MMSG_PREC_DOUBLE);
	mmsg_buf_append_lit(b, "}");
}

void mkd_history_list_json(mkd_history *h, uint64_t from, size_t limit, mmsg_buf *b,
                           uint64_t *next)
{
	*next = 0;
	mmsg_buf_append_lit(b, "[");
	if (h) {
		pthread_mutex_lock(&h->lock);
		ensure_loaded(h);
		size_t lo = 0, hi = h->count;
		while (lo < hi) {
			size_t mid = lo + (hi - lo) / 2;
			if (h->e[mid].p.pose < from)
				lo = mid + 1;
			else
				hi = mid;
		}
		size_t i;
		for (i = lo; i < h->count && i - lo < limit; i++) {
			if (i > lo)
				mmsg_buf_append_lit(b, ",");
			list_entry(b, &h->e[i].p, h->model->example_count);
		}
		if (i < h->count)
			*next = h->e[i].p.pose;
		pthread_mutex_unlock(&h->lock);
	}
	mmsg_buf_append_lit(b, "]");
}

/* ------------------------------------------------------------------------ */
/* Notes                                                                    */
/* ------------------------------------------------------------------------ */

int mkd_history_add_note(mkd_history *h, uint64_t pose, long long vertex, const char *text,
                         const char *author, mmsg_buf *note_out, char *msg, size_t msz)
{
	if (!h) {
		snprintf(msg, msz, "out of memory");
		return -1;
	}
	mkd_note n = {.pose = pose, .vertex = vertex, .time_ms = unix_ms(), .text = strdup(text)};
	snprintf(n.author, sizeof n.author, "%s", author);
	if (!n.text) {
		snprintf(msg, msz, "out of memory");
		return -1;
	}
	mmsg_buf rec = {0};
	int rc = 0;
	pthread_mutex_lock(&h->lock);
	ensure_loaded(h);
	if (h->note_count >= h->d->cfg.max_notes) {
		snprintf(msg, msz, "session %s has %zu notes, the cap (--max-notes)", h->j->id,
		         h->note_count);
		rc = -2;
	} else {
		n.id = h->next_note;
		note_record(&rec, &n);
		if (rec.failed) {
			snprintf(msg, msz, "out of memory");
			rc = -1;
		} else if (!h->memory) {
			rc = mkd_store_history_append(h->d, h->j, rec.data, rec.len, 0, NULL, msg, msz);
		}
		if (rc == 0 && push_note(h, &n)) {
			snprintf(msg, msz, "out of memory");
			rc = -1;
		}
	}
	pthread_mutex_unlock(&h->lock);
	if (rc == 0) {
		mkd_note_json(&n, note_out);
	} else {
		free(n.text);
	}
	mmsg_buf_free(&rec);
	return rc;
}

void mkd_history_notes_json(mkd_history *h, uint64_t from, size_t limit, mmsg_buf *b,
                            size_t *total, uint64_t *next)
{
	*total = 0;
	*next = 0;
	mmsg_buf_append_lit(b, "[");
	if (h) {
		pthread_mutex_lock(&h->lock);
		ensure_loaded(h);
		size_t k = 0, i;
		for (i = 0; i < h->note_count; i++) {
			if (h->notes[i].id < from)
				continue;
			if (k == limit) {
				*next = h->notes[i].id;
				break;
			}
			if (k++)
				mmsg_buf_append_lit(b, ",");
			mkd_note_json(&h->notes[i], b);
		}
		*total = h->note_count;
		pthread_mutex_unlock(&h->lock);
	}
	mmsg_buf_append_lit(b, "]");
}
