/*
 * features.c - deformation gradients and the sparse operator G.
 *
 * Following Sumner and Popovic, each triangle (p0, p1, p2) gets a fourth
 * vertex p3 = p0 + n / sqrt(|n|), n = (p1 - p0) x (p2 - p0): along the
 * normal, at a distance that scales like the edges, so the tetrahedron is
 * well shaped whatever the triangle's size. With E = [p1-p0, p2-p0, p3-p0]
 * the gradient that maps the reference tetrahedron to a posed one is
 * T = E' E^{-1}. Row r of T is linear in coordinate r of the four posed
 * vertices with coefficients from E^{-1} alone, so one operator G (3T rows,
 * V + T columns) serves x, y and z: that is why the solver factors one
 * n x n matrix and solves with three right-hand sides per feature column.
 * G has four entries per row and is applied on the fly from E^{-1}.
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

void mk_apply_G(const meshik_model *m, const double *x, double *out)
{
	const size_t nv = m->nv;
	for (size_t j = 0; j < m->nt; j++) {
		const uint32_t *t = m->tri + 3 * j;
		const double *vi = m->vinv + 9 * j;
		double x0 = x[t[0]];
		double e0 = x[t[1]] - x0, e1 = x[t[2]] - x0, e2 = x[nv + j] - x0;
		for (int c = 0; c < 3; c++)
			out[3 * j + c] = e0 * vi[c] + e1 * vi[3 + c] + e2 * vi[6 + c];
	}
}

void mk_apply_GT(const meshik_model *m, const double *y, double *out)
{
	const size_t nv = m->nv;
	memset(out, 0, m->n * sizeof(double));
	for (size_t j = 0; j < m->nt; j++) {
		const uint32_t *t = m->tri + 3 * j;
		const double *vi = m->vinv + 9 * j;
		const double *yj = y + 3 * j;
		double a0 = vi[0] * yj[0] + vi[1] * yj[1] + vi[2] * yj[2];
		double a1 = vi[3] * yj[0] + vi[4] * yj[1] + vi[5] * yj[2];
		double a2 = vi[6] * yj[0] + vi[7] * yj[1] + vi[8] * yj[2];
		out[t[1]] += a0;
		out[t[2]] += a1;
		out[nv + j] += a2;
		out[t[0]] -= a0 + a1 + a2;
	}
}

cholmod_sparse *mk_build_M(const meshik_model *m, cholmod_common *c)
{
	/* every diagonal entry is present, even for vertices that no triangle
	 * uses: the factor sets those rows to identity and needs the slot */
	size_t nnz = m->nt * 3 * 10 + m->n;
	cholmod_triplet *T = cholmod_allocate_triplet(m->n, m->n, nnz, 1, CHOLMOD_REAL, c);
	if (!T)
		return NULL;
	int *ti = T->i, *tj = T->j;
	double *tx = T->x;
	size_t k = 0;
	for (size_t j = 0; j < m->nt; j++) {
		const uint32_t *t = m->tri + 3 * j;
		const double *vi = m->vinv + 9 * j;
		int idx[4] = {(int)t[0], (int)t[1], (int)t[2], (int)(m->nv + j)};
		for (int col = 0; col < 3; col++) {
			double g[4] = {-(vi[col] + vi[3 + col] + vi[6 + col]), vi[col], vi[3 + col], vi[6 + col]};
			for (int a = 0; a < 4; a++)
				for (int b = 0; b < 4; b++) {
					if (idx[a] > idx[b])
						continue;
					ti[k] = idx[a];
					tj[k] = idx[b];
					tx[k] = g[a] * g[b];
					k++;
				}
		}
	}
	for (size_t v = 0; v < m->n; v++) {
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
