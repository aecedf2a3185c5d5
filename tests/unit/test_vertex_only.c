/*
 * test_vertex_only.c - the vertex-only system against the formulation it
 * replaced, on generated meshes.
 *
 * The library eliminates each triangle's fourth vertex (features.c) and
 * takes quasi-Newton steps in w (solver.c). The reference here is the
 * paper's formulation written out densely, independently of the library's
 * solver: unknowns are the vertices and one fourth vertex per triangle, G
 * has four entries per row from V^-1, and every Gauss-Newton iteration
 * solves for U = K^-1 G^T (f - G c) and Z = K^-1 G^T J and steps by the
 * Schur complement. Both are run to full convergence; the feature space
 * f(w), J(w) is the library's (meshik_model_features, checked against
 * finite differences and the examples in test_solver.c).
 *
 * Elimination is exact, so the optimum is the same point: positions agree
 * to 1e-9 of the bounding-box diagonal and weights to 1e-9, in both
 * spaces, with hard and soft handles. Also: a work space reused across
 * models of other sizes, and a solve shared between threads, give the
 * answers of a fresh single-threaded solve; warm-started solves after a
 * handle move in parts end where a cold solve does.
 */
#include "meshik.h"
#include "check.h"
#include "testmesh.h"

#include <stdint.h>
#include <string.h>

#define PI 3.14159265358979323846

/* --- dense linear algebra ------------------------------------------------ */

/* In-place Cholesky of the n x n SPD matrix A (row-major, lower). 0 or -1. */
static int chol(double *A, size_t n)
{
	for (size_t j = 0; j < n; j++) {
		double s = A[j * n + j];
		for (size_t k = 0; k < j; k++) s -= A[j * n + k] * A[j * n + k];
		if (!(s > 0)) return -1;
		A[j * n + j] = sqrt(s);
		for (size_t i = j + 1; i < n; i++) {
			double t = A[i * n + j];
			for (size_t k = 0; k < j; k++) t -= A[i * n + k] * A[j * n + k];
			A[i * n + j] = t / A[j * n + j];
		}
	}
	return 0;
}

static void chol_solve(const double *L, size_t n, double *x)
{
	for (size_t i = 0; i < n; i++) {
		double t = x[i];
		for (size_t k = 0; k < i; k++) t -= L[i * n + k] * x[k];
		x[i] = t / L[i * n + i];
	}
	for (size_t i = n; i-- > 0;) {
		double t = x[i];
		for (size_t k = i + 1; k < n; k++) t -= L[k * n + i] * x[k];
		x[i] = t / L[i * n + i];
	}
}

/* --- the four-vertex formulation ------------------------------------------ */

typedef struct reference {
	const tm_bar *b;
	size_t n, ne;       /* unknowns nv + nt, examples */
	double *G;          /* 3 nt x n, dense */
	int *free_index;    /* n: index among the free unknowns, or -1 */
	size_t nfree;
	double *L;          /* Cholesky of K (nfree x nfree) */
	double *c;          /* 3 x n: fixed values (hard) */
	double soft;        /* 0: hard handles */
	const uint32_t *hv;
	const double *hp;
	size_t nh;
	double lambda;
} reference;

static void tet_inverse(const double *pos, const uint32_t *t, double vi[9])
{
	const double *p0 = pos + 3 * t[0], *p1 = pos + 3 * t[1], *p2 = pos + 3 * t[2];
	double e1[3], e2[3], nr[3];
	for (int d = 0; d < 3; d++) { e1[d] = p1[d] - p0[d]; e2[d] = p2[d] - p0[d]; }
	nr[0] = e1[1] * e2[2] - e1[2] * e2[1];
	nr[1] = e1[2] * e2[0] - e1[0] * e2[2];
	nr[2] = e1[0] * e2[1] - e1[1] * e2[0];
	double s = 1 / sqrt(sqrt(nr[0] * nr[0] + nr[1] * nr[1] + nr[2] * nr[2]));
	double E[9] = {e1[0], e2[0], nr[0] * s, e1[1], e2[1], nr[1] * s, e1[2], e2[2], nr[2] * s};
	double det = E[0] * (E[4] * E[8] - E[5] * E[7]) - E[1] * (E[3] * E[8] - E[5] * E[6]) + E[2] * (E[3] * E[7] - E[4] * E[6]);
	vi[0] = (E[4] * E[8] - E[5] * E[7]) / det; vi[1] = (E[2] * E[7] - E[1] * E[8]) / det; vi[2] = (E[1] * E[5] - E[2] * E[4]) / det;
	vi[3] = (E[5] * E[6] - E[3] * E[8]) / det; vi[4] = (E[0] * E[8] - E[2] * E[6]) / det; vi[5] = (E[2] * E[3] - E[0] * E[5]) / det;
	vi[6] = (E[3] * E[7] - E[4] * E[6]) / det; vi[7] = (E[1] * E[6] - E[0] * E[7]) / det; vi[8] = (E[0] * E[4] - E[1] * E[3]) / det;
}

static int reference_init(reference *R, const tm_bar *b, size_t ne, const uint32_t *hv, const double *hp, size_t nh,
                          double soft, double lambda)
{
	memset(R, 0, sizeof *R);
	R->b = b; R->n = b->nv + b->nt; R->ne = ne; R->hv = hv; R->hp = hp; R->nh = nh; R->soft = soft; R->lambda = lambda;
	size_t n = R->n, P = 3 * b->nt;
	R->G = calloc(P * n, sizeof(double));
	R->free_index = malloc(n * sizeof(int));
	R->c = calloc(3 * n, sizeof(double));
	for (size_t j = 0; j < b->nt; j++) {
		double vi[9];
		tet_inverse(b->ref, b->tri + 3 * j, vi);
		size_t idx[4] = {b->tri[3 * j], b->tri[3 * j + 1], b->tri[3 * j + 2], b->nv + j};
		for (int col = 0; col < 3; col++) {
			double g[4] = {-(vi[col] + vi[3 + col] + vi[6 + col]), vi[col], vi[3 + col], vi[6 + col]};
			for (int a = 0; a < 4; a++) R->G[(3 * j + col) * n + idx[a]] += g[a];
		}
	}
	for (size_t i = 0; i < n; i++) R->free_index[i] = 0;
	if (soft == 0)
		for (size_t k = 0; k < nh; k++) {
			R->free_index[hv[k]] = -1;
			for (int r = 0; r < 3; r++) R->c[r * n + hv[k]] = hp[3 * k + r];
		}
	R->nfree = 0;
	for (size_t i = 0; i < n; i++) if (R->free_index[i] == 0) R->free_index[i] = (int)R->nfree++;
	size_t nf = R->nfree;
	R->L = calloc(nf * nf, sizeof(double));
	for (size_t row = 0; row < P; row++)
		for (size_t i = 0; i < n; i++) {
			double gi = R->G[row * n + i];
			if (gi == 0 || R->free_index[i] < 0) continue;
			for (size_t k = 0; k < n; k++) {
				double gk = R->G[row * n + k];
				if (gk == 0 || R->free_index[k] < 0) continue;
				R->L[R->free_index[i] * nf + R->free_index[k]] += gi * gk;
			}
		}
	if (soft > 0)
		for (size_t k = 0; k < nh; k++) R->L[R->free_index[hv[k]] * nf + R->free_index[hv[k]]] += soft;
	return chol(R->L, nf);
}

/* y (3 nt) = G x (x: n values) for one coordinate */
static void apply_G(const reference *R, const double *x, double *y)
{
	size_t n = R->n, P = 3 * R->b->nt;
	for (size_t row = 0; row < P; row++) {
		double s = 0;
		for (size_t i = 0; i < n; i++) s += R->G[row * n + i] * x[i];
		y[row] = s;
	}
}

/* x (n) = the optimal unknowns for feature rows y (3 nt) of coordinate r,
 * with the fixed values: K x_f = G_f^T (y - G_c c) (+ soft p). */
static void solve_coordinate(const reference *R, const double *y, int r, int with_handles, double *x)
{
	size_t n = R->n, P = 3 * R->b->nt, nf = R->nfree;
	double *gc = malloc(P * sizeof(double)), *rhs = calloc(nf, sizeof(double));
	if (with_handles) apply_G(R, R->c + r * n, gc); else memset(gc, 0, P * sizeof(double));
	for (size_t row = 0; row < P; row++)
		for (size_t i = 0; i < n; i++)
			if (R->free_index[i] >= 0) rhs[R->free_index[i]] += R->G[row * n + i] * (y[row] - gc[row]);
	if (R->soft > 0 && with_handles)
		for (size_t k = 0; k < R->nh; k++) rhs[R->free_index[R->hv[k]]] += R->soft * R->hp[3 * k + r];
	chol_solve(R->L, nf, rhs);
	for (size_t i = 0; i < n; i++)
		x[i] = R->free_index[i] >= 0 ? rhs[R->free_index[i]] : (with_handles ? R->c[r * n + i] : 0);
	free(gc); free(rhs);
}

/* Gauss-Newton with the Schur complement in w, to full convergence; then
 * the exact pose at the final w into pos (3 nv). Returns the iterations. */
static int reference_solve(reference *R, const meshik_model *m, meshik_mode mode, double *w, double *pos)
{
	size_t n = R->n, nt = R->b->nt, P = 3 * nt, F = 9 * nt, ne = R->ne;
	double *f = malloc(F * sizeof(double)), *J = malloc(F * ne * sizeof(double));
	double *y = malloc(P * sizeof(double)), *x = malloc(3 * n * sizeof(double)), *Z = malloc(3 * ne * n * sizeof(double));
	double *a = malloc(P * sizeof(double)), *D = malloc(P * ne * sizeof(double));
	double *N = malloc(ne * ne * sizeof(double)), *g = malloc(ne * sizeof(double));
	int it;
	for (it = 1; it <= 200; it++) {
		meshik_model_features(m, mode, w, f, J, NULL);
		memset(N, 0, ne * ne * sizeof(double));
		memset(g, 0, ne * sizeof(double));
		for (int r = 0; r < 3; r++) {
			for (size_t q = 0; q < P; q++) y[q] = f[9 * (q / 3) + 3 * r + q % 3];
			solve_coordinate(R, y, r, 1, x + r * n);
			apply_G(R, x + r * n, a);
			for (size_t q = 0; q < P; q++) a[q] -= y[q];
			for (size_t e = 0; e < ne; e++) {
				for (size_t q = 0; q < P; q++) y[q] = J[e * F + 9 * (q / 3) + 3 * r + q % 3];
				double *z = Z + (r * ne + e) * n;
				solve_coordinate(R, y, r, 0, z);
				apply_G(R, z, D + e * P);
				for (size_t q = 0; q < P; q++) D[e * P + q] -= y[q];
			}
			for (size_t e = 0; e < ne; e++) {
				for (size_t q = 0; q < P; q++) g[e] += D[e * P + q] * a[q];
				for (size_t e2 = 0; e2 < ne; e2++)
					for (size_t q = 0; q < P; q++) N[e * ne + e2] += D[e * P + q] * D[e2 * P + q];
			}
			if (R->soft > 0)
				for (size_t k = 0; k < R->nh; k++) {
					size_t v = R->hv[k];
					double ak = x[r * n + v] - R->hp[3 * k + r];
					for (size_t e = 0; e < ne; e++) {
						g[e] += R->soft * Z[(r * ne + e) * n + v] * ak;
						for (size_t e2 = 0; e2 < ne; e2++)
							N[e * ne + e2] += R->soft * Z[(r * ne + e) * n + v] * Z[(r * ne + e2) * n + v];
					}
				}
		}
		for (size_t e = 0; e < ne; e++) { N[e * ne + e] += R->lambda; g[e] += R->lambda * w[e]; }
		chol(N, ne);
		for (size_t e = 0; e < ne; e++) g[e] = -g[e];
		chol_solve(N, ne, g);
		double step = 0;
		for (size_t e = 0; e < ne; e++) { w[e] += g[e]; step = fmax(step, fabs(g[e])); }
		if (step < 1e-14) break;
	}
	/* the exact pose at the final weights */
	meshik_model_features(m, mode, w, f, NULL, NULL);
	for (int r = 0; r < 3; r++) {
		for (size_t q = 0; q < P; q++) y[q] = f[9 * (q / 3) + 3 * r + q % 3];
		solve_coordinate(R, y, r, 1, x + r * n);
		for (size_t v = 0; v < R->b->nv; v++) pos[3 * v + r] = x[r * n + v];
	}
	free(f); free(J); free(y); free(x); free(Z); free(a); free(D); free(N); free(g);
	return it;
}

static void reference_free(reference *R)
{
	free(R->G); free(R->free_index); free(R->c); free(R->L);
}

/* The linear space's penalty unit: the mean squared norm of the centred
 * examples (meshik.h), which are the linear Jacobian's columns. */
static double linear_scale(const meshik_model *m)
{
	size_t ne = meshik_model_example_count(m), F = 9 * meshik_model_triangle_count(m);
	double *J = malloc(F * ne * sizeof(double)), *w = calloc(ne, sizeof(double)), sq = 0;
	meshik_model_features(m, MESHIK_LINEAR, w, NULL, J, NULL);
	for (size_t k = 0; k < F * ne; k++) sq += J[k] * J[k];
	free(J); free(w);
	return sq / (double)ne;
}

/* --- the comparisons ------------------------------------------------------ */

static void compare_case(const char *what, size_t seg, size_t ring, meshik_mode mode, double soft)
{
	tm_bar b = tm_bar_make(seg, ring, TM_BAR_LEN, TM_BAR_RAD);
	double *ex[3] = {tm_bar_pose_twisted(seg, ring, 0, 0), tm_bar_pose_twisted(seg, ring, PI / 2, 0),
	                 tm_bar_pose_twisted(seg, ring, 0.3, 1.5)};
	double *target = tm_bar_pose_twisted(seg, ring, PI / 3, 0.7); /* outside the examples' span: a real residual */
	meshik_model_desc d = {b.nv, b.nt, 3, b.ref, b.tri, (const double *const *)ex};
	meshik_model *m = meshik_model_create(&d, NULL);
	uint32_t hv[64];
	double hp[192];
	size_t nh = 0;
	for (size_t k = 0; k < ring; k += 2) hv[nh++] = (uint32_t)k;                       /* base ring */
	for (size_t k = 0; k < ring; k += 3) hv[nh++] = (uint32_t)(seg * ring + k);        /* tip ring */
	hv[nh++] = (uint32_t)(seg / 2 * ring + 1);                                         /* middle */
	for (size_t k = 0; k < nh; k++) memcpy(hp + 3 * k, target + 3 * hv[k], 3 * sizeof(double));

	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.mode = mode;
	o.soft_weight = soft;
	o.position_tolerance = 0;
	o.energy_tolerance = 0;
	o.step_tolerance = 1e-13;
	o.max_iterations = 200;
	meshik_solver *s = meshik_solver_create(m, &o, NULL);
	double *x = malloc(3 * b.nv * sizeof(double)), *xr = malloc(3 * b.nv * sizeof(double)), w[3], wr[3];
	meshik_solve_stats st;
	meshik_error err;
	int rc = meshik_solver_set_handles(s, hv, hp, nh, &err);
	if (rc == 0) rc = meshik_solver_solve(s, x, w, &st, &err);

	reference R;
	double lambda = mode == MESHIK_LINEAR ? o.weight_penalty * linear_scale(m) : 0;
	int rrc = reference_init(&R, &b, 3, hv, hp, nh, soft, lambda);
	for (int i = 0; i < 3; i++) wr[i] = mode == MESHIK_NONLINEAR ? 1.0 / 3 : 0;
	int rit = rrc == 0 ? reference_solve(&R, m, mode, wr, xr) : -1;
	double diag = tm_model_diag(m), dx = tm_max_dist(x, xr, b.nv) / diag, dw = 0;
	for (int i = 0; i < 3; i++) dw = fmax(dw, fabs(w[i] - wr[i]) / fmax(1, fabs(wr[i])));
	char name[200];
	snprintf(name, sizeof name, "%s: vertex-only solve equals the 4-vertex formulation (positions and weights to 1e-9)",
	         what);
	CHECK(name, rc == 0 && rrc == 0 && dx <= 1e-9 && dw <= 1e-9,
	      "rc %d (%s) ref %d, %d vs %d iterations, position diff %.3g of the diagonal, weight diff %.3g, w = %.9f %.9f %.9f vs %.9f %.9f %.9f",
	      rc, rc ? err.message : "", rrc, st.iterations, rit, dx, dw, w[0], w[1], w[2], wr[0], wr[1], wr[2]);
	printf("# %s: %zu unknowns before, %zu now; position diff %.2g, weight diff %.2g; %d iterations (%d full) vs %d\n",
	       what, R.n, b.nv, dx, dw, st.iterations, st.full_iterations, rit);
	meshik_factor_info info;
	meshik_factor_get_info(meshik_solver_factor(s), &info);
	snprintf(name, sizeof name, "%s: the factored system is vertices x vertices", what);
	CHECK(name, info.unknowns == b.nv && info.supernodal == 0, "unknowns %zu (vertices %zu), supernodal %d",
	      info.unknowns, b.nv, info.supernodal);
	reference_free(&R);
	meshik_solver_destroy(s);
	meshik_model_release(m);
	free(x); free(xr); free(target);
	for (int i = 0; i < 3; i++) free(ex[i]);
	free(b.tri); free(b.ref);
}

/* One work space for solvers of models of different sizes, in both
 * orders, and one shared by three threads: each answer equals a fresh
 * single-threaded solve's to rounding. */
static void test_workspace_reuse(void)
{
	size_t shapes[2][2] = {{16, 12}, {5, 6}}, nex[2] = {2, 3};
	meshik_model *m[2];
	double *ex[2][3];
	tm_bar b[2];
	for (int k = 0; k < 2; k++) {
		b[k] = tm_bar_make(shapes[k][0], shapes[k][1], TM_BAR_LEN, TM_BAR_RAD);
		for (size_t i = 0; i < nex[k]; i++)
			ex[k][i] = tm_bar_pose_twisted(shapes[k][0], shapes[k][1], 0.6 * (double)i, 0.4 * (double)i);
		meshik_model_desc d = {b[k].nv, b[k].nt, nex[k], b[k].ref, b[k].tri, (const double *const *)ex[k]};
		m[k] = meshik_model_create(&d, NULL);
	}
	meshik_workspace *ws = meshik_workspace_create(3, NULL);
	double worst = 0;
	int rc_all = 0;
	for (int pass = 0; pass < 4; pass++) {
		int k = pass % 2 ? 0 : 1; /* small, big, small, big: the buffers grow, then are reused */
		size_t seg = shapes[k][0], ring = shapes[k][1], nv = b[k].nv;
		double *target = tm_bar_pose_twisted(seg, ring, 0.4, 0.3);
		uint32_t hv[3] = {0, (uint32_t)(seg * ring + 1), (uint32_t)(seg / 2 * ring)};
		double hp[9];
		for (int h = 0; h < 3; h++) memcpy(hp + 3 * h, target + 3 * hv[h], 3 * sizeof(double));
		double *xa = malloc(3 * nv * sizeof(double)), *xb = malloc(3 * nv * sizeof(double));
		meshik_solver *a = meshik_solver_create(m[k], NULL, NULL), *c = meshik_solver_create(m[k], NULL, NULL);
		meshik_solver_set_handles(a, hv, hp, 3, NULL);
		meshik_solver_set_handles(c, hv, hp, 3, NULL);
		meshik_workspace_set_threads(ws, pass < 2 ? 1 : 3);
		rc_all |= meshik_solver_solve_with(a, ws, xa, NULL, NULL, NULL);
		rc_all |= meshik_solver_solve(c, xb, NULL, NULL, NULL);
		worst = fmax(worst, tm_max_dist(xa, xb, nv) / tm_model_diag(m[k]));
		meshik_solver_destroy(a);
		meshik_solver_destroy(c);
		free(xa); free(xb); free(target);
	}
	CHECK("one work space across models of other sizes and thread counts solves as a fresh one does",
	      rc_all == 0 && worst <= 1e-12, "rc %d, worst difference %.3g of the diagonal", rc_all, worst);
	CHECK("a work space reports the memory it holds", meshik_workspace_memory_bytes(ws) > 0, "%zu",
	      meshik_workspace_memory_bytes(ws));
	meshik_workspace_destroy(ws);
	for (int k = 0; k < 2; k++) {
		meshik_model_release(m[k]);
		for (size_t i = 0; i < nex[k]; i++) free(ex[k][i]);
		free(b[k].tri); free(b[k].ref);
	}
	meshik_error err;
	CHECK("a work space of 0 threads is refused", meshik_workspace_create(0, &err) == NULL && err.code == MESHIK_EINVAL,
	      "code %d", err.code);
}

/* The threads of a work space claim a solve's parts as they come (a
 * descheduled helper's part is run by the caller), so which thread runs
 * which part changes from run to run. Each part writes only its own
 * buffer, so a drag solved again on fresh 3-thread work spaces gives the
 * same bits every time. */
static void test_parts_any_thread(void)
{
	size_t seg = 24, ring = 10;
	tm_bar b = tm_bar_make(seg, ring, TM_BAR_LEN, TM_BAR_RAD);
	double *ex[3] = {tm_bar_pose_twisted(seg, ring, 0, 0), tm_bar_pose_twisted(seg, ring, 0.9, 0.2),
	                 tm_bar_pose_twisted(seg, ring, -0.5, 0.6)};
	meshik_model_desc d = {b.nv, b.nt, 3, b.ref, b.tri, (const double *const *)ex};
	meshik_model *m = meshik_model_create(&d, NULL);
	double *target = tm_bar_pose_twisted(seg, ring, 0.4, 0.3);
	uint32_t hv[3] = {0, (uint32_t)(seg * ring + 1), (uint32_t)(seg / 2 * ring)};
	double *first = malloc(3 * b.nv * sizeof(double)), *x = malloc(3 * b.nv * sizeof(double));
	int rc_all = 0, same = 1;
	for (int run = 0; run < 6; run++) {
		meshik_workspace *ws = meshik_workspace_create(3, NULL);
		meshik_solver *s = meshik_solver_create(m, NULL, NULL);
		for (int frame = 0; frame < 8; frame++) {
			double hp[9];
			for (int h = 0; h < 3; h++) memcpy(hp + 3 * h, target + 3 * hv[h], 3 * sizeof(double));
			hp[1] += 0.02 * frame;
			meshik_solver_set_handles(s, hv, hp, 3, NULL);
			rc_all |= meshik_solver_solve_with(s, ws, x, NULL, NULL, NULL);
			if (run == 0 && frame == 7) memcpy(first, x, 3 * b.nv * sizeof(double));
		}
		if (run > 0) same &= memcmp(first, x, 3 * b.nv * sizeof(double)) == 0;
		meshik_solver_destroy(s);
		meshik_workspace_destroy(ws);
	}
	CHECK("a 3-thread work space gives the same bits whichever thread runs which part", rc_all == 0 && same,
	      "rc %d, same %d", rc_all, same);
	meshik_model_release(m);
	free(first); free(x); free(target);
	for (int i = 0; i < 3; i++) free(ex[i]);
	free(b.tri); free(b.ref);
}

/* A session that receives a handle move in one piece or in up to 24
 * coalesced parts, warm-starting each solve from the last, ends where a
 * cold solve of the last handles does, to 1e-5 of the bar's size (what
 * the daemon's coalescing test asks; the earlier Gauss-Newton solver was
 * within 5e-7). */
static void test_warm_equals_cold(void)
{
	size_t seg = 20, ring = 8;
	tm_bar b = tm_bar_make(seg, ring, TM_BAR_LEN, TM_BAR_RAD);
	double *ex[2] = {tm_bar_pose_twisted(seg, ring, 0, 0), tm_bar_pose_twisted(seg, ring, PI / 2, 0)};
	double *start = tm_bar_pose_twisted(seg, ring, PI / 4, 0);
	meshik_model_desc d = {b.nv, b.nt, 2, b.ref, b.tri, (const double *const *)ex};
	meshik_model *m = meshik_model_create(&d, NULL);
	uint32_t hv[16];
	double hp0[48], hp[48];
	size_t nh = tm_end_rings(seg, ring, start, hv, hp0);
	double scale = 0, worst = 0;
	for (size_t i = 0; i < 3 * b.nv; i++) scale = fmax(scale, fabs(b.ref[i]));
	int worst_parts = 0, rc_all = 0;
	double *x = malloc(3 * b.nv * sizeof(double)), *xc = malloc(3 * b.nv * sizeof(double));
	for (int parts = 1; parts <= 24; parts++) {
		meshik_solver *s = meshik_solver_create(m, NULL, NULL);
		memcpy(hp, hp0, sizeof hp);
		rc_all |= meshik_solver_set_handles(s, hv, hp, nh, NULL) | meshik_solver_solve(s, x, NULL, NULL, NULL);
		for (int p = 1; p <= parts; p++) {
			memcpy(hp, hp0, sizeof hp);
			for (size_t k = ring; k < nh; k++) hp[3 * k + 1] += 0.4 * p / parts;
			rc_all |= meshik_solver_set_handles(s, hv, hp, nh, NULL) | meshik_solver_solve(s, x, NULL, NULL, NULL);
		}
		rc_all |= tm_converged_solve(m, hv, hp, nh, xc, NULL);
		double e = tm_max_diff(x, xc, 3 * b.nv);
		if (e / scale > worst) { worst = e / scale; worst_parts = parts; }
		meshik_solver_destroy(s);
	}
	CHECK("a handle move in 1 to 24 warm-started parts ends where a cold solve does (1e-5 of the size)",
	      rc_all == 0 && worst <= 1e-5, "rc %d, worst %.3g (in %d parts)", rc_all, worst, worst_parts);
	printf("# warm after coalesced moves vs cold: worst %.2g of the size (%d parts)\n", worst, worst_parts);
	free(x); free(xc); free(start); free(ex[0]); free(ex[1]); free(b.tri); free(b.ref);
	meshik_model_release(m);
}

int main(void)
{
	compare_case("nonlinear, hard handles", 8, 6, MESHIK_NONLINEAR, 0);
	compare_case("nonlinear, soft handles", 8, 6, MESHIK_NONLINEAR, 50);
	compare_case("linear, hard handles", 8, 6, MESHIK_LINEAR, 0);
	compare_case("linear, soft handles", 7, 5, MESHIK_LINEAR, 20);
	test_workspace_reuse();
	test_parts_any_thread();
	test_warm_equals_cold();
	return CHECK_DONE();
}
