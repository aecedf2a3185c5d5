/*
 * test_regsweep_blocks.c - the region block passes (regsweep.c) against
 * straightforward per-triangle references built on the scalar feature
 * space (mk_regions_features: per triangle w_t = sum_k phi_k(t) W_k,
 * mk_nl_tri, mk_nl_tri_jacobian, the rest pose's c I).
 *
 *   - the 3-column right-hand sides Gh^T f(W) (mk_rsweep_rhs: lane
 *     weights, rows of four, the prefetch) equal the per-triangle sums to
 *     1e-12, and the fixed rows are 0;
 *   - the energy and the gradient in W (mk_rsweep_residual: edges built
 *     from scalars, each example's sum added into the block's regions from
 *     a register) equal sum_t |Gh p - f_t|^2 and -sum_t J_t^T res_t to
 *     1e-12, from the weights cache (right after the rhs pass) and not;
 * with one and two threads, the rest pose as an implicit example and not,
 * on a bar whose last block of four triangles is partial, with 3, 6 and 10
 * examples (each of the lane weights' loops).
 */
#include "meshik.h"
#include "core.h"
#include "regions.h"
#include "check.h"
#include "testmesh.h"
#include "testsweep.h"

#include <stdint.h>
#include <string.h>

#define PI 3.14159265358979323846


/* Gh^T f per vertex (rhs, 3 nv), the energy and the gradient in W (grad,
 * K ne) at pose pos, triangle by triangle from the scalar features. */
static double reference(const meshik_model *m, const mk_regions *rg, const double *W, const double *pos, double *rhs,
                        double *grad)
{
	const size_t nt = m->nt, nw = rg->K * m->ne;
	double *f = malloc(9 * nt * sizeof(double)), *jac = malloc(9 * nt * nw * sizeof(double)), E = 0;
	mk_regions_features(m, rg, W, f, jac);
	memset(rhs, 0, 3 * m->nv * sizeof(double));
	memset(grad, 0, nw * sizeof(double));
	for (size_t j = 0; j < nt; j++) {
		double res[9];
		for (int r = 0; r < 3; r++) E += ts_triangle_row(m, j, r, f + 9 * j + 3 * r, pos, rhs, res);
		for (size_t c = 0; c < nw; c++)
			for (int q = 0; q < 9; q++) grad[c] -= jac[c * 9 * nt + 9 * j + (size_t)q] * res[q];
	}
	free(f); free(jac);
	return E;
}

static void test_passes(const meshik_model *m, mk_regions *rg, const double *W, const double *pos, int threads,
                        int rest)
{
	const size_t nv = m->nv, nw = rg->K * m->ne;
	rg->rest = rest;
	meshik_workspace *ws = meshik_workspace_create(threads, NULL);
	meshik_workspace_set_threads(ws, threads);
	int ok = ws && mk_ws_reserve_nw(ws, m, nw) == 0;
	double *rhs = malloc(3 * nv * sizeof(double)), *got = malloc(3 * nv * sizeof(double));
	double *grad = malloc(nw * sizeof(double)), *g1 = calloc(nw, sizeof(double)), *g2 = calloc(nw, sizeof(double));
	double *W2 = malloc(nw * sizeof(double));
	double E = reference(m, rg, W, pos, rhs, grad), E1 = 0, E2 = 0;
	int fixed_zero = 1;
	if (ok) {
		/* one fixed vertex (its rows of B are 0), no constant part */
		memset(ws->fixed, 0, nv);
		memset(ws->bfix, 0, 3 * nv * sizeof(double));
		ws->fixed[nv / 2] = 1;
		mk_rsweep_rhs(ws, m, rg, W);
		const double *B = ws->B3->x;
		for (size_t v = 0; v < nv; v++)
			for (int r = 0; r < 3; r++) {
				got[3 * v + (size_t)r] = ws->fixed[v] ? rhs[3 * v + (size_t)r] : B[(size_t)r * nv + v];
				if (ws->fixed[v]) fixed_zero &= B[(size_t)r * nv + v] == 0;
			}
		E1 = mk_rsweep_residual(ws, m, rg, W, pos, g1); /* from the weights cache */
		memcpy(W2, W, nw * sizeof(double));
		W2[0] += 0.5; /* a pass at other weights (the cache holds W), then back at W, uncached */
		mk_rsweep_residual(ws, m, rg, W2, pos, g2);
		W2[0] -= 0.5;
		ws->cache_model = (meshik_model_release(ws->cache_model), NULL);
		E2 = mk_rsweep_residual(ws, m, rg, W2, pos, g2);
	}
	double e_rhs = tm_max_diff(rhs, got, 3 * nv) / tm_max_abs(rhs, 3 * nv);
	double gs = tm_max_abs(grad, nw), e_g1 = tm_max_diff(grad, g1, nw) / gs, e_g2 = tm_max_diff(grad, g2, nw) / gs;
	char name[200];
	snprintf(name, sizeof name, "%zu examples, %d thread(s), rest %d: Gh^T f(W) is the per-triangle sum (1e-12), "
	         "fixed rows 0", m->ne, threads, rest);
	CHECK(name, ok && e_rhs <= 1e-12 && fixed_zero, "relative %.3g, fixed rows zero %d", e_rhs, fixed_zero);
	snprintf(name, sizeof name, "%zu examples, %d thread(s), rest %d: energy and gradient in W are the "
	         "per-triangle sums, cached and not (1e-12)", m->ne, threads, rest);
	CHECK(name, ok && fabs(E1 - E) <= 1e-12 * E && fabs(E2 - E) <= 1e-12 * E && e_g1 <= 1e-12 && e_g2 <= 1e-12 && gs > 0,
	      "energy %.3g %.3g, gradient %.3g %.3g", fabs(E1 - E) / E, fabs(E2 - E) / E, e_g1, e_g2);
	free(rhs); free(got); free(grad); free(g1); free(g2); free(W2);
	meshik_workspace_destroy(ws);
}

/* The passes on a bar posed with ne examples (ne 3, 6 and 10: the lane
 * weights' loops for ne <= 4, <= 8 and any). */
static void test_examples(size_t ne)
{
	const size_t seg = 20, ring = 7; /* 294 triangles: the last block is partial */
	size_t nv = meshik_bar_vertex_count(seg, ring), nt = meshik_bar_triangle_count(seg, ring);
	uint32_t *tri = malloc(3 * nt * sizeof(uint32_t));
	double *ref = malloc(3 * nv * sizeof(double)), *ex[10], *pos = malloc(3 * nv * sizeof(double));
	meshik_bar_generate(seg, ring, 4.0, 0.5, 0, ref, tri);
	/* example 0 is the rest pose itself (not tied to the rest: regions.h) */
	for (size_t i = 0; i < ne; i++) {
		ex[i] = malloc(3 * nv * sizeof(double));
		meshik_bar_generate(seg, ring, 4.0, 0.5, i == 0 ? 0 : PI / 2 * sin(1.9 * (double)i), ex[i], NULL);
	}
	meshik_bar_generate(seg, ring, 4.0, 0.5, PI / 5, pos, NULL);
	for (size_t k = 0; k < 3 * nv; k++) pos[k] += 0.01 * sin(0.91 * (double)k);
	meshik_model_desc d = {nv, nt, ne, ref, tri, (const double *const *)ex};
	meshik_model *m = meshik_model_create(&d, NULL);
	const uint32_t hv[4] = {0, (uint32_t)(nv / 3), (uint32_t)(2 * nv / 3), (uint32_t)(nv - 1)};
	mk_regions *rg = m ? mk_regions_build(m, hv, 4, 6, NULL) : NULL;
	char name[200];
	snprintf(name, sizeof name, "%zu examples: the test model and its regions build (a partial last block, blocks "
	         "spanning regions)", ne);
	CHECK(name, m && rg && nt % MK_LANES != 0 && rg->K >= 4 && rg->bptr[rg->nblocks] > rg->nblocks,
	      "model %p regions %p", (void *)m, (void *)rg);
	if (m && rg) {
		const size_t nw = rg->K * m->ne;
		double *W = malloc(nw * sizeof(double));
		for (size_t c = 0; c < nw; c++) W[c] = (0.75 + 0.9 * sin(1.3 * (double)c + 0.4)) / (double)ne;
		for (int threads = 1; threads <= 2; threads++)
			for (int rest = 0; rest <= 1; rest++) test_passes(m, rg, W, pos, threads, rest);
		free(W);
	}
	mk_regions_free(rg);
	meshik_model_release(m);
	free(tri); free(ref); free(pos);
	for (size_t i = 0; i < ne; i++) free(ex[i]);
}

int main(void)
{
	test_examples(3);
	test_examples(6);
	test_examples(10);
	return CHECK_DONE();
}
