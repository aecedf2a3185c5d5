/*
 * test_collapsed.c - triangles collapsed to zero area in an example
 * (issue 13): accepted, counted, with finite features whose rotation is that
 * of the surface around them, and a pose the solver reproduces.
 *
 * The model: a generated bar (20 segments x 8, length 10), examples straight
 * and bent by 90 degrees, with small triangles (ring 11 squeezed onto ring
 * 10, vertex 3 of every ring onto vertex 2) where quantization would
 * collapse them. The bent example is then spoiled three ways, by moves of
 * the size of those small edges: two ring neighbours made one point (what
 * Draco's 11-bit quantization does to the lion), a vertex moved onto the
 * line through two others (collinear), and a whole triangle made one point.
 * A fourth vertex at zero offset would leave T rank 1 for two coincident
 * vertices, and the polar decomposition would pick the rotation about the
 * remaining axis at will; the check that the rotation takes the reference
 * normal to the surface normal catches that.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "meshik.h"

#define SEG 20
#define RING 8
#define PI 3.14159265358979323846

/* Zero area up to rounding: |e1 x e2| below 1e-12 of the longer edge's
 * square (a midpoint is on its line only to rounding). */
static int zero_area(const double *p, const uint32_t *t)
{
	const double *a = p + 3 * t[0], *b = p + 3 * t[1], *c = p + 3 * t[2];
	double e1[3], e2[3];
	for (int d = 0; d < 3; d++) {
		e1[d] = b[d] - a[d];
		e2[d] = c[d] - a[d];
	}
	double n[3] = {e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]};
	double l = fmax(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2], e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2]);
	return !(sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) > 1e-12 * l);
}

/* The unit normal of triangle t in pose p (zero for a collapsed one). */
static void normal(const double *p, const uint32_t *t, double n[3])
{
	const double *a = p + 3 * t[0], *b = p + 3 * t[1], *c = p + 3 * t[2];
	double e1[3], e2[3];
	for (int d = 0; d < 3; d++) {
		e1[d] = b[d] - a[d];
		e2[d] = c[d] - a[d];
	}
	n[0] = e1[1] * e2[2] - e1[2] * e2[1];
	n[1] = e1[2] * e2[0] - e1[0] * e2[2];
	n[2] = e1[0] * e2[1] - e1[1] * e2[0];
	double l = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
	for (int d = 0; d < 3 && l > 0; d++) n[d] /= l;
}

/* The surface normal around collapsed triangle t: the sum of the
 * (area-weighted) normals of the triangles at its vertices, made
 * perpendicular to t's longest edge unless t is one point; unit. */
static void surface_normal(const double *p, const uint32_t *tri, size_t nt, const uint32_t *t, double out[3])
{
	double s[3] = {0, 0, 0};
	for (int k = 0; k < 3; k++)
		for (size_t j = 0; j < nt; j++)
			for (int q = 0; q < 3; q++)
				if (tri[3 * j + q] == t[k]) {
					const uint32_t *u = tri + 3 * j;
					const double *a = p + 3 * u[0], *b = p + 3 * u[1], *c = p + 3 * u[2];
					s[0] += (b[1] - a[1]) * (c[2] - a[2]) - (b[2] - a[2]) * (c[1] - a[1]);
					s[1] += (b[2] - a[2]) * (c[0] - a[0]) - (b[0] - a[0]) * (c[2] - a[2]);
					s[2] += (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
				}
	double line[3] = {0, 0, 0}, best = 0;
	for (int k = 0; k < 3; k++) {
		const double *a = p + 3 * t[k], *b = p + 3 * t[(k + 1) % 3];
		double e[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]}, l = sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
		if (l > best) { best = l; for (int d = 0; d < 3; d++) line[d] = e[d] / l; }
	}
	double dot = s[0] * line[0] + s[1] * line[1] + s[2] * line[2];
	for (int d = 0; d < 3; d++) s[d] -= dot * line[d];
	double l = sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2]);
	for (int d = 0; d < 3; d++) out[d] = s[d] / l;
}

static int all_finite(const double *x, size_t n)
{
	for (size_t i = 0; i < n; i++)
		if (!isfinite(x[i])) return 0;
	return 1;
}

static void check_case(const char *name, const double *ref, const double *bent, const double *spoiled,
                       const uint32_t *tri, size_t nv, size_t nt)
{
	char n[160];
	meshik_error err;
	size_t expect = 0, first_expect = SIZE_MAX;
	for (size_t j = 0; j < nt; j++)
		if (zero_area(spoiled, tri + 3 * j)) {
			if (!expect) first_expect = j;
			expect++;
		}
	const double *exc[2] = {ref, bent}, *exs[2] = {ref, spoiled};
	meshik_model_desc dc = {nv, nt, 2, ref, tri, exc}, ds = {nv, nt, 2, ref, tri, exs};
	meshik_model *clean = meshik_model_create(&dc, &err);
	meshik_model *m = meshik_model_create(&ds, &err);
	snprintf(n, sizeof n, "%s: the model is created", name);
	CHECK(n, clean && m && expect > 0, "%s (%zu collapsed triangles made)", m ? "" : err.message, expect);
	if (!clean || !m) {
		meshik_model_release(clean);
		meshik_model_release(m);
		return;
	}
	size_t first, got = meshik_model_collapsed_count(m, 1, &first), f0;
	snprintf(n, sizeof n, "%s: collapsed triangles counted", name);
	CHECK(n, got == expect && first == first_expect && meshik_model_collapsed_count(m, 0, &f0) == 0 && f0 == SIZE_MAX &&
	      meshik_model_collapsed_count(m, 2, NULL) == 0,
	      "counted %zu (first %zu), made %zu (first %zu)", got, first, expect, first_expect);

	/* features finite in both spaces, at the examples and between them */
	double *f = malloc(9 * nt * sizeof(double)), *jac = malloc(18 * nt * sizeof(double));
	int finite = 1;
	const double ws[4][2] = {{1, 0}, {0, 1}, {0.5, 0.5}, {-0.3, 1.4}};
	for (int k = 0; k < 4; k++)
		for (int mode = 0; mode < 2; mode++) {
			finite &= meshik_model_features(m, (meshik_mode)mode, ws[k], f, jac, NULL) == MESHIK_OK;
			finite &= all_finite(f, 9 * nt) && all_finite(jac, 18 * nt);
		}
	snprintf(n, sizeof n, "%s: features and Jacobians are finite", name);
	CHECK(n, finite, "a NaN or Inf in the features");

	/* The contract of the fourth vertex: the rotation of a collapsed
	 * triangle's feature takes the reference normal to the example's surface
	 * normal around it (the area-weighted normals at its three vertices,
	 * made perpendicular to the line it collapsed onto). */
	double *fs = malloc(9 * nt * sizeof(double));
	meshik_model_features(m, MESHIK_NONLINEAR, ws[1], fs, NULL, NULL);
	double worst = 0;
	size_t worst_j = 0;
	for (size_t j = 0; j < nt; j++) {
		if (!zero_area(spoiled, tri + 3 * j)) continue;
		double R[9], S[9], nref[3], nr[3], around[3];
		meshik_polar(fs + 9 * j, R, S);
		normal(ref, tri + 3 * j, nref);
		surface_normal(spoiled, tri, nt, tri + 3 * j, around);
		for (int d = 0; d < 3; d++) nr[d] = R[3 * d] * nref[0] + R[3 * d + 1] * nref[1] + R[3 * d + 2] * nref[2];
		double c = nr[0] * around[0] + nr[1] * around[1] + nr[2] * around[2];
		double x[3] = {nr[1] * around[2] - nr[2] * around[1], nr[2] * around[0] - nr[0] * around[2],
		               nr[0] * around[1] - nr[1] * around[0]};
		double a = atan2(sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]), c); /* accurate near 0 */
		if (!(a <= worst)) { worst = a; worst_j = j; }
	}
	free(fs);
	snprintf(n, sizeof n, "%s: a collapsed triangle turns the reference normal to the surface's", name);
	CHECK(n, worst <= 1e-9, "triangle %zu: %.3g radians off", worst_j, worst);

	/* handles on every third vertex at the spoiled pose: w = (0, 1) has zero
	 * residual, and the solve finds that pose */
	meshik_solver *s = meshik_solver_create(m, NULL, &err); /* defaults: nonlinear, hard handles */
	size_t nh = 0;
	uint32_t *hv = malloc(nv * sizeof(uint32_t));
	double *hp = malloc(3 * nv * sizeof(double)), *x = malloc(3 * nv * sizeof(double));
	for (size_t v = 0; v < nv; v += 3, nh++) {
		hv[nh] = (uint32_t)v;
		memcpy(hp + 3 * nh, spoiled + 3 * v, 3 * sizeof(double));
	}
	int rc = s ? meshik_solver_set_handles(s, hv, hp, nh, &err) : -1;
	rc = rc ? rc : meshik_solver_solve(s, x, NULL, NULL, &err);
	double d = 0;
	for (size_t k = 0; !rc && k < 3 * nv; k++) d = fmax(d, fabs(x[k] - spoiled[k]));
	snprintf(n, sizeof n, "%s: the solver reproduces the collapsed pose", name);
	/* the solver stops at ~1e-4 of the length's relative change per
	 * iteration; 1e-3 of the bar's length is ten times that */
	CHECK(n, rc == 0 && all_finite(x, 3 * nv) && d <= 1e-3 * 10, "rc %d (%s), max |x - example| %.3g", rc,
	      rc ? err.message : "", d);
	meshik_solver_destroy(s);
	free(hv);
	free(hp);
	free(x);
	free(f);
	free(jac);
	meshik_model_release(clean);
	meshik_model_release(m);
}

/* Small triangles where quantization would collapse them: ring 11 moved to
 * 3% of its distance from ring 10, and in every ring vertex 3 to 2% of its
 * distance from vertex 2. */
static void squeeze(double *p)
{
	for (size_t i = 0; i < RING; i++)
		for (int d = 0; d < 3; d++)
			p[3 * (11 * RING + i) + d] = p[3 * (10 * RING + i) + d] +
			                             0.03 * (p[3 * (11 * RING + i) + d] - p[3 * (10 * RING + i) + d]);
	for (size_t k = 0; k <= SEG; k++)
		for (int d = 0; d < 3; d++)
			p[3 * (k * RING + 3) + d] = p[3 * (k * RING + 2) + d] +
			                            0.02 * (p[3 * (k * RING + 3) + d] - p[3 * (k * RING + 2) + d]);
}

int main(void)
{
	size_t nv = meshik_bar_vertex_count(SEG, RING), nt = meshik_bar_triangle_count(SEG, RING);
	double *ref = malloc(3 * nv * sizeof(double)), *bent = malloc(3 * nv * sizeof(double));
	double *sp = malloc(3 * nv * sizeof(double));
	uint32_t *tri = malloc(3 * nt * sizeof(uint32_t));
	meshik_bar_generate(SEG, RING, 10, 1, 0, ref, tri);
	meshik_bar_generate(SEG, RING, 10, 1, PI / 2, bent, NULL);
	const size_t a = 10 * RING + 2, b = a + 1, a2 = a + RING, b2 = b + RING; /* ring 10 and 11 */

	squeeze(ref);
	squeeze(bent);
	/* quantization-sized moves (the squeezed edges are 0.015 long) */
	memcpy(sp, bent, 3 * nv * sizeof(double));
	memcpy(sp + 3 * b, sp + 3 * a, 3 * sizeof(double)); /* two ring neighbours at one point */
	check_case("coincident", ref, bent, sp, tri, nv, nt);

	memcpy(sp, bent, 3 * nv * sizeof(double));
	double u[3], l = 0, dot = 0;
	for (int d = 0; d < 3; d++) { u[d] = sp[3 * a + d] - sp[3 * a2 + d]; l += u[d] * u[d]; }
	for (int d = 0; d < 3; d++) { u[d] /= sqrt(l); dot += (sp[3 * b2 + d] - sp[3 * a2 + d]) * u[d]; }
	for (int d = 0; d < 3; d++) sp[3 * b2 + d] = sp[3 * a2 + d] + dot * u[d]; /* onto the line a2..a */
	check_case("collinear", ref, bent, sp, tri, nv, nt);

	memcpy(sp, bent, 3 * nv * sizeof(double));
	memcpy(sp + 3 * a2, sp + 3 * a, 3 * sizeof(double));
	memcpy(sp + 3 * b2, sp + 3 * a, 3 * sizeof(double)); /* a whole triangle at one point */
	check_case("point", ref, bent, sp, tri, nv, nt);

	/* the reference is where a collapse cannot work: still refused */
	memcpy(sp, ref, 3 * nv * sizeof(double));
	memcpy(sp + 3 * b, sp + 3 * a, 3 * sizeof(double));
	const double *ex[1] = {bent};
	meshik_model_desc dr = {nv, nt, 1, sp, tri, ex};
	meshik_error err;
	meshik_model *mr = meshik_model_create(&dr, &err);
	CHECK("a triangle collapsed in the reference is refused", !mr && err.code == MESHIK_EMESH &&
	      strstr(err.message, "degenerate"), "%s", mr ? "accepted" : err.message);
	meshik_model_release(mr);
	free(ref);
	free(bent);
	free(sp);
	free(tri);
	return CHECK_DONE();
}
