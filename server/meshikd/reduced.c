/*
 * reduced.c - the reduced models of a daemon's models ("mode": "reduced").
 *
 * A reduced model (the solver's meshik_reduced: bones, skinning weights,
 * proxies) depends on the model and on B only, so it is built once, by the
 * first session that solves with that B, and shared by every later session
 * of the model, as factors are through the cache. It lives as long as the
 * model. Building takes about as long as preprocessing the model (seconds
 * on large meshes); it runs on the worker of that first solve, under the
 * model's reduced_lock, so concurrent first solves wait for one build
 * instead of making several. A model keeps at most MKD_REDUCED_KINDS of
 * them; a session asking for yet another B builds its own.
 */
#include "model.h"
#include "mreq.h"

_Static_assert(MREQ_MAX_BONES == MESHIK_REDUCED_MAX_BONES, "proto and solver disagree on the largest B");

static size_t effective_bones(const mkd_model *m, size_t bones)
{
	size_t b = bones ? bones : MESHIK_REDUCED_DEFAULT_BONES;
	return b < m->triangle_count ? b : m->triangle_count;
}

meshik_reduced *mkd_model_reduced(mkd_daemon *d, mkd_model *m, size_t bones, meshik_error *err)
{
	const size_t want = effective_bones(m, bones);
	pthread_mutex_lock(&m->reduced_lock);
	for (size_t i = 0; i < m->reduced_count; i++) {
		meshik_reduced_info info;
		meshik_reduced_get_info(m->reduced[i], &info);
		if (info.bones_requested == want) {
			meshik_reduced *r = meshik_reduced_retain(m->reduced[i]);
			pthread_mutex_unlock(&m->reduced_lock);
			return r;
		}
	}
	meshik_reduced *r = NULL;
	if (mkd_model_ensure(d, m, err) == 0)
		r = meshik_reduced_create(m->model, want, err);
	if (r) {
		meshik_reduced_info info;
		meshik_reduced_get_info(r, &info);
		atomic_fetch_add(&d->metrics.reduced_builds, 1);
		mkd_log("model %s: reduced model of %zu bones (%zu kept, %zu proxies) built in %.1f ms, fit error %.3g",
		        m->id, want, info.bones, info.proxies, info.build_ms, info.fit_error);
		if (m->reduced_count < MKD_REDUCED_KINDS && !atomic_load(&m->deleted))
			m->reduced[m->reduced_count++] = meshik_reduced_retain(r);
	}
	pthread_mutex_unlock(&m->reduced_lock);
	return r;
}

size_t mkd_model_reduced_infos(mkd_model *m, meshik_reduced_info *out, size_t max)
{
	pthread_mutex_lock(&m->reduced_lock);
	size_t n = m->reduced_count < max ? m->reduced_count : max;
	for (size_t i = 0; i < n; i++)
		meshik_reduced_get_info(m->reduced[i], &out[i]);
	pthread_mutex_unlock(&m->reduced_lock);
	return n;
}
