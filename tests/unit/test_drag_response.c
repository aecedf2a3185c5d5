/*
 * test_drag_response.c - the drag frame's pose response (solver.c:
 * predicted_step, update_handle_rows; sweep.c: mk_sweep_residual_dir).
 *
 * A frame solves, in the same solve as its pose, for the pose's response
 * to its handle move at fixed weights, and in the same gradient pass for
 * the gradient's change along it; a rank-one update then makes the kept
 * change of the gradient with the handles (dgdh) exact along the drag at
 * the frame's weights, where the next frame starts. This test checks:
 *   - the fused pass: its gradient equals mk_sweep_residual's bit for
 *     rounding (1e-12 relative), and its directional part equals the
 *     difference of two plain passes at the pose moved by dx dq^T and at
 *     the pose (the gradient is affine in the pose at fixed w): 1e-8
 *     relative to that difference;
 *   - a drag of a generated bar's tip ring, up to 1.1 % of its length a
 *     frame (twice test_drag_frame.c's), takes exactly one solve on at
 *     least 90 % of its frames after the first four (23 of 24). Before the
 *     response dgdh was exact only where the last full iteration was, and
 *     10 of these 24 frames took a second solve;
 *   - every frame still ends where a cold solve does (a quarter of the
 *     position tolerance: a frame stops when its next step would move no
 *     vertex by a tenth of it) and at the exact optimum for the weights it
 *     reports (1e-9 of the diagonal).
 */
#include "meshik.h"
#include "core.h"
#include "check.h"
#include "testmesh.h"

#include <stdint.h>
#include <string.h>

#define PI 3.14159265358979323846

static double max_abs(const double *a, size_t n)
{
	double e = 0;
	for (size_t i = 0; i < n; i++) e = fmax(e, fabs(a[i]));
	return e;
}

/* The fused gradient pass against two plain ones. */
static void test_fused_pass(meshik_model *m, const double *pose, size_t nv)
{
	meshik_workspace *ws = meshik_workspace_create(2, NULL);
	meshik_workspace_set_threads(ws, 2);
	int ok = mk_ws_reserve(ws, m) == 0;
	const size_t ne = m->ne;
	double w[3] = {0.2, 0.5, 0.3}, g[3], g_dir[3], dg[3], g_moved[3], dq[3] = {0.36, 0.48, 0.8};
	double *dx = malloc(nv * sizeof(double)), *moved = malloc(3 * nv * sizeof(double));
	for (size_t v = 0; v < nv; v++) {
		dx[v] = 0.05 * sin(0.37 * (double)v) + 0.02 * cos(1.3 * (double)v);
		for (int r = 0; r < 3; r++) moved[3 * v + r] = pose[3 * v + r] + dx[v] * dq[r];
	}
	double E = mk_sweep_residual(ws, m, MESHIK_NONLINEAR, w, pose, g);
	double E_dir = mk_sweep_residual_dir(ws, m, w, pose, dx, dq, g_dir, dg);
	mk_sweep_residual(ws, m, MESHIK_NONLINEAR, w, moved, g_moved);
	double diff[3];
	for (size_t i = 0; i < ne; i++) diff[i] = g_moved[i] - g[i];
	double e_g = tm_max_diff(g, g_dir, ne) / max_abs(g, ne), e_dg = tm_max_diff(dg, diff, ne) / max_abs(diff, ne);
	CHECK("the fused pass's gradient and energy are the plain pass's (1e-12)",
	      ok && e_g <= 1e-12 && fabs(E - E_dir) <= 1e-12 * E, "gradient %.3g, energy %.3g", e_g, fabs(E - E_dir) / E);
	CHECK("the fused pass's change along dx dq^T is the plain passes' difference (1e-8)", ok && e_dg <= 1e-8 &&
	      max_abs(diff, ne) > 0, "relative %.3g (difference %.3g)", e_dg, max_abs(diff, ne));
	free(dx); free(moved);
	meshik_workspace_destroy(ws);
}

static void test_ring_drag(tm_drag *dr, double diag)
{
	const size_t frames = 28, skip = 4;
	meshik_model *m = dr->m;
	const uint32_t *hv = dr->hv;
	const double *hp = dr->hp;
	size_t nv = dr->b.nv, nh = dr->nh;
	double *x = malloc(3 * nv * sizeof(double)), *xc = malloc(3 * nv * sizeof(double)), w[3], wc[3];
	meshik_solver *s = meshik_solver_create(m, NULL, NULL);
	meshik_solve_stats st;
	int rc = meshik_solver_set_handles(s, hv, hp, nh, NULL) | meshik_solver_solve(s, x, w, &st, NULL);
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	const double tol = o.position_tolerance; /* relative to the diagonal */
	double worst = 0, worst_exact = 0;
	int one = 0, counted = 0;
	for (size_t f = 1; f <= frames; f++) {
		/* the tip ring up and sideways: up to 1.1 % of the length a frame,
		 * twice test_drag_frame.c's drag */
		double t = 0.2 * sin(2 * PI * (double)f / (double)frames);
		tm_drag_move(dr, t);
		rc |= meshik_solver_set_handles(s, hv, hp, nh, NULL) | meshik_solver_solve(s, x, w, &st, NULL);
		if (f > skip) {
			counted++;
			one += st.iterations == 1;
		}
		rc |= tm_converged_solve(m, hv, hp, nh, xc, wc);
		worst = fmax(worst, tm_max_diff(x, xc, 3 * nv) / diag);
		worst_exact = fmax(worst_exact, tm_distance_to_exact(m, nv, hv, hp, nh, x, w, &rc) / diag);
	}
	CHECK("drag frames end where cold solves do (a quarter of the position tolerance)",
	      rc == 0 && worst <= 0.25 * tol, "rc %d, worst %.3g of the diagonal", rc, worst);
	CHECK("a drag frame's pose is the exact optimum for its weights (1e-9 of the diagonal)",
	      rc == 0 && worst_exact <= 1e-9, "rc %d, worst %.3g", rc, worst_exact);
	CHECK("at least 90 % of the drag's frames take exactly one solve", rc == 0 && one >= 0.9 * counted,
	      "%d of %d", one, counted);
	printf("# drag: %d of %d frames with one solve; worst %.2g of the diagonal from cold, %.2g from exact\n",
	       one, counted, worst, worst_exact);
	meshik_solver_destroy(s);
	free(x); free(xc);
}

int main(void)
{
	tm_drag dr;
	tm_drag_make(&dr, 20, 8);
	const double *ref = dr.b.ref;
	size_t nv = dr.b.nv;
	double lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
	for (size_t v = 0; v < nv; v++)
		for (int r = 0; r < 3; r++) {
			lo[r] = fmin(lo[r], ref[3 * v + r]);
			hi[r] = fmax(hi[r], ref[3 * v + r]);
		}
	double diag = sqrt((hi[0] - lo[0]) * (hi[0] - lo[0]) + (hi[1] - lo[1]) * (hi[1] - lo[1]) +
	                   (hi[2] - lo[2]) * (hi[2] - lo[2]));
	test_fused_pass(dr.m, dr.start, nv);
	test_ring_drag(&dr, diag);
	tm_drag_free(&dr);
	return CHECK_DONE();
}
