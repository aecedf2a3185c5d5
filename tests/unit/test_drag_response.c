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
	double e_g = max_diff(g, g_dir, ne) / max_abs(g, ne), e_dg = max_diff(dg, diff, ne) / max_abs(diff, ne);
	CHECK("the fused pass's gradient and energy are the plain pass's (1e-12)",
	      ok && e_g <= 1e-12 && fabs(E - E_dir) <= 1e-12 * E, "gradient %.3g, energy %.3g", e_g, fabs(E - E_dir) / E);
	CHECK("the fused pass's change along dx dq^T is the plain passes' difference (1e-8)", ok && e_dg <= 1e-8 &&
	      max_abs(diff, ne) > 0, "relative %.3g (difference %.3g)", e_dg, max_abs(diff, ne));
	free(dx); free(moved);
	meshik_workspace_destroy(ws);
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

/* How far x is from the exact optimum at weights w (as test_drag_frame.c:
 * a warm-started solve of one iteration is a full iteration, whose pose is
 * the exact solve at w). */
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

static void test_ring_drag(meshik_model *m, const double *start, size_t seg, size_t ring, size_t nv, double diag)
{
	const size_t frames = 28, skip = 4;
	uint32_t hv[16];
	double hp[48];
	size_t nh = 0;
	for (size_t k = 0; k < ring; k++) hv[nh++] = (uint32_t)k;
	for (size_t k = 0; k < ring; k++) hv[nh++] = (uint32_t)(seg * ring + k);
	for (size_t k = 0; k < nh; k++) memcpy(hp + 3 * k, start + 3 * hv[k], 3 * sizeof(double));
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
		for (size_t k = ring; k < nh; k++) {
			hp[3 * k + 1] = start[3 * hv[k] + 1] + t;
			hp[3 * k + 2] = start[3 * hv[k] + 2] + 0.5 * t;
		}
		rc |= meshik_solver_set_handles(s, hv, hp, nh, NULL) | meshik_solver_solve(s, x, w, &st, NULL);
		if (f > skip) {
			counted++;
			one += st.iterations == 1;
		}
		rc |= cold_solve(m, hv, hp, nh, xc, wc);
		worst = fmax(worst, max_diff(x, xc, 3 * nv) / diag);
		worst_exact = fmax(worst_exact, distance_to_exact(m, nv, hv, hp, nh, x, w, &rc) / diag);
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
	const size_t seg = 20, ring = 8;
	size_t nv = meshik_bar_vertex_count(seg, ring), nt = meshik_bar_triangle_count(seg, ring);
	uint32_t *tri = malloc(3 * nt * sizeof(uint32_t));
	double *ref = malloc(3 * nv * sizeof(double));
	meshik_bar_generate(seg, ring, 4.0, 0.5, 0, ref, tri);
	double *ex[3] = {bar_pose(seg, ring, 0), bar_pose(seg, ring, PI / 2), bar_pose(seg, ring, -PI / 3)};
	double *start = bar_pose(seg, ring, PI / 5);
	meshik_model_desc d = {nv, nt, 3, ref, tri, (const double *const *)ex};
	meshik_model *m = meshik_model_create(&d, NULL);
	double lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
	for (size_t v = 0; v < nv; v++)
		for (int r = 0; r < 3; r++) {
			lo[r] = fmin(lo[r], ref[3 * v + r]);
			hi[r] = fmax(hi[r], ref[3 * v + r]);
		}
	double diag = sqrt((hi[0] - lo[0]) * (hi[0] - lo[0]) + (hi[1] - lo[1]) * (hi[1] - lo[1]) +
	                   (hi[2] - lo[2]) * (hi[2] - lo[2]));
	test_fused_pass(m, start, nv);
	test_ring_drag(m, start, seg, ring, nv, diag);
	meshik_model_release(m);
	free(start); free(tri); free(ref);
	for (int i = 0; i < 3; i++) free(ex[i]);
	return CHECK_DONE();
}
