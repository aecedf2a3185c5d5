/*
 * test_sweep_blocks.c - the nonlinear block passes (sweep.c, featblock.h)
 * against straightforward per-triangle references.
 *
 *   - featblock.h: the vector sqrt is the scalar one bit for bit; the exp
 *     coefficients, whose small-angle series is computed only when a lane
 *     needs it, give the scalar path's R and Jr (mk_rotation_exp_jacobian)
 *     in blocks of all-small, mixed and all-large lanes; the scatter in rows
 *     of four equals the scatter in rows of three bit for bit.
 *   - sweep.c: the 3-column right-hand sides Gh^T f(w) (mk_sweep_rhs) and
 *     the energy, the gradient and its change along dx dq^T
 *     (mk_sweep_residual_dir, from the weights cache or not) equal sums over
 *     triangles of mk_nl_tri / mk_nl_tri_jacobian to 1e-12, with one and two
 *     threads, at weights where some blocks mix small and large angles.
 */
#include "meshik.h"
#include "core.h"
#include "featblock.h"
#include "check.h"
#include "testmesh.h"
#include "testsweep.h"

#include <stdint.h>
#include <string.h>

#define PI 3.14159265358979323846


static void test_sqrt(void)
{
	int same = 1;
	for (int k = 0; k < 1000; k++) {
		v4d x = {k * 0.37, 1e-300 * k, 1e10 / (k + 1), (double)k * k + 0.5};
		v4d s = v4_sqrt(x);
		for (int l = 0; l < 4; l++) same &= s[l] == sqrt(x[l]);
	}
	CHECK("v4_sqrt is the scalar sqrt bit for bit", same, "a lane differs");
}

/* R and Jr of v4_exp_coefficients / v4_exp_from_coefficients against
 * mk_rotation_exp_jacobian, for lanes of the given angles. */
static double exp_error(const double angle[4])
{
	v4d v[3], coef[4], R[9], J[9];
	double axis[4][3];
	for (int l = 0; l < 4; l++) {
		double a[3] = {0.3 + l, -0.5 * l + 0.2, 0.7}, n = sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
		for (int d = 0; d < 3; d++) axis[l][d] = angle[l] * a[d] / n;
	}
	for (int d = 0; d < 3; d++) v[d] = (v4d){axis[0][d], axis[1][d], axis[2][d], axis[3][d]};
	v4_exp_coefficients(v, coef);
	v4_exp_from_coefficients(v, coef, R, J);
	double e = 0;
	for (int l = 0; l < 4; l++) {
		double Rs[9], Js[9];
		mk_rotation_exp_jacobian(axis[l], Rs, Js);
		for (int q = 0; q < 9; q++) e = fmax(e, fmax(fabs(R[q][l] - Rs[q]), fabs(J[q][l] - Js[q])));
	}
	return e;
}

static void test_exp(void)
{
	const double small[4] = {0, 1e-7, 4e-4, 9e-4}, mixed[4] = {2e-4, 0.3, 9.9e-4, 2.5}, large[4] = {1e-3, 0.5, 2, 3};
	double es = exp_error(small), em = exp_error(mixed), el = exp_error(large);
	CHECK("the block exp matches the scalar one with all lanes small, mixed, all large (1e-15)",
	      es <= 1e-15 && em <= 1e-15 && el <= 1e-15, "small %.3g mixed %.3g large %.3g", es, em, el);
}

static void test_scatter4(const meshik_model *m)
{
	double *acc3 = calloc(3 * m->nv, sizeof(double)), *acc4 = NULL;
	int ok = posix_memalign((void **)&acc4, 32, 4 * m->nv * sizeof(double)) == 0 && acc3;
	if (ok) memset(acc4, 0, 4 * m->nv * sizeof(double));
	for (size_t b = 0; ok && b < m->nblocks; b++) {
		v4d f[9];
		for (int q = 0; q < 9; q++)
			for (int l = 0; l < 4; l++) f[q][l] = sin(1.7 * (double)(b * 36 + (size_t)q * 4 + (size_t)l)) + 0.1 * q;
		v4_block_scatter_rhs(m, b, f, acc3);
		v4_block_scatter_rhs4(m, b, f, acc4);
	}
	int same = ok, pad = ok;
	for (size_t v = 0; ok && v < m->nv; v++) {
		for (int r = 0; r < 3; r++) same &= acc3[3 * v + (size_t)r] == acc4[4 * v + (size_t)r];
		pad &= acc4[4 * v + 3] == 0;
	}
	CHECK("the scatter in rows of four equals the scatter in rows of three bit for bit (padding stays 0)",
	      same && pad && m->nt % MK_LANES != 0, "same %d padding %d (%zu triangles)", same, pad, m->nt);
	free(acc3); free(acc4);
}

/* The references: Gh^T f per vertex, E, the gradient and its change along
 * dx dq^T, summed triangle by triangle from the scalar feature. */
static double reference(const meshik_model *m, const double *w, const double *pos, const double *dx, const double dq[3],
                        double *rhs, double *grad, double *dgrad)
{
	const size_t ne = m->ne;
	double E = 0, *jac = malloc(9 * ne * sizeof(double));
	memset(rhs, 0, 3 * m->nv * sizeof(double));
	memset(grad, 0, ne * sizeof(double));
	memset(dgrad, 0, ne * sizeof(double));
	for (size_t j = 0; j < m->nt; j++) {
		const uint32_t *t = m->tri + 3 * j;
		const double *g = m->op[j].g;
		double R[9], S[9], Jr[9], f[9], res[9], res2[9];
		mk_nl_tri(m, j, w, R, S, Jr, f);
		mk_nl_tri_jacobian(m, j, R, S, Jr, jac);
		double de1 = dx[t[1]] - dx[t[0]], de2 = dx[t[2]] - dx[t[0]];
		for (int r = 0; r < 3; r++) {
			E += ts_triangle_row(m, j, r, f + 3 * r, pos, rhs, res);
			for (int c = 0; c < 3; c++) res2[3 * r + c] = dq[r] * (g[2 * c] * de1 + g[2 * c + 1] * de2);
		}
		for (size_t i = 0; i < ne; i++)
			for (int q = 0; q < 9; q++) {
				grad[i] -= jac[9 * i + (size_t)q] * res[q];
				dgrad[i] -= jac[9 * i + (size_t)q] * res2[q];
			}
	}
	free(jac);
	return E;
}

/* The passes at w with `threads` threads; cached: the gradient pass reads
 * the weights cache of the right-hand-side pass (else it is computed at
 * weights the cache does not hold). */
static void test_passes(const meshik_model *m, const double *w, const double *pos, int threads, const char *what)
{
	const size_t nv = m->nv, ne = m->ne;
	meshik_workspace *ws = meshik_workspace_create(threads, NULL);
	meshik_workspace_set_threads(ws, threads);
	int ok = ws && mk_ws_reserve(ws, m) == 0;
	double *dx = malloc(nv * sizeof(double)), *rhs = malloc(3 * nv * sizeof(double)), *got = malloc(3 * nv * sizeof(double));
	double grad[8], dgrad[8], g1[8], dg1[8], g2[8], dg2[8], dq[3] = {0.36, 0.48, 0.8}, w2[8];
	for (size_t v = 0; v < nv; v++) dx[v] = 0.05 * sin(0.37 * (double)v) + 0.02 * cos(1.3 * (double)v);
	double E = reference(m, w, pos, dx, dq, rhs, grad, dgrad), E1 = 0, E2 = 0;
	if (ok) {
		memset(ws->fixed, 0, nv);
		memset(ws->bfix, 0, 3 * nv * sizeof(double));
		mk_sweep_rhs(ws, m, MESHIK_NONLINEAR, w);
		const double *B = ws->B3->x;
		for (size_t v = 0; v < nv; v++)
			for (int r = 0; r < 3; r++) got[3 * v + (size_t)r] = B[(size_t)r * nv + v];
		E1 = mk_sweep_residual_dir(ws, m, w, pos, dx, dq, g1, dg1); /* from the cache */
		memcpy(w2, w, ne * sizeof(double));
		mk_sweep_rhs(ws, m, MESHIK_NONLINEAR, w2);
		w2[0] += 1.0; /* the cache holds w: a pass at other weights and back */
		mk_sweep_residual(ws, m, MESHIK_NONLINEAR, w2, pos, g2);
		w2[0] -= 1.0;
		ws->cache_model = (meshik_model_release(ws->cache_model), NULL); /* not cached */
		E2 = mk_sweep_residual_dir(ws, m, w2, pos, dx, dq, g2, dg2);
	}
	double e_rhs = tm_max_diff(rhs, got, 3 * nv) / tm_max_abs(rhs, 3 * nv);
	double e_g1 = tm_max_diff(grad, g1, ne) / tm_max_abs(grad, ne), e_dg1 = tm_max_diff(dgrad, dg1, ne) / tm_max_abs(dgrad, ne);
	double e_g2 = tm_max_diff(grad, g2, ne) / tm_max_abs(grad, ne), e_dg2 = tm_max_diff(dgrad, dg2, ne) / tm_max_abs(dgrad, ne);
	char name[200];
	snprintf(name, sizeof name, "%s, %d thread(s): Gh^T f(w) is the per-triangle sum (1e-12)", what, threads);
	CHECK(name, ok && e_rhs <= 1e-12, "relative %.3g", e_rhs);
	snprintf(name, sizeof name, "%s, %d thread(s): energy, gradient and its change along dx dq^T are the "
	         "per-triangle sums, cached and not (1e-12)", what, threads);
	CHECK(name, ok && fabs(E1 - E) <= 1e-12 * E && fabs(E2 - E) <= 1e-12 * E && e_g1 <= 1e-12 && e_dg1 <= 1e-12 &&
	      e_g2 <= 1e-12 && e_dg2 <= 1e-12 && tm_max_abs(dgrad, ne) > 0,
	      "energy %.3g %.3g, gradient %.3g %.3g, change %.3g %.3g", fabs(E1 - E) / E, fabs(E2 - E) / E, e_g1, e_g2,
	      e_dg1, e_dg2);
	free(dx); free(rhs); free(got);
	meshik_workspace_destroy(ws);
}

/* How many blocks hold both a lane of angle below 1e-3 and one above. */
static size_t mixed_blocks(const meshik_model *m, const double *w)
{
	size_t mixed = 0;
	for (size_t b = 0; b < m->nblocks; b++) {
		int small = 0, large = 0;
		for (size_t l = 0; l < MK_LANES; l++) {
			size_t j = b * MK_LANES + l < m->nt ? b * MK_LANES + l : m->nt - 1;
			double v[3] = {0, 0, 0};
			for (size_t i = 0; i < m->ne; i++)
				for (int q = 0; q < 3; q++) v[q] += w[i] * m->rs[MK_RS(m, j, i, q)];
			double t = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
			small |= t < 1e-3;
			large |= t >= 1e-3;
		}
		mixed += small && large;
	}
	return mixed;
}

int main(void)
{
	const size_t seg = 20, ring = 7; /* 294 triangles: the last block is partial */
	size_t nv = meshik_bar_vertex_count(seg, ring), nt = meshik_bar_triangle_count(seg, ring);
	uint32_t *tri = malloc(3 * nt * sizeof(uint32_t));
	double *ref = malloc(3 * nv * sizeof(double)), *ex[3], *pos = malloc(3 * nv * sizeof(double));
	const double bend[3] = {0, PI / 2, -PI / 3};
	meshik_bar_generate(seg, ring, 4.0, 0.5, 0, ref, tri);
	for (int i = 0; i < 3; i++) {
		ex[i] = malloc(3 * nv * sizeof(double));
		meshik_bar_generate(seg, ring, 4.0, 0.5, bend[i], ex[i], NULL);
	}
	meshik_bar_generate(seg, ring, 4.0, 0.5, PI / 5, pos, NULL);
	for (size_t k = 0; k < 3 * nv; k++) pos[k] += 0.01 * sin(0.91 * (double)k);
	meshik_model_desc d = {nv, nt, 3, ref, tri, (const double *const *)ex};
	meshik_model *m = meshik_model_create(&d, NULL);
	CHECK("the test model builds", m != NULL, "meshik_model_create failed");
	if (!m) return CHECK_DONE();
	test_sqrt();
	test_exp();
	test_scatter4(m);
	/* a blend near the rest example: angles on both sides of 1e-3 */
	double w_mixed[3] = {1, 0, 0}, w_large[3] = {0.2, 0.5, 0.3};
	size_t mb = 0;
	for (int k = 1; k <= 400 && mb == 0; k++) {
		w_mixed[1] = 1e-5 * k;
		w_mixed[0] = 1 - w_mixed[1];
		mb = mixed_blocks(m, w_mixed);
	}
	CHECK("the near-rest weights put small and large angles in one block", mb > 0, "%zu mixed blocks", mb);
	for (int threads = 1; threads <= 2; threads++) {
		test_passes(m, w_large, pos, threads, "bent weights");
		test_passes(m, w_mixed, pos, threads, "near-rest weights");
	}
	meshik_model_release(m);
	free(tri); free(ref); free(pos);
	for (int i = 0; i < 3; i++) free(ex[i]);
	return CHECK_DONE();
}
