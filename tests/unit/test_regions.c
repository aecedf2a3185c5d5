/*
 * test_regions.c - spatially varying example weights (regions.c,
 * regsweep.c, the region solve in solver.c) on meshes the test generates.
 *
 *   - the regions: K, centres (handles first), phi a partition of unity
 *     with no value below 1e-6, area shares summing to 1, adjacency;
 *   - the blended feature's Jacobian against central finite differences;
 *   - the sweeps: the gradient sweep's gradient against finite differences
 *     of its own energy, and the full iteration's Gauss-Newton matrix and
 *     gradient (with Z = 0) against J^T P J and J^T P res from that
 *     Jacobian;
 *   - regions = 1 is the paper bit for bit (poses and weights, over a drag);
 *   - a bar with two joints, whose two examples each bend one joint, posed
 *     with both bent: the regions (beta 0.01) reach the target within 1 %
 *     of the mean edge length, the paper (one weight vector) cannot (> 10 %);
 *   - two threads answer what one does; soft handles work with regions;
 *   - a new handle set moves the regions and carries W over;
 *   - the solved message's "region_weights";
 *   - hostile options are refused with MESHIK_EINVAL.
 */
#include "meshik.h"
#include "regions.h"
#include "mmsg.h"
#include "check.h"
#include "testmesh.h"
#include "testregions.h"

#include <stdint.h>
#include <string.h>

static uint64_t rng = 88172645463325252ull;
static double urand(void)
{
	rng ^= rng << 13; rng ^= rng >> 7; rng ^= rng << 17;
	return (double)(rng >> 11) / 9007199254740992.0;
}

static double mean_edge(const tm_bar *b)
{
	double s = 0;
	for (size_t j = 0; j < b->nt; j++)
		for (int c = 0; c < 3; c++) {
			const double *p = b->ref + 3 * b->tri[3 * j + c], *q = b->ref + 3 * b->tri[3 * j + (c + 1) % 3];
			s += sqrt((p[0] - q[0]) * (p[0] - q[0]) + (p[1] - q[1]) * (p[1] - q[1]) + (p[2] - q[2]) * (p[2] - q[2]));
		}
	return s / (3.0 * (double)b->nt);
}

static void test_build(const tm_bar *b, meshik_model *m)
{
	uint32_t hv[16];
	size_t nh = tm_joint_handles(b, hv);
	uint32_t sorted[16];
	memcpy(sorted, hv, nh * sizeof *hv);
	for (size_t i = 0; i < nh; i++)
		for (size_t k = i + 1; k < nh; k++)
			if (sorted[k] < sorted[i]) { uint32_t t = sorted[i]; sorted[i] = sorted[k]; sorted[k] = t; }
	mk_regions *rg = mk_regions_build(m, sorted, nh, 12, NULL);
	CHECK("regions: built", rg != NULL, "NULL");
	if (!rg) return;
	CHECK("regions: K = max(12, handles)", rg->K == 12, "K = %zu", rg->K);
	int handles_first = 1;
	for (size_t k = 0; k < nh; k++) handles_first &= rg->centre[k] == sorted[k];
	CHECK("regions: the handles are the first centres", handles_first, "no");
	double worst_sum = 0, smallest = 1, omega = 0;
	size_t most = 0;
	for (size_t j = 0; j < b->nt; j++) {
		double s = 0;
		for (uint32_t q = rg->ptr[j]; q < rg->ptr[j + 1]; q++) { s += rg->phi[q]; smallest = fmin(smallest, rg->phi[q]); }
		worst_sum = fmax(worst_sum, fabs(s - 1));
		if (rg->ptr[j + 1] - rg->ptr[j] > most) most = rg->ptr[j + 1] - rg->ptr[j];
	}
	for (size_t k = 0; k < rg->K; k++) omega += rg->omega[k];
	CHECK("regions: phi sums to 1 per triangle", worst_sum < 1e-12, "off by %g", worst_sum);
	CHECK("regions: no phi below 1e-6", smallest >= 1e-6, "smallest %g", smallest);
	CHECK("regions: a few nonzero phi per triangle, not all K", most >= 2 && most < rg->K, "at most %zu", most);
	CHECK_NEAR("regions: area shares sum to 1", omega, 1.0, 1e-12);
	CHECK("regions: adjacency", rg->nadj >= rg->K - 1 && rg->nadj < rg->K * (rg->K - 1) / 2, "%zu pairs", rg->nadj);
	CHECK("regions: width positive", rg->width > 0 && rg->width < TM_JOINT_LEN, "s = %g", rg->width);
	/* transfer onto itself is the identity */
	size_t ne = meshik_model_example_count(m), nw = rg->K * ne;
	double *W = malloc(nw * sizeof *W), *W2 = malloc(nw * sizeof *W2);
	for (size_t i = 0; i < nw; i++) W[i] = urand() - 0.5;
	int rc = mk_regions_transfer(rg, W, rg, W2, ne);
	CHECK("regions: transfer onto the same regions is the identity", rc == 0 && tm_max_dist(W, W2, nw / 3) < 1e-6,
	      "rc %d, off by %g", rc, tm_max_dist(W, W2, nw / 3));
	free(W); free(W2);
	mk_regions_free(rg);
}

/* The sweeps at a pose that is not optimal, on a work space set up by hand:
 * no fixed vertices, no handle terms. */
static void test_jacobian(meshik_model *m)
{
	uint32_t hv[3] = {0, 7, 20};
	mk_regions *rg = mk_regions_build(m, hv, 3, 4, NULL);
	if (!rg) { CHECK("jacobian: regions", 0, "NULL"); return; }
	const size_t ne = m->ne, nt = m->nt, nw = rg->K * ne;
	double *W = malloc(nw * sizeof *W), *Wp = malloc(nw * sizeof *W);
	for (size_t i = 0; i < nw; i++) W[i] = 0.3 + 0.8 * urand();
	double *f = malloc(9 * nt * sizeof *f);
	double *jac = malloc(9 * nt * nw * sizeof *jac);
	mk_regions_features(m, rg, W, f, jac);
	double scale, worst = tr_jacobian_fd_error(m, rg, W, jac, &scale);
	CHECK("jacobian: blended features vs central differences", worst <= 1e-7 * scale, "%g (scale %g)", worst, scale);

	/* the gradient sweep, against finite differences of its own energy */
	meshik_workspace *ws = meshik_workspace_create(1, NULL);
	if (mk_ws_reserve_nw(ws, m, nw) != 0) { CHECK("jacobian: work space", 0, "no memory"); return; }
	double *pos = malloc(3 * m->nv * sizeof *pos), *g = malloc(nw * sizeof *g), *g2 = malloc(nw * sizeof *g);
	for (size_t i = 0; i < 3 * m->nv; i++) pos[i] = m->ref[i] + 0.05 * (urand() - 0.5);
	memset(ws->fixed, 0, m->nv);
	memset(ws->bfix, 0, 3 * m->nv * sizeof(double));
	double E0 = mk_rsweep_residual(ws, m, rg, W, pos, g);
	double gworst = 0, gscale = 0;
	for (size_t c = 0; c < nw; c++) {
		memcpy(Wp, W, nw * sizeof *W);
		Wp[c] += 1e-5;
		double Ep = mk_rsweep_residual(ws, m, rg, Wp, pos, g2);
		Wp[c] -= 2e-5;
		double Em = mk_rsweep_residual(ws, m, rg, Wp, pos, g2);
		double fd = (Ep - Em) / (2e-5) / 2; /* g is the half gradient */
		gworst = fmax(gworst, fabs(fd - g[c]));
		gscale = fmax(gscale, fabs(g[c]));
	}
	CHECK("jacobian: gradient sweep vs differences of its energy", E0 > 0 && gworst <= 1e-6 * gscale,
	      "%g (scale %g, E %g)", gworst, gscale, E0);
	/* the cached second sweep at the same W (after the rhs sweep) agrees */
	mk_rsweep_rhs(ws, m, rg, W);
	double E1 = mk_rsweep_residual(ws, m, rg, W, pos, g2);
	CHECK("jacobian: the cached gradient sweep agrees", fabs(E1 - E0) <= 1e-12 * E0 && tm_max_dist(g, g2, nw / 3) <= 1e-12 * gscale,
	      "E %g vs %g", E1, E0);

	/* the full iteration's system with Z = 0: N = sum (P J)^T (P J), grad = -sum (P J)^T res */
	const size_t k = 3 * (nw + 1);
	double *Xbuf = calloc(k * m->nv, sizeof *Xbuf);
	const double **X = malloc(k * sizeof *X);
	for (size_t c = 0; c < k; c++) X[c] = Xbuf + c * m->nv;
	for (size_t v = 0; v < m->nv; v++)
		for (int r = 0; r < 3; r++) Xbuf[(size_t)r * m->nv + v] = pos[3 * v + r];
	double *N = malloc(nw * nw * sizeof *N), *gf = malloc(nw * sizeof *gf), *pos2 = malloc(3 * m->nv * sizeof *pos2);
	double Ef = mk_rsweep_full_reduce(ws, m, rg, W, X, pos2, N, gf);
	double nworst = 0, nscale = 0;
	for (size_t a = 0; a < nw; a++)
		for (size_t c = 0; c < nw; c++) {
			double s = 0;
			for (size_t j = 0; j < nt; j++) {
				const double *d = m->op[j].d;
				for (int r = 0; r < 3; r++) {
					const double *ya = jac + a * 9 * nt + 9 * j + 3 * r, *yc = jac + c * 9 * nt + 9 * j + 3 * r;
					double da = d[0] * ya[0] + d[1] * ya[1] + d[2] * ya[2], dc = d[0] * yc[0] + d[1] * yc[1] + d[2] * yc[2];
					for (int q = 0; q < 3; q++) s += (ya[q] - d[q] * da) * (yc[q] - d[q] * dc);
				}
			}
			nworst = fmax(nworst, fabs(s - N[a * nw + c]));
			nscale = fmax(nscale, fabs(s));
		}
	CHECK("jacobian: full iteration's N (Z = 0) = J^T P J", nworst <= 1e-10 * nscale, "%g (scale %g)", nworst, nscale);
	CHECK("jacobian: full iteration's gradient and energy = the sweep's",
	      tm_max_dist(gf, g, nw / 3) <= 1e-10 * gscale && fabs(Ef - E0) <= 1e-10 * E0, "E %g vs %g", Ef, E0);
	free(Xbuf); free(X); free(N); free(gf); free(pos2);
	free(pos); free(g); free(g2);
	meshik_workspace_destroy(ws);
	free(W); free(Wp); free(f); free(jac);
	mk_regions_free(rg);
}

/* regions 0 and 1 answer the same bits, over a cold solve and a drag. */
static void test_one_region(const tm_bar *b, meshik_model *m, const double *target)
{
	uint32_t hv[16];
	size_t nh = tm_joint_handles(b, hv);
	double hp[48];
	int same = 1;
	meshik_solver *s[2];
	for (int q = 0; q < 2; q++) {
		meshik_solver_options o;
		meshik_solver_options_default(&o);
		o.regions = q;
		s[q] = meshik_solver_create(m, &o, NULL);
	}
	double *x[2] = {malloc(3 * b->nv * sizeof(double)), malloc(3 * b->nv * sizeof(double))};
	double w[2][4];
	for (int frame = 0; frame < 6; frame++) {
		for (size_t h = 0; h < nh; h++)
			for (int r = 0; r < 3; r++) hp[3 * h + r] = target[3 * hv[h] + r] + (h == 0 ? 0.02 * frame : 0);
		for (int q = 0; q < 2; q++) {
			meshik_solver_set_handles(s[q], hv, hp, nh, NULL);
			meshik_solver_solve(s[q], x[q], w[q], NULL, NULL);
		}
		same &= memcmp(x[0], x[1], 3 * b->nv * sizeof(double)) == 0 && memcmp(w[0], w[1], m->ne * sizeof(double)) == 0;
	}
	CHECK("regions = 1 equals the paper bit for bit", same && meshik_solver_region_count(s[1]) == 0, "differs");
	for (int q = 0; q < 2; q++) { meshik_solver_destroy(s[q]); free(x[q]); }
}

static void test_two_joints(const tm_bar *b, meshik_model *m, const double *target)
{
	uint32_t hv[16];
	size_t nh = tm_joint_handles(b, hv);
	double hp[48];
	for (size_t h = 0; h < nh; h++) memcpy(hp + 3 * h, target + 3 * hv[h], 3 * sizeof(double));
	double edge = mean_edge(b), err[2] = {0, 0};
	double *x = malloc(3 * b->nv * sizeof(double));
	for (int q = 0; q < 2; q++) {
		meshik_solver_options o;
		meshik_solver_options_default(&o);
		o.regions = q ? 12 : 0;
		/* the target lies in the regions' space, so the smoothness term
		 * only pulls away from it (max error 0.0027 edge lengths at beta
		 * 0.01, 0.023 at 0.1, 0.12 at 1): a small beta shows the space */
		o.region_beta = 0.01;
		meshik_error e;
		meshik_solver *s = meshik_solver_create(m, &o, &e);
		meshik_solve_stats st;
		int rc = meshik_solver_set_handles(s, hv, hp, nh, &e);
		if (rc == MESHIK_OK) rc = meshik_solver_solve(s, x, NULL, &st, &e);
		err[q] = rc == MESHIK_OK ? tm_max_dist(x, target, b->nv) / edge : INFINITY;
		printf("# two joints, %s: max error %.4g edge lengths, %d iterations (%d full), energy %.3g\n",
		       q ? "12 regions" : "paper", err[q], st.iterations, st.full_iterations, st.energy);
		if (q) {
			const double *W = meshik_solver_region_weights(s);
			size_t K = meshik_solver_region_count(s);
			for (size_t k = 0; W && k < K; k++) printf("#   W_%zu = (%.3f, %.3f)\n", k, W[2 * k], W[2 * k + 1]);
		}
		meshik_solver_destroy(s);
	}
	CHECK("two joints: the paper's one weight vector cannot bend both", err[0] > 0.1, "error %g edge lengths", err[0]);
	CHECK("two joints: the regions bend both within 1 % of the edge length", err[1] <= 0.01, "error %g edge lengths",
	      err[1]);
	free(x);
}

/* Two threads answer what one does (to rounding: the sums split
 * differently), and soft handles solve with regions too. */
static void test_threads_soft(const tm_bar *b, meshik_model *m, const double *target)
{
	uint32_t hv[16];
	size_t nh = tm_joint_handles(b, hv);
	double hp[48];
	for (size_t h = 0; h < nh; h++) memcpy(hp + 3 * h, target + 3 * hv[h], 3 * sizeof(double));
	double *x[3];
	int rc[3];
	for (int q = 0; q < 3; q++) {
		meshik_solver_options o;
		meshik_solver_options_default(&o);
		o.regions = 12;
		o.region_beta = 0.01;
		o.threads = q == 1 ? 2 : 1;
		if (q == 2) o.soft_weight = 1e4;
		meshik_solver *s = meshik_solver_create(m, &o, NULL);
		x[q] = malloc(3 * b->nv * sizeof(double));
		rc[q] = meshik_solver_set_handles(s, hv, hp, nh, NULL);
		if (rc[q] == MESHIK_OK) rc[q] = meshik_solver_solve(s, x[q], NULL, NULL, NULL);
		meshik_solver_destroy(s);
	}
	double edge = mean_edge(b), d12 = tm_max_dist(x[0], x[1], b->nv), ds = tm_max_dist(x[2], target, b->nv);
	CHECK("regions: two threads answer what one does", rc[0] == 0 && rc[1] == 0 && d12 <= 1e-6 * edge,
	      "rc %d %d, off by %g edge lengths", rc[0], rc[1], d12 / edge);
	CHECK("regions: soft handles (weight 1e4) reach the target within 2 % of the edge length",
	      rc[2] == 0 && ds <= 0.02 * edge, "rc %d, %g edge lengths", rc[2], ds / edge);
	for (int q = 0; q < 3; q++) free(x[q]);
}

/* A new handle set: the regions move with it and W is carried over by
 * least squares; the pose still reaches the target (it lies in the
 * space), as a cold solve with that set does. */
static void test_handle_change(const tm_bar *b, meshik_model *m, const double *target)
{
	uint32_t hv[16];
	size_t nh = tm_joint_handles(b, hv);
	double hp[48], edge = mean_edge(b);
	for (size_t h = 0; h < nh; h++) memcpy(hp + 3 * h, target + 3 * hv[h], 3 * sizeof(double));
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.regions = 12;
	o.region_beta = 0.01;
	meshik_solver *warm = meshik_solver_create(m, &o, NULL), *cold = meshik_solver_create(m, &o, NULL);
	double *x = malloc(3 * b->nv * sizeof(double)), *xc = malloc(3 * b->nv * sizeof(double));
	int rc = meshik_solver_set_handles(warm, hv, hp, nh, NULL);
	if (rc == MESHIK_OK) rc = meshik_solver_solve(warm, x, NULL, NULL, NULL);
	const uint32_t before = meshik_solver_region_centres(warm) ? meshik_solver_region_centres(warm)[nh - 1] : 0;
	/* drop the last middle-ring handle */
	if (rc == MESHIK_OK) rc = meshik_solver_set_handles(warm, hv, hp, nh - 1, NULL);
	meshik_solve_stats st;
	if (rc == MESHIK_OK) rc = meshik_solver_solve(warm, x, NULL, &st, NULL);
	int rcc = meshik_solver_set_handles(cold, hv, hp, nh - 1, NULL);
	if (rcc == MESHIK_OK) rcc = meshik_solver_solve(cold, xc, NULL, NULL, NULL);
	const uint32_t *c = meshik_solver_region_centres(warm);
	int moved = c && c[nh - 1] != before; /* that centre is a farthest point now */
	double e = tm_max_dist(x, target, b->nv) / edge, ec = tm_max_dist(xc, target, b->nv) / edge;
	CHECK("regions: a new handle set moves the regions and carries W over", rc == 0 && rcc == 0 && moved &&
	      meshik_solver_region_count(warm) == 12 && e <= 0.01 && ec <= 0.01,
	      "rc %d %d, moved %d, errors %g (carried) %g (cold) edge lengths", rc, rcc, moved, e, ec);
	meshik_solver_destroy(warm);
	meshik_solver_destroy(cold);
	free(x); free(xc);
}

/* The weights cache keyed by the regions (regsweep.c): a drag on a work
 * space of its own starts each frame from the last frame's sweep; the
 * same drag on a work space shared with another region session (another
 * handle set) and a paper session, solved in turn, never does. Both
 * answer the same bits, frame for frame. */
static void test_shared_workspace(const tm_bar *b, meshik_model *m, const double *target)
{
	uint32_t hv[16], hv2[16];
	size_t nh = tm_joint_handles(b, hv);
	for (size_t h = 0; h < nh; h++) hv2[h] = (hv[h] + 3) % (uint32_t)b->nv; /* the same count, other vertices */
	double hp[48], hp2[48];
	meshik_solver *s[4];
	for (int q = 0; q < 4; q++) {
		meshik_solver_options o;
		meshik_solver_options_default(&o);
		o.regions = q == 3 ? 0 : 12;
		o.region_beta = 0.05;
		s[q] = meshik_solver_create(m, &o, NULL);
	}
	meshik_workspace *own = meshik_workspace_create(1, NULL), *shared = meshik_workspace_create(1, NULL);
	double *x[2] = {malloc(3 * b->nv * sizeof(double)), malloc(3 * b->nv * sizeof(double))};
	int same = 1, rc = 0;
	for (int frame = 0; frame < 8; frame++) {
		for (size_t h = 0; h < nh; h++)
			for (int r = 0; r < 3; r++) {
				hp[3 * h + r] = target[3 * hv[h] + r] + (h == 0 ? 0.03 * frame : 0);
				hp2[3 * h + r] = target[3 * hv2[h] + r] - (h == 1 ? 0.03 * frame : 0);
			}
		rc |= meshik_solver_set_handles(s[0], hv, hp, nh, NULL);
		rc |= meshik_solver_solve_with(s[0], own, x[0], NULL, NULL, NULL);
		rc |= meshik_solver_set_handles(s[1], hv, hp, nh, NULL);
		rc |= meshik_solver_solve_with(s[1], shared, x[1], NULL, NULL, NULL);
		for (int q = 2; q < 4; q++) {
			rc |= meshik_solver_set_handles(s[q], q == 2 ? hv2 : hv, q == 2 ? hp2 : hp, nh, NULL);
			rc |= meshik_solver_solve_with(s[q], shared, NULL, NULL, NULL, NULL);
		}
		same &= memcmp(x[0], x[1], 3 * b->nv * sizeof(double)) == 0;
	}
	CHECK("regions: a work space shared with other sessions answers the bits of one of its own", rc == 0 && same,
	      "rc %d, same %d", rc, same);
	for (int q = 0; q < 4; q++) meshik_solver_destroy(s[q]);
	meshik_workspace_destroy(own);
	meshik_workspace_destroy(shared);
	free(x[0]); free(x[1]);
}

/* A session resumed from its journal (meshik_solver_set_region_warm_start
 * with the live session's pose, W and regularisation unit) answers the
 * next edit as the live session does: the same regions, the same mean
 * weights bit for bit, and, solved to tight tolerances, the same pose.
 * Hostile calls change nothing. */
static void test_region_warm_start(const tm_bar *b, meshik_model *m, const double *target)
{
	uint32_t hv[16];
	size_t nh = tm_joint_handles(b, hv);
	const size_t nv = b->nv, ne = 2;
	double hp[48], edge = mean_edge(b);
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.regions = 12;
	o.region_beta = 0.05;
	o.energy_tolerance = 1e-12;
	o.position_tolerance = 1e-9;
	o.max_iterations = 200;
	o.region_drag_lag = 0; /* converged frames: a lagging one's answer depends on the drag's path */
	meshik_solver *live = meshik_solver_create(m, &o, NULL), *back = meshik_solver_create(m, &o, NULL);
	meshik_solver *unit0 = meshik_solver_create(m, &o, NULL);
	double *x = malloc(3 * nv * sizeof(double)), *xb = malloc(3 * nv * sizeof(double));
	double *x0 = malloc(3 * nv * sizeof(double));
	int rc = 0;
	for (int frame = 0; frame < 4; frame++) {
		for (size_t h = 0; h < nh; h++)
			for (int r = 0; r < 3; r++) hp[3 * h + r] = target[3 * hv[h] + r] + (h == 0 && r == 1 ? 0.05 * frame : 0);
		rc |= meshik_solver_set_handles(live, hv, hp, nh, NULL);
		rc |= meshik_solver_solve(live, x, NULL, NULL, NULL);
	}
	size_t K = meshik_solver_region_count(live);
	double scale = meshik_solver_region_scale(live);
	const double *W = meshik_solver_region_weights(live);
	/* the journal's copy: the handles, then the pose, W and the unit */
	rc |= meshik_solver_set_handles(back, hv, hp, nh, NULL);
	rc |= meshik_solver_set_region_warm_start(back, meshik_solver_positions(live), W, K, scale, NULL);
	rc |= meshik_solver_set_handles(unit0, hv, hp, nh, NULL);
	rc |= meshik_solver_set_region_warm_start(unit0, meshik_solver_positions(live), W, K, 0, NULL);
	int same_mean = meshik_solver_region_count(back) == K &&
	                memcmp(meshik_solver_weights(back), meshik_solver_weights(live), ne * sizeof(double)) == 0 &&
	                memcmp(meshik_solver_region_weights(back), W, K * ne * sizeof(double)) == 0 &&
	                meshik_solver_region_scale(back) == scale && scale > 0;
	/* hostile calls: nothing changes */
	meshik_error err;
	double bad[3 * 16 * 12];
	memcpy(bad, W, K * ne * sizeof(double));
	bad[3] = NAN;
	meshik_solver_options po;
	meshik_solver_options_default(&po);
	meshik_solver *paper = meshik_solver_create(m, &po, NULL), *fresh = meshik_solver_create(m, &o, NULL);
	meshik_solver_set_handles(paper, hv, hp, nh, NULL);
	int refused = meshik_solver_set_region_warm_start(back, x, W, K + 1, scale, &err) == MESHIK_EINVAL &&
	              meshik_solver_set_region_warm_start(back, x, bad, K, scale, &err) == MESHIK_EINVAL &&
	              meshik_solver_set_region_warm_start(back, x, W, K, -1, &err) == MESHIK_EINVAL &&
	              meshik_solver_set_region_warm_start(back, x, NULL, K, scale, &err) == MESHIK_EINVAL &&
	              meshik_solver_set_region_warm_start(paper, x, W, K, scale, &err) == MESHIK_EINVAL &&
	              meshik_solver_set_region_warm_start(fresh, x, W, K, scale, &err) == MESHIK_EINVAL &&
	              memcmp(meshik_solver_region_weights(back), W, K * ne * sizeof(double)) == 0;
	/* the next edit */
	for (size_t h = 0; h < nh; h++) hp[3 * h + 1] += h == 1 ? -0.1 : 0;
	rc |= meshik_solver_set_handles(live, hv, hp, nh, NULL);
	rc |= meshik_solver_solve(live, x, NULL, NULL, NULL);
	rc |= meshik_solver_set_handles(back, hv, hp, nh, NULL);
	rc |= meshik_solver_solve(back, xb, NULL, NULL, NULL);
	rc |= meshik_solver_set_handles(unit0, hv, hp, nh, NULL);
	rc |= meshik_solver_solve(unit0, x0, NULL, NULL, NULL);
	double d = tm_max_dist(x, xb, nv) / edge, d0 = tm_max_dist(x, x0, nv) / edge;
	printf("# resumed session vs the live one: %.3g edge lengths (with the unit formed again: %.3g)\n", d, d0);
	CHECK("regions: a region warm start restores the regions, W, its mean and the unit bit for bit",
	      rc == 0 && same_mean, "rc %d, same %d (K %zu, scale %g)", rc, same_mean, K, scale);
	CHECK("regions: hostile region warm starts are refused (EINVAL) and change nothing", refused, "accepted");
	CHECK("regions: a session resumed from (pose, W, unit) answers the next edit as the live one, within 1e-6 edges",
	      rc == 0 && d <= 1e-6, "off by %g edge lengths (without the unit: %g)", d, d0);
	meshik_solver_destroy(live); meshik_solver_destroy(back); meshik_solver_destroy(unit0);
	meshik_solver_destroy(paper); meshik_solver_destroy(fresh);
	free(x); free(xb); free(x0);
}

/* The solved message with region weights (mmsg.c). */
static void test_message(void)
{
	mmsg_buf b = {0};
	double w[2] = {0.25, 0.75}, rw[4] = {0.5, 0.5, 0, 1};
	mmsg_solved m;
	memset(&m, 0, sizeof m);
	m.weights = w;
	m.weight_count = 2;
	int rc = mmsg_build_solved_regions(&b, &m, rw, 2);
	CHECK("solved message carries region_weights after weights",
	      rc == 0 && b.data && strstr(b.data, "\"weights\":[0.25,0.75],\"region_weights\":[[0.5,0.5],[0,1]],\"solve_ms\""),
	      "%s", b.data ? b.data : "(null)");
	rc = mmsg_build_solved(&b, &m);
	CHECK("solved message without regions has no region_weights", rc == 0 && !strstr(b.data, "region_weights"), "%s",
	      b.data);
	CHECK("region_weights without the array is refused", mmsg_build_solved_regions(&b, &m, NULL, 2) == -1, "accepted");
	mmsg_buf_free(&b);
}

static void test_hostile(meshik_model *m, meshik_model *lin_m)
{
	(void)lin_m;
	int bad[] = {-1, 257, 1 << 30};
	int refused = 1;
	for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
		meshik_solver_options o;
		meshik_solver_options_default(&o);
		o.regions = bad[i];
		meshik_error e;
		meshik_solver *s = meshik_solver_create(m, &o, &e);
		refused &= s == NULL && e.code == MESHIK_EINVAL;
		meshik_solver_destroy(s);
	}
	double badf[] = {-1, NAN, INFINITY};
	for (size_t i = 0; i < 3; i++)
		for (int which = 0; which < 2; which++) {
			meshik_solver_options o;
			meshik_solver_options_default(&o);
			o.regions = 12;
			if (which) o.region_alpha = badf[i]; else o.region_beta = badf[i];
			meshik_error e;
			meshik_solver *s = meshik_solver_create(m, &o, &e);
			refused &= s == NULL && e.code == MESHIK_EINVAL;
			meshik_solver_destroy(s);
		}
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.regions = 12;
	o.mode = MESHIK_LINEAR;
	meshik_error e;
	meshik_solver *s = meshik_solver_create(m, &o, &e);
	refused &= s == NULL && e.code == MESHIK_EINVAL;
	meshik_solver_destroy(s);
	CHECK("hostile region options are refused (EINVAL)", refused, "accepted");
	/* 256 regions on a mesh with fewer vertices: capped, solved */
	meshik_solver_options_default(&o);
	o.regions = 256;
	s = meshik_solver_create(m, &o, &e);
	uint32_t hv[2] = {0, (uint32_t)(meshik_model_vertex_count(m) - 1)};
	double hp[6];
	memcpy(hp, meshik_model_reference(m), 3 * sizeof(double));
	memcpy(hp + 3, meshik_model_reference(m) + 3 * hv[1], 3 * sizeof(double));
	hp[3] += 0.1;
	int rc = meshik_solver_set_handles(s, hv, hp, 2, &e);
	if (rc == MESHIK_OK) rc = meshik_solver_solve(s, NULL, NULL, NULL, &e);
	size_t K = meshik_solver_region_count(s);
	CHECK("256 regions on a small mesh: capped and solved", rc == MESHIK_OK && K >= 2 && K <= 256, "rc %d K %zu", rc, K);
	meshik_solver_destroy(s);
	/* every vertex a handle: the regions stay at 256 / examples unknowns */
	size_t nv = meshik_model_vertex_count(m), ne = meshik_model_example_count(m);
	uint32_t *all = malloc(nv * sizeof *all);
	for (size_t v = 0; v < nv; v++) all[v] = (uint32_t)v;
	meshik_solver_options_default(&o);
	o.regions = 2;
	s = meshik_solver_create(m, &o, &e);
	rc = meshik_solver_set_handles(s, all, meshik_model_reference(m), nv, &e);
	if (rc == MESHIK_OK) rc = meshik_solver_solve(s, NULL, NULL, NULL, &e);
	K = meshik_solver_region_count(s);
	CHECK("every vertex a handle: K x examples capped at 256", rc == MESHIK_OK && K * ne <= 256 && K >= 2,
	      "rc %d (%s) K %zu", rc, e.message, K);
	meshik_solver_destroy(s);
	free(all);
}

int main(void)
{
	tm_bar b = tm_joint_bar(30, 8);
	double *ex[2] = {tm_joint_pose(&b, 1.0, 0), tm_joint_pose(&b, 0, 1.0)};
	double *target = tm_joint_pose(&b, 1.0, 1.0);
	meshik_model *m = tm_bar_model(&b, ex, 2);
	if (!m) return 1;
	test_build(&b, m);
	test_jacobian(m);
	test_one_region(&b, m, target);
	test_two_joints(&b, m, target);
	test_threads_soft(&b, m, target);
	test_handle_change(&b, m, target);
	test_shared_workspace(&b, m, target);
	test_region_warm_start(&b, m, target);
	test_message();
	test_hostile(m, NULL);
	meshik_model_release(m);
	free(ex[0]); free(ex[1]); free(target); free(b.tri); free(b.ref);
	return CHECK_DONE();
}
