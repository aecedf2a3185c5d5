/*
 * sweep.c - the passes over triangles and vertices that make up an
 * iteration, run on the work space's threads.
 *
 * A quasi-Newton iteration (solver.c) needs, at weights w:
 *   - the right-hand sides Gh^T f_r(w), r = x, y, z (mk_sweep_rhs);
 *   - after the solve, the exact pose (mk_sweep_pose) and at it the energy
 *     and the exact gradient in w, -sum_j <dT_j/dw, residual_j>
 *     (mk_sweep_residual). The gradient never forms the Jacobian
 *     (featblock.h: v4_nl_block_gradient), so a sweep costs one exp and
 *     about 12 ne flops per triangle beyond the residual.
 * A full iteration (the Gauss-Newton matrix in w) also solves for
 * Z = K^{-1} Gh^T J, 3 ne more columns (mk_sweep_full_rhs, and
 * mk_sweep_full_reduce for D = Gh Z - P J and N = D^T D through BLAS). In
 * the nonlinear space with hard handles N is formed as the Schur
 * complement instead (mk_sweep_full_rhs_gram sums (P J)^T (P J) where the
 * right-hand sides are made, mk_sweep_full_schur subtracts Z^T C over
 * the vertices): no second pass computes J and D over the triangles.
 *
 * The nonlinear space runs four triangles at a time (featblock.h); the
 * scalar loops below serve the linear space, whose features are a blend
 * of stored arrays.
 *
 * Layout: a triangle's features are visited once per sweep, its example
 * data (featspace.c) is interleaved in blocks of four, and right-hand sides are
 * summed per thread in vertex-major rows (one cache line per corner for
 * all columns), then reduced and transposed into CHOLMOD's column-major
 * blocks in a pass over vertices. Triangles are split by index range
 * between threads; each thread writes only its own buffers.
 */
#include "core.h"
#include "featblock.h"

#include <math.h>
#include <string.h>

/* BLAS (OpenBLAS, the one CHOLMOD uses), Fortran interface. */
void dsyrk_(const char *uplo, const char *trans, const int *n, const int *k, const double *alpha, const double *a,
            const int *lda, const double *beta, double *c, const int *ldc);
void dgemv_(const char *trans, const int *m, const int *n, const double *alpha, const double *a, const int *lda,
            const double *x, const int *incx, const double *beta, double *y, const int *incy);

#define MK_CHUNK 256 /* triangles per BLAS block in mk_sweep_full_reduce (workspace.c sizes it) */

/* The block sweeps, compiled three times: for AVX-512 (x86-64-v4: the
 * same 4-wide vectors, but 32 registers instead of 16, so a block's R, S,
 * Jr, f and residual stay out of the stack; horse gradient pass 0.40 ->
 * 0.32 ms, lion 0.34 -> 0.26, the same bits as v3), for AVX2 + FMA
 * (x86-64-v3) and for the baseline, picked once at load time. Contraction
 * into FMA changes results by rounding only. */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define MK_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default"), optimize("fp-contract=fast", "no-math-errno")))
#else
#define MK_CLONES
#endif


typedef struct sweep_ctx {
	meshik_workspace *ws;
	const meshik_model *m;
	meshik_mode mode;
	const double *w;
	const double *prev;
	double *pos;
	size_t k;          /* columns of the pass */
	int with_jacobian; /* full passes: the Jacobian columns too */
	int gram;          /* mk_sweep_full_rhs_gram: sum (P J)^T (P J) too */
	int cached;        /* the weights cache holds w: read it, no exp */
	const double *const *Xcol; /* mk_sweep_pose: column r of the solution */
	const double *const *Xk;   /* mk_sweep_full_reduce: column c of the solution */
	const double *dx;          /* mk_sweep_residual_dir: the pose response (nv) */
	double dq[3];              /* and its direction in x, y, z */
} sweep_ctx;

static double *thread_acc(const sweep_ctx *x, int tid)
{
	return x->ws->acc + (size_t)tid * x->ws->cap_nv * x->ws->cap_k;
}

/* The nonlinear 3-column sweep's rows of four (x, y, z, 0 a vertex;
 * featblock.h: v4_block_scatter_rhs4) in thread tid's block, 32-byte
 * aligned (the block holds nv k >= 6 nv values). */
static double *thread_acc4(const sweep_ctx *x, int tid)
{
	uintptr_t a = (uintptr_t)thread_acc(x, tid);
	return (double *)((a + 31) & ~(uintptr_t)31);
}

static double *thread_partial(const sweep_ctx *x, int tid)
{
	size_t ne = x->ws->cap_ne;
	return x->ws->partial + (size_t)tid * (2 + ne + ne * ne);
}

/* Linear space: f_j = mean_j + sum w_i dfeat_ij. */
static void linear_feature(const meshik_model *m, size_t j, const double *w, double f[9])
{
	const size_t F = 9 * m->nt;
	memcpy(f, m->mean + 9 * j, 9 * sizeof(double));
	for (size_t i = 0; i < m->ne; i++) {
		const double *d = m->dfeat + i * F + 9 * j;
		for (int q = 0; q < 9; q++) f[q] += w[i] * d[q];
	}
}

/* Linear space: f_j and its (constant) Jacobian, df_j/dw_i at jac + 9 i. */
static void linear_feature_jacobian(const meshik_model *m, size_t j, const double *w, double f[9], double *jac)
{
	linear_feature(m, j, w, f);
	for (size_t i = 0; i < m->ne; i++) memcpy(jac + 9 * i, m->dfeat + i * 9 * m->nt + 9 * j, 9 * sizeof(double));
}

/* Adds Gh_j^T y (y: one row of a feature, 3 values) to column `col` of the
 * vertex-major block acc (row length k) at the triangle's corners. */
static inline void scatter_GT(const mk_tri_op *op, const uint32_t *t, const double *y, double *acc, size_t k,
                              size_t col)
{
	const double *g = op->g;
	double a1 = g[0] * y[0] + g[2] * y[1] + g[4] * y[2];
	double a2 = g[1] * y[0] + g[3] * y[1] + g[5] * y[2];
	acc[t[1] * k + col] += a1;
	acc[t[2] * k + col] += a2;
	acc[t[0] * k + col] -= a1 + a2;
}

/* One row of the residual: Gh e - P y for the edges (e1, e2) and a feature
 * row y, into out[0..2]. */
static inline void residual_row(const mk_tri_op *op, double e1, double e2, const double *y, double *out)
{
	const double *g = op->g, *d = op->d;
	double dy = d[0] * y[0] + d[1] * y[1] + d[2] * y[2];
	for (int c = 0; c < 3; c++) out[c] = g[2 * c] * e1 + g[2 * c + 1] * e2 - (y[c] - d[c] * dy);
}

/* --- right-hand sides ---------------------------------------------------- */

/* The 3-column sweep of the nonlinear space, four triangles at a time:
 * Gh^T f into the thread's rows, and the transcendental part of each
 * feature (v and the exp coefficients, 7 numbers) into the weights cache:
 * the gradient sweep at the same weights rebuilds R, S, Jr and f from
 * them and the example data it reads anyway (cheaper than storing and
 * reloading all 36). */
#ifndef MK_AHEAD
#define MK_AHEAD 4
#endif
/* Prefetches block b + MK_AHEAD's example data and operator for the
 * right-hand-side pass: a block's loads come in one burst, then a few
 * hundred cycles of arithmetic leave the memory idle. Without it the
 * elephant's pass (example data far beyond the caches) took 2.9 ms
 * instead of 1.5-1.7 (4 examples; 10: 5.6 -> 2.9); the horse's, in cache,
 * is unchanged. The gradient pass, bound by its arithmetic, got slower
 * with it (horse 0.38 -> 0.42 ms) and does without. */
MK_INLINE void prefetch_block(const meshik_model *m, size_t b)
{
	if (b + MK_AHEAD >= m->nblocks) return;
	const size_t len = m->ne * 12 * MK_LANES;
	const char *rs = (const char *)(m->rs + (b + MK_AHEAD) * len), *ob = (const char *)(m->opb + (b + MK_AHEAD) * 9 * MK_LANES);
	for (size_t q = 0; q < len * sizeof(double); q += 64) __builtin_prefetch(rs + q);
	for (size_t q = 0; q < 9 * MK_LANES * sizeof(double); q += 64) __builtin_prefetch(ob + q);
}

MK_CLONES static void rhs_blocks(sweep_ctx *x, int tid, int n)
{
	const meshik_model *m = x->m;
	double *acc = thread_acc4(x, tid);
	size_t lo, hi;
	memset(acc, 0, 4 * m->nv * sizeof(double));
	mk_split(m->nblocks, tid, n, &lo, &hi);
	for (size_t b = lo; b < hi; b++) {
		v4d R[9], S[9], Jr[9], f[9];
		double *vc = x->ws->tri_cache + b * MK_VC * MK_LANES;
		prefetch_block(m, b);
		v4_nl_block(m, b, x->w, R, S, Jr, f, vc, 0);
#pragma GCC unroll 16
		for (int q = 0; q < 9; q++) v4_store(vc + (7 + q) * MK_LANES, S[q]);
		v4_block_scatter_rhs4(m, b, f, acc);
	}
}

/* Rows (3 r + c) MK_LANES + lane of a block's P J (P y = y - d (d . y),
 * the condensed operator's projection of a feature row), column i at
 * i ld, from row `row` of the chunk; lanes past the last triangle are 0. */
MK_CLONES static void gram_rows(const meshik_model *m, const double *jac, const double *ob, int lanes,
                                double *PJ, int row, int ld)
{
	const size_t ne = m->ne;
	v4d d[3], valid;
	for (int q = 0; q < 3; q++) d[q] = v4_load(ob + (6 + q) * MK_LANES);
	for (int l = 0; l < MK_LANES; l++) valid[l] = l < lanes ? 1.0 : 0.0;
	for (size_t i = 0; i < ne; i++)
		for (int r = 0; r < 3; r++) {
			const double *J = jac + 9 * i * MK_LANES + 3 * (size_t)r * MK_LANES;
			v4d y0 = v4_load(J), y1 = v4_load(J + MK_LANES), y2 = v4_load(J + 2 * MK_LANES);
			v4d dy = d[0] * y0 + d[1] * y1 + d[2] * y2;
			double *out = PJ + i * (size_t)ld + (size_t)row + 3 * (size_t)r * MK_LANES;
			v4_store(out, (y0 - d[0] * dy) * valid);
			v4_store(out + MK_LANES, (y1 - d[1] * dy) * valid);
			v4_store(out + 2 * MK_LANES, (y2 - d[2] * dy) * valid);
		}
}

/* N (upper, column-major) += PJ^T PJ for one chunk of rows. */
static void flush_gram(const double *PJ, int rows, int ld, int ne, double *N)
{
	if (rows == 0) return;
	const double one = 1.0;
	dsyrk_("U", "T", &ne, &rows, &one, PJ, &ld, &one, N, &ne);
}

/* The full iteration's right-hand sides in the nonlinear space, four
 * triangles at a time: Gh^T f (columns 0..2) and Gh^T (df/dw_i) (columns
 * 3 + r ne + i) into the thread's vertex-major rows. */
MK_CLONES static void full_rhs_blocks(sweep_ctx *x, int tid, int n)
{
	const meshik_model *m = x->m;
	const size_t ne = m->ne, k = x->k;
	const int ld = 9 * MK_CHUNK;
	double *acc = thread_acc(x, tid);
	double *jac = x->ws->tri_buf + (size_t)tid * x->ws->tri_buf_each; /* 9 ne vectors */
	double *PJ = jac + 36 * ne + ld; /* the chunk of rows of P J (full_reduce_blocks' D) */
	double *N = thread_partial(x, tid) + 1 + ne;
	int rows = 0;
	size_t lo, hi;
	memset(acc, 0, m->nv * k * sizeof(double));
	if (x->gram) memset(N, 0, ne * ne * sizeof(double));
	mk_split(m->nblocks, tid, n, &lo, &hi);
	for (size_t b = lo; b < hi; b++) {
		v4d R[9], S[9], Jr[9], f[9], g[6];
		v4_nl_block(m, b, x->w, R, S, Jr, f, NULL, 0);
		v4_nl_block_jacobian(m, b, R, S, Jr, jac);
		const double *ob = m->opb + b * 9 * MK_LANES;
		for (int q = 0; q < 6; q++) g[q] = v4_load(ob + q * MK_LANES);
		int lanes = (int)(m->nt - b * MK_LANES < MK_LANES ? m->nt - b * MK_LANES : MK_LANES);
		if (x->gram) {
			gram_rows(m, jac, ob, lanes, PJ, rows, ld);
			rows += 9 * MK_LANES;
			if (rows == ld) {
				flush_gram(PJ, rows, ld, (int)ne, N);
				rows = 0;
			}
		}
		for (size_t col = 0; col < k; col++) {
			int r = col < 3 ? (int)col : (int)((col - 3) / ne);
			v4d y0, y1, y2;
			if (col < 3) {
				y0 = f[3 * r]; y1 = f[3 * r + 1]; y2 = f[3 * r + 2];
			} else {
				const double *J = jac + 9 * ((col - 3) % ne) * MK_LANES + 3 * (size_t)r * MK_LANES;
				y0 = v4_load(J); y1 = v4_load(J + MK_LANES); y2 = v4_load(J + 2 * MK_LANES);
			}
			v4d a1 = g[0] * y0 + g[2] * y1 + g[4] * y2, a2 = g[1] * y0 + g[3] * y1 + g[5] * y2;
			for (int l = 0; l < lanes; l++) {
				const uint32_t *t = m->tri + 3 * (b * MK_LANES + (size_t)l);
				acc[t[1] * k + col] += a1[l];
				acc[t[2] * k + col] += a2[l];
				acc[t[0] * k + col] -= a1[l] + a2[l];
			}
		}
	}
	if (x->gram) flush_gram(PJ, rows, ld, (int)ne, N);
}

static void rhs_triangles(void *arg, int tid, int n)
{
	sweep_ctx *x = arg;
	if (x->mode == MESHIK_NONLINEAR) {
		if (x->with_jacobian) full_rhs_blocks(x, tid, n);
		else rhs_blocks(x, tid, n);
		return;
	}
	const meshik_model *m = x->m;
	size_t k = x->k, lo, hi;
	double *acc = thread_acc(x, tid);
	double *jac = x->ws->tri_buf + (size_t)tid * x->ws->tri_buf_each;
	memset(acc, 0, m->nv * k * sizeof(double));
	mk_split(m->nt, tid, n, &lo, &hi);
	for (size_t j = lo; j < hi; j++) {
		const uint32_t *t = m->tri + 3 * j;
		const mk_tri_op *op = m->op + j;
		double f[9];
		if (x->with_jacobian) {
			linear_feature_jacobian(m, j, x->w, f, jac);
		} else {
			/* the 3-column sweep leaves f for the gradient sweep */
			linear_feature(m, j, x->w, f);
			memcpy(x->ws->tri_cache + 9 * j, f, sizeof f);
		}
		for (int r = 0; r < 3; r++) scatter_GT(op, t, f + 3 * r, acc, k, (size_t)r);
		if (!x->with_jacobian) continue;
		for (int r = 0; r < 3; r++)
			for (size_t i = 0; i < m->ne; i++)
				scatter_GT(op, t, jac + 9 * i + 3 * r, acc, k, 3 + (size_t)r * m->ne + i);
	}
}

/* rhs_vertices for the 3 columns: the threads' sums into bres (unless
 * it holds them already), then B. One pass with its pointers in locals
 * (the loop that went through ws and thread_acc per value cost a fifth of
 * the triangle pass). */
static void rhs_vertices3(const sweep_ctx *x, size_t lo, size_t hi)
{
	const meshik_workspace *ws = x->ws;
	const size_t nv = x->m->nv;
	const int nthreads = ws->use < ws->threads ? ws->use : ws->threads, cached = x->cached;
	const int four = x->mode == MESHIK_NONLINEAR; /* rows of four (rhs_blocks) or of three */
	const double *bfix = ws->bfix;
	const unsigned char *fixed = ws->fixed;
	double *bres = ws->bres, *B0 = ws->B3->x, *B1 = B0 + nv, *B2 = B1 + nv;
	for (size_t v = lo; v < hi; v++) {
		double s0, s1, s2;
		if (cached) {
			s0 = bres[3 * v]; s1 = bres[3 * v + 1]; s2 = bres[3 * v + 2];
		} else {
			size_t row = four ? 4 * v : 3 * v;
			const double *a = (four ? thread_acc4(x, 0) : thread_acc(x, 0)) + row;
			s0 = a[0]; s1 = a[1]; s2 = a[2];
			for (int t = 1; t < nthreads; t++) {
				a = (four ? thread_acc4(x, t) : thread_acc(x, t)) + row;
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

/* Sums the threads' rows into the column-major block B (leading dimension
 * nv), adds bfix to the first three columns, zeroes fixed rows. */
static void rhs_vertices(void *arg, int tid, int n)
{
	sweep_ctx *x = arg;
	const meshik_model *m = x->m;
	meshik_workspace *ws = x->ws;
	size_t k = x->k, nv = m->nv, lo, hi;
	double *B = ws->Bk->x;
	int nthreads = ws->use < ws->threads ? ws->use : ws->threads;
	mk_split(nv, tid, n, &lo, &hi);
	if (k == 3) {
		rhs_vertices3(x, lo, hi);
		return;
	}
	for (size_t v = lo; v < hi; v++) {
		if (ws->fixed[v]) {
			for (size_t col = 0; col < k; col++) B[col * nv + v] = 0;
			continue;
		}
		for (size_t col = 0; col < k; col++) {
			double s = col < 3 ? ws->bfix[3 * v + col] : 0;
			for (int t = 0; t < nthreads; t++) s += thread_acc(x, t)[v * k + col];
			B[col * nv + v] = s;
		}
	}
}

void mk_sweep_rhs(meshik_workspace *ws, const meshik_model *m, meshik_mode mode, const double *w)
{
	sweep_ctx x = {.ws = ws, .m = m, .mode = mode, .w = w, .k = 3};
	x.cached = mk_ws_cache_holds(ws, m, mode, w);
	if (!x.cached) {
		/* the cache is rewritten: it holds nothing until the sweep is done */
		meshik_model_release(ws->cache_model);
		ws->cache_model = NULL;
		mk_ws_parallel(ws, rhs_triangles, &x);
	}
	mk_ws_parallel(ws, rhs_vertices, &x);
	if (!x.cached) {
		ws->cache_model = meshik_model_retain((meshik_model *)m);
		ws->cache_mode = mode;
		memcpy(ws->cache_w, w, m->ne * sizeof(double));
	}
}

void mk_sweep_full_rhs(meshik_workspace *ws, const meshik_model *m, meshik_mode mode, const double *w)
{
	sweep_ctx x = {.ws = ws, .m = m, .mode = mode, .w = w, .k = 3 * (m->ne + 1), .with_jacobian = 1};
	mk_ws_parallel(ws, rhs_triangles, &x);
	mk_ws_parallel(ws, rhs_vertices, &x);
}

void mk_sweep_full_rhs_gram(meshik_workspace *ws, const meshik_model *m, const double *w)
{
	sweep_ctx x = {.ws = ws, .m = m, .mode = MESHIK_NONLINEAR, .w = w, .k = 3 * (m->ne + 1), .with_jacobian = 1,
	               .gram = 1};
	mk_ws_parallel(ws, rhs_triangles, &x);
	mk_ws_parallel(ws, rhs_vertices, &x);
}

/* --- the pose ------------------------------------------------------------- */

static void pose_vertices(void *arg, int tid, int n)
{
	sweep_ctx *x = arg;
	const meshik_workspace *ws = x->ws;
	const unsigned char *fixed = ws->fixed;
	const double *cval = ws->cval, *X0 = x->Xcol[0], *X1 = x->Xcol[1], *X2 = x->Xcol[2], *prev = x->prev;
	double *pos = x->pos;
	size_t lo, hi;
	double move2 = 0;
	mk_split(x->m->nv, tid, n, &lo, &hi);
	for (size_t v = lo; v < hi; v++) {
		double p0 = X0[v], p1 = X1[v], p2 = X2[v];
		if (fixed[v]) {
			p0 = cval[3 * v]; p1 = cval[3 * v + 1]; p2 = cval[3 * v + 2];
		}
		pos[3 * v] = p0; pos[3 * v + 1] = p1; pos[3 * v + 2] = p2;
		if (prev) {
			double d0 = p0 - prev[3 * v], d1 = p1 - prev[3 * v + 1], d2 = p2 - prev[3 * v + 2];
			double d = d0 * d0 + d1 * d1 + d2 * d2;
			/* a NaN move is skipped, as fmax skipped it */
			move2 = d > move2 ? d : move2;
		}
	}
	thread_partial(x, tid)[0] = move2;
}

double mk_sweep_pose(meshik_workspace *ws, const meshik_model *m, const double *const X[3], double *pos,
                     const double *prev)
{
	sweep_ctx x = {.ws = ws, .m = m, .Xcol = X, .pos = pos, .prev = prev};
	mk_ws_parallel(ws, pose_vertices, &x);
	double move2 = 0;
	int n = ws->use < ws->threads ? ws->use : ws->threads;
	for (int t = 0; t < n; t++) move2 = fmax(move2, thread_partial(&x, t)[0]);
	return sqrt(move2);
}

/* --- energy and gradient at an exact pose --------------------------------- */

/* v4_nl_block_gradient for res into acc and, in the same loop over the
 * examples (their data read once), for the rank-one residual
 * res2[3 r + c] = dq[r] gq[c] into acc2: its A = R^T res2 is u gq^T with
 * u = R^T dq, and the axial part of A S^T is (S gq) x u. */
MK_INLINE void block_gradient2(const meshik_model *m, size_t blk, const v4d R[9], const v4d S[9], const v4d Jr[9],
                               const v4d res[9], const double dq[3], const v4d gq[3], double *acc, double *acc2)
{
	v4d A[9], q[3], A2[9], q2[3], u[3], sg[3];
	v4_block_gradient_parts(R, S, Jr, res, A, q);
#pragma GCC unroll 16
	for (int a = 0; a < 3; a++) u[a] = R[a] * dq[0] + R[3 + a] * dq[1] + R[6 + a] * dq[2];
#pragma GCC unroll 16
	for (int b = 0; b < 3; b++) sg[b] = S[3 * b] * gq[0] + S[3 * b + 1] * gq[1] + S[3 * b + 2] * gq[2];
#pragma GCC unroll 16
	for (int a = 0; a < 3; a++)
#pragma GCC unroll 16
		for (int b = 0; b < 3; b++) A2[3 * a + b] = u[a] * gq[b];
	v4d ax[3] = {sg[1] * u[2] - sg[2] * u[1], sg[2] * u[0] - sg[0] * u[2], sg[0] * u[1] - sg[1] * u[0]};
#pragma GCC unroll 16
	for (int d = 0; d < 3; d++) q2[d] = Jr[d] * ax[0] + Jr[3 + d] * ax[1] + Jr[6 + d] * ax[2];
	const double *rec = m->rs + blk * m->ne * 12 * MK_LANES;
	for (size_t i = 0; i < m->ne; i++, rec += 12 * MK_LANES) {
		v4d r0 = v4_load(rec), r1 = v4_load(rec + MK_LANES), r2 = v4_load(rec + 2 * MK_LANES);
		v4d s = r0 * q[0] + r1 * q[1] + r2 * q[2], s2 = r0 * q2[0] + r1 * q2[1] + r2 * q2[2];
#pragma GCC unroll 16
		for (int d = 0; d < 9; d++) {
			v4d sd = v4_load(rec + (3 + d) * MK_LANES);
			s += sd * A[d];
			s2 += sd * A2[d];
		}
		v4_store(acc + 4 * i, v4_load(acc + 4 * i) - s);
		v4_store(acc2 + 4 * i, v4_load(acc2 + 4 * i) - s2);
	}
}

/* The corners of block b's triangles (lanes past the last triangle repeat
 * it), and valid: 1 in the lanes of real triangles, else 0. */
MK_INLINE void block_corners(const meshik_model *m, size_t b, uint32_t c[3][MK_LANES], v4d *valid)
{
	size_t j0 = b * MK_LANES;
#pragma GCC unroll 4
	for (int l = 0; l < MK_LANES; l++) {
		size_t j = j0 + (size_t)l, jj = j < m->nt ? j : m->nt - 1;
		for (int k = 0; k < 3; k++) c[k][l] = m->tri[3 * jj + (size_t)k];
	}
	if (valid) {
		size_t left = m->nt - j0;
		*valid = (v4d){1.0, left > 1 ? 1.0 : 0.0, left > 2 ? 1.0 : 0.0, left > 3 ? 1.0 : 0.0};
	}
}

/* Block b's edge vectors p1 - p0 and p2 - p0 per coordinate (pos: 3 a
 * vertex), built from whole scalars: lane by lane stores into a vector
 * and its reload stalled on store forwarding. */
MK_INLINE void block_edges(const meshik_model *m, size_t b, const double *pos, v4d e1[3], v4d e2[3], v4d *valid)
{
	uint32_t c[3][MK_LANES];
	block_corners(m, b, c, valid);
	const double *p0[4], *p1[4], *p2[4];
#pragma GCC unroll 4
	for (int l = 0; l < MK_LANES; l++) {
		p0[l] = pos + 3 * (size_t)c[0][l];
		p1[l] = pos + 3 * (size_t)c[1][l];
		p2[l] = pos + 3 * (size_t)c[2][l];
	}
#pragma GCC unroll 3
	for (int r = 0; r < 3; r++) {
		v4d a = {p0[0][r], p0[1][r], p0[2][r], p0[3][r]};
		e1[r] = (v4d){p1[0][r], p1[1][r], p1[2][r], p1[3][r]} - a;
		e2[r] = (v4d){p2[0][r], p2[1][r], p2[2][r], p2[3][r]} - a;
	}
}

/* The same for one value a vertex (dx: nv). */
MK_INLINE void block_edges1(const meshik_model *m, size_t b, const double *dx, v4d *e1, v4d *e2)
{
	uint32_t c[3][MK_LANES];
	block_corners(m, b, c, NULL);
	v4d a = {dx[c[0][0]], dx[c[0][1]], dx[c[0][2]], dx[c[0][3]]};
	*e1 = (v4d){dx[c[1][0]], dx[c[1][1]], dx[c[1][2]], dx[c[1][3]]} - a;
	*e2 = (v4d){dx[c[2][0]], dx[c[2][1]], dx[c[2][2]], dx[c[2][3]]} - a;
}

/* The gradient sweep of the nonlinear space, four triangles at a time
 * (lanes past the last triangle add nothing). With `dir` (a constant in
 * both callers), also the gradient's change along the pose response
 * x->dx (ws: mk_sweep_residual_dir) into the thread's second sums. */
MK_INLINE void residual_blocks_any(sweep_ctx *x, int tid, int n, int dir)
{
	const meshik_model *m = x->m;
	const size_t ne = m->ne;
	double *part = thread_partial(x, tid), *grad = part + 1, *dgrad = grad + ne;
	double *acc = x->ws->tri_buf + (size_t)tid * x->ws->tri_buf_each; /* 4 per example (8 with dir) */
	double *acc2 = acc + 4 * ne;
	v4d E = v4_set1(0);
	size_t lo, hi;
	memset(acc, 0, (dir ? 8 : 4) * ne * sizeof(double));
	mk_split(m->nblocks, tid, n, &lo, &hi);
	for (size_t b = lo; b < hi; b++) {
		const double *ob = m->opb + b * 9 * MK_LANES;
		v4d R[9], S[9], Jr[9], f[9], g[6], d[3], e1[3], e2[3], res[9], valid, de1, de2;
		if (x->cached) v4_nl_block_kept(x->ws->tri_cache + b * MK_VC * MK_LANES, R, S, Jr, f);
		else v4_nl_block(m, b, x->w, R, S, Jr, f, NULL, 0);
#pragma GCC unroll 16
		for (int q = 0; q < 6; q++) g[q] = v4_load(ob + q * MK_LANES);
#pragma GCC unroll 16
		for (int q = 0; q < 3; q++) d[q] = v4_load(ob + (6 + q) * MK_LANES);
		block_edges(m, b, x->pos, e1, e2, &valid);
		if (dir) block_edges1(m, b, x->dx, &de1, &de2);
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
		if (dir) {
			/* the residual's change at fixed w: Gh dx (gq) times dq */
			v4d gq[3];
#pragma GCC unroll 16
			for (int q = 0; q < 3; q++) gq[q] = (g[2 * q] * de1 + g[2 * q + 1] * de2) * valid;
			block_gradient2(m, b, R, S, Jr, res, x->dq, gq, acc, acc2);
		} else {
			v4_nl_block_gradient(m, b, R, S, Jr, res, acc);
		}
	}
	part[0] = E[0] + E[1] + E[2] + E[3];
	for (size_t i = 0; i < ne; i++) grad[i] = acc[4 * i] + acc[4 * i + 1] + acc[4 * i + 2] + acc[4 * i + 3];
	if (dir)
		for (size_t i = 0; i < ne; i++)
			dgrad[i] = acc2[4 * i] + acc2[4 * i + 1] + acc2[4 * i + 2] + acc2[4 * i + 3];
}

MK_CLONES static void residual_blocks(sweep_ctx *x, int tid, int n) { residual_blocks_any(x, tid, n, 0); }

MK_CLONES static void residual_blocks_dir(sweep_ctx *x, int tid, int n) { residual_blocks_any(x, tid, n, 1); }

static void residual_triangles(void *arg, int tid, int n)
{
	sweep_ctx *x = arg;
	if (x->mode == MESHIK_NONLINEAR) {
		if (x->dx) residual_blocks_dir(x, tid, n);
		else residual_blocks(x, tid, n);
		return;
	}
	const meshik_model *m = x->m;
	const size_t ne = m->ne, F = 9 * m->nt;
	double *part = thread_partial(x, tid), *grad = part + 1;
	size_t lo, hi;
	double E = 0;
	memset(grad, 0, ne * sizeof(double));
	mk_split(m->nt, tid, n, &lo, &hi);
	for (size_t j = lo; j < hi; j++) {
		const uint32_t *t = m->tri + 3 * j;
		const mk_tri_op *op = m->op + j;
		const double *p0 = x->pos + 3 * (size_t)t[0], *p1 = x->pos + 3 * (size_t)t[1], *p2 = x->pos + 3 * (size_t)t[2];
		double f[9], res[9];
		if (x->cached)
			memcpy(f, x->ws->tri_cache + 9 * j, sizeof f);
		else
			linear_feature(m, j, x->w, f);
		for (int r = 0; r < 3; r++) residual_row(op, p1[r] - p0[r], p2[r] - p0[r], f + 3 * r, res + 3 * r);
		for (int q = 0; q < 9; q++) E += res[q] * res[q];
		for (size_t i = 0; i < ne; i++) {
			const double *d = m->dfeat + i * F + 9 * j;
			double s = 0;
			for (int q = 0; q < 9; q++) s += d[q] * res[q];
			grad[i] -= s;
		}
	}
	part[0] = E;
}

static double residual_sum(meshik_workspace *ws, const meshik_model *m, sweep_ctx *x, double *grad, double *dgrad)
{
	x->cached = mk_ws_cache_holds(ws, m, x->mode, x->w);
	mk_ws_parallel(ws, residual_triangles, x);
	int n = ws->use < ws->threads ? ws->use : ws->threads;
	double E = 0;
	memset(grad, 0, m->ne * sizeof(double));
	if (dgrad) memset(dgrad, 0, m->ne * sizeof(double));
	for (int t = 0; t < n; t++) {
		const double *part = thread_partial(x, t);
		E += part[0];
		for (size_t i = 0; i < m->ne; i++) grad[i] += part[1 + i];
		if (dgrad)
			for (size_t i = 0; i < m->ne; i++) dgrad[i] += part[1 + m->ne + i];
	}
	return E;
}

double mk_sweep_residual(meshik_workspace *ws, const meshik_model *m, meshik_mode mode, const double *w,
                         const double *pos, double *grad)
{
	sweep_ctx x = {.ws = ws, .m = m, .mode = mode, .w = w, .pos = (double *)pos};
	return residual_sum(ws, m, &x, grad, NULL);
}

double mk_sweep_residual_dir(meshik_workspace *ws, const meshik_model *m, const double *w, const double *pos,
                             const double *dx, const double dq[3], double *grad, double *dgrad)
{
	sweep_ctx x = {.ws = ws, .m = m, .mode = MESHIK_NONLINEAR, .w = w, .pos = (double *)pos, .dx = dx,
	               .dq = {dq[0], dq[1], dq[2]}};
	return residual_sum(ws, m, &x, grad, dgrad);
}

/* --- the full iteration's reduced system ---------------------------------- */

/* ws->rows (vertex-major) from X, fixed rows: values in the pose columns, 0
 * in the Z columns; and pos. */
static void full_rows(void *arg, int tid, int n)
{
	sweep_ctx *x = arg;
	meshik_workspace *ws = x->ws;
	size_t nv = x->m->nv, k = x->k, lo, hi;
	mk_split(nv, tid, n, &lo, &hi);
	for (size_t v = lo; v < hi; v++) {
		double *row = ws->rows + v * k;
		if (ws->fixed[v]) {
			for (size_t col = 0; col < k; col++) row[col] = col < 3 ? ws->cval[3 * v + col] : 0;
		} else {
			for (size_t col = 0; col < k; col++) row[col] = x->Xk[col][v];
		}
		for (int r = 0; r < 3; r++) x->pos[3 * v + r] = row[r];
	}
}

/* Adds one block of `rows` rows of D (column-major, leading dimension ld)
 * and a to N (upper, column-major) and grad. */
static void flush_block(const double *D, const double *a, int rows, int ld, int ne, double *N, double *grad)
{
	if (rows == 0) return;
	const double one = 1.0;
	const int inc = 1;
	dsyrk_("U", "T", &ne, &rows, &one, D, &ld, &one, N, &ne);
	dgemv_("T", &rows, &ne, &one, D, &ld, a, &inc, &one, grad, &inc);
}

/* The full iteration's reduced system in the nonlinear space, four
 * triangles at a time. The rows of a block go into the BLAS chunk as
 * (row of the feature, lane): the order of the rows of D and a does not
 * change D^T D or D^T a. */
MK_CLONES static void full_reduce_blocks(sweep_ctx *x, int tid, int n)
{
	meshik_workspace *ws = x->ws;
	const meshik_model *m = x->m;
	const size_t ne = m->ne, k = x->k;
	const int ld = 9 * MK_CHUNK;
	double *jac = ws->tri_buf + (size_t)tid * ws->tri_buf_each, *a = jac + 36 * ne, *D = a + ld;
	double *part = thread_partial(x, tid), *grad = part + 1, *N = grad + ne;
	v4d E = v4_set1(0);
	int rows = 0;
	size_t lo, hi;
	memset(grad, 0, (ne + ne * ne) * sizeof(double));
	mk_split(m->nblocks, tid, n, &lo, &hi);
	for (size_t b = lo; b < hi; b++) {
		v4d R[9], S[9], Jr[9], f[9], g[6], d[3], valid;
		v4_nl_block(m, b, x->w, R, S, Jr, f, NULL, 0);
		v4_nl_block_jacobian(m, b, R, S, Jr, jac);
		const double *ob = m->opb + b * 9 * MK_LANES;
		for (int q = 0; q < 6; q++) g[q] = v4_load(ob + q * MK_LANES);
		for (int q = 0; q < 3; q++) d[q] = v4_load(ob + (6 + q) * MK_LANES);
		const double *x0[MK_LANES], *x1[MK_LANES], *x2[MK_LANES];
		for (int l = 0; l < MK_LANES; l++) {
			size_t j = b * MK_LANES + (size_t)l, jj = j < m->nt ? j : m->nt - 1;
			const uint32_t *t = m->tri + 3 * jj;
			x0[l] = ws->rows + t[0] * k; x1[l] = ws->rows + t[1] * k; x2[l] = ws->rows + t[2] * k;
			valid[l] = j < m->nt ? 1.0 : 0.0;
		}
		for (size_t col = 0; col < k; col++) {
			int r = col < 3 ? (int)col : (int)((col - 3) / ne);
			v4d e1, e2, y[3];
			for (int l = 0; l < MK_LANES; l++) {
				e1[l] = x1[l][col] - x0[l][col];
				e2[l] = x2[l][col] - x0[l][col];
			}
			if (col < 3) {
				for (int c = 0; c < 3; c++) y[c] = f[3 * r + c];
			} else {
				const double *J = jac + 9 * ((col - 3) % ne) * MK_LANES + 3 * (size_t)r * MK_LANES;
				for (int c = 0; c < 3; c++) y[c] = v4_load(J + (size_t)c * MK_LANES);
			}
			v4d dy = d[0] * y[0] + d[1] * y[1] + d[2] * y[2];
			for (int c = 0; c < 3; c++) {
				v4d res = (g[2 * c] * e1 + g[2 * c + 1] * e2 - (y[c] - d[c] * dy)) * valid;
				size_t row = (size_t)rows + (3 * (size_t)r + (size_t)c) * MK_LANES;
				if (col < 3) {
					v4_store(a + row, res);
					E += res * res;
				} else {
					v4_store(D + ((col - 3) % ne) * (size_t)ld + row, res);
				}
			}
		}
		rows += 9 * MK_LANES;
		if (rows == ld) {
			flush_block(D, a, rows, ld, (int)ne, N, grad);
			rows = 0;
		}
	}
	flush_block(D, a, rows, ld, (int)ne, N, grad);
	part[0] = E[0] + E[1] + E[2] + E[3];
}

static void full_triangles(void *arg, int tid, int n)
{
	sweep_ctx *x = arg;
	if (x->mode == MESHIK_NONLINEAR) {
		full_reduce_blocks(x, tid, n);
		return;
	}
	meshik_workspace *ws = x->ws;
	const meshik_model *m = x->m;
	const size_t ne = m->ne, k = x->k;
	const int ld = 9 * MK_CHUNK;
	double *scratch = ws->tri_buf + (size_t)tid * ws->tri_buf_each;
	double *jac = scratch, *a = jac + 9 * ne, *D = a + ld;
	double *part = thread_partial(x, tid), *grad = part + 1, *N = grad + ne;
	double E = 0;
	int rows = 0;
	size_t lo, hi;
	memset(grad, 0, (ne + ne * ne) * sizeof(double));
	mk_split(m->nt, tid, n, &lo, &hi);
	for (size_t j = lo; j < hi; j++) {
		const uint32_t *t = m->tri + 3 * j;
		const mk_tri_op *op = m->op + j;
		const double *x0 = ws->rows + t[0] * k, *x1 = ws->rows + t[1] * k, *x2 = ws->rows + t[2] * k;
		double f[9];
		linear_feature_jacobian(m, j, x->w, f, jac);
		for (int r = 0; r < 3; r++) {
			double res[3];
			residual_row(op, x1[r] - x0[r], x2[r] - x0[r], f + 3 * r, res);
			for (int c = 0; c < 3; c++) {
				a[rows + 3 * r + c] = res[c];
				E += res[c] * res[c];
			}
			for (size_t i = 0; i < ne; i++) {
				size_t col = 3 + (size_t)r * ne + i;
				residual_row(op, x1[col] - x0[col], x2[col] - x0[col], jac + 9 * i + 3 * r, res);
				for (int c = 0; c < 3; c++) D[i * (size_t)ld + (size_t)rows + 3 * (size_t)r + (size_t)c] = res[c];
			}
		}
		rows += 9;
		if (rows == ld) {
			flush_block(D, a, rows, ld, (int)ne, N, grad);
			rows = 0;
		}
	}
	flush_block(D, a, rows, ld, (int)ne, N, grad);
	part[0] = E;
}

double mk_sweep_full_reduce(meshik_workspace *ws, const meshik_model *m, meshik_mode mode, const double *w,
                            const double *const *X, double *pos, double *N, double *grad)
{
	const size_t ne = m->ne;
	sweep_ctx x = {.ws = ws, .m = m, .mode = mode, .w = w, .Xk = X, .pos = pos, .k = 3 * (ne + 1)};
	mk_ws_parallel(ws, full_rows, &x);
	mk_ws_parallel(ws, full_triangles, &x);
	int n = ws->use < ws->threads ? ws->use : ws->threads;
	double E = 0;
	memset(grad, 0, ne * sizeof(double));
	memset(N, 0, ne * ne * sizeof(double));
	for (int t = 0; t < n; t++) {
		const double *part = thread_partial(&x, t);
		E += part[0];
		for (size_t i = 0; i < ne; i++) grad[i] += part[1 + i];
		/* upper triangle, column-major: (i, i2) with i <= i2 at i + i2 ne */
		for (size_t i2 = 0; i2 < ne; i2++)
			for (size_t i = 0; i <= i2; i++) N[i2 * ne + i] += part[1 + ne + i2 * ne + i];
	}
	for (size_t i2 = 0; i2 < ne; i2++)
		for (size_t i = 0; i < i2; i++) N[i * ne + i2] = N[i2 * ne + i];
	return E;
}

/* Thread tid's share of the vertices: its partial N (upper) -= sum_r
 * Z_r^T C_r over them, C_r = Gh^T J_r the right-hand sides in ws->Bk
 * (fixed rows 0, as Z's). */
static void schur_vertices(void *arg, int tid, int n)
{
	sweep_ctx *x = arg;
	const size_t ne = x->m->ne, nv = x->m->nv;
	const double *C = x->ws->Bk->x;
	double *N = thread_partial(x, tid) + 1 + ne;
	size_t lo, hi;
	mk_split(nv, tid, n, &lo, &hi);
	for (int r = 0; r < 3; r++)
		for (size_t i2 = 0; i2 < ne; i2++) {
			const double *c = C + (3 + (size_t)r * ne + i2) * nv;
			for (size_t i = 0; i <= i2; i++) {
				const double *z = x->Xk[3 + (size_t)r * ne + i];
				double t = 0;
				for (size_t v = lo; v < hi; v++) t += z[v] * c[v];
				N[i2 * ne + i] -= t;
			}
		}
}

double mk_sweep_full_schur(meshik_workspace *ws, const meshik_model *m, const double *w, const double *const *X,
                           double *pos, double *N, double *grad)
{
	const size_t ne = m->ne;
	sweep_ctx x = {.ws = ws, .m = m, .mode = MESHIK_NONLINEAR, .w = w, .Xk = X, .pos = pos, .k = 3 * (ne + 1)};
	mk_ws_parallel(ws, full_rows, &x);
	mk_ws_parallel(ws, schur_vertices, &x);
	/* the energy and the exact gradient at pos (thread partials' first
	 * 1 + ne values; their N parts stay) */
	double E = mk_sweep_residual(ws, m, MESHIK_NONLINEAR, w, pos, grad);
	int n = ws->use < ws->threads ? ws->use : ws->threads;
	memset(N, 0, ne * ne * sizeof(double));
	for (int t = 0; t < n; t++) {
		const double *part = thread_partial(&x, t) + 1 + ne;
		for (size_t i2 = 0; i2 < ne; i2++)
			for (size_t i = 0; i <= i2; i++) N[i2 * ne + i] += part[i2 * ne + i];
	}
	for (size_t i2 = 0; i2 < ne; i2++)
		for (size_t i = 0; i < i2; i++) N[i * ne + i2] = N[i2 * ne + i];
	return E;
}

/* --- rows of the last right-hand-side pass -------------------------------- */

void mk_sweep_acc_rows(const meshik_workspace *ws, const meshik_model *m, const uint32_t *verts, size_t count,
                       size_t col0, size_t ncol, double *out)
{
	const size_t k = 3 * (m->ne + 1);
	int n = ws->use < ws->threads ? ws->use : ws->threads;
	if (n < 1) n = 1;
	for (size_t a = 0; a < count; a++)
		for (size_t c = 0; c < ncol; c++) {
			double s = 0;
			for (int t = 0; t < n; t++) s += ws->acc[(size_t)t * ws->cap_nv * ws->cap_k + verts[a] * k + col0 + c];
			out[a * ncol + c] = s;
		}
}
