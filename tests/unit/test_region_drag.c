/*
 * test_region_drag.c - drag frames with regions (solver.c: the one-solve
 * frame of the paper, predicted_step, run on the K ne weights; and
 * region_drag_lag). On the two-joint bar of test_regions.c (testmesh.h),
 * posed with both joints bent, one end of the bar is dragged sideways in
 * steps of 2 % of its length a frame, as ../shared/bench/drag.py
 * drags a pose set. Checks:
 *   - every frame's pose is the exact optimum for the region weights W it
 *     reports: the exact solve at that W (regsweep.c's right-hand side
 *     and CHOLMOD on the solver's own factor, computed here) is within
 *     1e-9 of the bar's size;
 *   - a drag frame takes one solve: the median over the frames is 1, the
 *     mean at most 1.5 (before the prediction ran on regions every frame
 *     solved at the old weights and again at the new: 2 at least);
 *   - a frame leaves W at most half its handle move from the optimum in
 *     pose terms, with slack for the estimate (region_drag_lag): each
 *     frame's pose is within its handle move of where the same frame
 *     converged (the handles solved again until converged) ends;
 *   - when the handles stop, the next solve (same handles) converges and
 *     ends where the drag solved to convergence at every frame ends, to
 *     1e-4 of the size (the position tolerance).
 */
#include "meshik.h"
#include "core.h"
#include "regions.h"
#include "check.h"
#include "testmesh.h"

#include <stdint.h>
#include <stdlib.h>
#include <string.h>

static int cmp_u32(const void *a, const void *b)
{
	uint32_t x = *(const uint32_t *)a, y = *(const uint32_t *)b;
	return x < y ? -1 : x > y;
}

static int cmp_int(const void *a, const void *b)
{
	return *(const int *)a - *(const int *)b;
}

/* The exact pose at region weights W for the hard handles (hv, hp): the
 * regions rebuilt for the handle set (mk_regions_build is deterministic),
 * the right-hand side of regsweep.c with the handles' columns moved over,
 * one solve with the solver's factor. 0 or -1. */
static int exact_pose(meshik_model *m, const meshik_solver *s, const uint32_t *hv, const double *hp, size_t nh,
                      const double *W, double *out)
{
	const size_t nv = m->nv;
	uint32_t sorted[16];
	memcpy(sorted, hv, nh * sizeof *sorted);
	qsort(sorted, nh, sizeof *sorted, cmp_u32);
	mk_regions *rg = mk_regions_build(m, sorted, nh, 12, NULL);
	meshik_workspace *ws = meshik_workspace_create(1, NULL);
	if (!rg || !ws || rg->K != meshik_solver_region_count(s) || mk_ws_reserve_nw(ws, m, rg->K * m->ne) != 0) {
		mk_regions_free(rg);
		meshik_workspace_destroy(ws);
		return -1;
	}
	memset(ws->fixed, 0, nv);
	memset(ws->bfix, 0, 3 * nv * sizeof(double));
	for (size_t v = 0; v < nv; v++)
		if (m->comp[v] == UINT32_MAX) {
			ws->fixed[v] = 1;
			memcpy(ws->cval + 3 * v, m->ref + 3 * v, 3 * sizeof(double));
		}
	const int *Mp = m->Mfull->p, *Mi = m->Mfull->i;
	const double *Mx = m->Mfull->x;
	for (size_t k = 0; k < nh; k++) {
		ws->fixed[hv[k]] = 1;
		memcpy(ws->cval + 3 * hv[k], hp + 3 * k, 3 * sizeof(double));
		for (int q = Mp[hv[k]]; q < Mp[hv[k] + 1]; q++)
			for (int r = 0; r < 3; r++) ws->bfix[3 * (size_t)Mi[q] + r] -= Mx[q] * hp[3 * k + r];
	}
	mk_rsweep_rhs(ws, m, rg, W);
	cholmod_common c;
	mk_cholmod_start(&c);
	cholmod_dense *X = cholmod_solve(CHOLMOD_A, meshik_solver_factor(s)->L, ws->B3, &c);
	for (size_t v = 0; X && v < nv; v++)
		for (int r = 0; r < 3; r++)
			out[3 * v + r] = ws->fixed[v] ? ws->cval[3 * v + r] : ((const double *)X->x)[(size_t)r * nv + v];
	int rc = X ? 0 : -1;
	cholmod_free_dense(&X, &c);
	cholmod_finish(&c);
	mk_regions_free(rg);
	meshik_workspace_destroy(ws);
	return rc;
}

/* Handles at the target, those of the far end (x > 3/4 of the length)
 * moved by t sideways (y). */
static void drag_handles(const tm_bar *b, const double *target, const uint32_t *hv, size_t nh, double t, double *hp)
{
	for (size_t h = 0; h < nh; h++) {
		memcpy(hp + 3 * h, target + 3 * hv[h], 3 * sizeof(double));
		if (b->ref[3 * hv[h]] > 0.75 * TM_JOINT_LEN) hp[3 * h + 1] += t;
	}
}

/* Solves the same handles again until a solve reports convergence (at
 * most 20 solves); the iterations of them all. */
static int settle(meshik_solver *s, double *x, meshik_solve_stats *st, int *rc)
{
	int its = 0;
	for (int q = 0; q < 20; q++) {
		*rc |= meshik_solver_solve(s, x, NULL, st, NULL);
		its += st->iterations;
		if (st->converged) break;
	}
	return its;
}

#define FRAMES 24

static void test_drag(const tm_bar *b, meshik_model *m, const double *target)
{
	uint32_t hv[16];
	size_t nh = tm_joint_handles(b, hv);
	double hp[48];
	meshik_solver *s[2]; /* the drag; the same drag converged at every frame */
	for (int q = 0; q < 2; q++) {
		meshik_solver_options o;
		meshik_solver_options_default(&o);
		o.regions = 12;
		o.region_beta = 0.05;
		s[q] = meshik_solver_create(m, &o, NULL);
	}
	const size_t n3 = 3 * b->nv;
	double *x = malloc(n3 * sizeof(double)), *xc = malloc(n3 * sizeof(double)), *xe = malloc(n3 * sizeof(double));
	meshik_solve_stats st;
	int rc = 0, its[FRAMES], sum_its = 0, lag_ok = 1;
	drag_handles(b, target, hv, nh, 0, hp);
	for (int q = 0; q < 2; q++)
		rc |= meshik_solver_set_handles(s[q], hv, hp, nh, NULL) | meshik_solver_solve(s[q], x, NULL, NULL, NULL);
	double worst_exact = 0, worst_lag = 0, step = 0.02 * TM_JOINT_LEN;
	for (int f = 1; f <= FRAMES; f++) {
		drag_handles(b, target, hv, nh, step * f, hp);
		rc |= meshik_solver_set_handles(s[0], hv, hp, nh, NULL) | meshik_solver_solve(s[0], x, NULL, &st, NULL);
		its[f - 1] = st.iterations;
		sum_its += st.iterations;
		rc |= exact_pose(m, s[0], hv, hp, nh, meshik_solver_region_weights(s[0]), xe);
		worst_exact = fmax(worst_exact, tm_max_dist(x, xe, b->nv) / TM_JOINT_LEN);
		rc |= meshik_solver_set_handles(s[1], hv, hp, nh, NULL);
		settle(s[1], xc, &st, &rc);
		double lag = tm_max_dist(x, xc, b->nv);
		worst_lag = fmax(worst_lag, lag / step);
		lag_ok &= lag <= step;
	}
	qsort(its, FRAMES, sizeof *its, cmp_int);
	double mean_its = (double)sum_its / FRAMES;
	CHECK("region drag: each frame's pose is the exact optimum for its region weights (1e-9 of the size)",
	      rc == 0 && worst_exact <= 1e-9, "rc %d, worst %.3g", rc, worst_exact);
	CHECK("region drag: one solve a frame (median 1, mean at most 1.5)", rc == 0 && its[FRAMES / 2] == 1 && mean_its <= 1.5,
	      "rc %d, median %d, mean %.2f", rc, its[FRAMES / 2], mean_its);
	CHECK("region drag: a frame ends within its handle move of the converged frame", rc == 0 && lag_ok,
	      "worst %.3g handle moves", worst_lag);
	/* the handles stop: the same handles once more */
	int settle_its = settle(s[0], x, &st, &rc);
	int converged_once = st.converged && settle_its >= 1;
	double d = tm_max_dist(x, xc, b->nv) / TM_JOINT_LEN;
	CHECK("region drag: when the handles stop, the next solve converges where converged frames end (1e-4 of the size)",
	      rc == 0 && converged_once && d <= 1e-4, "rc %d, converged %d after %d iterations, %.3g of the size", rc,
	      converged_once, settle_its, d);
	printf("# region drag of %d frames: median %d, mean %.2f solves a frame; exact to %.2g of the size; "
	       "lag at most %.2f handle moves; settled in %d iterations to %.2g of the size\n",
	       FRAMES, its[FRAMES / 2], mean_its, worst_exact, worst_lag, settle_its, d);
	for (int q = 0; q < 2; q++) meshik_solver_destroy(s[q]);
	free(x); free(xc); free(xe);
}

int main(void)
{
	tm_bar b = tm_joint_bar(30, 8);
	double *ex[2] = {tm_joint_pose(&b, 1.0, 0), tm_joint_pose(&b, 0, 1.0)};
	double *target = tm_joint_pose(&b, 0.8, 0.8);
	meshik_model *m = tm_bar_model(&b, ex, 2);
	if (!m) return 1;
	test_drag(&b, m, target);
	meshik_model_release(m);
	free(ex[0]); free(ex[1]); free(target); free(b.tri); free(b.ref);
	return CHECK_DONE();
}
