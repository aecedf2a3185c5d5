/*
 * test_cold.c - the cold first pose's path, on generated meshes.
 *
 * A cold solve factors the handle set's system from the model's symbolic
 * analysis (model.c analyze_M), forms the Gauss-Newton matrix N once
 * (the nonlinear space with hard handles: as the Schur complement
 * sum_r J_r^T P^T P J_r - Z_r^T C_r, solver.c schur_form) and goes on with
 * quasi-Newton steps (cold_keeps_N). This checks, white-box where it must
 * (core.h):
 *   - N, the energy and the gradient of the Schur form against the
 *     residual form D_r = Gh Z_r - P J_r at the same weights: N to 1e-10
 *     of its largest entry (its rounding is eps |J^T P J|, and
 *     |J^T P J| / |N| is printed), the energy to 1e-12, the gradient to
 *     1e-9 of its largest entry (the two differ by Z^T Gh^T res, zero at
 *     the exact pose up to the solve's rounding);
 *   - a cold solve takes exactly one full iteration, converges, and ends
 *     at the optimum (a Gauss-Newton iteration from its answer moves no
 *     vertex by more than 1e-5 of the size: a twentieth of the position
 *     tolerance, the stopping rule being the energy's there) with an
 *     example reproduced from its handles to 1e-9;
 *   - a factor's ordering is the model's analysis, and its solves equal
 *     those of a factor analysed afresh;
 *   - large work-space buffers start on a 2 MiB boundary (memory.c).
 */
#include "core.h"
#include "check.h"
#include "testmesh.h"

#include <stdint.h>
#include <string.h>

#define PI 3.14159265358979323846

static double max_abs_diff(const double *a, const double *b, size_t n, double *amax)
{
	double d = 0, m = 0;
	for (size_t i = 0; i < n; i++) {
		d = fmax(d, fabs(a[i] - b[i]));
		m = fmax(m, fabs(a[i]));
	}
	*amax = m;
	return d;
}

typedef struct bar_model {
	size_t seg, ring, nv, nt, ne;
	uint32_t *tri;
	double *ref, *ex[4];
	meshik_model *m;
} bar_model;

static bar_model bar_model_make(size_t seg, size_t ring)
{
	bar_model b = {.seg = seg, .ring = ring, .ne = 4};
	b.nv = meshik_bar_vertex_count(seg, ring);
	b.nt = meshik_bar_triangle_count(seg, ring);
	b.tri = malloc(3 * b.nt * sizeof(uint32_t));
	b.ref = malloc(3 * b.nv * sizeof(double));
	meshik_bar_generate(seg, ring, TM_BAR_LEN, TM_BAR_RAD, 0, b.ref, b.tri);
	b.ex[0] = tm_bar_pose_twisted(seg, ring, 0, 0);
	b.ex[1] = tm_bar_pose_twisted(seg, ring, PI / 2, 0);
	b.ex[2] = tm_bar_pose_twisted(seg, ring, -PI / 3, PI / 4);
	b.ex[3] = tm_bar_pose_twisted(seg, ring, PI / 6, -PI / 2);
	meshik_model_desc d = {b.nv, b.nt, b.ne, b.ref, b.tri, (const double *const *)b.ex};
	b.m = meshik_model_create(&d, NULL);
	return b;
}

static void bar_model_free(bar_model *b)
{
	meshik_model_release(b->m);
	free(b->tri); free(b->ref);
	for (size_t i = 0; i < b->ne; i++) free(b->ex[i]);
}

/* The solver's set_fixed for hard handles: fixed rows, their values, and
 * the right-hand side's constant part -M(:, h) p. */
static void fix_handles(meshik_workspace *ws, const meshik_model *m, const uint32_t *hv, const double *hp, size_t nh)
{
	memset(ws->fixed, 0, m->nv);
	memset(ws->bfix, 0, 3 * m->nv * sizeof(double));
	const int *Mp = m->Mfull->p, *Mi = m->Mfull->i;
	const double *Mx = m->Mfull->x;
	for (size_t k = 0; k < nh; k++) {
		ws->fixed[hv[k]] = 1;
		memcpy(ws->cval + 3 * hv[k], hp + 3 * k, 3 * sizeof(double));
	}
	for (size_t k = 0; k < nh; k++)
		for (int q = Mp[hv[k]]; q < Mp[hv[k] + 1]; q++)
			for (int r = 0; r < 3; r++) ws->bfix[3 * (size_t)Mi[q] + r] -= Mx[q] * hp[3 * k + r];
}

/* Solves ws->Bk with f; col[c] points at column c of *X. */
static int solve_block(meshik_workspace *ws, const meshik_factor *f, cholmod_dense **X, const double **col)
{
	*X = cholmod_solve(CHOLMOD_A, f->L, ws->Bk, &ws->c);
	if (!*X) return -1;
	for (size_t c = 0; c < ws->Bk->ncol; c++) col[c] = (const double *)(*X)->x + c * ws->Bk->nrow;
	return 0;
}

static void test_schur_form(void)
{
	bar_model b = bar_model_make(24, 10);
	const size_t ne = b.ne, nv = b.nv, k = 3 * (ne + 1);
	double *target = tm_bar_pose_twisted(b.seg, b.ring, PI / 3, PI / 5);
	uint32_t hv[32];
	double hp[96];
	size_t nh = tm_end_rings(b.seg, b.ring, target, hv, hp);
	meshik_factor *f = b.m ? meshik_factor_create(b.m, hv, nh, 0, NULL) : NULL;
	meshik_workspace *ws = meshik_workspace_create(2, NULL);
	int ok = b.m && f && ws && mk_ws_reserve(ws, b.m) == 0;
	double w[4] = {0.35, 0.4, 0.15, 0.2};
	double N1[16], N2[16], g1[4], g2[4], E1 = 0, E2 = 0, gram_max = 0;
	double *pos = malloc(3 * nv * sizeof(double));
	const double **col = malloc(k * sizeof *col);
	cholmod_dense *X1 = NULL, *X2 = NULL;
	if (ok) {
		fix_handles(ws, b.m, hv, hp, nh);
		mk_sweep_full_rhs(ws, b.m, MESHIK_NONLINEAR, w);
		ok = solve_block(ws, f, &X1, col) == 0;
		if (ok) E1 = mk_sweep_full_reduce(ws, b.m, MESHIK_NONLINEAR, w, col, pos, N1, g1);
		mk_sweep_full_rhs_gram(ws, b.m, w);
		/* the Gram part alone, summed over the threads' partials: the size
		 * of the terms N is the difference of */
		for (int t = 0; t < ws->threads; t++)
			for (size_t q = 0; q < ne * ne; q++)
				gram_max = fmax(gram_max, fabs(ws->partial[(size_t)t * (2 + ne + ne * ne) + 1 + ne + q]));
		ok = ok && solve_block(ws, f, &X2, col) == 0;
		if (ok) E2 = mk_sweep_full_schur(ws, b.m, w, col, pos, N2, g2);
	}
	double nmax, gmax, dn = max_abs_diff(N1, N2, ne * ne, &nmax), dg = max_abs_diff(g1, g2, ne, &gmax);
	int sym = 1;
	for (size_t i = 0; i < ne; i++)
		for (size_t j = 0; j < ne; j++) sym &= N2[i * ne + j] == N2[j * ne + i];
	CHECK("schur form: N equals sum D^T D of the residuals (1e-10 of its largest entry)",
	      ok && nmax > 0 && dn <= 1e-10 * nmax, "ok %d, |dN| %.3g of |N| %.3g", ok, dn, nmax);
	CHECK("schur form: N is symmetric", ok && sym, "ok %d", ok);
	CHECK("schur form: the energy equals the residuals' (1e-12)", ok && E1 > 0 && fabs(E1 - E2) <= 1e-12 * E1,
	      "ok %d, %.17g vs %.17g", ok, E1, E2);
	CHECK("schur form: the gradient equals the residuals' (1e-9 of its largest entry)",
	      ok && gmax > 0 && dg <= 1e-9 * gmax, "ok %d, |dg| %.3g of |g| %.3g", ok, dg, gmax);
	printf("# schur form on the bar (%zu vertices, %zu examples, %zu handles): |dN| / |N| = %.2g, "
	       "|J^T P J| / |N| = %.3g, |dg| / |g| = %.2g\n", nv, ne, nh, dn / nmax, gram_max / nmax, dg / gmax);
	if (ws) {
		cholmod_free_dense(&X1, &ws->c);
		cholmod_free_dense(&X2, &ws->c);
	}
	meshik_workspace_destroy(ws);
	meshik_factor_release(f);
	free(pos); free(col); free(target);
	bar_model_free(&b);
}

static void test_one_full_iteration(void)
{
	bar_model b = bar_model_make(24, 10);
	const size_t nv = b.nv;
	uint32_t hv[32];
	double hp[96];
	double scale = 0;
	for (size_t i = 0; i < 3 * nv; i++) scale = fmax(scale, fabs(b.ref[i]));
	double *x = malloc(3 * nv * sizeof(double)), *xe = malloc(3 * nv * sizeof(double)), w[4];
	int rc = b.m ? 0 : -1, one_full = 1, converged = 1, its = 0;
	double worst_exact = 0, worst_example = 0;
	/* targets: a blend no example is, and example 3 itself */
	double *targets[2] = {tm_bar_pose_twisted(b.seg, b.ring, PI / 3, PI / 5), b.ex[2]};
	for (int q = 0; q < 2 && rc == 0; q++) {
		size_t nh = tm_end_rings(b.seg, b.ring, targets[q], hv, hp);
		if (q == 1) /* and every 7th vertex, so that the example is determined */
			for (size_t v = b.ring + 3; v < b.seg * b.ring && nh < 32; v += 7 * b.ring / 2) {
				hv[nh] = (uint32_t)v;
				memcpy(hp + 3 * nh++, targets[q] + 3 * v, 3 * sizeof(double));
			}
		meshik_solver *s = meshik_solver_create(b.m, NULL, NULL);
		meshik_solve_stats st;
		rc |= meshik_solver_set_handles(s, hv, hp, nh, NULL) | meshik_solver_solve(s, x, w, &st, NULL);
		one_full &= st.full_iterations == 1;
		converged &= st.converged;
		its = its > st.iterations ? its : st.iterations;
		/* a Gauss-Newton iteration from the answer, with a fresh N */
		meshik_solver_options o;
		meshik_solver_options_default(&o);
		o.max_iterations = 2;
		meshik_solver *e = meshik_solver_create(b.m, &o, NULL);
		rc |= meshik_solver_set_handles(e, hv, hp, nh, NULL) | meshik_solver_set_warm_start(e, x, w, NULL) |
		      meshik_solver_solve(e, xe, NULL, NULL, NULL);
		double dmax;
		worst_exact = fmax(worst_exact, max_abs_diff(x, xe, 3 * nv, &dmax) / scale);
		if (q == 1) worst_example = max_abs_diff(x, targets[q], 3 * nv, &dmax) / scale;
		meshik_solver_destroy(e);
		meshik_solver_destroy(s);
	}
	CHECK("a cold solve takes exactly one full iteration", rc == 0 && one_full, "rc %d", rc);
	CHECK("cold solves converge (under the iteration cap)", rc == 0 && converged && its < 30, "rc %d, %d iterations",
	      rc, its);
	CHECK("a cold answer is the optimum (Gauss-Newton from it moves <= 1e-5 of the size)",
	      rc == 0 && worst_exact <= 1e-5, "rc %d, %.3g", rc, worst_exact);
	CHECK("a cold solve reproduces an example from its handles (1e-9 of the size)",
	      rc == 0 && worst_example <= 1e-9, "rc %d, %.3g", rc, worst_example);
	printf("# cold solves on the bar: one full iteration, at most %d iterations; %.2g from a Gauss-Newton "
	       "iteration, example reproduced to %.2g\n", its, worst_exact, worst_example);
	free(x); free(xe); free(targets[0]);
	bar_model_free(&b);
}

static void test_model_analysis(void)
{
	bar_model b = bar_model_make(16, 8);
	uint32_t hv[32], hv2[32];
	double hp[96];
	size_t nh = tm_end_rings(b.seg, b.ring, b.ex[1], hv, hp);
	for (size_t k = 0; k < nh; k++) hv2[k] = hv[k] + 1; /* another handle set */
	meshik_factor *f1 = b.m ? meshik_factor_create(b.m, hv, nh, 0, NULL) : NULL;
	meshik_factor *f2 = b.m ? meshik_factor_create(b.m, hv2, nh, 0, NULL) : NULL;
	int same_perm = f1 && f2 && b.m->Lsym;
	for (size_t j = 0; same_perm && j < b.nv; j++)
		same_perm = ((int *)f1->L->Perm)[j] == ((int *)b.m->Lsym->Perm)[j] &&
		            ((int *)f2->L->Perm)[j] == ((int *)b.m->Lsym->Perm)[j];
	CHECK("factors of two handle sets take the model's ordering", same_perm, "f1 %p f2 %p", (void *)f1, (void *)f2);
	/* a factor analysed afresh from the same matrix (identity rows at the
	 * handles) solves alike */
	cholmod_common c;
	mk_cholmod_start(&c);
	double rel = INFINITY;
	cholmod_sparse *A = f1 ? cholmod_copy_sparse(b.m->M, &c) : NULL;
	if (A) {
		unsigned char *fixed = calloc(b.nv, 1);
		for (size_t k = 0; k < nh; k++) fixed[hv[k]] = 1;
		const int *Ap = A->p, *Ai = A->i;
		double *Ax = A->x;
		for (size_t j = 0; j < b.nv; j++)
			for (int p = Ap[j]; p < Ap[j + 1]; p++)
				if (fixed[Ai[p]] || fixed[j]) Ax[p] = (size_t)Ai[p] == j ? 1.0 : 0.0;
		c.supernodal = CHOLMOD_SIMPLICIAL;
		cholmod_factor *L = cholmod_analyze(A, &c);
		cholmod_dense *B = cholmod_ones(b.nv, 3, CHOLMOD_REAL, &c);
		if (L && cholmod_factorize(A, L, &c) && B) {
			cholmod_dense *X1 = cholmod_solve(CHOLMOD_A, f1->L, B, &c), *X2 = cholmod_solve(CHOLMOD_A, L, B, &c);
			double xmax;
			if (X1 && X2) rel = max_abs_diff(X2->x, X1->x, 3 * b.nv, &xmax) / xmax;
			cholmod_free_dense(&X1, &c);
			cholmod_free_dense(&X2, &c);
		}
		cholmod_free_dense(&B, &c);
		cholmod_free_factor(&L, &c);
		cholmod_free_sparse(&A, &c);
		free(fixed);
	}
	cholmod_finish(&c);
	CHECK("a factor from the model's analysis solves as one analysed afresh (1e-12)", rel <= 1e-12, "%.3g", rel);
	meshik_factor_release(f1);
	meshik_factor_release(f2);
	bar_model_free(&b);
}

static void test_big_buffers(void)
{
	size_t big = (size_t)3 << 20, small = 4096;
	unsigned char *p = mk_big_alloc(big), *q = mk_big_calloc(big / 8, 8), *r = mk_big_alloc(small);
	int ok = p && q && r && (uintptr_t)p % ((size_t)2 << 20) == 0 && (uintptr_t)q % ((size_t)2 << 20) == 0;
	int zero = q != NULL;
	for (size_t i = 0; q && i < big; i++) zero &= q[i] == 0;
	if (p) memset(p, 0xab, big);
	if (r) memset(r, 0xcd, small);
	CHECK("buffers of 2 MiB or more start on a 2 MiB boundary, and big calloc zeroes", ok && zero && p[big - 1] == 0xab,
	      "p %p q %p r %p zero %d", (void *)p, (void *)q, (void *)r, zero);
	free(p); free(q); free(r);
}

int main(void)
{
	test_schur_form();
	test_one_full_iteration();
	test_model_analysis();
	test_big_buffers();
	return CHECK_DONE();
}
