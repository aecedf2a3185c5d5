/* model.c - a model as the daemon holds it: made from an upload or from
 * its stored record, its solver data loaded on first use, retained by
 * every session and request that uses it. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "model.h"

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
	for (size_t i = 0; i < m->reduced_count; i++)
		meshik_reduced_release(m->reduced[i]);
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
		m->model = mkd_store_model_data(d, m->id, m->blob, err);
		if (m->model) {
			atomic_fetch_add(&d->metrics.store_loads, 1);
			mkd_log("model %s: restored from the store in %.1f ms", m->id, mkd_now_ms() - t0);
		}
		rc = m->model ? 0 : -1;
	}
	pthread_mutex_unlock(&m->load_lock);
	return rc;
}

/* The parts every model has, made or restored. */
static mkd_model *model_init(mkd_model *m)
{
	m->has_qbox = mframe_session_box(m->bmin, m->bmax, &m->qbox) == MFRAME_OK;
	pthread_mutex_init(&m->load_lock, NULL);
	pthread_mutex_init(&m->reduced_lock, NULL);
	pthread_mutex_init(&m->mirror_lock, NULL);
	atomic_store(&m->refcount, 1);
	return m;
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
	return model_init(m);
}

mkd_model *mkd_model_from_record(mkd_model_record *rec)
{
	mkd_model *m = calloc(1, sizeof *m);
	if (!m) {
		free(rec->name);
		return NULL;
	}
	snprintf(m->id, sizeof m->id, "%s", rec->id);
	snprintf(m->blob, sizeof m->blob, "%s", rec->blob);
	m->name = rec->name;
	rec->name = NULL;
	m->stored_preprocess_ms = rec->preprocess_ms;
	m->stored_memory_bytes = rec->memory_bytes;
	m->vertex_count = rec->vertex_count;
	m->triangle_count = rec->triangle_count;
	m->example_count = rec->example_count;
	m->component_count = rec->component_count;
	m->collapsed_count = rec->collapsed_count;
	memcpy(m->bmin, rec->bmin, sizeof m->bmin);
	memcpy(m->bmax, rec->bmax, sizeof m->bmax);
	return model_init(m);
}

void mkd_model_record_of(const mkd_model *m, mkd_model_record *rec)
{
	memset(rec, 0, sizeof *rec);
	snprintf(rec->id, sizeof rec->id, "%s", m->id);
	snprintf(rec->blob, sizeof rec->blob, "%s", m->blob);
	rec->name = m->name;
	rec->preprocess_ms = m->stored_preprocess_ms;
	rec->memory_bytes = m->stored_memory_bytes;
	rec->vertex_count = m->vertex_count;
	rec->triangle_count = m->triangle_count;
	rec->example_count = m->example_count;
	rec->component_count = m->component_count;
	rec->collapsed_count = m->collapsed_count;
	memcpy(rec->bmin, m->bmin, sizeof rec->bmin);
	memcpy(rec->bmax, m->bmax, sizeof rec->bmax);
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

int mkd_model_store(mkd_daemon *d, mkd_model *m, const meshik_model_desc *desc, char *msg,
                    size_t msz)
{
	mkd_model_record rec;
	mkd_model_record_of(m, &rec);
	int rc = mkd_store_put_model(d, &rec, desc, msg, msz);
	snprintf(m->blob, sizeof m->blob, "%s", rec.blob);
	return rc;
}
