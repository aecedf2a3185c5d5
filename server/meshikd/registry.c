/*
 * registry.c - models and sessions by id, a cache of the store: load ->
 * restore -> register happens here (DESIGN.md, "Registry").
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "registry.h"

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
		if (!strcmp(mkd_session_id(d->sessions[i]), id))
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
	mkd_model_record rec;
	if (mkd_store_load_model(d, id, 1, &rec))
		return NULL;
	mkd_model *loaded = mkd_model_from_record(&rec);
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
			if (mkd_session_model(d->sessions[i]) == m && doomed)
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
			mkd_session_unstore(doomed[i]);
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
	mkd_store_delete_model(d, m->id, m->blob);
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
	if (session_named(d, mkd_session_id(s)) || d->session_count >= d->cfg.max_sessions ||
	    atomic_load(&mkd_session_model(s)->deleted) ||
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

/* A stored session whose model is gone went with it: its files too. */
static void remove_orphan(mkd_daemon *d, const char *id, const char *model)
{
	mkd_store_session_delete(d, id, NULL);
	mkd_log("store: removed session %s of the deleted model %s", id, model);
}

/* Load -> restore: the stored session `id` as a session (not registered,
 * not ready), or NULL (absent, corrupt, or its model gone). */
static mkd_session *load_session(mkd_daemon *d, const char *id)
{
	mkd_stored_session ss;
	if (mkd_store_load_session(d, id, 1, &ss))
		return NULL;
	mkd_model *m = mkd_registry_find_model(d, ss.rec.model);
	const char *bad = NULL;
	if (!m && !mkd_store_model_exists(d, ss.rec.model))
		remove_orphan(d, id, ss.rec.model);
	else if (!m)
		mkd_store_skipped(d, id, "session journal %s: its model %s cannot be loaded", id,
		                  ss.rec.model);
	else if (ss.weight_count != m->example_count ||
	         (ss.handle_count && ss.handles[ss.handle_count - 1].vertex >= m->vertex_count))
		bad = "its last state record is not valid";
	if (bad)
		mkd_store_skipped(d, id, "session journal %s: %s", id, bad);
	if (!m || bad) {
		free(ss.handles);
		free(ss.weights);
		free(ss.region_weights);
		mkd_model_release(m);
		return NULL;
	}
	mkd_session *s = mkd_session_restore(d, m, &ss);
	mkd_model_release(m);
	if (s && ss.torn)
		mkd_store_skipped(d, NULL, "the torn tail of session journal %s: %s at byte %zu; restored "
		                  "the state of record %zu (pose %llu), the last complete one; the tail is "
		                  "dropped at the next update", id, ss.torn, ss.good_bytes, ss.good_records,
		                  (unsigned long long)ss.pose);
	return s;
}

static void scan_model(void *arg, const char *id)
{
	mkd_model_release(mkd_registry_find_model(arg, id));
}

static void scan_session(void *arg, const char *id)
{
	mkd_session_release(mkd_registry_find_session(arg, id));
}

void mkd_registry_scan_models(mkd_daemon *d)
{
	mkd_store_each(d, 0, scan_model, d);
}

void mkd_registry_scan(mkd_daemon *d)
{
	if (!d->store)
		return;
	double t0 = mkd_now_ms();
	mkd_store_each(d, 0, scan_model, d);
	mkd_store_each(d, 1, scan_session, d);
	mkd_log("store: %zu models and %zu sessions restored in %.1f ms (rebuilt on first use)",
	        mkd_registry_model_count(d), mkd_registry_session_count(d), mkd_now_ms() - t0);
}

mkd_session *mkd_registry_find_session(mkd_daemon *d, const char *id)
{
	mkd_session *s = lookup_session(d, id);
	if (!d->store)
		return s;
	if (s) {
		int changed = mkd_session_store_changed(s);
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
	mkd_session *loaded = load_session(d, id);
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
		if (!strcmp(mkd_session_id(d->sessions[i]), id)) {
			s = d->sessions[i];
			d->sessions[i] = d->sessions[--d->session_count];
			break;
		}
	pthread_mutex_unlock(&d->reg_lock);
	if (!s)
		return -1;
	mkd_session_unstore(s);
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
