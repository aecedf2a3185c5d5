/*
 * test_region_rest.c - the rest pose in every region (regions.h: rest,
 * tied; meshik_solver_options.region_rest), on jointed bars the test
 * generates.
 *
 *   - with the rest, W = 0 blends the reference: every triangle's feature
 *     is the identity (to rounding), where the plain space gives 0;
 *   - the rest's feature and its Jacobian (the plain ones plus c I in the
 *     stretch, c = 1 - sum tied_i w_i) against central differences;
 *   - an example that is the reference itself is not tied (its weight
 *     already is the rest's: tied, it would move nothing), the bent ones
 *     are;
 *   - region_rest 0 and 1 both solve, differently, and a value other than
 *     0 or 1 is refused (MESHIK_EINVAL).
 */
#include "meshik.h"
#include "regions.h"
#include "check.h"
#include "testregions.h"

#include <stdint.h>
#include <string.h>

enum { SEG = 20, RING = 8 };
#define LEN 6.0
#define RAD 0.3

static uint64_t rng = 0x9E3779B97F4A7C15ull;
static double urand(void)
{
	rng ^= rng << 13; rng ^= rng >> 7; rng ^= rng << 17;
	return (double)(rng >> 11) / 9007199254740992.0;
}

/* The reference bar, and ne examples: example 0 the reference itself when
 * with_rest, the others bent at two joints by growing angles. */
static meshik_model *bar_model(size_t ne, int with_rest, double **ref_out, uint32_t **tri_out)
{
	size_t nv = meshik_bar_vertex_count(SEG, RING), nt = meshik_bar_triangle_count(SEG, RING);
	double *ref = malloc(3 * nv * sizeof *ref);
	uint32_t *tri = malloc(3 * nt * sizeof *tri);
	meshik_bar_generate(SEG, RING, LEN, RAD, 0, ref, tri);
	double *ex[8];
	const double at[2] = {1.5, 4.5};
	for (size_t i = 0; i < ne; i++) {
		ex[i] = malloc(3 * nv * sizeof(double));
		double ang[2] = {0.4 * (double)(i + 1), -0.3 * (double)(i % 2 + 1)};
		if (with_rest && i == 0) memcpy(ex[i], ref, 3 * nv * sizeof(double));
		else meshik_jointed_bar_generate(SEG, RING, LEN, RAD, 2, at, ang, 0.8, ex[i], tri);
	}
	meshik_model_desc d = {nv, nt, ne, ref, tri, (const double *const *)ex};
	meshik_model *m = meshik_model_create(&d, NULL);
	for (size_t i = 0; i < ne; i++) free(ex[i]);
	*ref_out = ref;
	*tri_out = tri;
	return m;
}

static void test_features(void)
{
	double *ref;
	uint32_t *tri;
	meshik_model *m = bar_model(3, 1, &ref, &tri);
	uint32_t hv[3] = {0, 50, 150};
	mk_regions *rg = m ? mk_regions_build(m, hv, 3, 4, NULL) : NULL;
	if (!rg) { CHECK("rest: model and regions", 0, "NULL"); return; }
	const size_t ne = m->ne, nt = m->nt, nw = rg->K * ne;
	CHECK("rest: on after mk_regions_build (the library's default)", rg->rest == 1 && MK_REGION_REST == 1,
	      "rest %d", rg->rest);
	CHECK("rest: the reference as an example is not tied, the bent ones are",
	      rg->tied[0] == 0 && rg->tied[1] == 1 && rg->tied[2] == 1, "tied %g %g %g", rg->tied[0], rg->tied[1],
	      rg->tied[2]);

	double *W = calloc(nw, sizeof *W);
	double *f = malloc(9 * nt * sizeof *f), *fp = malloc(9 * nt * sizeof *f);
	double *jac = malloc(9 * nt * nw * sizeof *jac);
	mk_regions_features(m, rg, W, f, NULL);
	double off = 0;
	for (size_t j = 0; j < nt; j++)
		for (int q = 0; q < 9; q++) off = fmax(off, fabs(f[9 * j + q] - (q % 4 == 0 ? 1.0 : 0.0)));
	rg->rest = 0;
	mk_regions_features(m, rg, W, fp, NULL);
	double plain = 0;
	for (size_t q = 0; q < 9 * nt; q++) plain = fmax(plain, fabs(fp[q]));
	rg->rest = 1;
	CHECK("rest: W = 0 blends the reference (identity features; the plain space gives 0)",
	      off <= 1e-12 && plain == 0, "off by %g, plain %g", off, plain);

	for (size_t i = 0; i < nw; i++) W[i] = 0.2 + 0.6 * urand();
	mk_regions_features(m, rg, W, f, jac);
	double scale, worst = tr_jacobian_fd_error(m, rg, W, jac, &scale);
	CHECK("rest: the blended features' Jacobian vs central differences", worst <= 1e-7 * scale && scale > 0,
	      "%g (scale %g)", worst, scale);
	free(W); free(f); free(fp); free(jac);
	mk_regions_free(rg);
	meshik_model_release(m);
	free(ref); free(tri);
}

/* The option end to end: both values solve, to different poses; others are refused. */
static void test_option(void)
{
	double *ref;
	uint32_t *tri;
	meshik_model *m = bar_model(3, 0, &ref, &tri);
	if (!m) { CHECK("option: model", 0, "NULL"); return; }
	const size_t nv = m->nv;
	uint32_t hv[4] = {0, 1, (uint32_t)(nv - 1), (uint32_t)(nv - 2)};
	double hp[12];
	for (int k = 0; k < 4; k++) {
		memcpy(hp + 3 * k, ref + 3 * hv[k], 3 * sizeof(double));
		if (k >= 2) hp[3 * k + 1] += 1.0;
	}
	double *x[2];
	int rc[2];
	for (int r = 0; r < 2; r++) {
		meshik_solver_options o;
		meshik_solver_options_default(&o);
		o.regions = 12;
		o.region_rest = r;
		meshik_solver *s = meshik_solver_create(m, &o, NULL);
		x[r] = malloc(3 * nv * sizeof(double));
		rc[r] = !s || meshik_solver_set_handles(s, hv, hp, 4, NULL) || meshik_solver_solve(s, x[r], NULL, NULL, NULL);
		meshik_solver_destroy(s);
	}
	double d = 0;
	for (size_t i = 0; i < 3 * nv; i++) d = fmax(d, fabs(x[0][i] - x[1][i]));
	CHECK("option: region_rest 0 and 1 both solve, to different poses", rc[0] == 0 && rc[1] == 0 && d > 1e-6,
	      "rc %d %d, poses %g apart", rc[0], rc[1], d);
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.regions = 12;
	o.region_rest = 2;
	meshik_error err;
	meshik_solver *bad = meshik_solver_create(m, &o, &err);
	CHECK("option: region_rest 2 is refused (EINVAL)", !bad && err.code == MESHIK_EINVAL, "%s", bad ? "created" : err.message);
	meshik_solver_destroy(bad);
	free(x[0]); free(x[1]);
	meshik_model_release(m);
	free(ref); free(tri);
}

int main(void)
{
	test_features();
	test_option();
	return CHECK_DONE();
}
