/*
 * test_solver.c - the MeshIK solver library on meshes the test generates:
 * features, rotations, the Jacobian, the solve in both feature spaces, the
 * factor modifications, and bad input.
 */
#include "meshik.h"
#include "check.h"
#include "testmesh.h"

#include <pthread.h>
#include <stdint.h>
#include <string.h>

#define PI 3.14159265358979323846

typedef struct bar {
	size_t seg, ring, nv, nt;
	double length, radius;
	uint32_t *tri;
} bar;

static bar bar_make(size_t seg, size_t ring, double radius)
{
	bar b = {seg, ring, meshik_bar_vertex_count(seg, ring), meshik_bar_triangle_count(seg, ring), 4.0, radius, NULL};
	b.tri = malloc(3 * b.nt * sizeof(uint32_t));
	double *tmp = malloc(3 * b.nv * sizeof(double));
	meshik_bar_generate(seg, ring, b.length, b.radius, 0, tmp, b.tri);
	free(tmp);
	return b;
}

static double *bar_pose(const bar *b, double bend)
{
	double *p = malloc(3 * b->nv * sizeof(double));
	meshik_bar_generate(b->seg, b->ring, b->length, b->radius, bend, p, NULL);
	return p;
}

/* the straight bar with ring k rotated about x by angle * k / seg */
static double *bar_twist(const bar *b, double angle)
{
	double *p = bar_pose(b, 0);
	for (size_t v = 0; v < b->nv; v++) {
		double x = p[3 * v], t = angle * x / b->length;
		double y = p[3 * v + 1], z = p[3 * v + 2];
		p[3 * v + 1] = cos(t) * y - sin(t) * z;
		p[3 * v + 2] = sin(t) * y + cos(t) * z;
	}
	return p;
}

static meshik_model *model_of(const bar *b, double **ex, size_t ne)
{
	double *ref = bar_pose(b, 0);
	meshik_model_desc d = {b->nv, b->nt, ne, ref, b->tri, (const double *const *)ex};
	meshik_error err;
	meshik_model *m = meshik_model_create(&d, &err);
	if (!m) printf("# model_create: %s\n", err.message);
	free(ref);
	return m;
}

static double bbox_diag(const double *p, size_t nv)
{
	double mn[3] = {1e300, 1e300, 1e300}, mx[3] = {-1e300, -1e300, -1e300};
	for (size_t v = 0; v < nv; v++)
		for (int d = 0; d < 3; d++) { mn[d] = fmin(mn[d], p[3 * v + d]); mx[d] = fmax(mx[d], p[3 * v + d]); }
	return sqrt((mx[0] - mn[0]) * (mx[0] - mn[0]) + (mx[1] - mn[1]) * (mx[1] - mn[1]) + (mx[2] - mn[2]) * (mx[2] - mn[2]));
}

static uint64_t rng = 88172645463325252ull;
static double urand(void)
{
	rng ^= rng << 13; rng ^= rng >> 7; rng ^= rng << 17;
	return (double)(rng >> 11) / 9007199254740992.0;
}

static void test_rotations(void)
{
	double worst_rt = 0, worst_angle = 0;
	int n = 0;
	double angles[] = {0, 1e-12, 1e-7, 1e-3, 0.5, 1, 2, 3, 3.1, 3.14, 3.1415, PI - 1e-6, PI - 1e-9};
	for (size_t ai = 0; ai < sizeof angles / sizeof *angles; ai++)
		for (int trial = 0; trial < 50; trial++) {
			double ax[3] = {urand() - 0.5, urand() - 0.5, urand() - 0.5};
			double l = sqrt(ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2]);
			double v[3], R[9], v2[3], R2[9];
			for (int d = 0; d < 3; d++) v[d] = ax[d] / l * angles[ai];
			meshik_rotation_exp(v, R);
			meshik_rotation_log(R, v2);
			meshik_rotation_exp(v2, R2);
			for (int d = 0; d < 9; d++) worst_rt = fmax(worst_rt, fabs(R[d] - R2[d]));
			/* below pi the log is unique: it must give v back; the
			 * conditioning of the axis is ~ 1/(pi - angle) */
			double e = 0;
			for (int d = 0; d < 3; d++) e = fmax(e, fabs(v[d] - v2[d]));
			double tol = 1e-15 / fmax(PI - angles[ai], 1e-9) + 1e-13;
			if (e > tol * 10 && angles[ai] < PI - 1e-6) worst_angle = fmax(worst_angle, e);
			n++;
		}
	CHECK("rotation exp(log(R)) == R up to angles near pi", worst_rt < 1e-12, "max error %.3g over %d", worst_rt, n);
	CHECK("rotation log(exp(v)) == v below pi", worst_angle == 0, "max error %.3g", worst_angle);
	/* exactly pi: log must still give a rotation vector of length pi */
	double Rpi[9] = {1, 0, 0, 0, -1, 0, 0, 0, -1}, v[3];
	meshik_rotation_log(Rpi, v);
	CHECK_NEAR("rotation log at exactly pi has angle pi", sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]), PI, 1e-12);
}

static void test_polar(void)
{
	double worst_orth = 0, worst_rec = 0, worst_sym = 0, worst_det = 0;
	for (int trial = 0; trial < 3000; trial++) {
		double A[9], R[9], S[9];
		for (int d = 0; d < 9; d++) A[d] = 2 * urand() - 1;
		int kind = trial % 4;
		if (kind == 1) { for (int d = 0; d < 3; d++) A[d] = -A[d]; } /* likely a reflection */
		if (kind == 2) { for (int d = 0; d < 3; d++) A[6 + d] = A[d] * 0.5 + A[3 + d] * 0.25 + 1e-13 * urand(); } /* near-singular */
		if (kind == 3) { for (int d = 0; d < 3; d++) A[3 + d] = 3 * A[d]; A[6] = A[7] = A[8] = 0; } /* rank 1 */
		meshik_polar(A, R, S);
		for (int i = 0; i < 3; i++)
			for (int j = 0; j < 3; j++) {
				double rr = 0, rs = 0;
				for (int k = 0; k < 3; k++) { rr += R[3 * k + i] * R[3 * k + j]; rs += R[3 * i + k] * S[3 * k + j]; }
				worst_orth = fmax(worst_orth, fabs(rr - (i == j)));
				worst_rec = fmax(worst_rec, fabs(rs - A[3 * i + j]));
				if (kind < 2) worst_sym = fmax(worst_sym, fabs(S[3 * i + j] - S[3 * j + i]));
			}
		double det = R[0] * (R[4] * R[8] - R[5] * R[7]) - R[1] * (R[3] * R[8] - R[5] * R[6]) + R[2] * (R[3] * R[7] - R[4] * R[6]);
		worst_det = fmax(worst_det, fabs(det - 1));
	}
	CHECK("polar R is orthonormal (incl. reflections, singular)", worst_orth < 1e-12, "%.3g", worst_orth);
	CHECK("polar R is a proper rotation", worst_det < 1e-12, "%.3g", worst_det);
	CHECK("polar R S reproduces A", worst_rec < 1e-12, "%.3g", worst_rec);
	CHECK("polar S is symmetric for regular A", worst_sym < 1e-9, "%.3g", worst_sym);
}

static void test_features(const bar *b)
{
	double *ex[1] = {bar_pose(b, PI / 2)};
	meshik_model *m = model_of(b, ex, 1);
	CHECK("model of a bar is created", m != NULL, "create failed");
	if (!m) return;
	double *T = malloc(9 * b->nt * sizeof(double));
	meshik_model_gradients(m, meshik_model_reference(m), T, NULL);
	double e = 0;
	for (size_t j = 0; j < b->nt; j++)
		for (int d = 0; d < 9; d++) e = fmax(e, fabs(T[9 * j + d] - (d % 4 == 0)));
	CHECK("the reference's own features are identities", e < 1e-12, "max deviation %.3g", e);
	/* a rigid motion of the reference has the rotation as every gradient */
	double *p = bar_pose(b, 0), rv[3] = {0.3, -0.7, 0.2}, R[9];
	meshik_rotation_exp(rv, R);
	for (size_t v = 0; v < b->nv; v++) {
		double q[3];
		for (int r = 0; r < 3; r++) q[r] = R[3 * r] * p[3 * v] + R[3 * r + 1] * p[3 * v + 1] + R[3 * r + 2] * p[3 * v + 2] + 5;
		memcpy(p + 3 * v, q, sizeof q);
	}
	meshik_model_gradients(m, p, T, NULL);
	e = 0;
	for (size_t j = 0; j < b->nt; j++)
		for (int d = 0; d < 9; d++) e = fmax(e, fabs(T[9 * j + d] - R[d]));
	CHECK("a rigid motion's features are its rotation", e < 1e-12, "max deviation %.3g", e);
	CHECK("bar has one connected component", meshik_model_component_count(m) == 1, "%zu", meshik_model_component_count(m));
	free(p); free(T); free(ex[0]);
	meshik_model_release(m);
}

static void test_jacobian(const bar *b)
{
	double *ex[3] = {bar_pose(b, 0), bar_pose(b, PI / 2), bar_twist(b, 2.5)};
	meshik_model *m = model_of(b, ex, 3);
	size_t F = 9 * b->nt;
	double *f0 = malloc(F * sizeof(double)), *f1 = malloc(F * sizeof(double)), *J = malloc(3 * F * sizeof(double));
	for (int mode = 0; mode < 2; mode++) {
		double w[3] = {0.2, 0.5, 0.45}, worst = 0, scale = 0;
		meshik_model_features(m, (meshik_mode)mode, w, NULL, J, NULL);
		for (int i = 0; i < 3; i++) {
			double h = 1e-6, wp[3], wm[3];
			memcpy(wp, w, sizeof w); memcpy(wm, w, sizeof w);
			wp[i] += h; wm[i] -= h;
			meshik_model_features(m, (meshik_mode)mode, wp, f1, NULL, NULL);
			meshik_model_features(m, (meshik_mode)mode, wm, f0, NULL, NULL);
			for (size_t k = 0; k < F; k++) {
				double fd = (f1[k] - f0[k]) / (2 * h);
				worst = fmax(worst, fabs(fd - J[i * F + k]));
				scale = fmax(scale, fabs(J[i * F + k]));
			}
		}
		/* central differences: error ~ h^2 |f'''| + eps/h ~ 1e-10 */
		CHECK(mode ? "linear Jacobian matches finite differences" : "nonlinear Jacobian matches finite differences",
		      worst < 1e-7 * fmax(scale, 1), "max error %.3g (scale %.3g)", worst, scale);
	}
	/* unit weights reproduce the examples exactly in the nonlinear space */
	double worst = 0;
	double *T = malloc(F * sizeof(double));
	for (int i = 0; i < 3; i++) {
		double w[3] = {0, 0, 0};
		w[i] = 1;
		meshik_model_features(m, MESHIK_NONLINEAR, w, f0, NULL, NULL);
		meshik_model_gradients(m, ex[i], T, NULL);
		for (size_t k = 0; k < F; k++) worst = fmax(worst, fabs(f0[k] - T[k]));
	}
	CHECK("nonlinear f(e_i) equals example i's gradients", worst < 1e-12, "%.3g", worst);
	free(T); free(f0); free(f1); free(J);
	for (int i = 0; i < 3; i++) free(ex[i]);
	meshik_model_release(m);
}

static void ring_handles(const bar *b, const size_t *rings, size_t nr, const double *pose, uint32_t *hv, double *hp,
                         size_t *nh)
{
	*nh = 0;
	for (size_t r = 0; r < nr; r++)
		for (size_t i = 0; i < b->ring; i++) {
			uint32_t v = (uint32_t)(rings[r] * b->ring + i);
			hv[*nh] = v;
			memcpy(hp + 3 * *nh, pose + 3 * v, 3 * sizeof(double));
			(*nh)++;
		}
}

static void test_reproduce(const bar *b)
{
	double *ex[3] = {bar_pose(b, 0), bar_pose(b, PI / 2), bar_twist(b, 2.0)};
	meshik_model *m = model_of(b, ex, 3);
	uint32_t hv[256];
	double hp[768];
	size_t nh, rings[] = {0, b->seg / 2, b->seg};
	for (int target = 1; target < 3; target++)
		for (int mode = 0; mode < 2; mode++) {
			meshik_solver_options o;
			meshik_solver_options_default(&o);
			o.mode = (meshik_mode)mode;
			o.weight_penalty = 0;
			o.position_tolerance = 0; /* converge fully: the error bound is 1e-9 */
			meshik_solver *s = meshik_solver_create(m, &o, NULL);
			ring_handles(b, rings, 3, ex[target], hv, hp, &nh);
			meshik_error err;
			meshik_solve_stats st;
			double *x = malloc(3 * b->nv * sizeof(double)), w[3];
			int rc = meshik_solver_set_handles(s, hv, hp, nh, &err);
			if (rc == 0) rc = meshik_solver_solve(s, x, w, &st, &err);
			double rel = rc == 0 ? tm_max_dist(x, ex[target], b->nv) / bbox_diag(ex[target], b->nv) : 1;
			char name[160];
			snprintf(name, sizeof name, "%s: example %d reproduced from its own vertices (rel err <= 1e-9)",
			         mode ? "linear" : "nonlinear", target);
			CHECK(name, rc == 0 && rel <= 1e-9, "rc %d (%s), rel error %.3g, %d iterations, w = %.6f %.6f %.6f", rc,
			      rc ? err.message : "", rel, st.iterations, w[0], w[1], w[2]);
			if (mode == 0) {
				snprintf(name, sizeof name, "nonlinear: example %d reproduced with its unit weight", target);
				CHECK(name, fabs(w[target] - 1) < 1e-6 && fabs(w[3 - target]) < 1e-6, "w = %.9f %.9f %.9f", w[0], w[1], w[2]);
			}
			free(x);
			meshik_solver_destroy(s);
		}
	for (int i = 0; i < 3; i++) free(ex[i]);
	meshik_model_release(m);
}

/* edge length ratios of a pose against the reference */
static void edge_ratios(const bar *b, const double *ref, const double *p, double *lo, double *hi)
{
	*lo = 1e300; *hi = 0;
	for (size_t j = 0; j < b->nt; j++)
		for (int k = 0; k < 3; k++) {
			uint32_t a = b->tri[3 * j + k], c = b->tri[3 * j + (k + 1) % 3];
			double l0 = 0, l1 = 0;
			for (int d = 0; d < 3; d++) {
				l0 += (ref[3 * a + d] - ref[3 * c + d]) * (ref[3 * a + d] - ref[3 * c + d]);
				l1 += (p[3 * a + d] - p[3 * c + d]) * (p[3 * a + d] - p[3 * c + d]);
			}
			double r = sqrt(l1 / l0);
			*lo = fmin(*lo, r); *hi = fmax(*hi, r);
		}
}

static void test_bend(const bar *b)
{
	double *ex[2] = {bar_pose(b, 0), bar_pose(b, PI / 2)};
	double *half = bar_pose(b, PI / 4);
	meshik_model *m = model_of(b, ex, 2);
	uint32_t hv[256];
	double hp[768];
	size_t nh, rings0[] = {0};
	/* base ring at rest, tip ring where the 45-degree bar has it */
	ring_handles(b, rings0, 1, ex[0], hv, hp, &nh);
	size_t rings1[] = {b->seg}, nh2;
	ring_handles(b, rings1, 1, half, hv + nh, hp + 3 * nh, &nh2);
	nh += nh2;
	double *x = malloc(3 * b->nv * sizeof(double));
	double lo[2], hi[2], mid_err[2];
	int iters[2], rcs[2], conv[2];
	for (int mode = 0; mode < 2; mode++) {
		meshik_solver_options o;
		meshik_solver_options_default(&o);
		o.mode = (meshik_mode)mode;
		meshik_solver *s = meshik_solver_create(m, &o, NULL);
		meshik_solve_stats st;
		meshik_error err;
		meshik_solver_set_handles(s, hv, hp, nh, NULL);
		int rc = meshik_solver_solve(s, x, NULL, &st, &err);
		if (rc) printf("# solve: %s\n", err.message);
		edge_ratios(b, ex[0], x, &lo[mode], &hi[mode]);
		mid_err[mode] = tm_max_dist(x, half, b->nv) / b->length;
		iters[mode] = st.iterations;
		rcs[mode] = rc;
		conv[mode] = st.converged;
		printf("# %s bend: edge ratios [%.4f, %.4f], max distance to the 45-degree bar %.4f x length, %d iterations\n",
		       mode ? "linear" : "nonlinear", lo[mode], hi[mode], mid_err[mode], st.iterations);
		if (mode == 0) {
			/* warm start: a small drag of the tip needs few iterations */
			double *tip = bar_pose(b, PI / 4 + 0.02);
			ring_handles(b, rings1, 1, tip, hv + nh - nh2, hp + 3 * (nh - nh2), &nh2);
			meshik_solver_set_handles(s, hv, hp, nh, NULL);
			meshik_solver_solve(s, NULL, NULL, &st, NULL);
			CHECK("warm start: a small drag converges in at most 2 iterations", st.converged && st.iterations <= 2,
			      "%d iterations (converged %d)", st.iterations, st.converged);
			CHECK("warm start: the drag reuses the factorization", st.factor_action == 0, "action %d", st.factor_action);
			ring_handles(b, rings1, 1, half, hv + nh - nh2, hp + 3 * (nh - nh2), &nh2);
			free(tip);
		}
		meshik_solver_destroy(s);
	}
	CHECK("nonlinear bend keeps every edge length within 2%", lo[0] >= 0.98 && hi[0] <= 1.02, "[%.4f, %.4f]", lo[0], hi[0]);
	CHECK("nonlinear bend follows the 45-degree pose (within 2% of the length)", mid_err[0] < 0.02, "%.4f", mid_err[0]);
	CHECK("nonlinear bend converged", rcs[0] == 0 && conv[0], "rc %d, converged %d after %d iterations", rcs[0], conv[0],
	      iters[0]);
	/* linear blending of identity and a 90-degree rotation shrinks by up to cos 45 */
	CHECK("linear bend shrinks measurably (some edge below 95%)", lo[1] < 0.95, "[%.4f, %.4f]", lo[1], hi[1]);
	free(x); free(half); free(ex[0]); free(ex[1]);
	meshik_model_release(m);
}

/* A session restored from disk resumes from its stored pose: a solver
 * given another solver's pose and weights as its warm start converges at
 * once to the same pose; bad warm starts are refused and change nothing. */
static void test_warm_start(const bar *b)
{
	double *ex[2] = {bar_pose(b, 0), bar_pose(b, PI / 2)};
	double *half = bar_pose(b, PI / 3); /* not the initial guess (uniform weights: 45 degrees) */
	meshik_model *m = model_of(b, ex, 2);
	uint32_t hv[256];
	double hp[768];
	size_t nh, nh2, rings0[] = {0}, rings1[] = {b->seg};
	ring_handles(b, rings0, 1, ex[0], hv, hp, &nh);
	ring_handles(b, rings1, 1, half, hv + nh, hp + 3 * nh, &nh2);
	nh += nh2;
	size_t nv = b->nv;
	double *xa = malloc(3 * nv * sizeof(double)), *xb = malloc(3 * nv * sizeof(double));
	double wa[2], wb[2];
	meshik_solve_stats sa, sb;
	meshik_solver *a = meshik_solver_create(m, NULL, NULL), *c = meshik_solver_create(m, NULL, NULL);
	meshik_solver_set_handles(a, hv, hp, nh, NULL);
	int rc = meshik_solver_solve(a, xa, wa, &sa, NULL);
	meshik_error err;
	double bad[2] = {NAN, 0.5};
	int rbad = meshik_solver_set_warm_start(c, xa, bad, &err);
	CHECK("warm start: a NaN weight is refused and changes nothing",
	      rbad == MESHIK_EINVAL && meshik_solver_weights(c)[0] == 0.5, "rc %d w0 %g", rbad,
	      meshik_solver_weights(c)[0]);
	int rw = meshik_solver_set_warm_start(c, xa, wa, &err);
	meshik_solver_set_handles(c, hv, hp, nh, NULL);
	int rc2 = meshik_solver_solve(c, xb, wb, &sb, NULL);
	double d = tm_max_dist(xa, xb, nv), diag = b->length; /* the bar's bounding-box diagonal is > length */
	CHECK("warm start from a converged pose: one iteration, same pose within the position tolerance",
	      rc == 0 && rw == 0 && rc2 == 0 && sb.iterations <= 1 && sa.iterations > sb.iterations &&
	          d <= 1e-4 * diag * 2,
	      "cold %d its, warm %d its, max distance %.3g (tolerance %.3g)", sa.iterations, sb.iterations, d,
	      1e-4 * diag * 2);
	meshik_solver_destroy(a);
	meshik_solver_destroy(c);
	free(xa); free(xb); free(half); free(ex[0]); free(ex[1]);
	meshik_model_release(m);
}

static void test_modify(const bar *b)
{
	double *ex[2] = {bar_pose(b, 0), bar_pose(b, PI / 2)};
	double *target = bar_pose(b, PI / 3);
	meshik_model *m = model_of(b, ex, 2);
	for (int soft = 0; soft < 2; soft++) {
		meshik_solver_options o;
		meshik_solver_options_default(&o);
		o.soft_weight = soft ? 100.0 : 0;
		meshik_solver *s = meshik_solver_create(m, &o, NULL);
		uint32_t hv[64];
		double hp[192];
		size_t nh = 0;
		uint32_t set1[] = {0, 1, 2, 3, (uint32_t)(b->seg * b->ring), (uint32_t)(b->seg * b->ring + 2)};
		for (size_t i = 0; i < 6; i++) { hv[nh] = set1[i]; memcpy(hp + 3 * nh, target + 3 * set1[i], 24); nh++; }
		meshik_solve_stats st;
		meshik_solver_set_handles(s, hv, hp, nh, NULL);
		meshik_solver_solve(s, NULL, NULL, &st, NULL);
		int first = st.factor_action;
		/* drop one handle, add three */
		nh = 5;
		uint32_t more[] = {(uint32_t)(b->seg / 2 * b->ring), (uint32_t)(b->seg / 2 * b->ring + 5), (uint32_t)(b->seg * b->ring + 7)};
		for (size_t i = 0; i < 3; i++) { hv[nh] = more[i]; memcpy(hp + 3 * nh, target + 3 * more[i], 24); nh++; }
		double *x1 = malloc(3 * b->nv * sizeof(double)), *x2 = malloc(3 * b->nv * sizeof(double));
		meshik_error err;
		meshik_solver_set_handles(s, hv, hp, nh, NULL);
		int rc = meshik_solver_solve(s, x1, NULL, &st, &err);
		int action = st.factor_action;
		meshik_factor_info info;
		meshik_factor_get_info(meshik_solver_factor(s), &info);
		/* the same handle set on a fresh solver: a full factorization */
		meshik_solver *s2 = meshik_solver_create(m, &o, NULL);
		meshik_solver_set_handles(s2, hv, hp, nh, NULL);
		meshik_solver_solve(s2, x2, NULL, &st, NULL);
		int action2 = st.factor_action;
		double rel = tm_max_dist(x1, x2, b->nv) / b->length;
		char name[128];
		snprintf(name, sizeof name, "%s: first solve factorizes in full", soft ? "soft" : "hard");
		CHECK(name, first == 2, "action %d", first);
		snprintf(name, sizeof name, "%s: a handle-set change goes through CHOLMOD Modify", soft ? "soft" : "hard");
		CHECK(name, rc == 0 && action == 1 && info.origin == MESHIK_FACTOR_MODIFIED &&
		      info.rows_added == 1 && info.rows_deleted == 3, "rc %d (%s) action %d origin %d +%zu -%zu", rc,
		      rc ? err.message : "", action, info.origin, info.rows_added, info.rows_deleted);
		snprintf(name, sizeof name, "%s: the modified factor solves like a full one (rel 1e-8)", soft ? "soft" : "hard");
		CHECK(name, action2 == 2 && rel < 1e-8, "rel difference %.3g", rel);
		/* a factor handed over from a cache */
		meshik_solver *s3 = meshik_solver_create(m, &o, NULL);
		meshik_solver_set_handles(s3, hv, hp, nh, NULL);
		rc = meshik_solver_use_factor(s3, meshik_solver_factor(s2), NULL);
		meshik_solver_solve(s3, x1, NULL, &st, NULL);
		snprintf(name, sizeof name, "%s: a shared factor is reused as is", soft ? "soft" : "hard");
		CHECK(name, rc == 0 && st.factor_action == 0 && tm_max_dist(x1, x2, b->nv) < 1e-12 * b->length, "rc %d action %d", rc,
		      st.factor_action);
		meshik_solver_destroy(s3);
		meshik_solver_destroy(s2);
		meshik_solver_destroy(s);
		free(x1); free(x2);
	}
	free(target); free(ex[0]); free(ex[1]);
	meshik_model_release(m);
}

static void test_bad_input(const bar *b)
{
	double *ex[1] = {bar_pose(b, 0.5)};
	meshik_model *m = model_of(b, ex, 1);
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.position_tolerance = 0; /* converge fully, so re-solving gives the same pose */
	o.energy_tolerance = 0;
	meshik_solver *s = meshik_solver_create(m, &o, NULL);
	meshik_error err;
	uint32_t hv[3] = {0, 1, 2};
	double hp[9] = {0, 0.3, 0, 0, 0, 0.3, 0, -0.3, 0};
	meshik_solver_set_handles(s, hv, hp, 3, NULL);
	double *x0 = malloc(3 * b->nv * sizeof(double));
	meshik_solver_solve(s, x0, NULL, NULL, NULL);
	uint32_t bad_v[3] = {0, 1, (uint32_t)b->nv};
	CHECK("handle vertex out of range is rejected", meshik_solver_set_handles(s, bad_v, hp, 3, &err) == MESHIK_EHANDLES,
	      "%s", err.message);
	uint32_t dup[3] = {0, 1, 1};
	CHECK("duplicate handle vertex is rejected", meshik_solver_set_handles(s, dup, hp, 3, &err) == MESHIK_EHANDLES, "%s",
	      err.message);
	double nanp[9] = {0, 0, 0, NAN, 0, 0, 0, 0, 0};
	CHECK("NaN handle position is rejected", meshik_solver_set_handles(s, hv, nanp, 3, &err) == MESHIK_EHANDLES, "%s",
	      err.message);
	CHECK("empty handle set is rejected", meshik_solver_set_handles(s, hv, hp, 0, &err) == MESHIK_EHANDLES, "%s",
	      err.message);
	double *x1 = malloc(3 * b->nv * sizeof(double));
	CHECK("rejected handles leave the last pose unchanged", tm_max_dist(x0, meshik_solver_positions(s), b->nv) == 0, "moved");
	meshik_solve_stats st;
	meshik_solver_solve(s, x1, NULL, &st, NULL);
	CHECK("rejected handles leave the old handle set in force", tm_max_dist(x0, x1, b->nv) < 1e-7 * b->length,
	      "moved by %.3g", tm_max_dist(x0, x1, b->nv));
	meshik_solver_destroy(s);
	meshik_model_release(m);

	/* degenerate triangle in the reference, NaN and degenerate examples */
	double *ref = bar_pose(b, 0);
	meshik_model_desc d = {b->nv, b->nt, 1, ref, b->tri, (const double *const *)ex};
	uint32_t *tri2 = malloc(3 * b->nt * sizeof(uint32_t));
	memcpy(tri2, b->tri, 3 * b->nt * sizeof(uint32_t));
	tri2[2] = tri2[1];
	d.triangles = tri2;
	CHECK("a degenerate reference triangle is rejected", !meshik_model_create(&d, &err) && err.code == MESHIK_EMESH, "%s",
	      err.message);
	d.triangles = b->tri;
	ex[0][7] = NAN;
	CHECK("a NaN in an example is rejected", !meshik_model_create(&d, &err) && err.code == MESHIK_EMESH, "%s", err.message);
	memcpy(ex[0] + 3 * b->tri[1], ex[0] + 3 * b->tri[0], 3 * sizeof(double));
	ex[0][7] = 0;
	/* issue 13: a triangle collapsed in an example is a legitimate pose
	 * (Draco's default quantization makes them), accepted and counted;
	 * tests/unit/test_collapsed.c checks its gradient */
	meshik_model *mc = meshik_model_create(&d, &err);
	size_t first_collapsed = 0;
	CHECK("a triangle collapsed in an example is accepted and counted",
	      mc && meshik_model_collapsed_count(mc, 0, &first_collapsed) >= 1 && first_collapsed == 0, "%s",
	      mc ? "not counted" : err.message);
	meshik_model_release(mc);
	/* two components, handles on one only */
	size_t nv2 = 2 * b->nv, nt2 = 2 * b->nt;
	double *ref2 = malloc(3 * nv2 * sizeof(double));
	uint32_t *t2 = malloc(3 * nt2 * sizeof(uint32_t));
	memcpy(ref2, ref, 3 * b->nv * sizeof(double));
	for (size_t k = 0; k < 3 * b->nv; k++) ref2[3 * b->nv + k] = ref[k] + (k % 3 == 2 ? 5 : 0);
	memcpy(t2, b->tri, 3 * b->nt * sizeof(uint32_t));
	for (size_t k = 0; k < 3 * b->nt; k++) t2[3 * b->nt + k] = b->tri[k] + (uint32_t)b->nv;
	const double *exs[1] = {ref2};
	meshik_model_desc d2 = {nv2, nt2, 1, ref2, t2, exs};
	meshik_model *m2 = meshik_model_create(&d2, &err);
	CHECK("two-component model has two components", m2 && meshik_model_component_count(m2) == 2, "m2 %p", (void *)m2);
	if (m2) {
		meshik_solver *s2 = meshik_solver_create(m2, NULL, NULL);
		CHECK("a component without a handle is rejected", meshik_solver_set_handles(s2, hv, hp, 3, &err) == MESHIK_EHANDLES,
		      "%s", err.message);
		printf("# %s\n", err.message);
		meshik_solver_destroy(s2);
		meshik_model_release(m2);
	}
	free(ref2); free(t2); free(tri2); free(ref); free(x0); free(x1); free(ex[0]);
}

/* The same reproduction with the vertices in a random order: nothing may
 * depend on the generator's tidy numbering (component labelling did). */
static void test_permuted(const bar *b)
{
	uint32_t *perm = malloc(b->nv * sizeof *perm), *tri = malloc(3 * b->nt * sizeof *tri);
	for (size_t v = 0; v < b->nv; v++) perm[v] = (uint32_t)v;
	for (size_t v = b->nv - 1; v > 0; v--) {
		size_t k = (size_t)(urand() * (double)(v + 1));
		if (k > v) k = v;
		uint32_t t = perm[v]; perm[v] = perm[k]; perm[k] = t;
	}
	/* new index of old vertex v is perm[v] */
	for (size_t k = 0; k < 3 * b->nt; k++) tri[k] = perm[b->tri[k]];
	double *src[3] = {bar_pose(b, 0), bar_pose(b, PI / 2), bar_twist(b, 2.0)}, *ex[3], *ref = malloc(3 * b->nv * sizeof(double));
	for (int i = 0; i < 3; i++) {
		ex[i] = malloc(3 * b->nv * sizeof(double));
		for (size_t v = 0; v < b->nv; v++) memcpy(ex[i] + 3 * perm[v], src[i] + 3 * v, 3 * sizeof(double));
	}
	memcpy(ref, ex[0], 3 * b->nv * sizeof(double));
	meshik_model_desc d = {b->nv, b->nt, 3, ref, tri, (const double *const *)ex};
	meshik_model *m = meshik_model_create(&d, NULL);
	CHECK("permuted bar: one connected component", m && meshik_model_component_count(m) == 1, "%zu",
	      m ? meshik_model_component_count(m) : 0);
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.position_tolerance = 0;
	meshik_solver *s = meshik_solver_create(m, &o, NULL);
	uint32_t hv[64];
	double hp[192];
	size_t nh = 0;
	for (size_t k = 0; k < b->ring; k++) {
		uint32_t olds[3] = {(uint32_t)k, (uint32_t)(b->seg / 2 * b->ring + k), (uint32_t)(b->seg * b->ring + k)};
		for (int q = 0; q < 3; q++) {
			hv[nh] = perm[olds[q]];
			memcpy(hp + 3 * nh, ex[1] + 3 * hv[nh], 3 * sizeof(double));
			nh++;
		}
	}
	double *x = malloc(3 * b->nv * sizeof(double));
	meshik_error err;
	int rc = meshik_solver_set_handles(s, hv, hp, nh, &err);
	if (!rc) rc = meshik_solver_solve(s, x, NULL, NULL, &err);
	double rel = rc ? 1 : tm_max_dist(x, ex[1], b->nv) / bbox_diag(ex[1], b->nv);
	CHECK("permuted bar: example reproduced (rel err <= 1e-9)", rc == 0 && rel <= 1e-9, "rc %d rel %.3g", rc, rel);
	meshik_solver_destroy(s);
	meshik_model_release(m);
	for (int i = 0; i < 3; i++) { free(src[i]); free(ex[i]); }
	free(ref); free(x); free(perm); free(tri);
}

/* Open meshes (with a boundary) and genus 1: a grid and a torus, each with
 * one smoothly deformed example, reproduced from every seventh vertex. */
static void reproduce_generic(const char *what, const double *ref, size_t nv, const uint32_t *tri, size_t nt,
                              const double *ex)
{
	const double *exs[1] = {ex};
	meshik_model_desc d = {nv, nt, 1, ref, tri, exs};
	meshik_error err;
	meshik_model *m = meshik_model_create(&d, &err);
	char name[160];
	snprintf(name, sizeof name, "%s: model created", what);
	CHECK(name, m != NULL, "%s", err.message);
	if (!m) return;
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.position_tolerance = 0;
	meshik_solver *s = meshik_solver_create(m, &o, NULL);
	size_t nh = 0;
	uint32_t *hv = malloc(nv * sizeof *hv);
	double *hp = malloc(3 * nv * sizeof *hp), *x = malloc(3 * nv * sizeof *x);
	for (size_t v = 0; v < nv; v += 7) {
		hv[nh] = (uint32_t)v;
		memcpy(hp + 3 * nh, ex + 3 * v, 3 * sizeof(double));
		nh++;
	}
	int rc = meshik_solver_set_handles(s, hv, hp, nh, &err);
	if (!rc) rc = meshik_solver_solve(s, x, NULL, NULL, &err);
	double rel = rc ? 1 : tm_max_dist(x, ex, nv) / bbox_diag(ex, nv);
	snprintf(name, sizeof name, "%s: example reproduced from every 7th vertex (rel err <= 1e-9)", what);
	CHECK(name, rc == 0 && rel <= 1e-9, "rc %d (%s) rel %.3g", rc, rc ? err.message : "", rel);
	free(hv); free(hp); free(x);
	meshik_solver_destroy(s);
	meshik_model_release(m);
}

static void test_topologies(void)
{
	/* an open grid, bent into a quarter cylinder */
	enum { G = 16 };
	size_t nv = (G + 1) * (G + 1), nt = 2 * G * G;
	double *ref = malloc(3 * nv * sizeof(double)), *ex = malloc(3 * nv * sizeof(double));
	uint32_t *tri = malloc(3 * nt * sizeof(uint32_t));
	for (size_t i = 0; i <= G; i++)
		for (size_t j = 0; j <= G; j++) {
			size_t v = i * (G + 1) + j;
			double u = (double)i / G, t = (double)j / G;
			ref[3 * v] = u; ref[3 * v + 1] = t; ref[3 * v + 2] = 0;
			double a = u * PI / 2, r = 2 / PI;
			ex[3 * v] = r * sin(a); ex[3 * v + 1] = t; ex[3 * v + 2] = r * (1 - cos(a));
		}
	size_t k = 0;
	for (size_t i = 0; i < G; i++)
		for (size_t j = 0; j < G; j++) {
			uint32_t a = (uint32_t)(i * (G + 1) + j), b = a + 1, c = a + G + 1, d = c + 1;
			tri[k++] = a; tri[k++] = c; tri[k++] = b;
			tri[k++] = b; tri[k++] = c; tri[k++] = d;
		}
	reproduce_generic("open grid (boundary)", ref, nv, tri, nt, ex);
	free(ref); free(ex); free(tri);

	/* a torus, twisted about its axis and squashed */
	enum { U = 24, V = 12 };
	nv = U * V; nt = 2 * U * V;
	ref = malloc(3 * nv * sizeof(double)); ex = malloc(3 * nv * sizeof(double));
	tri = malloc(3 * nt * sizeof(uint32_t));
	for (size_t i = 0; i < U; i++)
		for (size_t j = 0; j < V; j++) {
			size_t v = i * V + j;
			double a = 2 * PI * (double)i / U, b = 2 * PI * (double)j / V;
			double R = 1, r = 0.3;
			ref[3 * v] = (R + r * cos(b)) * cos(a);
			ref[3 * v + 1] = (R + r * cos(b)) * sin(a);
			ref[3 * v + 2] = r * sin(b);
			double b2 = b + 0.8 * sin(a);
			ex[3 * v] = (R + r * cos(b2)) * cos(a) * 1.2;
			ex[3 * v + 1] = (R + r * cos(b2)) * sin(a) * 0.8;
			ex[3 * v + 2] = r * sin(b2) + 0.3 * cos(a);
		}
	k = 0;
	for (size_t i = 0; i < U; i++)
		for (size_t j = 0; j < V; j++) {
			uint32_t a = (uint32_t)(i * V + j), b = (uint32_t)(i * V + (j + 1) % V);
			uint32_t c = (uint32_t)(((i + 1) % U) * V + j), d = (uint32_t)(((i + 1) % U) * V + (j + 1) % V);
			tri[k++] = a; tri[k++] = c; tri[k++] = b;
			tri[k++] = b; tri[k++] = c; tri[k++] = d;
		}
	reproduce_generic("torus (genus 1)", ref, nv, tri, nt, ex);
	free(ref); free(ex); free(tri);
}

/* One model and one factor shared read-only by four threads, each with its
 * own solver and its own target: every thread must get what a lone solver
 * gets (the API's promise: no global state, immutable shared objects). */
typedef struct thread_job {
	meshik_model *m;
	meshik_factor *f;
	const bar *b;
	const uint32_t *hv;
	size_t nh;
	double bend;
	double *out;
	int rc;
} thread_job;

static void job_handles(const thread_job *j, double *hp)
{
	double *pose = bar_pose(j->b, j->bend);
	for (size_t k = 0; k < j->nh; k++) memcpy(hp + 3 * k, pose + 3 * j->hv[k], 3 * sizeof(double));
	free(pose);
}

static void *thread_solve(void *arg)
{
	thread_job *j = arg;
	double hp[96];
	job_handles(j, hp);
	meshik_solver *s = meshik_solver_create(j->m, NULL, NULL);
	j->rc = !s;
	for (int rep = 0; rep < 20 && !j->rc; rep++) {
		meshik_solver_reset(s);
		j->rc = meshik_solver_set_handles(s, j->hv, hp, j->nh, NULL);
		if (!j->rc) j->rc = meshik_solver_use_factor(s, j->f, NULL);
		if (!j->rc) j->rc = meshik_solver_solve(s, j->out, NULL, NULL, NULL);
	}
	meshik_solver_destroy(s);
	return NULL;
}

static void test_threads(const bar *b)
{
	double *ex[2] = {bar_pose(b, 0), bar_pose(b, PI / 2)};
	meshik_model *m = model_of(b, ex, 2);
	uint32_t hv[32];
	size_t nh = 0;
	for (size_t i = 0; i < b->ring; i++) {
		hv[nh++] = (uint32_t)i;
		hv[nh++] = (uint32_t)(b->seg * b->ring + i);
	}
	meshik_factor *f = meshik_factor_create(m, hv, nh, 0, NULL);
	thread_job jobs[4];
	pthread_t th[4];
	for (int t = 0; t < 4; t++) {
		jobs[t] = (thread_job){m, f, b, hv, nh, 0.3 * (t + 1), malloc(3 * b->nv * sizeof(double)), -1};
		pthread_create(&th[t], NULL, thread_solve, &jobs[t]);
	}
	for (int t = 0; t < 4; t++) pthread_join(th[t], NULL);
	double worst = 0;
	int rc = 0;
	double *x = malloc(3 * b->nv * sizeof(double));
	for (int t = 0; t < 4; t++) {
		double hp[96];
		job_handles(&jobs[t], hp);
		meshik_solver *s = meshik_solver_create(m, NULL, NULL);
		meshik_solver_set_handles(s, hv, hp, nh, NULL);
		rc |= meshik_solver_solve(s, x, NULL, NULL, NULL) | jobs[t].rc;
		worst = fmax(worst, tm_max_dist(x, jobs[t].out, b->nv));
		meshik_solver_destroy(s);
		free(jobs[t].out);
	}
	CHECK("4 threads sharing a model and a factor solve as a lone solver does", rc == 0 && worst < 1e-12 * b->length,
	      "rc %d, max difference %.3g", rc, worst);
	free(x);
	meshik_factor_release(f);
	meshik_model_release(m);
	free(ex[0]); free(ex[1]);
}

int main(void)
{
	bar b = bar_make(24, 10, 0.3);
	/* a thin bar for the bend: a real bend stretches the outside by
	 * radius * curvature = 0.04 * (pi/4) / 4 = 0.8% at 45 degrees, so
	 * "edge lengths within 2%" is a statement about the solver */
	bar thin = bar_make(40, 8, 0.04);
	test_rotations();
	test_polar();
	test_features(&b);
	test_jacobian(&b);
	test_reproduce(&b);
	test_permuted(&b);
	test_topologies();
	test_threads(&b);
	test_bend(&thin);
	test_warm_start(&thin);
	free(thin.tri);
	test_modify(&b);
	test_bad_input(&b);
	free(b.tri);
	return CHECK_DONE();
}
