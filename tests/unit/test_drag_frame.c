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
#include "testmesh.h"

#include <stdint.h>
#include <string.h>

#define PI 3.14159265358979323846

static void test_drag(void)
{
	const size_t frames = 24;
	tm_drag dr;
	tm_drag_make(&dr, 20, 8);
	meshik_model *m = dr.m;
	const uint32_t *hv = dr.hv;
	const double *hp = dr.hp, *ref = dr.b.ref;
	size_t nv = dr.b.nv, nh = dr.nh;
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
		tm_drag_move(&dr, t);
		rc |= meshik_solver_set_handles(s, hv, hp, nh, NULL) | meshik_solver_solve(s, x, w, &st, NULL);
		its += st.iterations;
		rc |= tm_converged_solve(m, hv, hp, nh, xc, wc);
		worst = fmax(worst, tm_max_diff(x, xc, 3 * nv) / scale);
		worst_exact = fmax(worst_exact, tm_distance_to_exact(m, nv, hv, hp, nh, x, w, &rc) / scale);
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
	tm_drag_free(&dr);
	free(x); free(xc);
}

int main(void)
{
	test_drag();
	return CHECK_DONE();
}
