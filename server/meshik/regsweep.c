/*
 * regsweep.c - the sweeps of sweep.c for spatially varying weights
 * (regions.h): the unknowns are W (K x ne, region-major), triangle t uses
 * w_t = sum_k phi_k(t) W_k in the paper's nonlinear space, and by the
 * chain rule df_t/dW_ki = phi_k(t) df_t/dw_i.
 *
 * The four-lane kernels of featblock.h run as in sweep.c, with one weight
 * vector per lane (v4_nl_block_lanes) blended from the few nonzero phi of
 * each triangle. The gradient sweep keeps the per-triangle gradient of
 * v4_nl_block_gradient and scatters it into the regions that triangle
 * touches, so it still never forms the Jacobian: a drag frame costs about
 * what the paper's does (one exp per triangle) plus nnz(phi) ne flops per
 * triangle. A full iteration solves for all 3 (K ne + 1) columns; each
 * triangle adds Gh^T phi_k J to the columns of its own regions only.
 *
 * The weights cache of the work space: mk_rsweep_rhs leaves the exp
 * coefficients, the blended stretch (MK_VC) and Gh^T f for the sweeps
 * that follow at the same W (which then neither blend nor take an exp): the
 * gradient sweep after it, and the next frame's first solve (its W is
 * where the last frame ended). The key is (model, MK_CACHE_REGIONS + the
 * regions' id, W), so no paper sweep and no other regions (another
 * session, another handle set) match it.
 *
 * The drag frame's two passes (rhs at the new W, then the gradient from
 * the cache) take sweep.c's techniques: the scatter in rows of four, a
 * prefetch four blocks ahead, edges built from scalars, the x86-64-v4
 * clone, and loops whose trip count is the examples' (fixed) rather than
 * the block's regions' (varying) unrolled with their sums in registers:
 * horse 12-region rhs pass 0.51 -> 0.39 ms, gradient 0.52 -> 0.34 ms
 * (README: regions, speed; test_regsweep_blocks checks them against
 * per-triangle references).
 */
#include "regions.h"
#include "featblock.h"

#include <math.h>
#include <string.h>

void dsyrk_(const char *uplo, const char *trans, const int *n, const int *k, const double *alpha, const double *a,
            const int *lda, const double *beta, double *c, const int *ldc);
void dgemv_(const char *trans, const int *m, const int *n, const double *alpha, const double *a, const int *lda,
            const double *x, const int *incx, const double *beta, double *y, const int *incy);

#define MK_CHUNK 256
#define MK_CACHE_REGIONS (1 << 30) /* + the regions' id (regions.h) */

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
/* as sweep.c's block sweeps: x86-64-v4 (32 vector registers, the same
 * 4-wide vectors), x86-64-v3 (AVX2, FMA) and the baseline */
#define MK_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default"), optimize("fp-contract=fast", "no-math-errno")))
#else
#define MK_CLONES
#endif

typedef struct rsweep {
	meshik_workspace *ws;
	const meshik_model *m;
	const mk_regions *rg;
	const double *W;
	size_t nw, k;       /* weight unknowns (K ne), columns of the pass */
	int cached, jac;    /* read the cache; full pass */
	const double *pos;  /* residual sweep: the exact pose */
	double *pos_out;    /* full reduce: the pose */
	const double *const *X;
} rsweep;

static double *acc_of(const rsweep *x, int tid)
{
	return x->ws->acc + (size_t)tid * x->ws->cap_nv * x->ws->cap_k;
}

/* The 3-column pass's rows of four (x, y, z, 0 a vertex; featblock.h:
 * v4_block_scatter_rhs4) in thread tid's block, 32-byte aligned (the
 * block holds nv k >= 6 nv values). */
static double *acc4_of(const rsweep *x, int tid)
{
	uintptr_t a = (uintptr_t)acc_of(x, tid);
	return (double *)((a + 31) & ~(uintptr_t)31);
}

static double *part_of(const rsweep *x, int tid)
{
	size_t c = x->ws->cap_ne;
	return x->ws->partial + (size_t)tid * (2 + c + c * c);
}

static double *scratch_of(const rsweep *x, int tid)
{
	return x->ws->tri_buf + (size_t)tid * x->ws->tri_buf_each;
}

static int threads_of(const meshik_workspace *ws)
{
	return ws->use < ws->threads ? ws->use : ws->threads;
}

/* wl[4 i + l] = w_t of lane l of block b (padded lanes: the last triangle,
 * as the model's blocks are padded), from the block's phi vectors: one
 * vector FMA per region the block touches and example (a scalar loop per
 * lane was 30 % of a drag frame, mostly stalls on the stores to wl). Two
 * sums per example, even and odd regions (one chain of 9 dependent FMAs
 * was 12 % of a sweep). This loop runs over the examples, then the
 * regions: its inner trip count changes from block to block. */
MK_INLINE void lane_weights_any(const rsweep *x, size_t b, double *restrict wl)
{
	const mk_regions *rg = x->rg;
	const size_t ne = x->m->ne;
	const uint32_t lo = rg->bptr[b], hi = rg->bptr[b + 1];
	for (size_t i = 0; i < ne; i++) {
		v4d w0 = v4_set1(0), w1 = v4_set1(0);
		uint32_t e = lo;
		for (; e + 1 < hi; e += 2) {
			w0 += v4_load(rg->bphi + (size_t)e * MK_LANES) * x->W[(size_t)rg->breg[e] * ne + i];
			w1 += v4_load(rg->bphi + (size_t)(e + 1) * MK_LANES) * x->W[(size_t)rg->breg[e + 1] * ne + i];
		}
		if (e < hi) w0 += v4_load(rg->bphi + (size_t)e * MK_LANES) * x->W[(size_t)rg->breg[e] * ne + i];
		v4_store(wl + 4 * i, w0 + w1);
	}
}

/* The same sums in the same order for ne <= N (a constant: 4 or 8), the
 * regions outside and the examples inside, unrolled, so that the 2 ne sums
 * stay in registers and only the region loop's exit is data-dependent
 * (the loop above mispredicted its exits: 0.12 of the horse's 0.43 ms rhs
 * pass). */
MK_INLINE void lane_weights_upto(const rsweep *x, size_t b, double *restrict wl, const size_t N)
{
	const mk_regions *rg = x->rg;
	const size_t ne = x->m->ne;
	const uint32_t lo = rg->bptr[b], hi = rg->bptr[b + 1];
	v4d w0[8], w1[8];
#pragma GCC unroll 8
	for (size_t i = 0; i < N; i++) w0[i] = w1[i] = v4_set1(0);
	uint32_t e = lo;
	for (; e + 1 < hi; e += 2) {
		const v4d p0 = v4_load(rg->bphi + (size_t)e * MK_LANES), p1 = v4_load(rg->bphi + (size_t)(e + 1) * MK_LANES);
		const double *W0 = x->W + (size_t)rg->breg[e] * ne, *W1 = x->W + (size_t)rg->breg[e + 1] * ne;
#pragma GCC unroll 8
		for (size_t i = 0; i < N; i++)
			if (i < ne) {
				w0[i] += p0 * W0[i];
				w1[i] += p1 * W1[i];
			}
	}
	if (e < hi) {
		const v4d p0 = v4_load(rg->bphi + (size_t)e * MK_LANES);
		const double *W0 = x->W + (size_t)rg->breg[e] * ne;
#pragma GCC unroll 8
		for (size_t i = 0; i < N; i++)
			if (i < ne) w0[i] += p0 * W0[i];
	}
#pragma GCC unroll 8
	for (size_t i = 0; i < N; i++)
		if (i < ne) v4_store(wl + 4 * i, w0[i] + w1[i]);
}

MK_INLINE void lane_weights(const rsweep *x, size_t b, double *restrict wl)
{
	const size_t ne = x->m->ne;
	if (ne <= 4) lane_weights_upto(x, b, wl, 4);
	else if (ne <= 8) lane_weights_upto(x, b, wl, 8);
	else lane_weights_any(x, b, wl);
}

/* The rest pose as an implicit example (regions.h: rest, tied): S_t
 * gains c I, c = 1 - sum_i tied_i w_t,i, so f = R S_t gains c R; R and Jr
 * depend on log R only and stay. */
MK_INLINE void rest_blend(const rsweep *x, const double *wl, const v4d R[9], v4d S[9], v4d f[9])
{
	if (!x->rg->rest) return;
	v4d c = v4_set1(1.0);
	for (size_t i = 0; i < x->m->ne; i++) c -= x->rg->tied[i] * v4_load(wl + 4 * i);
	S[0] += c; S[4] += c; S[8] += c;
#pragma GCC unroll 9
	for (int q = 0; q < 9; q++) f[q] += c * R[q];
}

/* With the rest: df/dw_i = R ([u_i]x S + s_i - tied_i I), the plain
 * Jacobian less tied_i R. */
MK_INLINE void rest_jacobian(const rsweep *x, const v4d R[9], double *jac)
{
	if (!x->rg->rest) return;
	for (size_t i = 0; i < x->m->ne; i++)
#pragma GCC unroll 9
		for (int q = 0; q < 9; q++) {
			double *p = jac + (9 * i + (size_t)q) * MK_LANES;
			v4_store(p, v4_load(p) - x->rg->tied[i] * R[q]);
		}
}

/* --- right-hand sides ----------------------------------------------------- */

#ifndef MK_AHEAD
#define MK_AHEAD 4
#endif
/* Prefetches block b + MK_AHEAD's example data, operator and phi for the
 * right-hand-side pass (as sweep.c's: a block's loads come in one burst,
 * then a few hundred cycles of arithmetic leave the memory idle). */
MK_INLINE void prefetch_block(const rsweep *x, size_t b)
{
	const meshik_model *m = x->m;
	if (b + MK_AHEAD >= m->nblocks) return;
	const size_t len = m->ne * 12 * MK_LANES, nb = b + MK_AHEAD;
	const char *rs = (const char *)(m->rs + nb * len), *ob = (const char *)(m->opb + nb * 9 * MK_LANES);
	for (size_t q = 0; q < len * sizeof(double); q += 64) __builtin_prefetch(rs + q);
	for (size_t q = 0; q < 9 * MK_LANES * sizeof(double); q += 64) __builtin_prefetch(ob + q);
	__builtin_prefetch(x->rg->bphi + (size_t)x->rg->bptr[nb] * MK_LANES);
}

MK_CLONES static void rhs_blocks(rsweep *x, int tid, int n)
{
	const meshik_model *m = x->m;
	double *acc = acc4_of(x, tid), *wl = scratch_of(x, tid);
	size_t lo, hi;
	memset(acc, 0, 4 * m->nv * sizeof(double));
	mk_split(m->nblocks, tid, n, &lo, &hi);
	for (size_t b = lo; b < hi; b++) {
		v4d R[9], S[9], Jr[9], f[9];
		prefetch_block(x, b);
		lane_weights(x, b, wl);
		double *vc = x->ws->tri_cache + b * MK_VC * MK_LANES;
		v4_nl_block_lanes(m, b, wl, R, S, Jr, f, vc, 0);
		rest_blend(x, wl, R, S, f);
#pragma GCC unroll 16
		for (int q = 0; q < 9; q++) v4_store(vc + (7 + q) * MK_LANES, S[q]);
		v4_block_scatter_rhs4(m, b, f, acc);
	}
}

/* Columns 0..2: Gh^T f; column 3 + r nw + k ne + i: Gh^T phi_k (df/dw_i)_r,
 * for the regions k of each triangle only. */
MK_CLONES static void full_rhs_blocks(rsweep *x, int tid, int n)
{
	const meshik_model *m = x->m;
	const mk_regions *rg = x->rg;
	const size_t ne = m->ne, k = x->k, nw = x->nw;
	double *acc = acc_of(x, tid), *jac = scratch_of(x, tid), *wl = jac + 36 * ne;
	size_t lo, hi;
	memset(acc, 0, m->nv * k * sizeof(double));
	mk_split(m->nblocks, tid, n, &lo, &hi);
	for (size_t b = lo; b < hi; b++) {
		v4d R[9], S[9], Jr[9], f[9], g[6];
		lane_weights(x, b, wl);
		v4_nl_block_lanes(m, b, wl, R, S, Jr, f, NULL, 0);
		rest_blend(x, wl, R, S, f);
		v4_nl_block_jacobian(m, b, R, S, Jr, jac);
		rest_jacobian(x, R, jac);
		const double *ob = m->opb + b * 9 * MK_LANES;
		for (int q = 0; q < 6; q++) g[q] = v4_load(ob + q * MK_LANES);
		for (int l = 0; l < MK_LANES; l++) {
			size_t j = b * MK_LANES + (size_t)l;
			if (j >= m->nt) break;
			const uint32_t *t = m->tri + 3 * j;
			double *c0 = acc + t[0] * k, *c1 = acc + t[1] * k, *c2 = acc + t[2] * k;
			for (int r = 0; r < 3; r++) {
				double y0 = f[3 * r][l], y1 = f[3 * r + 1][l], y2 = f[3 * r + 2][l];
				double a1 = g[0][l] * y0 + g[2][l] * y1 + g[4][l] * y2, a2 = g[1][l] * y0 + g[3][l] * y1 + g[5][l] * y2;
				c1[r] += a1; c2[r] += a2; c0[r] -= a1 + a2;
			}
			for (uint32_t q = rg->ptr[j]; q < rg->ptr[j + 1]; q++) {
				const double p = rg->phi[q];
				const size_t base = 3 + (size_t)rg->reg[q] * ne;
				for (int r = 0; r < 3; r++)
					for (size_t i = 0; i < ne; i++) {
						const double *J = jac + (9 * i + 3 * (size_t)r) * MK_LANES + (size_t)l;
						double y0 = p * J[0], y1 = p * J[MK_LANES], y2 = p * J[2 * MK_LANES];
						double a1 = g[0][l] * y0 + g[2][l] * y1 + g[4][l] * y2;
						double a2 = g[1][l] * y0 + g[3][l] * y1 + g[5][l] * y2;
						size_t col = base + (size_t)r * nw + i;
						c1[col] += a1; c2[col] += a2; c0[col] -= a1 + a2;
					}
			}
		}
	}
}

static void rhs_triangles(void *arg, int tid, int n)
{
	rsweep *x = arg;
	if (x->jac) full_rhs_blocks(x, tid, n);
	else rhs_blocks(x, tid, n);
}

/* rhs_vertices for the 3 columns: the threads' rows of four summed into
 * bres (unless it holds them already: all rows, the fixed set is the
 * handles'), then B; its pointers in locals (sweep.c: rhs_vertices3). */
static void rhs_vertices3(const rsweep *x, size_t lo, size_t hi)
{
	const meshik_workspace *ws = x->ws;
	const size_t nv = x->m->nv;
	const int nthreads = threads_of(ws), cached = x->cached;
	const double *bfix = ws->bfix;
	const unsigned char *fixed = ws->fixed;
	double *bres = ws->bres, *B0 = ws->B3->x, *B1 = B0 + nv, *B2 = B1 + nv;
	for (size_t v = lo; v < hi; v++) {
		double s0, s1, s2;
		if (cached) {
			s0 = bres[3 * v]; s1 = bres[3 * v + 1]; s2 = bres[3 * v + 2];
		} else {
			const double *a = acc4_of(x, 0) + 4 * v;
			s0 = a[0]; s1 = a[1]; s2 = a[2];
			for (int t = 1; t < nthreads; t++) {
				a = acc4_of(x, t) + 4 * v;
				s0 += a[0]; s1 += a[1]; s2 += a[2];
			}
			bres[3 * v] = s0; bres[3 * v + 1] = s1; bres[3 * v + 2] = s2;
		}
		int f = fixed[v];
		B0[v] = f ? 0 : s0 + bfix[3 * v];
		B1[v] = f ? 0 : s1 + bfix[3 * v + 1];
		B2[v] = f ? 0 : s2 + bfix[3 * v + 2];
	}
}

/* The threads' rows summed into CHOLMOD's column-major block, bfix added
 * to the pose columns, fixed rows zero (sweep.c: rhs_vertices). */
static void rhs_vertices(void *arg, int tid, int n)
{
	rsweep *x = arg;
	meshik_workspace *ws = x->ws;
	const size_t k = x->k, nv = x->m->nv;
	double *B = ws->Bk->x;
	int nthreads = threads_of(ws);
	size_t lo, hi;
	mk_split(nv, tid, n, &lo, &hi);
	if (k == 3) {
		rhs_vertices3(x, lo, hi);
		return;
	}
	for (size_t v = lo; v < hi; v++) {
		for (size_t col = 0; col < k; col++) {
			double s = 0;
			if (!ws->fixed[v]) {
				s = col < 3 ? ws->bfix[3 * v + col] : 0;
				for (int t = 0; t < nthreads; t++) s += acc_of(x, t)[v * k + col];
			}
			B[col * nv + v] = s;
		}
	}
}

/* The weights cache holds the sweep of these regions at W: the key is the
 * model, the regions' id in the mode (no paper mode is that large) and W. */
static int cache_holds(const meshik_workspace *ws, const meshik_model *m, const mk_regions *rg, const double *W)
{
	return ws->cache_model == m && ws->cache_mode == MK_CACHE_REGIONS + (int)rg->id &&
	       memcmp(ws->cache_w, W, rg->K * m->ne * sizeof(double)) == 0;
}

void mk_rsweep_rhs(meshik_workspace *ws, const meshik_model *m, const mk_regions *rg, const double *W)
{
	rsweep x = {.ws = ws, .m = m, .rg = rg, .W = W, .nw = rg->K * m->ne, .k = 3};
	x.cached = cache_holds(ws, m, rg, W);
	if (!x.cached) {
		meshik_model_release(ws->cache_model); /* tri_cache and bres are rewritten */
		ws->cache_model = NULL;
		mk_ws_parallel(ws, rhs_triangles, &x);
	}
	mk_ws_parallel(ws, rhs_vertices, &x);
	if (!x.cached) {
		ws->cache_model = meshik_model_retain((meshik_model *)m);
		ws->cache_mode = MK_CACHE_REGIONS + (int)rg->id;
		memcpy(ws->cache_w, W, x.nw * sizeof(double));
	}
}

void mk_rsweep_full_rhs(meshik_workspace *ws, const meshik_model *m, const mk_regions *rg, const double *W)
{
	size_t nw = rg->K * m->ne;
	rsweep x = {.ws = ws, .m = m, .rg = rg, .W = W, .nw = nw, .k = 3 * (nw + 1), .jac = 1};
	mk_ws_parallel(ws, rhs_triangles, &x);
	mk_ws_parallel(ws, rhs_vertices, &x);
}

/* --- energy and gradient at an exact pose --------------------------------- */

/* Block b's edge vectors p1 - p0 and p2 - p0 per coordinate (pos: 3 a
 * vertex; lanes past the last triangle repeat it) and valid (1 in the
 * lanes of real triangles, else 0), built from whole scalars: lane by lane
 * stores into a vector and its reload stall on store forwarding (sweep.c:
 * block_edges). */
MK_INLINE void block_edges(const meshik_model *m, size_t b, const double *pos, v4d e1[3], v4d e2[3], v4d *valid)
{
	const size_t j0 = b * MK_LANES, left = m->nt - j0;
	const double *p0[MK_LANES], *p1[MK_LANES], *p2[MK_LANES];
#pragma GCC unroll 4
	for (int l = 0; l < MK_LANES; l++) {
		size_t j = j0 + (size_t)l, jj = j < m->nt ? j : m->nt - 1;
		const uint32_t *t = m->tri + 3 * jj;
		p0[l] = pos + 3 * (size_t)t[0];
		p1[l] = pos + 3 * (size_t)t[1];
		p2[l] = pos + 3 * (size_t)t[2];
	}
#pragma GCC unroll 3
	for (int r = 0; r < 3; r++) {
		v4d a = {p0[0][r], p0[1][r], p0[2][r], p0[3][r]};
		e1[r] = (v4d){p1[0][r], p1[1][r], p1[2][r], p1[3][r]} - a;
		e2[r] = (v4d){p2[0][r], p2[1][r], p2[2][r], p2[3][r]} - a;
	}
	*valid = (v4d){1.0, left > 1 ? 1.0 : 0.0, left > 2 ? 1.0 : 0.0, left > 3 ? 1.0 : 0.0};
}

/* -<df/dw_i, res> for example i's record rec (v4_nl_block_gradient's sum)
 * and, with the rest, + tied_i <R, res> (t). */
MK_INLINE v4d gradient_sum(const double *rec, const v4d q[3], const v4d A[9], int rest, double tied, v4d t)
{
	v4d s = v4_load(rec) * q[0] + v4_load(rec + MK_LANES) * q[1] + v4_load(rec + 2 * MK_LANES) * q[2];
#pragma GCC unroll 16
	for (int d = 0; d < 9; d++) s += v4_load(rec + (3 + d) * MK_LANES) * A[d];
	v4d l = v4_set1(0) - s;
	if (rest) l = l + tied * t;
	return l;
}

/* g4 (4 a weight unknown, region-major: grad per lane) += phi_k(t)
 * df_t/dW_ki . res for block b's regions k: v4_nl_block_gradient and
 * rest_gradient for example i, then at once into the block's regions
 * (padded lanes have res = 0), the per-example sums kept in a register
 * instead of stored, reloaded and scattered from a scratch row (the same
 * operations in the same order). */
MK_INLINE void region_gradient(const rsweep *x, size_t b, const v4d R[9], const v4d S[9], const v4d Jr[9],
                               const v4d res[9], double *g4)
{
	const meshik_model *m = x->m;
	const mk_regions *rg = x->rg;
	const size_t ne = m->ne;
	const uint32_t e0 = rg->bptr[b], e1 = rg->bptr[b + 1];
	v4d A[9], q[3], t = v4_set1(0);
	v4_block_gradient_parts(R, S, Jr, res, A, q);
	if (rg->rest)
#pragma GCC unroll 9
		for (int c = 0; c < 9; c++) t += R[c] * res[c];
	const double *rec = m->rs + b * ne * 12 * MK_LANES;
	if (ne <= 8) {
		/* all of the block's sums first, then the regions outside and the
		 * examples inside, unrolled: no data-dependent inner exit */
		v4d l[8];
#pragma GCC unroll 8
		for (size_t i = 0; i < 8; i++)
			l[i] = i < ne ? gradient_sum(rec + i * 12 * MK_LANES, q, A, rg->rest, rg->tied[i], t) : v4_set1(0);
		for (uint32_t e = e0; e < e1; e++) {
			const v4d p = v4_load(rg->bphi + (size_t)e * MK_LANES);
			double *gk = g4 + (size_t)rg->breg[e] * ne * 4;
#pragma GCC unroll 8
			for (size_t i = 0; i < 8; i++)
				if (i < ne) v4_store(gk + 4 * i, v4_load(gk + 4 * i) + p * l[i]);
		}
		return;
	}
	for (size_t i = 0; i < ne; i++, rec += 12 * MK_LANES) {
		v4d l = gradient_sum(rec, q, A, rg->rest, rg->tied[i], t);
		for (uint32_t e = e0; e < e1; e++) {
			double *gk = g4 + ((size_t)rg->breg[e] * ne + i) * 4;
			v4_store(gk, v4_load(gk) + v4_load(rg->bphi + (size_t)e * MK_LANES) * l);
		}
	}
}

MK_CLONES static void residual_blocks(rsweep *x, int tid, int n)
{
	const meshik_model *m = x->m;
	const size_t ne = m->ne, nw = x->nw;
	double *part = part_of(x, tid), *grad = part + 1;
	double *wl = scratch_of(x, tid) + 4 * ne, *g4 = wl + 4 * ne; /* g4: grad per lane */
	v4d E = v4_set1(0);
	size_t lo, hi;
	memset(g4, 0, 4 * nw * sizeof(double));
	mk_split(m->nblocks, tid, n, &lo, &hi);
	for (size_t b = lo; b < hi; b++) {
		const double *ob = m->opb + b * 9 * MK_LANES;
		v4d R[9], S[9], Jr[9], f[9], g[6], d[3], e1[3], e2[3], res[9], valid;
		if (x->cached) {
			v4_nl_block_kept(x->ws->tri_cache + b * MK_VC * MK_LANES, R, S, Jr, f);
		} else {
			lane_weights(x, b, wl);
			v4_nl_block_lanes(m, b, wl, R, S, Jr, f, NULL, 0);
			rest_blend(x, wl, R, S, f);
		}
#pragma GCC unroll 16
		for (int q = 0; q < 6; q++) g[q] = v4_load(ob + q * MK_LANES);
#pragma GCC unroll 16
		for (int q = 0; q < 3; q++) d[q] = v4_load(ob + (6 + q) * MK_LANES);
		block_edges(m, b, x->pos, e1, e2, &valid);
#pragma GCC unroll 16
		for (int r = 0; r < 3; r++) {
			v4d df = d[0] * f[3 * r] + d[1] * f[3 * r + 1] + d[2] * f[3 * r + 2];
#pragma GCC unroll 16
			for (int q = 0; q < 3; q++) {
				v4d rq = g[2 * q] * e1[r] + g[2 * q + 1] * e2[r] - (f[3 * r + q] - d[q] * df);
				res[3 * r + q] = rq * valid;
				E += res[3 * r + q] * res[3 * r + q];
			}
		}
		region_gradient(x, b, R, S, Jr, res, g4);
	}
	for (size_t c = 0; c < nw; c++) grad[c] = (g4[4 * c] + g4[4 * c + 1]) + (g4[4 * c + 2] + g4[4 * c + 3]);
	part[0] = E[0] + E[1] + E[2] + E[3];
}

static void residual_triangles(void *arg, int tid, int n)
{
	residual_blocks(arg, tid, n);
}

double mk_rsweep_residual(meshik_workspace *ws, const meshik_model *m, const mk_regions *rg, const double *W,
                          const double *pos, double *grad)
{
	size_t nw = rg->K * m->ne;
	rsweep x = {.ws = ws, .m = m, .rg = rg, .W = W, .nw = nw, .pos = pos};
	x.cached = cache_holds(ws, m, rg, W);
	mk_ws_parallel(ws, residual_triangles, &x);
	double E = 0;
	memset(grad, 0, nw * sizeof(double));
	for (int t = 0; t < threads_of(ws); t++) {
		const double *part = part_of(&x, t);
		E += part[0];
		for (size_t i = 0; i < nw; i++) grad[i] += part[1 + i];
	}
	return E;
}

/* --- the full iteration's reduced system ---------------------------------- */

static void full_rows(void *arg, int tid, int n)
{
	rsweep *x = arg;
	meshik_workspace *ws = x->ws;
	size_t nv = x->m->nv, k = x->k, lo, hi;
	mk_split(nv, tid, n, &lo, &hi);
	for (size_t v = lo; v < hi; v++) {
		double *row = ws->rows + v * k;
		if (ws->fixed[v])
			for (size_t col = 0; col < k; col++) row[col] = col < 3 ? ws->cval[3 * v + col] : 0;
		else
			for (size_t col = 0; col < k; col++) row[col] = x->X[col][v];
		for (int r = 0; r < 3; r++) x->pos_out[3 * v + r] = row[r];
	}
}

static void flush_block(const double *D, const double *a, int rows, int ld, int nw, double *N, double *grad)
{
	if (rows == 0) return;
	const double one = 1.0;
	const int inc = 1;
	dsyrk_("U", "T", &nw, &rows, &one, D, &ld, &one, N, &nw);
	dgemv_("T", &rows, &nw, &one, D, &ld, a, &inc, &one, grad, &inc);
}

/* D = Gh Z - P phi J for every column of Z (Z is dense over the vertices,
 * so every triangle has a row in every column), a the residual. */
MK_CLONES static void full_reduce_blocks(rsweep *x, int tid, int n)
{
	meshik_workspace *ws = x->ws;
	const meshik_model *m = x->m;
	const mk_regions *rg = x->rg;
	const size_t ne = m->ne, k = x->k, nw = x->nw, K = rg->K;
	const int ld = 9 * MK_CHUNK;
	double *jac = scratch_of(x, tid), *a = jac + 36 * ne, *D = a + ld, *wl = D + nw * (size_t)ld, *phib = wl + 4 * ne;
	double *part = part_of(x, tid), *grad = part + 1, *N = grad + nw;
	v4d E = v4_set1(0);
	int rows = 0;
	size_t lo, hi;
	memset(grad, 0, (nw + nw * nw) * sizeof(double));
	mk_split(m->nblocks, tid, n, &lo, &hi);
	for (size_t b = lo; b < hi; b++) {
		v4d R[9], S[9], Jr[9], f[9], g[6], d[3], valid;
		lane_weights(x, b, wl);
		v4_nl_block_lanes(m, b, wl, R, S, Jr, f, NULL, 0);
		rest_blend(x, wl, R, S, f);
		v4_nl_block_jacobian(m, b, R, S, Jr, jac);
		rest_jacobian(x, R, jac);
		const double *ob = m->opb + b * 9 * MK_LANES;
		for (int q = 0; q < 6; q++) g[q] = v4_load(ob + q * MK_LANES);
		for (int q = 0; q < 3; q++) d[q] = v4_load(ob + (6 + q) * MK_LANES);
		const double *x0[MK_LANES], *x1[MK_LANES], *x2[MK_LANES];
		memset(phib, 0, 4 * K * sizeof(double));
		for (int l = 0; l < MK_LANES; l++) {
			size_t j = b * MK_LANES + (size_t)l, jj = j < m->nt ? j : m->nt - 1;
			const uint32_t *t = m->tri + 3 * jj;
			x0[l] = ws->rows + t[0] * k; x1[l] = ws->rows + t[1] * k; x2[l] = ws->rows + t[2] * k;
			valid[l] = j < m->nt ? 1.0 : 0.0;
			for (uint32_t q = rg->ptr[jj]; q < rg->ptr[jj + 1]; q++) phib[4 * (size_t)rg->reg[q] + (size_t)l] = rg->phi[q];
		}
		for (size_t col = 0; col < k; col++) {
			size_t c3 = col - 3, rem = col < 3 ? 0 : c3 % nw;
			int r = col < 3 ? (int)col : (int)(c3 / nw);
			v4d e1, e2, y[3];
			for (int l = 0; l < MK_LANES; l++) {
				e1[l] = x1[l][col] - x0[l][col];
				e2[l] = x2[l][col] - x0[l][col];
			}
			if (col < 3) {
				for (int c = 0; c < 3; c++) y[c] = f[3 * r + c];
			} else {
				v4d p = v4_load(phib + 4 * (rem / ne));
				const double *J = jac + (9 * (rem % ne) + 3 * (size_t)r) * MK_LANES;
				for (int c = 0; c < 3; c++) y[c] = p * v4_load(J + (size_t)c * MK_LANES);
			}
			v4d dy = d[0] * y[0] + d[1] * y[1] + d[2] * y[2];
			for (int c = 0; c < 3; c++) {
				v4d res = (g[2 * c] * e1 + g[2 * c + 1] * e2 - (y[c] - d[c] * dy)) * valid;
				size_t row = (size_t)rows + (3 * (size_t)r + (size_t)c) * MK_LANES;
				if (col < 3) {
					v4_store(a + row, res);
					E += res * res;
				} else {
					v4_store(D + rem * (size_t)ld + row, res);
				}
			}
		}
		rows += 9 * MK_LANES;
		if (rows == ld) {
			flush_block(D, a, rows, ld, (int)nw, N, grad);
			rows = 0;
		}
	}
	flush_block(D, a, rows, ld, (int)nw, N, grad);
	part[0] = E[0] + E[1] + E[2] + E[3];
}

static void full_triangles(void *arg, int tid, int n)
{
	full_reduce_blocks(arg, tid, n);
}

double mk_rsweep_full_reduce(meshik_workspace *ws, const meshik_model *m, const mk_regions *rg, const double *W,
                             const double *const *X, double *pos, double *N, double *grad)
{
	const size_t nw = rg->K * m->ne;
	rsweep x = {.ws = ws, .m = m, .rg = rg, .W = W, .nw = nw, .k = 3 * (nw + 1), .X = X, .pos_out = pos};
	mk_ws_parallel(ws, full_rows, &x);
	mk_ws_parallel(ws, full_triangles, &x);
	double E = 0;
	memset(grad, 0, nw * sizeof(double));
	memset(N, 0, nw * nw * sizeof(double));
	for (int t = 0; t < threads_of(ws); t++) {
		const double *part = part_of(&x, t);
		E += part[0];
		for (size_t i = 0; i < nw; i++) grad[i] += part[1 + i];
		for (size_t i2 = 0; i2 < nw; i2++)
			for (size_t i = 0; i <= i2; i++) N[i2 * nw + i] += part[1 + nw + i2 * nw + i];
	}
	for (size_t i2 = 0; i2 < nw; i2++)
		for (size_t i = 0; i < i2; i++) N[i * nw + i2] = N[i2 * nw + i];
	return E;
}

void mk_rsweep_acc_rows(const meshik_workspace *ws, const meshik_model *m, const mk_regions *rg,
                        const uint32_t *verts, size_t count, double *out)
{
	const size_t nw = rg->K * m->ne, k = 3 * (nw + 1);
	int n = threads_of(ws);
	if (n < 1) n = 1;
	for (size_t a = 0; a < count; a++)
		for (size_t c = 0; c < 3 * nw; c++) {
			double s = 0;
			for (int t = 0; t < n; t++) s += ws->acc[(size_t)t * ws->cap_nv * ws->cap_k + verts[a] * k + 3 + c];
			out[a * 3 * nw + c] = s;
		}
}

/* --- the reference (scalar) feature space ---------------------------------- */

void mk_regions_features(const meshik_model *m, const mk_regions *rg, const double *W, double *f, double *jac)
{
	const size_t ne = m->ne, nt = m->nt, nw = rg->K * ne;
	double wt[64], jt[9 * 64]; /* ne <= 64: the tests' models */
	if (jac) memset(jac, 0, 9 * nt * nw * sizeof *jac);
	for (size_t j = 0; j < nt; j++) {
		for (size_t i = 0; i < ne && i < 64; i++) wt[i] = 0;
		for (uint32_t q = rg->ptr[j]; q < rg->ptr[j + 1]; q++)
			for (size_t i = 0; i < ne && i < 64; i++) wt[i] += rg->phi[q] * W[(size_t)rg->reg[q] * ne + i];
		double R[9], S[9], Jr[9], fj[9];
		mk_nl_tri(m, j, wt, R, S, Jr, fj);
		double c = 1.0; /* the rest pose's weight (regions.h: rest) */
		for (size_t i = 0; i < ne && i < 64; i++) c -= rg->tied[i] * wt[i];
		if (rg->rest) {
			S[0] += c; S[4] += c; S[8] += c;
			for (int q = 0; q < 9; q++) fj[q] += c * R[q];
		}
		if (f) memcpy(f + 9 * j, fj, sizeof fj);
		if (!jac) continue;
		mk_nl_tri_jacobian(m, j, R, S, Jr, jt);
		if (rg->rest)
			for (size_t i = 0; i < ne && i < 64; i++)
				for (int q = 0; q < 9; q++) jt[9 * i + (size_t)q] -= rg->tied[i] * R[q];
		for (uint32_t q = rg->ptr[j]; q < rg->ptr[j + 1]; q++)
			for (size_t i = 0; i < ne && i < 64; i++)
				for (int c = 0; c < 9; c++)
					jac[((size_t)rg->reg[q] * ne + i) * 9 * nt + 9 * j + (size_t)c] = rg->phi[q] * jt[9 * i + (size_t)c];
	}
}
