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
	m->logr = malloc(3 * m->nt * ne * sizeof(double));
	m->sym = malloc(9 * m->nt * ne * sizeof(double));
	if (!m->mean || !m->dfeat || !m->logr || !m->sym)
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
	for (size_t i = 0; i < ne; i++)
		for (size_t j = 0; j < m->nt; j++) {
			double R[9];
			meshik_polar(feat + i * F + 9 * j, R, m->sym + (i * m->nt + j) * 9);
			meshik_rotation_log(R, m->logr + (i * m->nt + j) * 3);
		}
	m->memory += (F * (1 + ne) + 12 * m->nt * ne) * sizeof(double);
	return 0;
}

static void skew(const double u[3], double K[9])
{
	K[0] = 0; K[1] = -u[2]; K[2] = u[1];
	K[3] = u[2]; K[4] = 0; K[5] = -u[0];
	K[6] = -u[1]; K[7] = u[0]; K[8] = 0;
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
	for (size_t j = 0; j < m->nt; j++) {
		double v[3] = {0, 0, 0}, S[9] = {0};
		for (size_t i = 0; i < ne; i++) {
			const double *r = m->logr + (i * m->nt + j) * 3;
			const double *s = m->sym + (i * m->nt + j) * 9;
			for (int d = 0; d < 3; d++) v[d] += w[i] * r[d];
			for (int d = 0; d < 9; d++) S[d] += w[i] * s[d];
		}
		double R[9];
		meshik_rotation_exp(v, R);
		if (f_out)
			mk_mat3_mul(R, S, f_out + 9 * j);
		if (!jac_out)
			continue;
		double Jr[9];
		mk_rotation_right_jacobian(v, Jr);
		for (size_t i = 0; i < ne; i++) {
			const double *r = m->logr + (i * m->nt + j) * 3;
			const double *s = m->sym + (i * m->nt + j) * 9;
			double u[3], K[9], KS[9], A[9], B[9];
			for (int d = 0; d < 3; d++)
				u[d] = Jr[3 * d] * r[0] + Jr[3 * d + 1] * r[1] + Jr[3 * d + 2] * r[2];
			skew(u, K);
			mk_mat3_mul(K, S, KS);
			mk_mat3_mul(R, KS, A);
			mk_mat3_mul(R, s, B);
			double *out = jac_out + i * F + 9 * j;
			for (int d = 0; d < 9; d++) out[d] = A[d] + B[d];
		}
	}
	return meshik_ok(err);
}

const char *meshik_mode_name(meshik_mode mode)
{
	return mode == MESHIK_LINEAR ? "linear" : mode == MESHIK_NONLINEAR ? "nonlinear" : "unknown";
}

int meshik_mode_parse(const char *name)
{
	if (!name) return -1;
	if (strcmp(name, "nonlinear") == 0) return MESHIK_NONLINEAR;
	if (strcmp(name, "linear") == 0) return MESHIK_LINEAR;
	return -1;
}
