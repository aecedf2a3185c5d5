/*
 * registry.c - models and sessions by id.
 *
 * Two small arrays under one mutex (the daemon holds at most --max-models
 * models and --max-sessions sessions, and lookups are a strcmp scan of a
 * few thousand entries at worst, far below a solve). Everything handed out
 * is retained, so a DELETE racing with a request in flight only removes
 * the name: the object lives until its last user releases it.
 *
 * Ids are random ("m" or "s" + 16 hex digits), so that replicas sharing
 * one store never hand out the same one; what protects a session is its
 * tokens (128 random bits each), not the secrecy of its id.
 *
 * With a store (store.c), the registry is a cache of it: a lookup that
 * misses loads the model or session from the store (another replica made
 * it, or this process restarted), and a session lookup that hits checks
 * the journal's stat first: if another replica wrote the journal since
 * (it served the session while this one was unreachable), the copy here
 * is stale and is replaced by a fresh load; if the journal is gone (the
 * session was deleted elsewhere), the copy is dropped.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "daemon.h"

mkd_model *mkd_model_retain(mkd_model *m)
{
	if (m)
		atomic_fetch_add(&m->refcount, 1);
	return m;
}

void mkd_model_release(mkd_model *m)
{
	if (!m || atomic_fetch_sub(&m->refcount, 1) != 1)
		return;
	mkd_model_reduced_free(m);
	meshik_model_release(m->model);
	pthread_mutex_destroy(&m->load_lock);
	pthread_mutex_destroy(&m->reduced_lock);
	pthread_mutex_destroy(&m->mirror_lock);
	free(m->mirror_json);
	free(m->name);
	free(m);
}

int mkd_model_ensure(mkd_daemon *d, mkd_model *m, meshik_error *err)
{
	pthread_mutex_lock(&m->load_lock);
	int rc = 0;
	if (!m->model) {
		double t0 = mkd_now_ms();
		m->model = mkd_store_model_data(d, m, err);
		if (m->model) {
			atomic_fetch_add(&d->metrics.store_loads, 1);
			mkd_log("model %s: restored from the store in %.1f ms", m->id, mkd_now_ms() - t0);
		}
		rc = m->model ? 0 : -1;
	}
	pthread_mutex_unlock(&m->load_lock);
	return rc;
}



int mkd_registry_init(mkd_daemon *d)
{
	pthread_mutex_init(&d->reg_lock, NULL);
	d->next_serial = 1;
	return 0;
}

void mkd_registry_destroy(mkd_daemon *d)
{
	pthread_mutex_lock(&d->reg_lock);
	for (size_t i = 0; i < d->session_count; i++) {
		mkd_session_close(d->sessions[i], 1001, "server shutting down");
		mkd_session_release(d->sessions[i]);
	}
	d->session_count = 0;
	for (size_t i = 0; i < d->model_count; i++)
		mkd_model_release(d->models[i]);
	d->model_count = 0;
	free(d->sessions);
	free(d->models);
	d->sessions = NULL;
	d->models = NULL;
	pthread_mutex_unlock(&d->reg_lock);
}

static int grow(void ***arr, size_t *cap, size_t need)
{
	if (need <= *cap)
		return 0;
	size_t nc = *cap ? *cap * 2 : 16;
	while (nc < need)
		nc *= 2;
	void **na = realloc(*arr, nc * sizeof *na);
	if (!na)
		return -1;
	*arr = na;
	*cap = nc;
	return 0;
}

mkd_model *mkd_model_new(mkd_daemon *d, meshik_model *model, const char *name)
{
	(void)d;
	mkd_model *m = calloc(1, sizeof *m);
	if (!m || !(m->name = strdup(name ? name : "")) || mkd_random_hex(m->id + 1, 8)) {
		if (m)
			free(m->name);
		free(m);
		meshik_model_release(model);
		return NULL;
	}
	m->id[0] = 'm'; /* + 16 random hex digits (unique across replicas) */
	m->model = model;
	m->vertex_count = meshik_model_vertex_count(model);
	m->triangle_count = meshik_model_triangle_count(model);
	m->example_count = meshik_model_example_count(model);
	m->component_count = meshik_model_component_count(model);
	for (size_t i = 0; i < m->example_count; i++)
		m->collapsed_count += meshik_model_collapsed_count(model, i, NULL);
	m->stored_preprocess_ms = meshik_model_preprocess_ms(model);
	m->stored_memory_bytes = meshik_model_memory_bytes(model);
	meshik_model_bounds(model, m->bmin, m->bmax);
	m->has_qbox = mframe_session_box(m->bmin, m->bmax, &m->qbox) == MFRAME_OK;
	pthread_mutex_init(&m->load_lock, NULL);
	pthread_mutex_init(&m->reduced_lock, NULL);
	pthread_mutex_init(&m->mirror_lock, NULL);
	atomic_store(&m->refcount, 1);
	return m;
}

void mkd_log_collapsed(const mkd_model *m)
{
	const uint32_t *tri = m->model ? meshik_model_triangles(m->model) : NULL;
	for (size_t i = 0; tri && i < m->example_count; i++) {
		size_t first, n = meshik_model_collapsed_count(m->model, i, &first);
		if (n)
			mkd_log("model %s \"%s\": warning: example %zu: %zu triangle%s collapsed to zero area "
			        "(first: triangle %zu (%u %u %u)); accepted as posed, each with its fourth vertex along "
			        "the surface normal around it", m->id, m->name, i, n, n == 1 ? "" : "s", first,
			        tri[3 * first], tri[3 * first + 1], tri[3 * first + 2]);
	}
}

/* The registered model / session with that id, or NULL; not retained.
 * Call with reg_lock held. */
static mkd_model *model_named(mkd_daemon *d, const char *id)
{
	for (size_t i = 0; i < d->model_count; i++)
		if (!strcmp(d->models[i]->id, id))
			return d->models[i];
	return NULL;
}

static mkd_session *session_named(mkd_daemon *d, const char *id)
{
	for (size_t i = 0; i < d->session_count; i++)
		if (!strcmp(d->sessions[i]->id, id))
			return d->sessions[i];
	return NULL;
}

/* Retained lookups (they take reg_lock). */
static mkd_model *lookup_model(mkd_daemon *d, const char *id)
{
	pthread_mutex_lock(&d->reg_lock);
	mkd_model *m = mkd_model_retain(model_named(d, id));
	pthread_mutex_unlock(&d->reg_lock);
	return m;
}

static mkd_session *lookup_session(mkd_daemon *d, const char *id)
{
	pthread_mutex_lock(&d->reg_lock);
	mkd_session *s = mkd_session_retain(session_named(d, id));
	pthread_mutex_unlock(&d->reg_lock);
	return s;
}

/* Registers m (retained). Returns m itself, the model already registered
 * under its id (retained; m is not registered), or NULL at the cap. */
static mkd_model *insert_model(mkd_daemon *d, mkd_model *m)
{
	pthread_mutex_lock(&d->reg_lock);
	mkd_model *old = model_named(d, m->id);
	if (old) {
		mkd_model_retain(old);
		pthread_mutex_unlock(&d->reg_lock);
		return old;
	}
	if (d->model_count >= d->cfg.max_models ||
	    grow((void ***)&d->models, &d->model_cap, d->model_count + 1)) {
		pthread_mutex_unlock(&d->reg_lock);
		return NULL;
	}
	m->serial = d->next_serial++;
	d->models[d->model_count++] = mkd_model_retain(m);
	pthread_mutex_unlock(&d->reg_lock);
	return mkd_model_retain(m);
}

int mkd_registry_insert_model(mkd_daemon *d, mkd_model *m)
{
	mkd_model *got = insert_model(d, m);
	mkd_model_release(got);
	if (got != m)
		return -1;
	atomic_fetch_add(&d->metrics.models_created, 1);
	return 0;
}

mkd_model *mkd_registry_add_model(mkd_daemon *d, meshik_model *model, const char *name,
                                  int *status)
{
	mkd_model *m = mkd_model_new(d, model, name);
	if (!m || mkd_registry_insert_model(d, m)) {
		mkd_model_release(m);
		*status = 503;
		return NULL;
	}
	*status = 201;
	return m;
}

/* Unregisters a model without touching the store (deleted elsewhere). */
static void forget_model(mkd_daemon *d, mkd_model *m);

mkd_model *mkd_registry_find_model(mkd_daemon *d, const char *id)
{
	mkd_model *m = lookup_model(d, id);
	if (!d->store)
		return m;
	if (m) {
		if (m->blob[0] && !mkd_store_model_exists(d, id)) {
			/* deleted by another replica */
			forget_model(d, m);
			mkd_model_release(m);
			return NULL;
		}
		return m;
	}
	mkd_model *loaded = mkd_store_load_model(d, id, 1);
	if (!loaded)
		return NULL;
	m = insert_model(d, loaded);
	mkd_model_release(loaded);
	if (!m)
		mkd_log("store: model %s not loaded: over the model cap (%zu, --max-models)", id,
		        d->cfg.max_models);
	return m;
}

/* Takes m out of the registry and closes its sessions. */
static int unregister_model(mkd_daemon *d, mkd_model *target, const char *id, mkd_model **out)
{
	mkd_model *m = NULL;
	mkd_session **doomed = NULL;
	size_t ndoomed = 0;
	pthread_mutex_lock(&d->reg_lock);
	for (size_t i = 0; i < d->model_count; i++)
		if (target ? d->models[i] == target : !strcmp(d->models[i]->id, id)) {
			m = d->models[i];
			d->models[i] = d->models[--d->model_count];
			break;
		}
	if (m) {
		atomic_store(&m->deleted, 1);
		doomed = malloc((d->session_count + 1) * sizeof *doomed);
		size_t k = 0;
		for (size_t i = 0; i < d->session_count; i++) {
			if (d->sessions[i]->model == m && doomed)
				doomed[ndoomed++] = d->sessions[i];
			else
				d->sessions[k++] = d->sessions[i];
		}
		if (doomed)
			d->session_count = k;
	}
	pthread_mutex_unlock(&d->reg_lock);
	if (!m)
		return -1;
	for (size_t i = 0; i < ndoomed; i++) {
		if (!target)
			mkd_store_session_delete(d, doomed[i]);
		mkd_session_close(doomed[i], 1001, "model deleted");
		mkd_session_release(doomed[i]);
	}
	free(doomed);
	mkd_cache_drop_model(d->cache, m->serial);
	*out = m;
	return 0;
}

static void forget_model(mkd_daemon *d, mkd_model *m)
{
	mkd_model *out;
	if (unregister_model(d, m, NULL, &out) == 0)
		mkd_model_release(out);
}

int mkd_registry_delete_model(mkd_daemon *d, const char *id)
{
	mkd_model *m;
	if (unregister_model(d, NULL, id, &m))
		return -1;
	mkd_store_delete_model(d, m);
	mkd_model_release(m);
	return 0;
}

mkd_model **mkd_registry_models(mkd_daemon *d, size_t *count)
{
	pthread_mutex_lock(&d->reg_lock);
	mkd_model **list = malloc((d->model_count + 1) * sizeof *list);
	*count = 0;
	if (list) {
		for (size_t i = 0; i < d->model_count; i++)
			list[i] = mkd_model_retain(d->models[i]);
		*count = d->model_count;
	}
	pthread_mutex_unlock(&d->reg_lock);
	return list;
}

void mkd_registry_models_free(mkd_model **list, size_t count)
{
	for (size_t i = 0; i < count; i++)
		mkd_model_release(list[i]);
	free(list);
}

int mkd_registry_add_session(mkd_daemon *d, mkd_session *s)
{
	pthread_mutex_lock(&d->reg_lock);
	if (session_named(d, s->id) || d->session_count >= d->cfg.max_sessions || atomic_load(&s->model->deleted) ||
	    grow((void ***)&d->sessions, &d->session_cap, d->session_count + 1)) {
		pthread_mutex_unlock(&d->reg_lock);
		return -1;
	}
	d->sessions[d->session_count++] = mkd_session_retain(s);
	pthread_mutex_unlock(&d->reg_lock);
	atomic_fetch_add(&d->metrics.sessions_created, 1);
	return 0;
}

/* Removes exactly s from the registry (if there). Returns 1 if it was. */
static int unregister_session(mkd_daemon *d, mkd_session *s)
{
	int found = 0;
	pthread_mutex_lock(&d->reg_lock);
	for (size_t i = 0; i < d->session_count; i++)
		if (d->sessions[i] == s) {
			d->sessions[i] = d->sessions[--d->session_count];
			found = 1;
			break;
		}
	pthread_mutex_unlock(&d->reg_lock);
	return found;
}

void mkd_registry_forget_session(mkd_daemon *d, mkd_session *s)
{
	if (unregister_session(d, s))
		mkd_session_release(s);
}

mkd_session *mkd_registry_find_session(mkd_daemon *d, const char *id)
{
	mkd_session *s = lookup_session(d, id);
	if (!d->store)
		return s;
	if (s) {
		int changed = mkd_store_session_changed(d, s);
		if (changed == 0)
			return s;
		/* Another replica deleted it, or served it and wrote its journal:
		 * this copy is stale. Its WebSocket clients reconnect (1001) and
		 * find the current state. */
		if (unregister_session(d, s)) {
			mkd_log("session %s: %s by another replica; %s", id,
			        changed < 0 ? "deleted" : "written", changed < 0 ? "dropped" : "reloading");
			mkd_session_close(s, 1001, changed < 0 ? "session deleted" : "session moved");
			mkd_session_release(s); /* the registry's reference */
		}
		mkd_session_release(s);
		if (changed < 0)
			return NULL;
	}
	mkd_session *loaded = mkd_store_load_session(d, id, 1);
	if (!loaded)
		return NULL;
	if (mkd_registry_add_session(d, loaded)) {
		mkd_session_release(loaded);
		/* a concurrent load won the race (or the cap): take the winner. (s
		 * is not reused here: it may be the stale copy released above.) */
		return lookup_session(d, id);
	}
	atomic_fetch_sub(&d->metrics.sessions_created, 1); /* restored, not created */
	return loaded;
}

int mkd_registry_delete_session(mkd_daemon *d, const char *id)
{
	mkd_session *s = NULL;
	pthread_mutex_lock(&d->reg_lock);
	for (size_t i = 0; i < d->session_count; i++)
		if (!strcmp(d->sessions[i]->id, id)) {
			s = d->sessions[i];
			d->sessions[i] = d->sessions[--d->session_count];
			break;
		}
	pthread_mutex_unlock(&d->reg_lock);
	if (!s)
		return -1;
	mkd_store_session_delete(d, s);
	mkd_session_close(s, 1001, "session deleted");
	mkd_session_release(s);
	return 0;
}

size_t mkd_registry_session_count(mkd_daemon *d)
{
	pthread_mutex_lock(&d->reg_lock);
	size_t n = d->session_count;
	pthread_mutex_unlock(&d->reg_lock);
	return n;
}

size_t mkd_registry_model_count(mkd_daemon *d)
{
	pthread_mutex_lock(&d->reg_lock);
	size_t n = d->model_count;
	pthread_mutex_unlock(&d->reg_lock);
	return n;
}

mkd_session **mkd_registry_sessions(mkd_daemon *d, size_t *count)
{
	pthread_mutex_lock(&d->reg_lock);
	mkd_session **list = malloc((d->session_count + 1) * sizeof *list);
	*count = 0;
	if (list) {
		for (size_t i = 0; i < d->session_count; i++)
			list[i] = mkd_session_retain(d->sessions[i]);
		*count = d->session_count;
	}
	pthread_mutex_unlock(&d->reg_lock);
	return list;
}
