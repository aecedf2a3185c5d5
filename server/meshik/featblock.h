/*
 * featblock.h - the nonlinear feature space, four triangles at a time.
 *
 * The sweeps of a drag frame (sweep.c) spend their time in one exp per
 * triangle and a few 3x3 products; done one triangle at a time these are
 * chains of dependent scalar operations. Here the same formulas
 * (featspace.c: mk_nl_tri, mk_nl_tri_jacobian; rotation.c:
 * mk_rotation_exp_jacobian) run on the four lanes of a vector, one
 * triangle per lane, with the model's per-triangle data stored in blocks
 * of four (core.h: MK_LANES). sin and cos come from a polynomial kernel
 * (the coefficients of FreeBSD's msun __kernel_sin/__kernel_cos, with a
 * two-part Cody-Waite reduction), so they vectorize too; the answers
 * agree with the scalar path to rounding (test_solver.c checks it).
 *
 * GCC vector extensions: without AVX a vector of four doubles is two SSE2
 * registers; sweep.c compiles its block sweeps for x86-64-v4 (AVX-512VL:
 * 32 vector registers) and x86-64-v3 (AVX2, FMA) as well and picks at run
 * time. Private to libmeshik; every function is
 * static inline so that each compiled variant gets its own copy.
 */
#ifndef MESHIK_FEATBLOCK_H
#define MESHIK_FEATBLOCK_H

#include "core.h"

/* vectors are passed by value between always-inlined functions only: no
 * call ever crosses the ABI the warning is about */
#pragma GCC diagnostic ignored "-Wpsabi"

typedef double v4d __attribute__((vector_size(32)));
typedef long v4l __attribute__((vector_size(32)));

#define MK_INLINE static inline __attribute__((always_inline))

MK_INLINE v4d v4_load(const double *p)
{
	v4d v;
	__builtin_memcpy(&v, p, sizeof v);
	return v;
}

MK_INLINE void v4_store(double *p, v4d v) { __builtin_memcpy(p, &v, sizeof v); }

MK_INLINE v4d v4_set1(double x) { return (v4d){x, x, x, x}; }

/* mask ? a : b, lane by lane (mask lanes all ones or all zeros) */
MK_INLINE v4d v4_select(v4l mask, v4d a, v4d b)
{
	v4l ia, ib;
	__builtin_memcpy(&ia, &a, sizeof ia);
	__builtin_memcpy(&ib, &b, sizeof ib);
	v4l r = (ia & mask) | (ib & ~mask);
	v4d out;
	__builtin_memcpy(&out, &r, sizeof out);
	return out;
}

/* Correctly rounded, as the scalar sqrt: on x86-64 two SSE2 sqrtpd (the
 * scalar calls kept an errno fallback each, and four serial sqrtsd). */
MK_INLINE v4d v4_sqrt(v4d x)
{
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
	typedef double v2d __attribute__((vector_size(16)));
	v2d lo = __builtin_shufflevector(x, x, 0, 1), hi = __builtin_shufflevector(x, x, 2, 3);
	lo = __builtin_ia32_sqrtpd(lo);
	hi = __builtin_ia32_sqrtpd(hi);
	return __builtin_shufflevector(lo, hi, 0, 1, 2, 3);
#else
	return (v4d){__builtin_sqrt(x[0]), __builtin_sqrt(x[1]), __builtin_sqrt(x[2]), __builtin_sqrt(x[3])};
#endif
}

/* Whether any lane of the mask is set. */
MK_INLINE int v4_any(v4l mask) { return (mask[0] | mask[1] | mask[2] | mask[3]) != 0; }

/* sin and cos of x >= 0 (x below 2^30): round x to the nearest multiple
 * k of pi/2, reduce, evaluate both kernels, and swap/negate by k mod 4. */
MK_INLINE void v4_sincos(v4d x, v4d *s_out, v4d *c_out)
{
	const v4d magic = v4_set1(6755399441055744.0); /* 1.5 * 2^52: round to integer */
	v4d k = (x * v4_set1(6.36619772367581382433e-01) + magic) - magic;
	v4d r = (x - k * v4_set1(1.57079632673412561417e+00)) - k * v4_set1(6.07710050650619224932e-11);
	v4d z = r * r, w = z * z;
	v4d sp = v4_set1(8.33333333332248946124e-03) +
	         z * (v4_set1(-1.98412698298579493134e-04) + z * v4_set1(2.75573137070700676789e-06)) +
	         z * w * (v4_set1(-2.50507602534068634195e-08) + z * v4_set1(1.58969099521155010221e-10));
	v4d s = r + r * z * (v4_set1(-1.66666666666666324348e-01) + z * sp);
	v4d cp = z * (v4_set1(4.16666666666666019037e-02) +
	              z * (v4_set1(-1.38888888888741095749e-03) + z * v4_set1(2.48015872894767294178e-05))) +
	         w * w * (v4_set1(-2.75573143513906633035e-07) +
	                  z * (v4_set1(2.08757232129817482790e-09) + z * v4_set1(-1.13596475577881948265e-11)));
	v4d hz = v4_set1(0.5) * z, one_minus = v4_set1(1.0) - hz;
	v4d c = one_minus + (((v4_set1(1.0) - one_minus) - hz) + z * cp);
	v4l q = __builtin_convertvector(k, v4l);
	v4l swap = -(q & 1), sneg = -((q >> 1) & 1), cneg = -(((q + 1) >> 1) & 1);
	v4d sq = v4_select(swap, c, s), cq = v4_select(swap, s, c);
	*s_out = v4_select(sneg, -sq, sq);
	*c_out = v4_select(cneg, -cq, cq);
}

/* The scalar coefficients of Rodrigues' exp(v) = I + a [v]x + b [v]x^2 and
 * of its right Jacobian I - c1 [v]x + c2 [v]x^2, as mk_rotation_exp_jacobian:
 * series below an angle of 1e-3, else the half-angle forms. coef: a, b,
 * c1, c2. */
MK_INLINE void v4_exp_coefficients(const v4d v[3], v4d coef[4])
{
	v4d x = v[0], y = v[1], z = v[2];
	v4d t2 = x * x + y * y + z * z, t = v4_sqrt(t2);
	v4l small = t < v4_set1(1e-3);
	/* a large-branch value computed at t = 0 would divide by zero: feed it
	 * a harmless angle in those lanes, the select drops the result */
	v4d tl = v4_select(small, v4_set1(1.0), t), t2l = tl * tl;
	v4d sh, ch;
	v4_sincos(v4_set1(0.5) * tl, &sh, &ch);
	v4d st = v4_set1(2.0) * sh * ch, h = sh / tl;
	v4d a_l = st / tl, b_l = v4_set1(2.0) * h * h, c2_l = (tl - st) / (t2l * tl);
	coef[0] = a_l;
	coef[1] = b_l;
	coef[2] = b_l;
	coef[3] = c2_l;
	/* the series' eight divisions only when a lane needs them (rare: an
	 * angle below 1e-3) */
	if (!v4_any(small))
		return;
	v4d a_s = v4_set1(1.0) - t2 / v4_set1(6.0) * (v4_set1(1.0) - t2 / v4_set1(20.0));
	v4d b_s = v4_set1(0.5) * (v4_set1(1.0) - t2 / v4_set1(12.0) * (v4_set1(1.0) - t2 / v4_set1(30.0)));
	v4d c1_s = v4_set1(0.5) - t2 / v4_set1(24.0) * (v4_set1(1.0) - t2 / v4_set1(30.0));
	v4d c2_s = v4_set1(1.0 / 6) - t2 / v4_set1(120.0) * (v4_set1(1.0) - t2 / v4_set1(42.0));
	coef[0] = v4_select(small, a_s, a_l);
	coef[1] = v4_select(small, b_s, b_l);
	coef[2] = v4_select(small, c1_s, b_l);
	coef[3] = v4_select(small, c2_s, c2_l);
}

/* R = exp(v) and J, its right Jacobian, from v4_exp_coefficients. */
MK_INLINE void v4_exp_from_coefficients(const v4d v[3], const v4d coef[4], v4d R[9], v4d J[9])
{
	v4d x = v[0], y = v[1], z = v[2];
	v4d a = coef[0], b = coef[1], c1 = coef[2], c2 = coef[3];
	v4d t2 = x * x + y * y + z * z, one = v4_set1(1.0);
	v4d xx = x * x - t2, yy = y * y - t2, zz = z * z - t2, xy = x * y, xz = x * z, yz = y * z;
	R[0] = one + b * xx;   R[1] = -a * z + b * xy; R[2] = a * y + b * xz;
	R[3] = a * z + b * xy; R[4] = one + b * yy;    R[5] = -a * x + b * yz;
	R[6] = -a * y + b * xz; R[7] = a * x + b * yz; R[8] = one + b * zz;
	J[0] = one + c2 * xx;    J[1] = c1 * z + c2 * xy;  J[2] = -c1 * y + c2 * xz;
	J[3] = -c1 * z + c2 * xy; J[4] = one + c2 * yy;    J[5] = c1 * x + c2 * yz;
	J[6] = c1 * y + c2 * xz; J[7] = -c1 * x + c2 * yz; J[8] = one + c2 * zz;
}

MK_INLINE void v4_mul3(const v4d a[9], const v4d b[9], v4d out[9])
{
#pragma GCC unroll 16
	for (int i = 0; i < 3; i++)
#pragma GCC unroll 16
		for (int j = 0; j < 3; j++)
			out[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
}

/* R, S, Jr and f = R S of block `blk` (mk_nl_tri's outputs), at one weight
 * vector w for all four lanes (per_lane 0), or at weights of each lane's own
 * (per_lane 1: weight i of lane l at w[4 i + l]). per_lane is a constant in
 * both callers, so the always-inlined loop has no branch. vc (7 vectors: v, then the exp coefficients):
 * when `have_vc`, taken from there (the transcendental part skipped), else
 * computed and stored. */
MK_INLINE void v4_nl_block_blend(const meshik_model *m, size_t blk, const double *w, int per_lane, v4d R[9],
                                 v4d S[9], v4d Jr[9], v4d f[9], double *vc, int have_vc)
{
	const size_t ne = m->ne;
	const double *rec = m->rs + blk * ne * 12 * MK_LANES;
	/* the twelve sums in registers (a loop over d left them on the stack,
	 * one memory operand per FMA) */
	v4d acc[12];
#pragma GCC unroll 12
	for (int d = 0; d < 12; d++) acc[d] = v4_set1(0);
	for (size_t i = 0; i < ne; i++, rec += 12 * MK_LANES) {
		v4d wi = per_lane ? v4_load(w + 4 * i) : v4_set1(w[i]);
#pragma GCC unroll 12
		for (int d = 0; d < 12; d++) acc[d] += wi * v4_load(rec + d * MK_LANES);
	}
	v4d v[3] = {acc[0], acc[1], acc[2]};
#pragma GCC unroll 9
	for (int d = 0; d < 9; d++) S[d] = acc[3 + d];
	v4d coef[4];
	if (have_vc) {
#pragma GCC unroll 16
		for (int q = 0; q < 4; q++) coef[q] = v4_load(vc + (3 + q) * MK_LANES);
	} else {
		v4_exp_coefficients(v, coef);
		if (vc)
#pragma GCC unroll 16
			for (int q = 0; q < 7; q++) v4_store(vc + q * MK_LANES, q < 3 ? v[q] : coef[q - 3]);
	}
	v4_exp_from_coefficients(v, coef, R, Jr);
	v4_mul3(R, S, f);
}

/* At weights w, the same for all four lanes. */
MK_INLINE void v4_nl_block(const meshik_model *m, size_t blk, const double *w, v4d R[9], v4d S[9], v4d Jr[9],
                           v4d f[9], double *vc, int have_vc)
{
	v4_nl_block_blend(m, blk, w, 0, R, S, Jr, f, vc, have_vc);
}

/* With weights of their own per lane (regions). */
MK_INLINE void v4_nl_block_lanes(const meshik_model *m, size_t blk, const double *wl, v4d R[9], v4d S[9], v4d Jr[9],
                                 v4d f[9], double *vc, int have_vc)
{
	v4_nl_block_blend(m, blk, wl, 1, R, S, Jr, f, vc, have_vc);
}

/* jac[9 i + q] = (df/dw_i)_q for the four lanes (mk_nl_tri_jacobian):
 * R [Jr r_i]x S + R s_i = R ([u]x S + s_i), with the skew product written
 * out. jac: 9 ne vectors, stored through v4_store (need not be aligned). */
MK_INLINE void v4_nl_block_jacobian(const meshik_model *m, size_t blk, const v4d R[9], const v4d S[9],
                                    const v4d Jr[9], double *jac)
{
	const double *rec = m->rs + blk * m->ne * 12 * MK_LANES;
	for (size_t i = 0; i < m->ne; i++, rec += 12 * MK_LANES) {
		v4d r0 = v4_load(rec), r1 = v4_load(rec + MK_LANES), r2 = v4_load(rec + 2 * MK_LANES);
		v4d u0 = Jr[0] * r0 + Jr[1] * r1 + Jr[2] * r2;
		v4d u1 = Jr[3] * r0 + Jr[4] * r1 + Jr[5] * r2;
		v4d u2 = Jr[6] * r0 + Jr[7] * r1 + Jr[8] * r2;
		v4d T[9];
#pragma GCC unroll 16
		for (int b = 0; b < 3; b++) {
			T[b] = -u2 * S[3 + b] + u1 * S[6 + b] + v4_load(rec + (3 + b) * MK_LANES);
			T[3 + b] = u2 * S[b] - u0 * S[6 + b] + v4_load(rec + (6 + b) * MK_LANES);
			T[6 + b] = -u1 * S[b] + u0 * S[3 + b] + v4_load(rec + (9 + b) * MK_LANES);
		}
		v4d Jv[9];
		v4_mul3(R, T, Jv);
#pragma GCC unroll 16
		for (int q = 0; q < 9; q++) v4_store(jac + (9 * i + (size_t)q) * MK_LANES, Jv[q]);
	}
}

/* A = R^T res and q = Jr^T axial(A S^T) of v4_nl_block_gradient, the
 * parts that do not depend on the example (the paper's and the regions'
 * gradient passes). */
MK_INLINE void v4_block_gradient_parts(const v4d R[9], const v4d S[9], const v4d Jr[9], const v4d res[9], v4d A[9],
                                       v4d q[3])
{
	v4d M[9];
#pragma GCC unroll 16
	for (int a = 0; a < 3; a++)
#pragma GCC unroll 16
		for (int b = 0; b < 3; b++)
			A[3 * a + b] = R[a] * res[b] + R[3 + a] * res[3 + b] + R[6 + a] * res[6 + b];
#pragma GCC unroll 16
	for (int a = 0; a < 3; a++)
#pragma GCC unroll 16
		for (int b = 0; b < 3; b++)
			M[3 * a + b] = A[3 * a] * S[3 * b] + A[3 * a + 1] * S[3 * b + 1] + A[3 * a + 2] * S[3 * b + 2];
	v4d ax[3] = {M[7] - M[5], M[2] - M[6], M[3] - M[1]};
#pragma GCC unroll 16
	for (int d = 0; d < 3; d++) q[d] = Jr[d] * ax[0] + Jr[3 + d] * ax[1] + Jr[6 + d] * ax[2];
}

/* acc[4 i .. 4 i + 3] -= <df/dw_i, res> for the four lanes, without
 * forming the Jacobian: <R [Jr r_i]x S, res> + <R s_i, res>
 * = r_i . (Jr^T axial(R^T res S^T)) + <s_i, R^T res>; acc need not be
 * aligned. */
MK_INLINE void v4_nl_block_gradient(const meshik_model *m, size_t blk, const v4d R[9], const v4d S[9], const v4d Jr[9],
                                    const v4d res[9], double *acc)
{
	v4d A[9], q[3];
	v4_block_gradient_parts(R, S, Jr, res, A, q);
	const double *rec = m->rs + blk * m->ne * 12 * MK_LANES;
	for (size_t i = 0; i < m->ne; i++, rec += 12 * MK_LANES) {
		v4d s = v4_load(rec) * q[0] + v4_load(rec + MK_LANES) * q[1] + v4_load(rec + 2 * MK_LANES) * q[2];
#pragma GCC unroll 16
		for (int d = 0; d < 9; d++) s += v4_load(rec + (3 + d) * MK_LANES) * A[d];
		v4_store(acc + 4 * i, v4_load(acc + 4 * i) - s);
	}
}

/* Block blk's right-hand side Gh^T f added into acc (3 nv, vertex-major
 * x, y, z): per triangle and row r of f, a1 = g_even . f_r and
 * a2 = g_odd . f_r go to its second and third corners, minus their sum to
 * its first (the condensed operator, mk_tri_op). */
/* a1 and a2 of block blk's rows r = 0..2 (see v4_block_scatter_rhs). */
MK_INLINE void v4_block_corner_sums(const meshik_model *m, size_t blk, const v4d f[9], v4d a1[3], v4d a2[3])
{
	v4d g[6];
	const double *ob = m->opb + blk * 9 * MK_LANES;
#pragma GCC unroll 16
	for (int q = 0; q < 6; q++) g[q] = v4_load(ob + q * MK_LANES);
#pragma GCC unroll 16
	for (int r = 0; r < 3; r++) {
		a1[r] = g[0] * f[3 * r] + g[2] * f[3 * r + 1] + g[4] * f[3 * r + 2];
		a2[r] = g[1] * f[3 * r] + g[3] * f[3 * r + 1] + g[5] * f[3 * r + 2];
	}
}

MK_INLINE void v4_block_scatter_rhs(const meshik_model *m, size_t blk, const v4d f[9], double *acc)
{
	v4d a1[3], a2[3];
	v4_block_corner_sums(m, blk, f, a1, a2);
#pragma GCC unroll 16
	for (int l = 0; l < MK_LANES; l++) {
		size_t j = blk * MK_LANES + (size_t)l;
		if (j >= m->nt) break;
		const uint32_t *t = m->tri + 3 * j;
#pragma GCC unroll 16
		for (int r = 0; r < 3; r++) {
			acc[3 * (size_t)t[1] + (size_t)r] += a1[r][l];
			acc[3 * (size_t)t[2] + (size_t)r] += a2[r][l];
			acc[3 * (size_t)t[0] + (size_t)r] -= a1[r][l] + a2[r][l];
		}
	}
}

/* out[l] = lane l of (a, b, c, d): a 4x4 transpose. */
MK_INLINE void v4_transpose(v4d a, v4d b, v4d c, v4d d, v4d out[4])
{
	v4d t0 = __builtin_shufflevector(a, b, 0, 4, 2, 6), t1 = __builtin_shufflevector(a, b, 1, 5, 3, 7);
	v4d t2 = __builtin_shufflevector(c, d, 0, 4, 2, 6), t3 = __builtin_shufflevector(c, d, 1, 5, 3, 7);
	out[0] = __builtin_shufflevector(t0, t2, 0, 1, 4, 5);
	out[1] = __builtin_shufflevector(t1, t3, 0, 1, 4, 5);
	out[2] = __builtin_shufflevector(t0, t2, 2, 3, 6, 7);
	out[3] = __builtin_shufflevector(t1, t3, 2, 3, 6, 7);
}

/* v4_block_scatter_rhs into rows of four (acc4: x, y, z, 0 per vertex,
 * 32-byte aligned): the three rows of a corner transposed into one
 * vector, so a triangle costs three vector read-modify-writes instead of
 * nine scalar ones. Each vertex gets the same additions in the same
 * order, so the sums are those of v4_block_scatter_rhs bit for bit. */
MK_INLINE void v4_block_scatter_rhs4(const meshik_model *m, size_t blk, const v4d f[9], double *acc4)
{
	v4d a0[3], a1[3], a2[3], c0[4], c1[4], c2[4], zero = v4_set1(0);
	v4_block_corner_sums(m, blk, f, a1, a2);
#pragma GCC unroll 16
	for (int r = 0; r < 3; r++) a0[r] = -(a1[r] + a2[r]);
	v4_transpose(a0[0], a0[1], a0[2], zero, c0);
	v4_transpose(a1[0], a1[1], a1[2], zero, c1);
	v4_transpose(a2[0], a2[1], a2[2], zero, c2);
	size_t j0 = blk * MK_LANES, lanes = m->nt - j0 < MK_LANES ? m->nt - j0 : MK_LANES;
	const uint32_t *t = m->tri + 3 * j0;
#pragma GCC unroll 4
	for (size_t l = 0; l < MK_LANES; l++, t += 3) {
		if (l >= lanes) break;
		double *p1 = acc4 + 4 * (size_t)t[1], *p2 = acc4 + 4 * (size_t)t[2], *p0 = acc4 + 4 * (size_t)t[0];
		v4_store(p1, v4_load(p1) + c1[l]);
		v4_store(p2, v4_load(p2) + c2[l]);
		v4_store(p0, v4_load(p0) + c0[l]);
	}
}

/* The weights cache, per lane of a block: v (3), the exp coefficients (4)
 * and the blended S (9; the regions' with the rest's c I), so that the
 * gradient pass at the weights of the last right-hand sides blends
 * nothing (workspace.c sizes it: 16 per triangle). */
#define MK_VC 16

/* R, S, Jr and f of a block from what a right-hand-side pass kept in the
 * weights cache at the same weights (per lane: v 3, the exp coefficients
 * 4, the blended S 9; the paper's and the regions' passes): no pass over
 * the examples. */
MK_INLINE void v4_nl_block_kept(const double *vc, v4d R[9], v4d S[9], v4d Jr[9], v4d f[9])
{
	v4d v[3], coef[4];
#pragma GCC unroll 16
	for (int q = 0; q < 3; q++) v[q] = v4_load(vc + q * MK_LANES);
#pragma GCC unroll 16
	for (int q = 0; q < 4; q++) coef[q] = v4_load(vc + (3 + q) * MK_LANES);
#pragma GCC unroll 16
	for (int q = 0; q < 9; q++) S[q] = v4_load(vc + (7 + q) * MK_LANES);
	v4_exp_from_coefficients(v, coef, R, Jr);
	v4_mul3(R, S, f);
}

#endif
