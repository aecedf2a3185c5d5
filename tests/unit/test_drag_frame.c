/*
 * test_drag_frame.c - the one-solve drag frame (solver.c: predicted_step).
 *
 * A drag keeps its handle set and moves the handles a little each frame.
 * The solver then predicts the gradient at (the last weights, the new
 * handles) without a solve, from rows of Gh^T J and Z kept by the last
 * full iteration, steps, and solves once at the new weights. This test
 * drags a generated bar's tip in small steps, as ../shared/bench/drag.py
 * drags a pose set, and checks:
 *   - every frame ends where a cold solve of its handles, run to full
 *     convergence, does: to 1e-5 of the bar's size (the bound of the
 *     warm-start test in test_vertex_only.c);
 *   - the pose a frame returns is the exact optimum for the weights it
 *     returns: a solve started at those weights with a fresh N (a full
 *     iteration, whose pose is an exact solve) moves no vertex by more
 *     than 1e-9 of the size before its step;
 *   - the frames take at most 1.5 iterations on average (each iteration is
 *     one 3-column solve). Before the prediction a frame was a solve at the
 *     old weights and one at the new ones: 2.0 on this drag, against 1.0
 *     with it.
 */
#include "meshik.h"
#include "check.h"

#include <stdint.h>
#include <string.h>

#define PI 3.14159265358979323846

static double *bar_pose(size_t seg, size_t ring, double bend)
{
	double *p = malloc(3 * meshik_bar_vertex_count(seg, ring) * sizeof(double));
	meshik_bar_generate(seg, ring, 4.0, 0.5, bend, p, NULL);
	return p;
}

static double max_diff(const double *a, const double *b, size_t n)
{
	double e = 0;
	for (size_t i = 0; i < n; i++) e = fmax(e, fabs(a[i] - b[i]));
	return e;
}

/* The converged answer for the handles (hv, hp): a cold solve with every
 * tolerance but the step's off. */
static int cold_solve(meshik_model *m, const uint32_t *hv, const double *hp, size_t nh, double *x, double *w)
{
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.position_tolerance = 0;
	o.energy_tolerance = 0;
	o.step_tolerance = 1e-13;
	o.max_iterations = 200;
	meshik_solver *c = meshik_solver_create(m, &o, NULL);
	int rc = meshik_solver_set_handles(c, hv, hp, nh, NULL) | meshik_solver_solve(c, x, w, NULL, NULL);
	meshik_solver_destroy(c);
	return rc;
}

/* How far the pose x is from the exact optimum at weights w: a solve
 * warm-started at (x, w) begins with a full iteration, whose pose is the
 * exact solve at w; with max_iterations 1 it stops there (the answer is
 * that pose, or its linear update by a step below the step tolerance). */
static double distance_to_exact(meshik_model *m, size_t nv, const uint32_t *hv, const double *hp, size_t nh,
                                const double *x, const double *w, int *rc)
{
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.max_iterations = 1;
	meshik_solver *e = meshik_solver_create(m, &o, NULL);
	double *xe = malloc(3 * nv * sizeof(double));
	*rc |= meshik_solver_set_handles(e, hv, hp, nh, NULL) | meshik_solver_set_warm_start(e, x, w, NULL) |
	       meshik_solver_solve(e, xe, NULL, NULL, NULL);
	double d = max_diff(x, xe, 3 * nv);
	free(xe);
	meshik_solver_destroy(e);
	return d;
}

static void test_drag(void)
{
	const size_t seg = 20, ring = 8, frames = 24;
	size_t nv = meshik_bar_vertex_count(seg, ring), nt = meshik_bar_triangle_count(seg, ring);
	uint32_t *tri = malloc(3 * nt * sizeof(uint32_t));
	double *ref = malloc(3 * nv * sizeof(double));
	meshik_bar_generate(seg, ring, 4.0, 0.5, 0, ref, tri);
	double *ex[3] = {bar_pose(seg, ring, 0), bar_pose(seg, ring, PI / 2), bar_pose(seg, ring, -PI / 3)};
	double *start = bar_pose(seg, ring, PI / 5);
	meshik_model_desc d = {nv, nt, 3, ref, tri, (const double *const *)ex};
	meshik_model *m = meshik_model_create(&d, NULL);
	uint32_t hv[16];
	double hp[48];
	size_t nh = 0;
	for (size_t k = 0; k < ring; k++) hv[nh++] = (uint32_t)k;
	for (size_t k = 0; k < ring; k++) hv[nh++] = (uint32_t)(seg * ring + k);
	for (size_t k = 0; k < nh; k++) memcpy(hp + 3 * k, start + 3 * hv[k], 3 * sizeof(double));
	double scale = 0;
	for (size_t i = 0; i < 3 * nv; i++) scale = fmax(scale, fabs(ref[i]));
	double *x = malloc(3 * nv * sizeof(double)), *xc = malloc(3 * nv * sizeof(double)), w[3], wc[3];
	meshik_solver *s = meshik_solver_create(m, NULL, NULL);
	meshik_solve_stats st;
	int rc = meshik_solver_set_handles(s, hv, hp, nh, NULL) | meshik_solver_solve(s, x, w, &st, NULL);
	double worst = 0, worst_exact = 0;
	int its = 0;
	for (size_t f = 1; f <= frames; f++) {
		/* the tip ring up and sideways, 0.7 % of the length a frame at most */
		double t = 0.1 * sin(2 * PI * (double)f / (double)frames);
		for (size_t k = ring; k < nh; k++) {
			hp[3 * k + 1] = start[3 * hv[k] + 1] + t;
			hp[3 * k + 2] = start[3 * hv[k] + 2] + 0.5 * t;
		}
		rc |= meshik_solver_set_handles(s, hv, hp, nh, NULL) | meshik_solver_solve(s, x, w, &st, NULL);
		its += st.iterations;
		rc |= cold_solve(m, hv, hp, nh, xc, wc);
		worst = fmax(worst, max_diff(x, xc, 3 * nv) / scale);
		worst_exact = fmax(worst_exact, distance_to_exact(m, nv, hv, hp, nh, x, w, &rc) / scale);
	}
	double mean_its = (double)its / (double)frames;
	CHECK("drag frames end where cold solves do (1e-5 of the size)", rc == 0 && worst <= 1e-5,
	      "rc %d, worst %.3g", rc, worst);
	CHECK("a drag frame's pose is the exact optimum for its weights (1e-9 of the size)",
	      rc == 0 && worst_exact <= 1e-9, "rc %d, worst %.3g", rc, worst_exact);
	CHECK("drag frames take at most 1.5 solves on average (one-solve frames)", rc == 0 && mean_its <= 1.5,
	      "rc %d, %.2f iterations a frame", rc, mean_its);
	printf("# drag of %zu frames: %.2f iterations a frame, worst %.2g of the size from cold, %.2g from exact\n",
	       frames, mean_its, worst, worst_exact);
	meshik_solver_destroy(s);
	meshik_model_release(m);
	free(x); free(xc); free(start); free(tri); free(ref);
	for (int i = 0; i < 3; i++) free(ex[i]);
}

int main(void)
{
	test_drag();
	return CHECK_DONE();
}
