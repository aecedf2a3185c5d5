/*
 * test_reduced.c - reduced models (skinning.c, reduced.c) on bars the test
 * generates: a two-segment bar with rigid bends is a skinning subspace of
 * two bones exactly, so its examples must come back to rounding; smooth
 * bends check the handles, convergence, the bone count, the accuracy
 * against the exact nonlinear solve, and bad input.
 */
#include "meshik.h"
#include "reduced.h"
#include "check.h"
#include "testmesh.h"

#include <pthread.h>
#include <stdatomic.h>
#include <string.h>

typedef struct bar {
	size_t seg, ring, nv, nt;
	double length, radius;
	uint32_t *tri;
	double *ref;
} bar;

static bar bar_make(size_t seg, size_t ring, double radius)
{
	bar b = {seg, ring, meshik_bar_vertex_count(seg, ring), meshik_bar_triangle_count(seg, ring), 4.0, radius, NULL, NULL};
	b.tri = malloc(3 * b.nt * sizeof(uint32_t));
	b.ref = malloc(3 * b.nv * sizeof(double));
	meshik_bar_generate(seg, ring, b.length, b.radius, 0, b.ref, b.tri);
	return b;
}

static void bar_free(bar *b) { free(b->tri); free(b->ref); }

/* The straight bar with everything beyond x = length/2 turned rigidly by
 * `angle` about the z axis through the joint: two bones exactly. */
static double *rigid_bend(const bar *b, double angle)
{
	double *p = malloc(3 * b->nv * sizeof(double));
	memcpy(p, b->ref, 3 * b->nv * sizeof(double));
	const double jx = 0.5 * b->length;
	for (size_t v = 0; v < b->nv; v++) {
		double x = p[3 * v] - jx, y = p[3 * v + 1];
		if (x <= 1e-9) continue;
		p[3 * v] = jx + cos(angle) * x - sin(angle) * y;
		p[3 * v + 1] = sin(angle) * x + cos(angle) * y;
	}
	return p;
}

static double *smooth_bend(const bar *b, double angle)
{
	double *p = malloc(3 * b->nv * sizeof(double));
	meshik_bar_generate(b->seg, b->ring, b->length, b->radius, angle, p, NULL);
	return p;
}

static meshik_model *model_of(const bar *b, double **ex, size_t ne)
{
	meshik_model_desc d = {b->nv, b->nt, ne, b->ref, b->tri, (const double *const *)ex};
	meshik_error err;
	meshik_model *m = meshik_model_create(&d, &err);
	if (!m) printf("# model_create: %s\n", err.message);
	return m;
}

static double dist(const double *a, const double *b)
{
	return sqrt((a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1]) + (a[2] - b[2]) * (a[2] - b[2]));
}

static double max_dist(const double *a, const double *b, size_t nv)
{
	double m = 0;
	for (size_t v = 0; v < nv; v++) m = fmax(m, dist(a + 3 * v, b + 3 * v));
	return m;
}

static double mean_dist(const double *a, const double *b, size_t nv)
{
	double s = 0;
	for (size_t v = 0; v < nv; v++) s += dist(a + 3 * v, b + 3 * v);
	return s / (double)nv;
}

static meshik_solver *reduced_solver(meshik_model *m, size_t bones)
{
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.mode = MESHIK_REDUCED;
	o.bones = bones;
	return meshik_solver_create(m, &o, NULL);
}

/* handles: vertex k * ring + s of rings `rings`, at pose p */
static size_t take_handles(const bar *b, const size_t *verts, size_t n, const double *p, uint32_t *hv, double *hp)
{
	for (size_t i = 0; i < n; i++) {
		hv[i] = (uint32_t)verts[i];
		memcpy(hp + 3 * i, p + 3 * verts[i], 3 * sizeof(double));
	}
	(void)b;
	return n;
}

static void test_rigid_two_bones(const bar *b)
{
	double angles[3] = {0.5, -0.4, 0.9};
	double *ex[3];
	for (int i = 0; i < 3; i++) ex[i] = rigid_bend(b, angles[i]);
	meshik_model *m = model_of(b, ex, 3);
	CHECK("reduced_rigid_model", m != NULL, "no model");
	if (!m) return;
	const double diag = tm_model_diag(m);
	meshik_error err;
	meshik_reduced *r = meshik_reduced_create(m, 2, &err);
	CHECK("reduced_rigid_build", r != NULL, "%s", err.message);
	if (!r) { meshik_model_release(m); return; }
	meshik_reduced_info info;
	meshik_reduced_get_info(r, &info);
	CHECK("reduced_rigid_two_bones", info.bones == 2 && info.bones_requested == 2, "%zu bones (asked %zu)", info.bones,
	      info.bones_requested);
	/* an exact subspace: the fit is exact to the rounding of the solves
	 * that recovered the poses (1e-9 of the size is far above 1e-16 x the
	 * condition of the factor and far below any modelling error) */
	CHECK("reduced_rigid_fit_exact", info.fit_error < 1e-9 && info.fit_error_max < 1e-9, "fit rms %.3g max %.3g",
	      info.fit_error, info.fit_error_max);
	double *fit = malloc(3 * b->nv * sizeof(double)), *pos = malloc(3 * b->nv * sizeof(double));
	double worst = 0;
	for (int e = 0; e < 3; e++) {
		meshik_reduced_example_fit(r, (size_t)e, fit, NULL);
		worst = fmax(worst, max_dist(fit, ex[e], b->nv));
	}
	CHECK("reduced_rigid_example_fit", worst < 1e-9 * diag, "worst vertex %.3g of the diagonal", worst / diag);
	/* examples from their own vertices: three on each segment's far ring */
	size_t verts[6] = {2 * b->ring, 2 * b->ring + 3, 2 * b->ring + 6,
	                   (b->seg - 2) * b->ring, (b->seg - 2) * b->ring + 3, (b->seg - 2) * b->ring + 6};
	uint32_t hv[6];
	double hp[18];
	meshik_solver *s = reduced_solver(m, 2);
	CHECK("reduced_use_reduced", s && meshik_solver_use_reduced(s, r, &err) == MESHIK_OK, "%s", err.message);
	worst = 0;
	double wdev = 0;
	int all_conv = 1;
	for (int e = 0; e < 3 && s; e++) {
		take_handles(b, verts, 6, ex[e], hv, hp);
		meshik_solve_stats st;
		double w[3];
		meshik_solver_reset(s);
		if (meshik_solver_set_handles(s, hv, hp, 6, &err) != MESHIK_OK ||
		    meshik_solver_solve(s, pos, w, &st, &err) != MESHIK_OK) {
			worst = INFINITY;
			printf("# solve: %s\n", err.message);
			break;
		}
		all_conv &= st.converged;
		worst = fmax(worst, max_dist(pos, ex[e], b->nv));
		for (int i = 0; i < 3; i++) wdev = fmax(wdev, fabs(w[i] - (i == e)));
	}
	/* a zero-residual problem: Gauss-Newton converges quadratically, and a
	 * cold solve stops on steps that move no vertex by 1e-7 of the size */
	CHECK("reduced_rigid_reproduces_examples", worst < 1e-5 * diag && all_conv,
	      "worst vertex %.3g of the diagonal (converged %d)", worst / diag, all_conv);
	CHECK("reduced_rigid_weights_are_the_example", wdev < 1e-3, "weights off by %.3g", wdev);
	meshik_solver_destroy(s);
	meshik_reduced_release(r);
	meshik_model_release(m);
	for (int i = 0; i < 3; i++) free(ex[i]);
	free(fit); free(pos);
}

/* The smooth model: bends both ways and a twist-free straight pose. */
static meshik_model *smooth_model(const bar *b, double ***ex_out)
{
	static const double ang[4] = {1.2, -1.2, 0.6, 0};
	double **ex = malloc(4 * sizeof *ex);
	for (int i = 0; i < 4; i++) ex[i] = smooth_bend(b, ang[i]);
	*ex_out = ex;
	return model_of(b, ex, 4);
}

static void test_handles_and_convergence(const bar *b)
{
	double **ex;
	meshik_model *m = smooth_model(b, &ex);
	if (!m) return;
	const double diag = tm_model_diag(m);
	meshik_error err;
	meshik_solver *s = reduced_solver(m, 0), *s2 = reduced_solver(m, 0);
	double *target = smooth_bend(b, 0.9); /* between the examples */
	size_t verts[3] = {0, 3, b->seg * b->ring + 2};
	uint32_t hv[3];
	double hp[9];
	take_handles(b, verts, 3, target, hv, hp);
	double *pos = malloc(3 * b->nv * sizeof(double)), *pos2 = malloc(3 * b->nv * sizeof(double));
	meshik_solve_stats st;
	int ok = meshik_solver_set_handles(s, hv, hp, 3, &err) == MESHIK_OK &&
	         meshik_solver_solve(s, pos, NULL, &st, &err) == MESHIK_OK;
	CHECK("reduced_smooth_solve", ok, "%s", err.message);
	if (!ok) goto done;
	CHECK("reduced_default_bones", meshik_solver_reduced(s) != NULL, "no reduced model after a solve");
	double herr = 0;
	for (int i = 0; i < 3; i++) herr = fmax(herr, dist(pos + 3 * hv[i], hp + 3 * i));
	/* three handles against 4 B unknowns a coordinate: satisfiable exactly,
	 * so only the rounding of the SVD and S (1e-16 x their condition) */
	CHECK("reduced_handles_exact", herr < 1e-9 * diag, "handle off by %.3g of the diagonal", herr / diag);
	CHECK("reduced_cold_converged", st.converged == 1, "not converged in %d iterations", st.iterations);
	/* the same handles from another start: the cold answers agree */
	double w0[4] = {0.7, 0.1, 0.1, 0.1};
	meshik_solver_set_warm_start(s2, target, w0, NULL);
	ok = meshik_solver_set_handles(s2, hv, hp, 3, &err) == MESHIK_OK &&
	     meshik_solver_solve(s2, pos2, NULL, NULL, &err) == MESHIK_OK;
	double dd = ok ? max_dist(pos, pos2, b->nv) : INFINITY;
	CHECK("reduced_cold_independent_of_start", dd < 1e-5 * diag, "%.3g of the diagonal apart", dd / diag);
	/* a drag: small moves of the far handle; the last warm answer is the
	 * cold answer for the same handles within the position tolerance */
	double start[3];
	memcpy(start, hp + 6, sizeof start);
	int frames_ok = 1, max_it = 0;
	for (int k = 1; k <= 12; k++) {
		hp[6] = start[0] + 0.01 * diag * k;
		hp[7] = start[1] - 0.005 * diag * k;
		if (meshik_solver_set_handles(s, hv, hp, 3, &err) != MESHIK_OK ||
		    meshik_solver_solve(s, pos, NULL, &st, &err) != MESHIK_OK) { frames_ok = 0; break; }
		if (st.iterations > max_it) max_it = st.iterations;
		herr = fmax(herr, dist(pos + 3 * hv[2], hp + 6));
	}
	CHECK("reduced_drag_frames", frames_ok && herr < 1e-9 * diag, "frames %d, handle off by %.3g", frames_ok,
	      herr / diag);
	meshik_solver_reset(s2);
	ok = meshik_solver_set_handles(s2, hv, hp, 3, &err) == MESHIK_OK &&
	     meshik_solver_solve(s2, pos2, NULL, NULL, &err) == MESHIK_OK;
	dd = ok ? max_dist(pos, pos2, b->nv) : INFINITY;
	CHECK("reduced_warm_equals_cold", dd < 1e-4 * diag, "%.3g of the diagonal apart (max %d iterations a frame)",
	      dd / diag, max_it);
	/* against the exact nonlinear solve for the same handles */
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	meshik_solver *nl = meshik_solver_create(m, &o, NULL);
	ok = meshik_solver_set_handles(nl, hv, hp, 3, &err) == MESHIK_OK &&
	     meshik_solver_solve(nl, pos2, NULL, NULL, &err) == MESHIK_OK;
	dd = ok ? mean_dist(pos, pos2, b->nv) : INFINITY;
	meshik_reduced_info info;
	meshik_reduced_get_info(meshik_solver_reduced(s), &info);
	printf("# smooth bar: %zu bones, %zu proxies, fit %.2g, reduced vs exact %.3g of the diagonal (mean)\n",
	       info.bones, info.proxies, info.fit_error, dd / diag);
	/* the pose is the projection of the exact pose for the reduced w (6.9e-5
	 * of the diagonal here); the energy's own minimiser in the subspace,
	 * which an earlier version returned, was 1.1e-4 away */
	CHECK("reduced_close_to_exact", dd < 1e-4 * diag, "mean %.3g of the diagonal", dd / diag);
	meshik_solver_destroy(nl);
done:
	meshik_solver_destroy(s);
	meshik_solver_destroy(s2);
	meshik_model_release(m);
	for (int i = 0; i < 4; i++) free(ex[i]);
	free(ex); free(target); free(pos); free(pos2);
}

/* The energy's detail columns (reduced.h): with 2 bones the smooth bends
 * are far from the subspace (fit error), but the energy's subspace holds
 * each example exactly and its features are the examples' own per
 * triangle, so handles at an example's vertices have an energy of zero at
 * w = e_k (w itself is not unique here: log R is linear in the bend
 * angle). Without the detail (or with its rows, fDel, fU or fW wrong)
 * the energy there is the fit's gradient residual. */
static void test_detail_energy(const bar *b)
{
	double **ex;
	meshik_model *m = smooth_model(b, &ex);
	if (!m) return;
	meshik_error err;
	meshik_solver *s = reduced_solver(m, 2);
	size_t verts[6] = {0, 5, 6 * b->ring + 3, 12 * b->ring + 7, 18 * b->ring + 1, b->seg * b->ring + 2};
	uint32_t hv[6];
	double hp[18], w[4], *pos = malloc(3 * b->nv * sizeof(double));
	meshik_solve_stats st;
	double worst_e = 0, worst_x = 0;
	const double diag = tm_model_diag(m);
	int ok = 1;
	for (int k = 0; k < 3 && ok; k++) { /* (example 3 is the rest pose) */
		take_handles(b, verts, 6, ex[k], hv, hp);
		meshik_solver_reset(s);
		ok = meshik_solver_set_handles(s, hv, hp, 6, &err) == MESHIK_OK &&
		     meshik_solver_solve(s, pos, w, &st, &err) == MESHIK_OK;
		if (!ok) break;
		/* |F|^2 is about 3 a triangle: the energy relative to that */
		worst_e = fmax(worst_e, st.energy / (3.0 * (double)b->nt));
		worst_x = fmax(worst_x, mean_dist(pos, ex[k], b->nv) / diag);
	}
	CHECK("reduced_detail_solve", ok, "%s", err.message);
	meshik_reduced_info info;
	if (ok) meshik_reduced_get_info(meshik_solver_reduced(s), &info);
	printf("# detail: %zu bones, fit %.2g; at the examples' handles energy %.3g (relative), pose %.3g of the diagonal from the example (mean)\n",
	       ok ? info.bones : 0, ok ? info.fit_error : 0, worst_e, worst_x);
	/* zero up to the regulariser (1e-8 of K's diagonal) and the solve's
	 * stopping rule: 1.3e-7 measured; without the detail 4e-2 */
	CHECK("reduced_detail_examples_zero_energy", ok && worst_e < 1e-5, "energy %.3g of |F|^2", worst_e);
	meshik_solver_destroy(s);
	meshik_model_release(m);
	for (int i = 0; i < 4; i++) free(ex[i]);
	free(ex); free(pos);
}

static void test_bones_honoured(const bar *b)
{
	double **ex;
	meshik_model *m = smooth_model(b, &ex);
	if (!m) return;
	meshik_error err;
	int ok = 1;
	double fit3 = 0;
	for (size_t B = 1; B <= 8 && ok; B *= 2) {
		meshik_reduced *r = meshik_reduced_create(m, B, &err);
		if (!r) { ok = 0; printf("# %zu bones: %s\n", B, err.message); break; }
		meshik_reduced_info in;
		meshik_reduced_get_info(r, &in);
		if (in.bones_requested != B || in.bones > B || in.bones == 0) ok = 0;
		/* every vertex: at most 4 influences, non-negative, summing to 1 */
		for (size_t v = 0; v < b->nv; v++) {
			double sum = 0;
			for (int k = 0; k < 4; k++) {
				uint32_t bone = r->ib[4 * v + k];
				if (bone == UINT32_MAX) continue;
				if (bone >= in.bones || r->iw[4 * v + k] < 0) ok = 0;
				sum += r->iw[4 * v + k];
			}
			if (fabs(sum - 1) > 1e-12) ok = 0;
		}
		if (B == 1) fit3 = in.fit_error;
		/* deterministic: a second build is the same model */
		meshik_reduced *r2 = meshik_reduced_create(m, B, NULL);
		double *a = malloc(3 * b->nv * sizeof(double)), *c = malloc(3 * b->nv * sizeof(double));
		meshik_reduced_example_fit(r, 1, a, NULL);
		meshik_reduced_example_fit(r2, 1, c, NULL);
		if (memcmp(a, c, 3 * b->nv * sizeof(double)) != 0) ok = 0;
		free(a); free(c);
		meshik_reduced_release(r2);
		meshik_reduced_release(r);
	}
	CHECK("reduced_bones_honoured", ok, "a reduced model broke its B, its weights or determinism");
	/* one affine bone cannot bend a bar: the fit error says so */
	CHECK("reduced_one_bone_fit_error", fit3 > 1e-3, "fit error %.3g with one bone", fit3);
	meshik_model_release(m);
	for (int i = 0; i < 4; i++) free(ex[i]);
	free(ex);
}

static void test_bad_input(const bar *b)
{
	double **ex;
	meshik_model *m = smooth_model(b, &ex);
	if (!m) return;
	meshik_error err;
	CHECK("reduced_bad_null_model", meshik_reduced_create(NULL, 4, &err) == NULL && err.code == MESHIK_EINVAL,
	      "accepted");
	CHECK("reduced_bad_too_many_bones",
	      meshik_reduced_create(m, MESHIK_REDUCED_MAX_BONES + 1, &err) == NULL && err.code == MESHIK_EINVAL, "accepted");
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.mode = MESHIK_REDUCED;
	o.bones = 100000;
	CHECK("reduced_bad_solver_bones", meshik_solver_create(m, &o, &err) == NULL, "accepted");
	o.bones = 0;
	o.soft_weight = 1;
	CHECK("reduced_bad_soft", meshik_solver_create(m, &o, &err) == NULL, "accepted soft handles");
	meshik_solver *s = reduced_solver(m, 4);
	meshik_reduced *r8 = meshik_reduced_create(m, 8, NULL);
	CHECK("reduced_bad_other_bones", meshik_solver_use_reduced(s, r8, &err) == MESHIK_EINVAL, "accepted");
	meshik_solver *nl = meshik_solver_create(m, NULL, NULL);
	CHECK("reduced_bad_not_reduced", meshik_solver_use_reduced(nl, r8, &err) == MESHIK_EINVAL, "accepted");
	double *pos = malloc(3 * b->nv * sizeof(double));
	CHECK("reduced_bad_example", meshik_reduced_example_fit(r8, 4, pos, &err) == MESHIK_EINVAL, "accepted");
	CHECK("reduced_bad_no_handles", meshik_solver_solve(s, pos, NULL, NULL, &err) == MESHIK_EHANDLES, "solved");
	uint32_t hv[2] = {0, (uint32_t)b->nv};
	double hp[6] = {0};
	CHECK("reduced_bad_handle_range", meshik_solver_set_handles(s, hv, hp, 2, &err) == MESHIK_EHANDLES, "accepted");
	/* more handles than the subspace can follow: a least-squares answer, not a crash */
	size_t n = b->nv;
	uint32_t *all = malloc(n * sizeof *all);
	double *tp = smooth_bend(b, 0.3);
	for (size_t v = 0; v < n; v++) all[v] = (uint32_t)v;
	int ok = meshik_solver_set_handles(s, all, tp, n, &err) == MESHIK_OK &&
	         meshik_solver_solve(s, pos, NULL, NULL, &err) == MESHIK_OK;
	double mean = ok ? mean_dist(pos, tp, n) / tm_model_diag(m) : INFINITY;
	CHECK("reduced_all_vertices_handles", ok && mean < 0.01, "%s (mean %.3g)", ok ? "far" : err.message, mean);
	meshik_solver_destroy(s);
	meshik_solver_destroy(nl);
	meshik_reduced_release(r8);
	meshik_model_release(m);
	for (int i = 0; i < 4; i++) free(ex[i]);
	free(ex); free(pos); free(all); free(tp);
}

/* A bar with more triangles than MK_PROXY_BUDGET: the proxies are split
 * (skinning.c, split_proxies) until the budget is filled; each keeps the
 * influence set of all its triangles, and the solve still meets its
 * handles exactly. */
static void test_split_proxies(void)
{
	bar b = bar_make(80, 8, 0.3);
	double **ex;
	meshik_model *m = smooth_model(&b, &ex);
	meshik_error err;
	meshik_reduced *r = m ? meshik_reduced_create(m, 20, &err) : NULL;
	CHECK("reduced_split_built", r != NULL && b.nt > MK_PROXY_BUDGET, "%s (%zu triangles)", r ? "ok" : err.message, b.nt);
	if (!r) goto done;
	CHECK("reduced_split_fills_budget", r->np == MK_PROXY_BUDGET, "%zu proxies", r->np);
	size_t *cnt = calloc(r->np, sizeof *cnt), bad = 0, empty = 0;
	for (size_t j = 0; j < b.nt; j++) {
		const size_t g = r->ptri[j], s0 = r->poff[g], ns = r->poff[g + 1] - s0;
		cnt[g]++;
		/* the bones of the triangle's corners are exactly the proxy's slots */
		size_t seen = 0;
		for (int a = 0; a < 3; a++)
			for (int sl = 0; sl < 4; sl++) {
				uint32_t bone = r->ib[4 * b.tri[3 * j + a] + sl];
				if (bone == UINT32_MAX) continue;
				size_t k = 0;
				while (k < ns && r->pbone[s0 + k] != bone) k++;
				if (k == ns) bad++;
				else seen |= (size_t)1 << k;
			}
		if (seen != ((size_t)1 << ns) - 1) bad++;
	}
	for (size_t g = 0; g < r->np; g++) empty += cnt[g] == 0;
	free(cnt);
	CHECK("reduced_split_influence_sets", bad == 0 && empty == 0, "%zu triangles off their proxy's bones, %zu empty proxies",
	      bad, empty);
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.mode = MESHIK_REDUCED;
	o.bones = 20;
	meshik_solver *s = meshik_solver_create(m, &o, &err);
	const size_t verts[3] = {0, b.nv / 2, b.nv - 1};
	uint32_t hv[3];
	double hp[9], *pos = malloc(3 * b.nv * sizeof(double));
	take_handles(&b, verts, 3, ex[2], hv, hp);
	int ok = s && meshik_solver_use_reduced(s, r, &err) == MESHIK_OK &&
	         meshik_solver_set_handles(s, hv, hp, 3, &err) == MESHIK_OK &&
	         meshik_solver_solve(s, pos, NULL, NULL, &err) == MESHIK_OK;
	double herr = 0;
	for (size_t i = 0; ok && i < 3; i++) herr = fmax(herr, dist(pos + 3 * (size_t)hv[i], hp + 3 * i));
	const double diag = tm_model_diag(m);
	CHECK("reduced_split_handles_exact", ok && herr < 1e-9 * diag, "%s, handle off by %.3g of the diagonal",
	      ok ? "solved" : err.message, herr / diag);
	/* with 1024 proxies the frame's sums run in chunks (4 of the evaluation,
	 * 8 of the projection) on the helper thread when it has a core: the
	 * same drag with the helper and without it gives the same bits */
	double *pos_a = malloc(3 * b.nv * sizeof(double)), *pos_b = malloc(3 * b.nv * sizeof(double));
	meshik_solver *sa = meshik_solver_create(m, &o, &err), *sb = meshik_solver_create(m, &o, &err);
	mk_redpool *pool = r->pool;
	int same = 1, solved = sa && sb && meshik_solver_use_reduced(sa, r, &err) == MESHIK_OK &&
	                      meshik_solver_use_reduced(sb, r, &err) == MESHIK_OK;
	CHECK("reduced_split_has_helper", pool != NULL, "no helper thread");
	for (int k = 0; solved && k < 6; k++) {
		hp[6] += 0.01 * diag;
		double wa[4], wb[4];
		r->pool = pool;
		solved = meshik_solver_set_handles(sa, hv, hp, 3, &err) == MESHIK_OK &&
		         meshik_solver_solve(sa, pos_a, wa, NULL, &err) == MESHIK_OK;
		r->pool = NULL;
		solved = solved && meshik_solver_set_handles(sb, hv, hp, 3, &err) == MESHIK_OK &&
		         meshik_solver_solve(sb, pos_b, wb, NULL, &err) == MESHIK_OK;
		same &= solved && memcmp(pos_a, pos_b, 3 * b.nv * sizeof(double)) == 0 && memcmp(wa, wb, sizeof wa) == 0;
	}
	r->pool = pool;
	CHECK("reduced_split_helper_same_bits", solved && same, "%s", solved ? "the poses differ" : err.message);
	meshik_solver_destroy(sa);
	meshik_solver_destroy(sb);
	free(pos_a); free(pos_b);
	free(pos);
	meshik_solver_destroy(s);
	meshik_reduced_release(r);
done:
	meshik_model_release(m);
	for (int i = 0; i < 4; i++) free(ex[i]);
	free(ex);
	bar_free(&b);
}

/* redpool.c: every chunk of every job runs exactly once, whoever runs it,
 * also with two callers on one pool (the second finds it busy and runs its
 * job alone), and the caller returns only when all are done. */
typedef struct pool_job { atomic_int *runs; int *out; size_t n; int tag; } pool_job;

static void pool_chunk(void *arg, size_t c)
{
	pool_job *J = arg;
	atomic_fetch_add(&J->runs[c], 1);
	J->out[c] = J->tag * 1000 + (int)c;
}

typedef struct pool_caller { mk_redpool *p; int bad; } pool_caller;

static void *pool_caller_run(void *arg)
{
	pool_caller *pc = arg;
	atomic_int runs[37];
	int out[37];
	for (int job = 0; job < 2000; job++) {
		size_t n = 2 + (size_t)job % 36;
		for (size_t c = 0; c < n; c++) { atomic_init(&runs[c], 0); out[c] = -1; }
		pool_job J = {runs, out, n, job};
		mk_redpool_run(pc->p, n, pool_chunk, &J);
		for (size_t c = 0; c < n; c++) pc->bad += atomic_load(&runs[c]) != 1 || out[c] != job * 1000 + (int)c;
	}
	return NULL;
}

static void test_redpool(void)
{
	mk_redpool *p = mk_redpool_create();
	CHECK("redpool_created", p != NULL, "no helper thread");
	pool_caller a = {p, 0}, b = {p, 0};
	pthread_t t;
	int threaded = pthread_create(&t, NULL, pool_caller_run, &b) == 0;
	pool_caller_run(&a);
	if (threaded) pthread_join(t, NULL);
	CHECK("redpool_every_chunk_once", a.bad == 0 && b.bad == 0 && threaded, "%d and %d chunks run other than once", a.bad,
	      b.bad);
	mk_redpool_destroy(p);
	pool_caller c = {NULL, 0};
	pool_caller_run(&c);
	CHECK("redpool_none_runs_inline", c.bad == 0, "%d chunks run other than once", c.bad);
}

/* The pose is skinned once a frame into the solver's pose and the caller's
 * buffer in one pass (solve_reduced): both must hold the same pose, also
 * when the caller passes no buffer, and a frame must not leave the
 * solver's pose behind the caller's. */
static void test_pose_outputs(const bar *b)
{
	double **ex;
	meshik_model *m = smooth_model(b, &ex);
	if (!m) return;
	const double diag = tm_model_diag(m);
	meshik_error err;
	meshik_solver *s = reduced_solver(m, 0), *s2 = reduced_solver(m, 0);
	double *target = smooth_bend(b, 0.6);
	size_t verts[3] = {0, 5, b->seg * b->ring + 1};
	uint32_t hv[3];
	double hp[9];
	take_handles(b, verts, 3, target, hv, hp);
	double *pos = malloc(3 * b->nv * sizeof(double));
	int same = 1, moved = 0, ok = 1;
	for (int k = 0; k < 4 && ok; k++) {
		hp[6] += 0.02 * diag;
		ok = meshik_solver_set_handles(s, hv, hp, 3, &err) == MESHIK_OK &&
		     meshik_solver_solve(s, pos, NULL, NULL, &err) == MESHIK_OK &&
		     meshik_solver_set_handles(s2, hv, hp, 3, &err) == MESHIK_OK &&
		     meshik_solver_solve(s2, NULL, NULL, NULL, &err) == MESHIK_OK;
		if (!ok) break;
		const double *sp = meshik_solver_positions(s), *sp2 = meshik_solver_positions(s2);
		same &= memcmp(sp, pos, 3 * b->nv * sizeof(double)) == 0 && memcmp(sp2, pos, 3 * b->nv * sizeof(double)) == 0;
		moved |= dist(sp + 3 * hv[2], hp + 6) < 1e-9 * diag && k > 0;
	}
	CHECK("reduced_pose_outputs_solve", ok, "%s", err.message);
	CHECK("reduced_pose_outputs_equal", ok && same,
	      "the solver's pose, the caller's copy and a solve without a buffer differ");
	CHECK("reduced_pose_outputs_follow", ok && moved, "the solver's pose did not follow the dragged handle");
	meshik_solver_destroy(s);
	meshik_solver_destroy(s2);
	meshik_model_release(m);
	for (int i = 0; i < 4; i++) free(ex[i]);
	free(ex); free(target); free(pos);
}

/* The handles' Green's functions in the energy (reduced.c, green_columns):
 * with the reference as the one example the features are w I, linear in
 * w, so the exact pose for any w is w x_ref + L^-1 E_h^T lambda + t: in the
 * energy's subspace with those columns, whatever the bones. The reduced
 * energy's minimum over w is then the exact solve's (and its w the exact
 * w); without them, the bones alone cannot follow the handles' pull (the
 * relative excess measured with MK_GREEN_COLS 0: 0.75, and w 5e-4 off). */
static void test_green_energy(const bar *b)
{
	double *ex[1] = {b->ref};
	meshik_model *m = model_of(b, ex, 1);
	if (!m) return;
	const double diag = tm_model_diag(m);
	meshik_error err;
	meshik_solver *s = reduced_solver(m, 2);
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	meshik_solver *nl = meshik_solver_create(m, &o, NULL);
	size_t verts[3] = {1, 12 * b->ring + 4, b->seg * b->ring + 7};
	uint32_t hv[3];
	double hp[9], wr = 0, wx = 0, *pos = malloc(3 * b->nv * sizeof(double));
	take_handles(b, verts, 3, b->ref, hv, hp);
	hp[1] += 0.08 * diag; hp[3] -= 0.05 * diag; hp[8] += 0.1 * diag; /* a bend and a stretch */
	meshik_solve_stats sr, sx;
	int ok = s && nl && meshik_solver_set_handles(s, hv, hp, 3, &err) == MESHIK_OK &&
	         meshik_solver_solve(s, pos, &wr, &sr, &err) == MESHIK_OK &&
	         meshik_solver_set_handles(nl, hv, hp, 3, &err) == MESHIK_OK &&
	         meshik_solver_solve(nl, pos, &wx, &sx, &err) == MESHIK_OK;
	CHECK("reduced_green_solves", ok, "%s", err.message);
	if (ok) {
		const double excess = (sr.energy - sx.energy) / sx.energy;
		printf("# green: energy reduced %.6g exact %.6g (excess %.3g), w %.6f / %.6f\n", sr.energy, sx.energy, excess, wr,
		       wx);
		/* the regulariser (1e-8 of K's diagonal) and the stopping rules
		 * (second order in w) only: 1e-5 is a thousandth of the excess
		 * without the columns */
		CHECK("reduced_green_energy_exact", sx.energy > 0 && fabs(excess) < 1e-5, "excess %.3g of the exact energy", excess);
		CHECK("reduced_green_w_exact", fabs(wr - wx) < 1e-4, "w %.6f against %.6f", wr, wx);
	}
	meshik_solver_destroy(s);
	meshik_solver_destroy(nl);
	meshik_model_release(m);
	free(pos);
}

/* More examples than get the detail columns (MK_DETAIL_MAX_EXAMPLES): the
 * energy has the bones' and the Green's columns only, and still solves
 * and meets its handles (an earlier handle_rows read detail that was not
 * there). */
static void test_many_examples(const bar *b)
{
	enum { NE = MK_DETAIL_MAX_EXAMPLES + 1 };
	double *ex[NE];
	for (int i = 0; i < NE; i++) ex[i] = smooth_bend(b, -1.2 + 2.4 * i / (NE - 1));
	meshik_model *m = model_of(b, ex, NE);
	meshik_error err;
	meshik_solver *s = m ? reduced_solver(m, 4) : NULL;
	double *target = smooth_bend(b, 0.5), hp[9], *pos = malloc(3 * b->nv * sizeof(double));
	size_t verts[3] = {0, 3, b->seg * b->ring + 2};
	uint32_t hv[3];
	take_handles(b, verts, 3, target, hv, hp);
	int ok = s && meshik_solver_set_handles(s, hv, hp, 3, &err) == MESHIK_OK &&
	         meshik_solver_solve(s, pos, NULL, NULL, &err) == MESHIK_OK;
	CHECK("reduced_many_examples_solve", ok, "%s", s ? err.message : "no model");
	double herr = 0;
	for (int i = 0; ok && i < 3; i++) herr = fmax(herr, dist(pos + 3 * hv[i], hp + 3 * i));
	CHECK("reduced_many_examples_handles", ok && herr < 1e-9 * tm_model_diag(m), "handle off by %.3g", herr);
	meshik_solver_destroy(s);
	meshik_model_release(m);
	for (int i = 0; i < NE; i++) free(ex[i]);
	free(target); free(pos);
}

/* A drag's frames start from what the last frame kept (reduced.c: q and
 * E at its w, the last full N for quasi-Newton steps, and w moved on along
 * the drag, drag_ahead): along a drag, at its reversal and after a jump
 * of the handles, each answer is a cold solve's for the same handles to
 * the stopping rule (the cold one converges 1000 x further). */
static void test_frame_cache(const bar *b)
{
	double **ex;
	meshik_model *m = smooth_model(b, &ex);
	if (!m) return;
	const double diag = tm_model_diag(m);
	meshik_error err;
	meshik_solver *c = reduced_solver(m, 0);
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	mk_reduced_handles *hs = NULL;
	double w[4] = {0.25, 0.25, 0.25, 0.25};
	double *target = smooth_bend(b, 0.7), *pos = malloc(3 * b->nv * sizeof(double)), *pos2 = malloc(3 * b->nv * sizeof(double));
	size_t verts[4] = {0, 3, 12 * b->ring + 5, b->seg * b->ring + 2};
	uint32_t hv[4];
	double hp[12], start[3], worst = 0;
	take_handles(b, verts, 4, target, hv, hp);
	memcpy(start, hp + 9, sizeof start);
	int ok = 1, frames = 0, evals = 0, steps = 0;
	/* 14 frames out, 6 back, then a jump */
	for (int k = 0; k <= 21 && ok; k++) {
		const double t = k <= 14 ? k : k <= 20 ? 28 - k : -10;
		hp[9] = start[0] + 0.006 * diag * t;
		hp[10] = start[1] - 0.004 * diag * t;
		meshik_solve_stats st;
		memset(&st, 0, sizeof st);
		meshik_solver_reset(c);
		ok = meshik_solver_set_handles(c, hv, hp, 4, &err) == MESHIK_OK &&
		     meshik_solver_solve(c, pos2, NULL, NULL, &err) == MESHIK_OK; /* (builds the reduced model) */
		ok = ok && mk_reduced_solve(meshik_solver_reduced(c), &hs, hv, hp, 4, &o, w, pos, NULL, &st, &err) == MESHIK_OK;
		if (!ok || k == 0) continue;
		evals += st.full_iterations;
		steps += st.iterations;
		if (ok) { worst = fmax(worst, max_dist(pos, pos2, b->nv) / diag); frames++; }
	}
	size_t carried, ahead;
	mk_reduced_handles_counts(hs, &carried, &ahead);
	printf("# frame cache: %d frames, %zu started from the kept state (%zu moved on), %d steps, %d evaluations, worst %.3g of the diagonal from cold\n",
	       frames, carried, ahead, steps, evals, worst);
	CHECK("reduced_frame_cache_solves", ok && frames == 21, "%s", err.message);
	/* the stopping rule's bound: a step under the position tolerance
	 * (1e-4 of the diagonal) is not taken, and the bound is a few times
	 * the vertices' true move */
	CHECK("reduced_frame_cache_equals_cold", worst < 2e-4, "%.3g of the diagonal from the cold answer", worst);
	/* a full evaluation's N serves 8 frames (MK_QN_FRAMES), so 18 of the 21
	 * at least; all of those but the second frame, the reversal and the
	 * jump move on */
	CHECK("reduced_frame_cache_used", carried >= 18 && ahead + 3 >= carried, "%zu carried, %zu moved on", carried, ahead);
	/* moved on along the drag, a frame starts a second-order error from
	 * its answer and takes one step; the reversal and the jump take two or
	 * three (28 steps measured; with the kept q wrong 32, with w moved on
	 * 30 x too far 63, without any of it 41) */
	CHECK("reduced_frame_cache_steps", steps * 2 <= 3 * frames, "%d steps in %d frames", steps, frames);
	mk_reduced_handles_free(hs);
	meshik_solver_destroy(c);
	meshik_model_release(m);
	for (int i = 0; i < 4; i++) free(ex[i]);
	free(ex); free(target); free(pos); free(pos2);
}

int main(void)
{
	bar b = bar_make(24, 10, 0.3);
	test_rigid_two_bones(&b);
	test_handles_and_convergence(&b);
	test_pose_outputs(&b);
	test_bones_honoured(&b);
	test_detail_energy(&b);
	test_green_energy(&b);
	test_many_examples(&b);
	test_frame_cache(&b);
	test_bad_input(&b);
	bar_free(&b);
	test_split_proxies();
	test_redpool();
	return CHECK_DONE();
}
