/*
 * model.c - a reference mesh and its examples, preprocessed once.
 *
 * Everything that depends on the reference and the examples only is
 * computed here and never changes: V_j^{-1} per triangle, the condensed
 * per-triangle operator Gh_j (features.c), the matrix M = sum Gh^T Gh, the connected components (each needs a handle, or the
 * system has a free translation), the linear space (mean and centred
 * examples) and the nonlinear space (rotation logs and stretch matrices).
 * A model is immutable afterwards, so any number of factors and solvers on
 * any threads can read it; the atomic reference count is its only mutable
 * field.
 */
#include "core.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

double mk_now_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

void mk_cholmod_start(cholmod_common *c)
{
	cholmod_start(c);
	c->print = 0;
	c->error_handler = NULL;
	c->supernodal = CHOLMOD_SUPERNODAL;
	c->final_asis = 1;
}

static uint32_t uf_find(uint32_t *parent, uint32_t x)
{
	while (parent[x] != x) {
		parent[x] = parent[parent[x]];
		x = parent[x];
	}
	return x;
}

/* The fill-reducing ordering and symbolic factor of M for a simplicial
 * factor (factor_numeric, factor.c), once per model: the matrix every
 * factor of the model factors has M's pattern whatever the handles (fixed
 * rows keep theirs as explicit zeros), so the analysis is the same. Done
 * per factor it was 7 ms of the horse's and 18-30 ms of the elephant's
 * cold first pose. */
static cholmod_factor *analyze_M(cholmod_sparse *M, cholmod_common *c)
{
	c->supernodal = CHOLMOD_SIMPLICIAL;
	return cholmod_analyze(M, c);
}

static void model_free(meshik_model *m)
{
	if (!m)
		return;
	cholmod_common c;
	mk_cholmod_start(&c);
	cholmod_free_sparse(&m->M, &c);
	cholmod_free_sparse(&m->Mfull, &c);
	cholmod_free_factor(&m->Lsym, &c);
	cholmod_finish(&c);
	free(m->ref);
	free(m->tri);
	free(m->comp);
	free(m->vinv);
	free(m->mean);
	free(m->dfeat);
	free(m->op);
	free(m->rs);
	free(m->opb);
	free(m->collapsed);
	free(m);
}

/* Each vertex's triangles (CSR: the triangles of v are vt[start[v] ..
 * start[v+1]-1]); 0 or -1 when out of memory. */
static int vertex_triangles(const meshik_model *m, size_t **start_out, uint32_t **vt_out)
{
	size_t *start = calloc(m->nv + 1, sizeof *start);
	uint32_t *vt = malloc(3 * m->nt * sizeof *vt);
	if (!start || !vt) {
		free(start);
		free(vt);
		return -1;
	}
	for (size_t k = 0; k < 3 * m->nt; k++) start[m->tri[k] + 1]++;
	for (size_t v = 0; v < m->nv; v++) start[v + 1] += start[v];
	for (size_t j = 0; j < m->nt; j++)
		for (int k = 0; k < 3; k++) vt[start[m->tri[3 * j + k]]++] = (uint32_t)j;
	for (size_t v = m->nv; v > 0; v--) start[v] = start[v - 1]; /* the fill moved each start to the next */
	start[0] = 0;
	*start_out = start;
	*vt_out = vt;
	return 0;
}

/* The examples' gradients T_ij = E_ij V_j^{-1} into feat (ne blocks of 9
 * nt). A triangle collapsed in an example is a legitimate pose (it is
 * counted in m->collapsed): its fourth vertex comes from the surface around
 * it (mk_tet_edges_collapsed); the vertex-to-triangle lists that needs are
 * built on the first one. */
static int example_gradients(meshik_model *m, const double *const *examples, double *feat, meshik_error *err)
{
	const size_t nt = m->nt;
	size_t *vt_start = NULL;
	uint32_t *vt = NULL;
	int rc = 0;
	for (size_t i = 0; i < m->ne && rc == 0; i++) {
		m->collapsed[2 * i] = 0;
		m->collapsed[2 * i + 1] = SIZE_MAX;
		for (size_t j = 0; j < nt; j++) {
			const uint32_t *t = m->tri + 3 * j;
			double E[9];
			if (mk_tet_edges(examples[i], t, E) != 0) {
				double Eref[9], around[3];
				if (!vt && vertex_triangles(m, &vt_start, &vt) != 0) {
					rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory for the vertex-triangle lists");
					break;
				}
				mk_tet_edges(m->ref, t, Eref); /* the reference passed: never fails */
				mk_surface_normal_around(examples[i], m->tri, vt_start, vt, t, around);
				mk_tet_edges_collapsed(examples[i], t, Eref, around, E);
				if (m->collapsed[2 * i]++ == 0)
					m->collapsed[2 * i + 1] = j;
			}
			mk_mat3_mul(E, m->vinv + 9 * j, feat + (i * nt + j) * 9);
		}
	}
	free(vt_start);
	free(vt);
	return rc;
}

meshik_model *meshik_model_create(const meshik_model_desc *desc, meshik_error *err)
{
	double t0 = mk_now_ms();
	if (!desc || !desc->reference || !desc->triangles || (desc->example_count && !desc->examples)) {
		meshik_fail(err, MESHIK_EINVAL, "meshik_model_create: NULL argument");
		return NULL;
	}
	if (desc->example_count == 0) {
		meshik_fail(err, MESHIK_EINVAL, "a model needs at least one example pose");
		return NULL;
	}
	const size_t nv = desc->vertex_count, nt = desc->triangle_count, ne = desc->example_count;
	/* CHOLMOD's int interface: keep n and the entries of M well inside int. */
	if (nv == 0 || nt == 0 || nv > 50000000 || nt > 50000000 || nv + nt > 60000000 || ne > 10000) {
		meshik_fail(err, MESHIK_ELIMIT, "model too large or empty (%zu vertices, %zu triangles, %zu examples)",
		            nv, nt, ne);
		return NULL;
	}
	if (meshik_mesh_validate(desc->reference, nv, desc->triangles, nt, err) != MESHIK_OK)
		return NULL;
	for (size_t i = 0; i < ne; i++) {
		const double *p = desc->examples[i];
		if (!p) {
			meshik_fail(err, MESHIK_EINVAL, "example %zu: NULL positions", i);
			return NULL;
		}
		for (size_t k = 0; k < 3 * nv; k++)
			if (!isfinite(p[k])) {
				meshik_fail(err, MESHIK_EMESH, "example %zu: vertex %zu has a non-finite coordinate", i, k / 3);
				return NULL;
			}
	}
	/* every failure below goes to `fail`, which frees what exists: the
	 * message is written first, while the model it may quote still lives */
	double *feat = NULL;
	unsigned char *used = NULL;
	uint32_t *label = NULL;
	meshik_model *m = calloc(1, sizeof *m);
	if (!m) {
		meshik_fail(err, MESHIK_ENOMEM, "out of memory");
		return NULL;
	}
	atomic_init(&m->refcount, 1);
	m->nv = nv; m->nt = nt; m->ne = ne;
	m->ref = malloc(3 * nv * sizeof(double));
	m->tri = malloc(3 * nt * sizeof(uint32_t));
	m->comp = malloc(nv * sizeof(uint32_t));
	m->vinv = malloc(9 * nt * sizeof(double));
	m->op = malloc(nt * sizeof *m->op);
	m->collapsed = malloc(2 * ne * sizeof *m->collapsed);
	feat = malloc(9 * nt * ne * sizeof(double));
	used = calloc(nv, 1);
	label = malloc(nv * sizeof(uint32_t));
	if (!m->ref || !m->tri || !m->comp || !m->vinv || !m->op || !m->collapsed || !feat || !used || !label) {
		meshik_fail(err, MESHIK_ENOMEM, "out of memory for a model of %zu vertices", nv);
		goto fail;
	}
	memcpy(m->ref, desc->reference, 3 * nv * sizeof(double));
	memcpy(m->tri, desc->triangles, 3 * nt * sizeof(uint32_t));
	m->memory = sizeof *m + (3 * nv + 9 * nt) * sizeof(double) + nt * sizeof *m->op + (3 * nt + nv) * sizeof(uint32_t);

	/* connected components of the referenced vertices */
	for (size_t v = 0; v < nv; v++) m->comp[v] = (uint32_t)v;
	for (size_t j = 0; j < nt; j++) {
		const uint32_t *t = m->tri + 3 * j;
		uint32_t a = uf_find(m->comp, t[0]);
		for (int k = 0; k < 3; k++) {
			used[t[k]] = 1;
			uint32_t b = uf_find(m->comp, t[k]);
			if (a != b) m->comp[b] = a;
		}
	}
	/* resolve every root before writing labels: m->comp is the union-find
	 * parent array until then, and a label written into it would break
	 * later finds */
	for (size_t v = 0; v < nv; v++) m->comp[v] = uf_find(m->comp, (uint32_t)v);
	for (size_t v = 0; v < nv; v++) label[v] = UINT32_MAX;
	size_t ncomp = 0;
	for (size_t v = 0; v < nv; v++) {
		if (!used[v]) continue;
		uint32_t r = m->comp[v];
		if (label[r] == UINT32_MAX) label[r] = (uint32_t)ncomp++;
	}
	for (size_t v = 0; v < nv; v++)
		m->comp[v] = used[v] ? label[m->comp[v]] : UINT32_MAX;
	m->ncomp = ncomp;

	/* reference tetrahedra and example gradients */
	for (size_t j = 0; j < nt; j++) {
		double E[9];
		if (mk_tet_edges(m->ref, m->tri + 3 * j, E) != 0 || mk_mat3_inverse(E, m->vinv + 9 * j) != 0) {
			meshik_fail(err, MESHIK_EMESH, "reference triangle %zu is degenerate", j);
			goto fail;
		}
		mk_tri_op_from_vinv(m->vinv + 9 * j, m->op + j);
	}
	if (example_gradients(m, desc->examples, feat, err) != 0)
		goto fail;
	if (mk_featspace_init(m, feat, err) != 0)
		goto fail;

	cholmod_common c;
	mk_cholmod_start(&c);
	m->M = mk_build_M(m, &c);
	m->Mfull = m->M ? cholmod_copy(m->M, 0, 1, &c) : NULL;
	m->Lsym = m->M ? analyze_M(m->M, &c) : NULL;
	cholmod_finish(&c);
	if (!m->M || !m->Mfull || !m->Lsym) {
		meshik_fail(err, MESHIK_ENOMEM, "out of memory building G^T G");
		goto fail;
	}
	m->memory += (((int *)m->M->p)[nv] + ((int *)m->Mfull->p)[nv]) * (sizeof(double) + sizeof(int)) +
	             2 * nv * sizeof(int);

	for (int d = 0; d < 3; d++) {
		m->bounds[d] = INFINITY;
		m->bounds[3 + d] = -INFINITY;
	}
	for (size_t i = 0; i <= ne; i++) {
		const double *p = i == 0 ? m->ref : desc->examples[i - 1];
		for (size_t v = 0; v < nv; v++)
			for (int d = 0; d < 3; d++) {
				m->bounds[d] = fmin(m->bounds[d], p[3 * v + d]);
				m->bounds[3 + d] = fmax(m->bounds[3 + d], p[3 * v + d]);
			}
	}
	m->diag = sqrt((m->bounds[3] - m->bounds[0]) * (m->bounds[3] - m->bounds[0]) +
	               (m->bounds[4] - m->bounds[1]) * (m->bounds[4] - m->bounds[1]) +
	               (m->bounds[5] - m->bounds[2]) * (m->bounds[5] - m->bounds[2]));
	free(feat);
	free(used);
	free(label);
	m->preprocess_ms = mk_now_ms() - t0;
	meshik_ok(err);
	return m;

fail:
	free(feat);
	free(used);
	free(label);
	model_free(m);
	return NULL;
}

meshik_model *meshik_model_retain(meshik_model *m)
{
	if (m) atomic_fetch_add(&m->refcount, 1);
	return m;
}

void meshik_model_release(meshik_model *m)
{
	if (m && atomic_fetch_sub(&m->refcount, 1) == 1)
		model_free(m);
}

size_t meshik_model_vertex_count(const meshik_model *m) { return m ? m->nv : 0; }
size_t meshik_model_triangle_count(const meshik_model *m) { return m ? m->nt : 0; }
size_t meshik_model_example_count(const meshik_model *m) { return m ? m->ne : 0; }
size_t meshik_model_component_count(const meshik_model *m) { return m ? m->ncomp : 0; }
const double *meshik_model_reference(const meshik_model *m) { return m ? m->ref : NULL; }
const uint32_t *meshik_model_triangles(const meshik_model *m) { return m ? m->tri : NULL; }
size_t meshik_model_memory_bytes(const meshik_model *m) { return m ? m->memory : 0; }
double meshik_model_preprocess_ms(const meshik_model *m) { return m ? m->preprocess_ms : 0; }

size_t meshik_model_collapsed_count(const meshik_model *m, size_t example, size_t *first)
{
	int ok = m && example < m->ne;
	if (first) *first = ok ? m->collapsed[2 * example + 1] : SIZE_MAX;
	return ok ? m->collapsed[2 * example] : 0;
}

void meshik_model_bounds(const meshik_model *m, double mn[3], double mx[3])
{
	for (int d = 0; d < 3; d++) {
		mn[d] = m ? m->bounds[d] : 0;
		mx[d] = m ? m->bounds[3 + d] : 0;
	}
}
