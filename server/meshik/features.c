/*
 * features.c - deformation gradients and the sparse operator G.
 *
 * Following Sumner and Popovic, each triangle (p0, p1, p2) gets a fourth
 * vertex p3 = p0 + n / sqrt(|n|), n = (p1 - p0) x (p2 - p0): along the
 * normal, at a distance that scales like the edges, so the tetrahedron is
 * well shaped whatever the triangle's size. With E = [p1-p0, p2-p0, p3-p0]
 * the gradient that maps the reference tetrahedron to a posed one is
 * T = E' E^{-1}. Row r of T is linear in coordinate r of the four posed
 * vertices with coefficients from E^{-1} alone, so one operator serves x,
 * y and z.
 *
 * The fourth vertex of a posed tetrahedron is not an unknown: it appears in
 * its own triangle's rows only, so it is eliminated exactly, triangle by
 * triangle (static condensation). With d = row 3 of E^{-1}, minimising
 * |B e + d u - f|^2 over the fourth vertex's offset u leaves |P (B e - f)|^2
 * with P = I - d d^T / |d|^2; Gh = P B is stored per triangle (mk_tri_op)
 * and the factored matrix is vertices x vertices (a third of the unknowns,
 * a quarter of the factor's entries on the horse).
 *
 * A triangle that collapses to zero area in an example (Draco's default
 * 11-bit quantization snaps two vertices of a small triangle together) has
 * no normal to put its fourth vertex on. mk_tet_edges_collapsed puts it
 * along the example's surface normal around the triangle (the area-weighted
 * normals of the triangles at its three vertices, made perpendicular to the
 * line it collapsed onto), at the reference tetrahedron's height: T maps the
 * reference normal to that unit normal, so the polar decomposition finds the
 * rotation of the surrounding surface (unique: T has rank 2) and S a zero
 * stretch across the collapsed direction. Only the reference must not
 * collapse: its V^{-1} is the operator.
 */
#include "core.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

int mk_tet_edges(const double *pos, const uint32_t *t, double E[9])
{
	const double *p0 = pos + 3 * (size_t)t[0], *p1 = pos + 3 * (size_t)t[1], *p2 = pos + 3 * (size_t)t[2];
	double e1[3], e2[3], nrm[3];
	for (int d = 0; d < 3; d++) {
		e1[d] = p1[d] - p0[d];
		e2[d] = p2[d] - p0[d];
	}
	nrm[0] = e1[1] * e2[2] - e1[2] * e2[1];
	nrm[1] = e1[2] * e2[0] - e1[0] * e2[2];
	nrm[2] = e1[0] * e2[1] - e1[1] * e2[0];
	double len = sqrt(nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2]);
	double l1 = e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2];
	double l2 = e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2];
	double longest = fmax(l1, l2);
	if (!(len > 1e-12 * longest) || !isfinite(len) || len == 0)
		return -1;
	double s = 1.0 / sqrt(len);
	for (int d = 0; d < 3; d++) {
		E[3 * d + 0] = e1[d];
		E[3 * d + 1] = e2[d];
		E[3 * d + 2] = nrm[d] * s;
	}
	return 0;
}

static double dot3(const double a[3], const double b[3]) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
static void cross3(const double a[3], const double b[3], double c[3])
{
	c[0] = a[1] * b[2] - a[2] * b[1];
	c[1] = a[2] * b[0] - a[0] * b[2];
	c[2] = a[0] * b[1] - a[1] * b[0];
}

void mk_surface_normal_around(const double *pos, const uint32_t *tri, const size_t *vt_start, const uint32_t *vt,
                              const uint32_t *t, double out[3])
{
	out[0] = out[1] = out[2] = 0;
	for (int k = 0; k < 3; k++)
		for (size_t q = vt_start[t[k]]; q < vt_start[t[k] + 1]; q++) {
			const uint32_t *u = tri + 3 * (size_t)vt[q];
			const double *p0 = pos + 3 * (size_t)u[0], *p1 = pos + 3 * (size_t)u[1], *p2 = pos + 3 * (size_t)u[2];
			double e1[3], e2[3], n[3];
			for (int d = 0; d < 3; d++) {
				e1[d] = p1[d] - p0[d];
				e2[d] = p2[d] - p0[d];
			}
			cross3(e1, e2, n); /* zero for collapsed neighbours */
			for (int d = 0; d < 3; d++) out[d] += n[d];
		}
}

/* The unit direction of c perpendicular to unit l (l NULL: c itself), in
 * out; -1 if c has (almost) no such component. */
static int unit_across(const double c[3], const double *l, double out[3])
{
	double x[3] = {c[0], c[1], c[2]};
	double before = sqrt(dot3(x, x));
	if (l) {
		double p = dot3(x, l);
		for (int d = 0; d < 3; d++) x[d] -= p * l[d];
	}
	double n = sqrt(dot3(x, x));
	if (!(n > 1e-6 * before) || !isfinite(n))
		return -1;
	for (int d = 0; d < 3; d++) out[d] = x[d] / n;
	return 0;
}

void mk_tet_edges_collapsed(const double *pos, const uint32_t *t, const double Eref[9], const double around[3],
                            double E[9])
{
	const double *p0 = pos + 3 * (size_t)t[0], *p1 = pos + 3 * (size_t)t[1], *p2 = pos + 3 * (size_t)t[2];
	double e[3][3], r1[3], r2[3], nref[3];
	for (int d = 0; d < 3; d++) {
		e[0][d] = p1[d] - p0[d];
		e[1][d] = p2[d] - p0[d];
		e[2][d] = p2[d] - p1[d];
		r1[d] = Eref[3 * d];
		r2[d] = Eref[3 * d + 1];
		nref[d] = Eref[3 * d + 2];
	}
	double h = sqrt(dot3(nref, nref)); /* the reference height, > 0 */
	for (int d = 0; d < 3; d++) nref[d] /= h;
	/* the line the triangle collapsed onto: its longest edge */
	int lk = 0;
	for (int k = 1; k < 3; k++)
		if (dot3(e[k], e[k]) > dot3(e[lk], e[lk])) lk = k;
	double L = sqrt(dot3(e[lk], e[lk]));
	double rscale = sqrt(fmax(dot3(r1, r1), dot3(r2, r2)));
	int point = !(L > 1e-9 * rscale); /* all three vertices (nearly) on one point */
	double line[3] = {0, 0, 0};
	if (!point)
		for (int d = 0; d < 3; d++) line[d] = e[lk][d] / L;
	const double *l = point ? NULL : line;
	double m[3];
	if (unit_across(around, l, m) && unit_across(nref, l, m)) {
		/* the reference normal lies along the line: any direction across it */
		double a[3] = {0, 0, 0};
		int k = fabs(line[0]) <= fabs(line[1]) ? (fabs(line[0]) <= fabs(line[2]) ? 0 : 2)
		                                         : (fabs(line[1]) <= fabs(line[2]) ? 1 : 2);
		a[k] = 1;
		unit_across(a, line, m);
	}
	if (point) {
		/* no in-plane direction survives: keep the reference triangle's
		 * shape, shrunk by 1e-8 and turned by the smallest rotation taking
		 * its normal to m, so that T still has a unique rotation */
		double axis[3], R[9];
		cross3(nref, m, axis);
		double s = sqrt(dot3(axis, axis)), c = dot3(nref, m), ang = atan2(s, c);
		if (s > 1e-12) {
			for (int d = 0; d < 3; d++) axis[d] *= ang / s;
		} else if (c < 0) { /* opposite: half a turn about any axis across */
			double a[3] = {1, 0, 0};
			if (unit_across(a, nref, axis)) { a[0] = 0; a[1] = 1; unit_across(a, nref, axis); }
			for (int d = 0; d < 3; d++) axis[d] *= ang;
		} else {
			axis[0] = axis[1] = axis[2] = 0;
		}
		meshik_rotation_exp(axis, R);
		for (int d = 0; d < 3; d++) {
			e[0][d] = 1e-8 * (R[3 * d] * r1[0] + R[3 * d + 1] * r1[1] + R[3 * d + 2] * r1[2]);
			e[1][d] = 1e-8 * (R[3 * d] * r2[0] + R[3 * d + 1] * r2[1] + R[3 * d + 2] * r2[2]);
		}
	}
	for (int d = 0; d < 3; d++) {
		E[3 * d + 0] = e[0][d];
		E[3 * d + 1] = e[1][d];
		E[3 * d + 2] = m[d] * h;
	}
}

void mk_tri_op_from_vinv(const double vi[9], mk_tri_op *op)
{
	/* T row r = e1_r vi[0..2] + e2_r vi[3..5] + (x3 - x0)_r vi[6..8]: the
	 * free fourth vertex can cancel any residual component along
	 * d = vi[6..8], so the optimum leaves the residual projected on d's
	 * orthogonal plane */
	double d[3] = {vi[6], vi[7], vi[8]};
	double dn = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
	for (int c = 0; c < 3; c++) op->d[c] = d[c] / dn;
	for (int k = 0; k < 2; k++) {
		const double *b = vi + 3 * k;
		double dot = op->d[0] * b[0] + op->d[1] * b[1] + op->d[2] * b[2];
		for (int c = 0; c < 3; c++) op->g[2 * c + k] = b[c] - op->d[c] * dot;
	}
}

cholmod_sparse *mk_build_M(const meshik_model *m, cholmod_common *c)
{
	/* every diagonal entry is present, even for vertices that no triangle
	 * uses: the factor sets those rows to identity and needs the slot */
	size_t nnz = m->nt * 6 + m->nv;
	cholmod_triplet *T = cholmod_allocate_triplet(m->nv, m->nv, nnz, 1, CHOLMOD_REAL, c);
	if (!T)
		return NULL;
	int *ti = T->i, *tj = T->j;
	double *tx = T->x;
	size_t k = 0;
	for (size_t j = 0; j < m->nt; j++) {
		const uint32_t *t = m->tri + 3 * j;
		const double *g = m->op[j].g;
		double A[3][3]; /* A[c][a]: feature column c, corner a */
		for (int col = 0; col < 3; col++) {
			A[col][1] = g[2 * col];
			A[col][2] = g[2 * col + 1];
			A[col][0] = -(A[col][1] + A[col][2]);
		}
		for (int a = 0; a < 3; a++)
			for (int b = 0; b < 3; b++) {
				if (t[a] > t[b] || (t[a] == t[b] && a > b))
					continue;
				ti[k] = (int)t[a];
				tj[k] = (int)t[b];
				tx[k] = A[0][a] * A[0][b] + A[1][a] * A[1][b] + A[2][a] * A[2][b];
				k++;
			}
	}
	for (size_t v = 0; v < m->nv; v++) {
		ti[k] = tj[k] = (int)v;
		tx[k] = 0;
		k++;
	}
	T->nnz = k;
	cholmod_sparse *M = cholmod_triplet_to_sparse(T, k, c);
	cholmod_free_triplet(&T, c);
	return M;
}

int meshik_model_gradients(const meshik_model *m, const double *positions, double *out, meshik_error *err)
{
	if (!m || !positions || !out)
		return meshik_fail(err, MESHIK_EINVAL, "meshik_model_gradients: NULL argument");
	for (size_t j = 0; j < m->nt; j++) {
		double E[9];
		if (mk_tet_edges(positions, m->tri + 3 * j, E) != 0)
			return meshik_fail(err, MESHIK_EMESH, "triangle %zu (%u %u %u) is degenerate in this pose", j,
			                   m->tri[3 * j], m->tri[3 * j + 1], m->tri[3 * j + 2]);
		mk_mat3_mul(E, m->vinv + 9 * j, out + 9 * j);
	}
	return meshik_ok(err);
}
