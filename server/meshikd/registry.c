/*
 * registry.c - models and sessions by id.
 *
 * Two small arrays under one mutex (the daemon holds at most --max-models
 * models and --max-sessions sessions, and lookups are a strcmp scan of a
 * few thousand entries at worst, far below a solve). Everything handed out
 * is retained, so a DELETE racing with a request in flight only removes
 * the name: the object lives until its last user releases it.
 *
 * Ids are short and sequential ("m1", "s7"); what protects a session is
 * its token (128 random bits), not the secrecy of its id.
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
	meshik_model_release(m->model);
	free(m->name);
	free(m);
}

int mkd_registry_init(mkd_daemon *d)
{
	pthread_mutex_init(&d->reg_lock, NULL);
	d->next_model = d->next_session = d->next_serial = 1;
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

mkd_model *mkd_registry_add_model(mkd_daemon *d, meshik_model *model, const char *name,
                                  int *status)
{
	mkd_model *m = calloc(1, sizeof *m);
	if (!m) {
		meshik_model_release(model);
		*status = 503;
		return NULL;
	}
	m->name = strdup(name ? name : "");
	if (!m->name) {
		free(m);
		meshik_model_release(model);
		*status = 503;
		return NULL;
	}
	m->model = model;
	m->vertex_count = meshik_model_vertex_count(model);
	m->triangle_count = meshik_model_triangle_count(model);
	m->example_count = meshik_model_example_count(model);
	m->component_count = meshik_model_component_count(model);
	meshik_model_bounds(model, m->bmin, m->bmax);
	m->has_qbox = mframe_session_box(m->bmin, m->bmax, &m->qbox) == MFRAME_OK;
	atomic_store(&m->refcount, 1);
	pthread_mutex_lock(&d->reg_lock);
	if (d->model_count >= d->cfg.max_models ||
	    grow((void ***)&d->models, &d->model_cap, d->model_count + 1)) {
		pthread_mutex_unlock(&d->reg_lock);
		mkd_model_release(m);
		*status = 503;
		return NULL;
	}
	snprintf(m->id, sizeof m->id, "m%llu", (unsigned long long)d->next_model++);
	m->serial = d->next_serial++;
	d->models[d->model_count++] = mkd_model_retain(m);
	pthread_mutex_unlock(&d->reg_lock);
	atomic_fetch_add(&d->metrics.models_created, 1);
	*status = 201;
	return m;
}

mkd_model *mkd_registry_find_model(mkd_daemon *d, const char *id)
{
	mkd_model *m = NULL;
	pthread_mutex_lock(&d->reg_lock);
	for (size_t i = 0; i < d->model_count; i++)
		if (!strcmp(d->models[i]->id, id)) {
			m = mkd_model_retain(d->models[i]);
			break;
		}
	pthread_mutex_unlock(&d->reg_lock);
	return m;
}

int mkd_registry_delete_model(mkd_daemon *d, const char *id)
{
	mkd_model *m = NULL;
	mkd_session **doomed = NULL;
	size_t ndoomed = 0;
	pthread_mutex_lock(&d->reg_lock);
	for (size_t i = 0; i < d->model_count; i++)
		if (!strcmp(d->models[i]->id, id)) {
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
		mkd_session_close(doomed[i], 1001, "model deleted");
		mkd_session_release(doomed[i]);
	}
	free(doomed);
	mkd_cache_drop_model(d->cache, m->serial);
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
	if (d->session_count >= d->cfg.max_sessions || atomic_load(&s->model->deleted) ||
	    grow((void ***)&d->sessions, &d->session_cap, d->session_count + 1)) {
		pthread_mutex_unlock(&d->reg_lock);
		return -1;
	}
	snprintf(s->id, sizeof s->id, "s%llu", (unsigned long long)d->next_session++);
	d->sessions[d->session_count++] = mkd_session_retain(s);
	pthread_mutex_unlock(&d->reg_lock);
	atomic_fetch_add(&d->metrics.sessions_created, 1);
	return 0;
}

mkd_session *mkd_registry_find_session(mkd_daemon *d, const char *id)
{
	mkd_session *s = NULL;
	pthread_mutex_lock(&d->reg_lock);
	for (size_t i = 0; i < d->session_count; i++)
		if (!strcmp(d->sessions[i]->id, id)) {
			s = mkd_session_retain(d->sessions[i]);
			break;
		}
	pthread_mutex_unlock(&d->reg_lock);
	return s;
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
