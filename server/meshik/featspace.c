/*
 * featspace.c - the two feature spaces of MeshIK and their Jacobians.
 *
 * Linear: f(w) = mean + sum_i w_i (f_i - mean). Mean-centring makes w = 0
 * the average pose, so the small penalty on |w|^2 the solver adds pulls
 * towards it rather than towards a collapsed mesh. The Jacobian is the
 * constant matrix of the centred examples, precomputed here.
 *
 * Nonlinear: every example gradient is split T_ij = R_ij S_ij (polar
 * decomposition, rotation.c). Rotations are blended in the log domain and
 * scale/shear linearly: T_j(w) = exp(sum_i w_i log R_ij) * sum_i w_i S_ij.
 * This keeps lengths when interpolating large rotations, where a linear
 * blend of matrices shrinks (a 90-degree bend blended half way becomes a
 * rotation scaled by cos 45 degrees). The derivative of exp uses its right
 * Jacobian: d exp(v)[u] = exp(v) [J_r(v) u]x.
 */
#include "core.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

int mk_featspace_init(meshik_model *m, const double *feat, meshik_error *err)
{
	const size_t F = 9 * m->nt, ne = m->ne;
	m->mean = calloc(F, sizeof(double));
	m->dfeat = malloc(F * ne * sizeof(double));
	m->nblocks = (m->nt + MK_LANES - 1) / MK_LANES;
	size_t padded = m->nblocks * MK_LANES;
	m->rs = malloc(12 * padded * ne * sizeof(double));
	m->opb = malloc(9 * padded * sizeof(double));
	if (!m->mean || !m->dfeat || !m->rs || !m->opb)
		return meshik_fail(err, MESHIK_ENOMEM, "out of memory for the feature space (%zu examples x %zu triangles)",
		                   ne, m->nt);
	for (size_t i = 0; i < ne; i++)
		for (size_t k = 0; k < F; k++)
			m->mean[k] += feat[i * F + k] / (double)ne;
	double sq = 0;
	for (size_t i = 0; i < ne; i++)
		for (size_t k = 0; k < F; k++) {
			double d = feat[i * F + k] - m->mean[k];
			m->dfeat[i * F + k] = d;
			sq += d * d;
		}
	sq /= (double)ne;
	/* One example (or identical ones): no spread; use the scale of an
	 * identity feature so the penalty is still well defined. */
	m->lin_scale = sq > 1e-20 * (double)m->nt ? sq : 3.0 * (double)m->nt;
	for (size_t j = 0; j < padded; j++) {
		size_t src = j < m->nt ? j : m->nt - 1; /* padding: the last triangle again */
		for (size_t i = 0; i < ne; i++) {
			double R[9], S[9], v[3];
			meshik_polar(feat + i * F + 9 * src, R, S);
			meshik_rotation_log(R, v);
			for (int q = 0; q < 3; q++) m->rs[MK_RS(m, j, i, q)] = v[q];
			for (int q = 0; q < 9; q++) m->rs[MK_RS(m, j, i, 3 + q)] = S[q];
		}
		const mk_tri_op *op = m->op + src;
		double *ob = m->opb + j / MK_LANES * 9 * MK_LANES + j % MK_LANES;
		for (int q = 0; q < 6; q++) ob[q * MK_LANES] = op->g[q];
		for (int q = 0; q < 3; q++) ob[(6 + q) * MK_LANES] = op->d[q];
	}
	m->memory += (F * (1 + ne) + 12 * padded * ne + 9 * padded) * sizeof(double);
	return 0;
}

static void skew(const double u[3], double K[9])
{
	K[0] = 0; K[1] = -u[2]; K[2] = u[1];
	K[3] = u[2]; K[4] = 0; K[5] = -u[0];
	K[6] = -u[1]; K[7] = u[0]; K[8] = 0;
}

/* Value q of example i of triangle j. */
static inline double rs_at(const meshik_model *m, size_t j, size_t i, int q)
{
	return m->rs[MK_RS(m, j, i, (size_t)q)];
}

void mk_nl_tri(const meshik_model *m, size_t j, const double *w, double R[9], double S[9], double Jr[9], double f[9])
{
	const size_t ne = m->ne;
	/* local sums: the outputs may alias nothing, but the compiler cannot
	 * know that, and would store every partial sum */
	double v0 = 0, v1 = 0, v2 = 0, s[9] = {0};
	for (size_t i = 0; i < ne; i++) {
		double wi = w[i];
		v0 += wi * rs_at(m, j, i, 0);
		v1 += wi * rs_at(m, j, i, 1);
		v2 += wi * rs_at(m, j, i, 2);
		for (int d = 0; d < 9; d++) s[d] += wi * rs_at(m, j, i, 3 + d);
	}
	double v[3] = {v0, v1, v2};
	mk_rotation_exp_jacobian(v, R, Jr);
	memcpy(S, s, sizeof s);
	if (f) mk_mul3(R, s, f);
}

void mk_nl_tri_jacobian(const meshik_model *m, size_t j, const double R[9], const double S[9], const double Jr[9],
                        double *jac)
{
	for (size_t i = 0; i < m->ne; i++) {
		double rec[12], u[3], K[9], KS[9], A[9], B[9];
		for (int q = 0; q < 12; q++) rec[q] = rs_at(m, j, i, q);
		for (int d = 0; d < 3; d++)
			u[d] = Jr[3 * d] * rec[0] + Jr[3 * d + 1] * rec[1] + Jr[3 * d + 2] * rec[2];
		skew(u, K);
		mk_mul3(K, S, KS);
		mk_mul3(R, KS, A);
		mk_mul3(R, rec + 3, B);
		for (int d = 0; d < 9; d++) jac[9 * i + d] = A[d] + B[d];
	}
}

int meshik_model_features(const meshik_model *m, meshik_mode mode, const double *w, double *f_out,
                          double *jac_out, meshik_error *err)
{
	if (!m || !w)
		return meshik_fail(err, MESHIK_EINVAL, "meshik_model_features: NULL argument");
	const size_t F = 9 * m->nt, ne = m->ne;
	for (size_t i = 0; i < ne; i++)
		if (!isfinite(w[i]))
			return meshik_fail(err, MESHIK_EINVAL, "weight %zu is not finite", i);
	if (mode == MESHIK_LINEAR) {
		if (f_out) {
			memcpy(f_out, m->mean, F * sizeof(double));
			for (size_t i = 0; i < ne; i++) {
				const double *d = m->dfeat + i * F;
				double wi = w[i];
				for (size_t k = 0; k < F; k++)
					f_out[k] += wi * d[k];
			}
		}
		if (jac_out)
			memcpy(jac_out, m->dfeat, F * ne * sizeof(double));
		return meshik_ok(err);
	}
	if (mode != MESHIK_NONLINEAR)
		return meshik_fail(err, MESHIK_EINVAL, "unknown feature space mode %d", (int)mode);
	double *jac = jac_out ? malloc(9 * ne * sizeof(double)) : NULL;
	if (jac_out && !jac)
		return meshik_fail(err, MESHIK_ENOMEM, "out of memory");
	for (size_t j = 0; j < m->nt; j++) {
		double R[9], S[9], Jr[9], f[9];
		mk_nl_tri(m, j, w, R, S, Jr, f);
		if (f_out) memcpy(f_out + 9 * j, f, sizeof f);
		if (!jac) continue;
		mk_nl_tri_jacobian(m, j, R, S, Jr, jac);
		for (size_t i = 0; i < ne; i++) memcpy(jac_out + i * F + 9 * j, jac + 9 * i, 9 * sizeof(double));
	}
	free(jac);
	return meshik_ok(err);
}

const char *meshik_mode_name(meshik_mode mode)
{
	return mode == MESHIK_LINEAR ? "linear" : mode == MESHIK_NONLINEAR ? "nonlinear"
	       : mode == MESHIK_REDUCED ? "reduced" : "unknown";
}

int meshik_mode_parse(const char *name)
{
	if (!name) return -1;
	if (strcmp(name, "nonlinear") == 0) return MESHIK_NONLINEAR;
	if (strcmp(name, "linear") == 0) return MESHIK_LINEAR;
	if (strcmp(name, "reduced") == 0) return MESHIK_REDUCED;
	return -1;
}
