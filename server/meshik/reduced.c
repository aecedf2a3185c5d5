/*
 * reduced.c - MeshIK in a reduced model's subspace: Gauss-Newton in the
 * weights w, each q the exact constrained optimum for its w. Here q has
 * the energy's nqe numbers a coordinate (the bones' and the examples'
 * detail columns, reduced.h); only the pose (energy_pose_q, x = M q) uses
 * the bones' nq.
 *
 * Per handle set the energy's subspace also takes the handles' Green's
 * functions L^-1 e_h (green_columns; with the projected solve): the exact
 * pose is what the examples' features give plus their sum weighted by the
 * handles' forces, which bones alone follow badly, so that without them the
 * energy's w drifted from the exact one (elephant, 4 examples, drag.py's
 * drag: 0.0064 -> 0.0034 of the diagonal; the projected pose at the exact
 * w is 0.0033). They cost one pass over the triangles per handle set:
 * C_g's rows there (Hy), K's border Phi^T L U.
 *
 * Handles are hard constraints A q_r = x_h,r on the subspace (A: the rows
 * phi_h of the handle vertices). Per handle set, once: the SVD of A gives
 * the minimum-norm solution q0 = A^+ x_h (least squares when the handles
 * ask for more than the subspace can do) and a basis Nz of A's null space;
 * the energy's matrix on that null space, Kz = Nz^T K Nz, is factored, and
 * S = Nz Kz^-1 Nz^T kept (nq x nq). Then for any w
 *
 *   q_r(w) = qh_r + S b_r(w),  qh_r = q0_r + S (regb_r - K q0_r),
 *   b_r(w) = sum_g C_g F_g,r(w)
 *
 * and, as in the full solver, the gradient of E(w) = E(q(w), w) needs no
 * derivative of q: dE/dw_i = -2 sum_{g,r} (C_g^T q_r - Q_g F_g,r) . dF_g,r/dw_i.
 * The Gauss-Newton matrix is exact and cheap here:
 *   N_ik = sum_r sum_g J_gi,r^T Q_g J_gk,r - beta_i,r^T S beta_k,r,
 *   beta_i,r = sum_g C_g J_gi,r
 * (Z = S beta is dq/dw, and Z^T K Z = beta^T S beta). So every iteration is
 * a full Gauss-Newton step, costing O(proxies ne + nq^2 ne); a step that
 * does not decrease the energy is halved. The step after a full one is
 * quasi-Newton: the gradient alone at the new w (gradient_only: q there
 * is the trial's, and q . beta_i is gathered per proxy), with the last N
 * and dq/dw; a drag frame's second step is a few % of its first, and
 * this one costs a fraction of a full evaluation (elephant, 4 examples:
 * frames 1.3 -> 1.1 ms, library, load 4).
 *
 * The pose returned is not the bones' part of that q but the projection,
 * in positions, of the energy's whole pose (bones, detail and Green's
 * columns) onto the bones, changed as little as possible in positions to
 * meet the handles (energy_pose_q; DESIGN.md section 6: the energy's
 * bones alone bend whole bones for what they cannot follow at their
 * borders). With the Green's columns the energy's pose is near the exact
 * one, and this projection beat the older one of the exact pose for the
 * w found (projected_q, a pass over 3 nq doubles a proxy: elephant, 4
 * examples 0.0034 -> 0.0027 of the diagonal). Only x = Phi q touches
 * every vertex.
 *
 * The work of a frame that grows with the proxies or the mesh (the sums
 * over the proxies, the products with S, x = Phi q) runs in
 * chunks through the reduced model's helper thread (redpool.c), which takes
 * some when it has a core; the partials are added in chunk order, so the
 * answer is the same bits whoever ran them. The pose is written once, into
 * the solver's pose and the caller's buffer together.
 */
#include "reduced.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* The per-proxy sums, compiled for AVX2+FMA and the baseline (chosen at
 * load time, as sweep.c's), vectorised over the 3 (ne + 1) columns. */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define MK_RED_CLONES __attribute__((target_clones("arch=x86-64-v3", "default"), \
                                     optimize("fp-contract=fast", "no-math-errno", "tree-vectorize")))
#else
#define MK_RED_CLONES
#endif

#define MK_PG_MAX_HANDLES 64 /* handles the projected pose serves at most */
#define MK_EVAL_CHUNKS 4      /* chunks of an evaluation's sums over the proxies at most */
#define MK_POSE_CHUNK 4096    /* vertices a chunk of x = M q (pose_chunk) */
#ifndef MK_GREEN_COLS
#define MK_GREEN_COLS 1       /* the handles' Green's functions in the energy (mk_reduced_handles; 0: none) */
#endif
#ifndef MK_QUASI_NEWTON
#define MK_QUASI_NEWTON 1     /* quasi-Newton steps (gradient_only) and the frame cache (mk_reduced_handles) */
#endif
#define MK_QN_RUN 3           /* quasi-Newton steps in a row at most */
#define MK_QN_FRAMES 8        /* frames a full evaluation's N serves at most */
#define MK_AHEAD_MAX 1.5      /* drag_ahead's factor at most */
#define MK_REG_GREEN 1e-8     /* their regulariser, relative (skinning.c's MK_REG) */

struct mk_reduced_handles {
	const meshik_reduced *r;
	size_t nh, rank;
	uint32_t *hv;       /* as given */
	/* The energy's unknowns a coordinate: the model's nqe, then ng = nh
	 * columns of the handles' Green's functions L^-1 e_h (0 without the
	 * projected solve). The exact pose is a blend of what the examples'
	 * features give plus these (x = L^-1 (y + E_h^T lambda)): with them the
	 * energy's subspace holds the exact pose's response to the handles,
	 * which the bones bend for, and its w comes nearer the exact one. */
	size_t nq, ng;
	double *K, *regb, *fDel; /* K, regb and fDel (reduced.h) grown by the ng columns; NULL: the model's (ng 0) */
	double *pinv;       /* nq x nh, column-major: q0 = pinv x_h */
	double *S;          /* nq x nq */
	/* the projected pose (energy_pose_q); pg 0 without the Green's
	 * functions or when its constraint system is singular (more handles
	 * than the subspace has freedom): then q is the energy's bones' part */
	int pg;
	double *A;          /* nh x nq, column-major: the handle rows */
	double *Th;         /* nq x nh, column-major: P L^-1 e_h */
	double *Hy;         /* 3 nh per proxy ([c][nh]): sum_{j in g} A_j L^-1 e_h, row c */
	double *GA;         /* nq x nh: (Phi^T Phi)^-1 A^T Sc, the least-position change meeting the handles */
	double *PD;         /* nq x nd, column-major: P of the detail columns (energy_pose_q) */
	/* Carried from frame to frame (mk_reduced_solve), one block (fc):
	 * the last solve's final evaluation, at fc_w (b and y = S b there, and
	 * its Econst: with the next frame's qh they give q and E at the same w
	 * without a pass over the proxies), and the last full evaluation's N
	 * and Y (sh_N, sh_Y, sh_age frames old) for the quasi-Newton steps. */
	double *fc, *fc_w, *fc_y, *fc_b, fc_Ec, *sh_N, *sh_Y;
	int fc_ok, sh_ok, sh_age;
	/* the handles of that solve (fc_h) and the one before (pr_w, pr_h):
	 * the drag's last move of w, which predicts this frame's w */
	double *fc_h, *pr_w, *pr_h;
	int pr_ok;
	size_t carried, ahead;  /* solves that started from the kept state, and of them moved on (tests) */
};

void mk_reduced_handles_free(mk_reduced_handles *h)
{
	if (!h) return;
	free(h->hv); free(h->pinv); free(h->S); free(h->K); free(h->regb); free(h->fDel);
	free(h->A); free(h->Th); free(h->Hy); free(h->GA); free(h->PD); free(h->fc);
	free(h);
}

void mk_reduced_handles_counts(const mk_reduced_handles *h, size_t *carried, size_t *ahead)
{
	*carried = h ? h->carried : 0;
	*ahead = h ? h->ahead : 0;
}

size_t mk_reduced_handles_bytes(const mk_reduced_handles *h)
{
	if (!h) return 0;
	const size_t nq = h->r->nq, nqe = h->nq;
	const size_t ne = h->r->model->ne;
	return sizeof *h + h->nh * sizeof(uint32_t) + (nqe * h->nh + nqe * nqe) * sizeof(double) +
	       (h->fc ? (2 * ne + 6 * nqe + ne * ne + nqe * 3 * (ne + 1) + 6 * h->nh) * sizeof(double) : 0) +
	       (h->K ? (nqe * nqe + 3 * nqe + (h->fDel ? 3 * nqe * h->r->model->ne : 0)) * sizeof(double) : 0) +
	       (h->pg ? (3 * nq * h->nh + 3 * h->nh * h->r->np + nq * h->r->nd) * sizeof(double) : 0);
}

static void dgemm_nn(size_t m, size_t n, size_t k, const double *A, const double *B, double *C, double beta)
{
	int im = (int)m, in = (int)n, ik = (int)k;
	double one = 1;
	if (!m || !n) return;
	if (!k) { if (beta == 0) memset(C, 0, m * n * sizeof(double)); return; }
	dgemm_("N", "N", &im, &in, &ik, &one, A, &im, B, &ik, &beta, C, &im);
}

/* C (m x n) = alpha A B + beta C, all column-major, for the frame's
 * products with few columns (n <= 3 (ne + 1)): A is read once, a column at a
 * time, while C stays in cache. dgemm packs all of A first on every call,
 * which for the former pX (4B x 3 np, 3.4 MB on the elephant) cost more than the
 * product itself. */
MK_RED_CLONES static void gemm_skinny_ld(size_t m, size_t n, size_t k, double alpha, const double *restrict A,
                                         const double *restrict B, size_t ldb, double beta, double *restrict C)
{
	if (beta == 0) memset(C, 0, m * n * sizeof(double));
	else if (beta != 1)
		for (size_t i = 0; i < m * n; i++) C[i] *= beta;
	for (size_t l = 0; l < k; l++) {
		const double *a = A + l * m;
		for (size_t j = 0; j < n; j++) {
			const double b = alpha * B[l + ldb * j];
			if (b == 0) continue;
			double *c = C + j * m;
			for (size_t i = 0; i < m; i++) c[i] += a[i] * b;
		}
	}
}

static void gemm_skinny(size_t m, size_t n, size_t k, double alpha, const double *restrict A,
                        const double *restrict B, double beta, double *restrict C)
{
	gemm_skinny_ld(m, n, k, alpha, A, B, k, beta, C);
}

/* A (nh x nq, column-major) of the handle rows: nq = r->nq (the pose's
 * columns), r->nqe (the energy's, with the detail columns) or more (the
 * Green's columns, U: nv x (nq - nqe), column-major). */
static double *handle_rows(const meshik_reduced *r, const uint32_t *hv, size_t nh, size_t nq, const double *U)
{
	double *A = calloc(nh * nq, sizeof(double));
	if (!A) return NULL;
	for (size_t i = 0; i < nh; i++) {
		const double *p = r->model->ref + 3 * (size_t)hv[i];
		for (int s = 0; s < 4; s++) {
			uint32_t b = r->ib[4 * (size_t)hv[i] + s];
			if (b == UINT32_MAX) continue;
			for (int k = 0; k < 4; k++) A[i + nh * (4 * (size_t)b + (size_t)k)] += r->iw[4 * hv[i] + s] * (k < 3 ? p[k] : 1.0);
		}
		for (int s = 0; s < 4 && r->nd && nq > r->nq; s++) { /* the detail columns (reduced.h) */
			uint32_t b = r->ib[4 * hv[i] + s];
			if (b == UINT32_MAX) continue;
			const size_t de = 3 * r->model->ne, c0 = r->nq + de * r->bpart[b];
			const double *d = r->ddet + de * hv[i];
			for (size_t k = 0; k < de; k++) A[i + nh * (c0 + k)] += r->iw[4 * hv[i] + s] * d[k];
		}
		for (size_t k = r->nqe; k < nq && U; k++) A[i + nh * k] = U[(k - r->nqe) * r->model->nv + hv[i]];
	}
	return A;
}

/* pinv and the null-space projector S of a handle set (G: its Green's
 * functions when h->ng). */
static int build_handles(mk_reduced_handles *h, const double *G, meshik_error *err)
{
	const meshik_reduced *r = h->r;
	const size_t nq = h->nq, nh = h->nh, mn = nh < nq ? nh : nq;
	double *A = handle_rows(r, h->hv, nh, nq, G);
	double *s = malloc(mn * sizeof(double)), *U = malloc(nh * mn * sizeof(double));
	double *VT = malloc(nq * nq * sizeof(double));
	h->pinv = calloc(nq * nh, sizeof(double));
	h->S = calloc(nq * nq, sizeof(double));
	double *work = NULL, *T = NULL, *Kz = NULL, *Y = NULL;
	int rc = MESHIK_OK;
	if (!A || !s || !U || !VT || !h->pinv || !h->S) { rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory"); goto done; }
	int im = (int)nh, in = (int)nq, lwork = -1, info = 0, ldu = (int)nh;
	double wq;
	dgesvd_("S", "A", &im, &in, A, &im, s, U, &ldu, VT, &in, &wq, &lwork, &info);
	lwork = (int)wq + 1;
	work = malloc((size_t)lwork * sizeof(double));
	if (!work) { rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory"); goto done; }
	dgesvd_("S", "A", &im, &in, A, &im, s, U, &ldu, VT, &in, work, &lwork, &info);
	if (info != 0) { rc = meshik_fail(err, MESHIK_ENUMERIC, "the handles' SVD failed (%d)", info); goto done; }
	size_t rank = 0;
	while (rank < mn && s[rank] > 1e-10 * s[0]) rank++;
	h->rank = rank;
	/* pinv = V_rank diag(1/s) U_rank^T; VT row k is v_k^T */
	for (size_t k = 0; k < rank; k++)
		for (size_t i = 0; i < nh; i++) {
			double u = U[i + nh * k] / s[k];
			for (size_t c = 0; c < nq; c++) h->pinv[c + nq * i] += VT[k + nq * c] * u;
		}
	const size_t kz = nq - rank;
	if (kz == 0) goto done;
	/* Nz (nq x kz, column-major): rows rank.. of VT, transposed */
	double *Nz = malloc(nq * kz * sizeof(double));
	T = malloc(nq * kz * sizeof(double));
	Kz = malloc(kz * kz * sizeof(double));
	Y = malloc(kz * nq * sizeof(double));
	if (!Nz || !T || !Kz || !Y) { free(Nz); rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory"); goto done; }
	for (size_t k = 0; k < kz; k++)
		for (size_t c = 0; c < nq; c++) Nz[c + nq * k] = VT[(rank + k) + nq * c];
	dgemm_nn(nq, kz, nq, h->K ? h->K : r->K, Nz, T, 0); /* K is symmetric: row- and column-major agree */
	{
		int ik = (int)kz, iq = (int)nq;
		double one = 1, zero = 0;
		dgemm_("T", "N", &ik, &ik, &iq, &one, Nz, &iq, T, &iq, &zero, Kz, &ik);
		/* Y = Nz^T (kz x nq) */
		for (size_t k = 0; k < kz; k++)
			for (size_t c = 0; c < nq; c++) Y[k + kz * c] = Nz[c + nq * k];
		if (mk_dense_spd_solve(Kz, kz, Y, nq) != 0) {
			free(Nz);
			rc = meshik_fail(err, MESHIK_ENUMERIC, "the reduced system is singular for this handle set");
			goto done;
		}
		dgemm_("N", "N", &iq, &iq, &ik, &one, Nz, &iq, Y, &ik, &zero, h->S, &iq);
	}
	free(Nz);
done:
	free(A); free(s); free(U); free(VT); free(work); free(T); free(Kz); free(Y);
	return rc;
}

/* Pseudo-inverse (n x n, column-major) of the n x n S by its SVD, singular
 * values below 1e-12 of the largest dropped; S is destroyed. -1 on failure. */
static int pinv_square(double *S, size_t n, double *out)
{
	double *s = malloc(n * sizeof(double)), *U = malloc(n * n * sizeof(double)), *VT = malloc(n * n * sizeof(double));
	double *work = NULL, wq;
	int in = (int)n, lwork = -1, info = 0, rc = -1;
	if (!s || !U || !VT) goto done;
	dgesvd_("A", "A", &in, &in, S, &in, s, U, &in, VT, &in, &wq, &lwork, &info);
	lwork = (int)wq + 1;
	if (!(work = malloc((size_t)lwork * sizeof(double)))) goto done;
	dgesvd_("A", "A", &in, &in, S, &in, s, U, &in, VT, &in, work, &lwork, &info);
	if (info != 0 || !(s[0] > 0)) goto done;
	memset(out, 0, n * n * sizeof(double));
	for (size_t k = 0; k < n && s[k] > 1e-12 * s[0]; k++)
		for (size_t i = 0; i < n; i++) {
			double u = U[i + n * k] / s[k];
			for (size_t c = 0; c < n; c++) out[c + n * i] += VT[k + n * c] * u;
		}
	rc = 0;
done:
	free(s); free(U); free(VT); free(work);
	return rc;
}

/* U (nv x nh, column-major) = L^-1 e_h with the reduced model's anchored
 * factor: a handle set's Green's functions (0 at the anchors). */
static double *green_functions(const meshik_reduced *r, const uint32_t *hv, size_t nh)
{
	const meshik_model *m = r->model;
	const size_t nv = m->nv;
	unsigned char *fixed = calloc(nv, 1), *seen = calloc(m->ncomp ? m->ncomp : 1, 1);
	cholmod_common c;
	mk_cholmod_start(&c);
	cholmod_dense *B = fixed && seen ? cholmod_zeros(nv, nh, CHOLMOD_REAL, &c) : NULL, *X = NULL;
	double *U = NULL;
	if (B) {
		/* the anchors (first vertex of each component) and unused vertices are fixed */
		for (size_t v = 0; v < nv; v++) {
			uint32_t cp = m->comp[v];
			if (cp == UINT32_MAX) fixed[v] = 1;
			else if (!seen[cp]) { seen[cp] = 1; fixed[v] = 1; }
		}
		double *bx = B->x;
		for (size_t i = 0; i < nh; i++) bx[i * nv + hv[i]] = fixed[hv[i]] ? 0 : 1;
		X = cholmod_solve(CHOLMOD_A, r->fac->L, B, &c);
	}
	if (X && (U = malloc(nv * nh * sizeof(double)))) {
		memcpy(U, X->x, nv * nh * sizeof(double));
		for (size_t v = 0; v < nv; v++)
			if (fixed[v])
				for (size_t i = 0; i < nh; i++) U[i * nv + v] = 0;
	}
	cholmod_free_dense(&B, &c);
	cholmod_free_dense(&X, &c);
	cholmod_finish(&c);
	free(fixed); free(seen);
	return U;
}

static size_t energy_row(const meshik_reduced *r, size_t v, size_t *cols, double *vals);

/* PD = P D (nq x nd): the projection of the detail columns, so that the
 * energy's q gives a pose in the bones (energy_pose_q). */
static int detail_projection(mk_reduced_handles *h)
{
	const meshik_reduced *r = h->r;
	const size_t nq = r->nq, nd = r->nd;
	size_t *cols = malloc((16 + 12 * MK_DETAIL_MAX_EXAMPLES) * sizeof(size_t));
	double *vals = malloc((16 + 12 * MK_DETAIL_MAX_EXAMPLES) * sizeof(double));
	h->PD = calloc(nq * nd, sizeof(double));
	if (!cols || !vals || !h->PD) { free(cols); free(vals); return -1; }
	for (size_t v = 0; v < r->model->nv; v++) {
		if (r->model->comp[v] == UINT32_MAX) continue;
		const size_t n = energy_row(r, v, cols, vals);
		for (size_t a = 0; a < n; a++) {
			if (cols[a] >= nq) continue;
			for (size_t d = 0; d < n; d++)
				if (cols[d] >= nq) h->PD[(cols[d] - nq) * nq + cols[a]] += vals[a] * vals[d];
		}
	}
	int in = (int)nq, id = (int)nd, info = 0;
	dpotrs_("L", &in, &id, r->MtM, &in, h->PD, &in, &info);
	free(cols); free(vals);
	return info == 0 ? 0 : -1;
}

/* The projected pose's operators for a handle set (energy_pose_q): Th
 * and PD project the Green's and the detail columns onto the bones; GA is
 * the least change of the projected pose, in positions, that meets the
 * handles. Leaves h->pg 0 (the energy's q) without U (green_columns). */
static int build_projected(mk_reduced_handles *h, const double *U, meshik_error *err)
{
	const meshik_reduced *r = h->r;
	const meshik_model *m = r->model;
	const size_t nq = r->nq, nh = h->nh, nv = m->nv;
	h->pg = 0;
	if (!U) return MESHIK_OK;
	h->A = handle_rows(r, h->hv, nh, nq, NULL);
	h->Th = malloc(nq * nh * sizeof(double));
	h->GA = malloc(nq * nh * sizeof(double));
	double *GiA = malloc(nq * nh * sizeof(double));
	double *Sa = malloc(nh * nh * sizeof(double)), *Sai = malloc(nh * nh * sizeof(double));
	int rc = MESHIK_OK;
	if (!h->A || !h->Th || !h->GA || !GiA || !Sa || !Sai) {
		rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory");
		goto done;
	}
	int in = (int)nq, ih = (int)nh, info = 0;
	/* Th = (Phi^T Phi)^-1 Phi^T U */
	memset(h->Th, 0, nq * nh * sizeof(double));
	for (size_t v = 0; v < nv; v++) {
		size_t ci[16];
		double cv[16];
		int n = 0;
		const double *p = m->ref + 3 * v;
		for (int sl = 0; sl < 4; sl++) {
			uint32_t b = r->ib[4 * v + sl];
			if (b == UINT32_MAX) continue;
			for (int k = 0; k < 4; k++) { ci[n] = 4 * (size_t)b + (size_t)k; cv[n++] = r->iw[4 * v + sl] * (k < 3 ? p[k] : 1.0); }
		}
		for (size_t i = 0; i < nh; i++) {
			const double u = U[i * nv + v];
			if (u == 0) continue;
			for (int a = 0; a < n; a++) h->Th[i * nq + ci[a]] += cv[a] * u;
		}
	}
	dpotrs_("L", &in, &ih, r->MtM, &in, h->Th, &in, &info);
	if (info != 0) goto done;
	if (r->nd && detail_projection(h) != 0) { rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory"); goto done; }
	/* GA = G^-1 A^T (A G^-1 A^T)^+ with G = Phi^T Phi */
	for (size_t i = 0; i < nh; i++)
		for (size_t k = 0; k < nq; k++) GiA[i * nq + k] = h->A[i + nh * k];
	dpotrs_("L", &in, &ih, r->MtM, &in, GiA, &in, &info);
	if (info != 0) goto done;
	for (size_t i = 0; i < nh; i++)
		for (size_t j = 0; j < nh; j++) {
			double x = 0;
			for (size_t k = 0; k < nq; k++) x += h->A[i + nh * k] * GiA[j * nq + k];
			Sa[i + nh * j] = x;
		}
	if (pinv_square(Sa, nh, Sai) != 0) goto done;
	dgemm_nn(nq, nh, nh, GiA, Sai, h->GA, 0);
	h->pg = 1;
done:
	free(GiA); free(Sa); free(Sai);
	return rc;
}

/* Vertex v's row phi_v in the energy's model columns (nqe: the bones',
 * then the detail's, reduced.h): n entries cols/vals, returned. */
static size_t energy_row(const meshik_reduced *r, size_t v, size_t *cols, double *vals)
{
	const double *p = r->model->ref + 3 * v;
	const size_t de = 3 * r->model->ne;
	size_t n = 0;
	for (int s = 0; s < 4; s++) {
		const uint32_t b = r->ib[4 * v + s];
		if (b == UINT32_MAX) continue;
		const double wv = r->iw[4 * v + s];
		for (int k = 0; k < 4; k++) { cols[n] = 4 * (size_t)b + (size_t)k; vals[n++] = wv * (k < 3 ? p[k] : 1.0); }
		if (!r->nd) continue;
		const size_t c0 = r->nq + de * r->bpart[b];
		for (size_t k = 0; k < de; k++) { cols[n] = c0 + k; vals[n++] = wv * r->ddet[de * v + k]; }
	}
	return n;
}

/* Proxy g's feature at example e, R(log R) S of its data (as proxy_feature at w = e_e). */
static void proxy_example_feature(const meshik_reduced *r, size_t g, size_t e, double T[9])
{
	const double *rs = r->prs + g * 12 * r->model->ne + 12 * e;
	double R[9];
	mk_rotation_exp_jacobian(rs, R, NULL);
	mk_mat3_mul(R, rs + 3, T);
}

/* One pass over the triangles with the Green's functions U (nv x nh):
 * A_j U per triangle into the proxies' Hy, into z = sum_j A_j^T A_j U (nv x
 * ng: L U, so that the energy's K grows by Phi^T z and U^T z), and into
 * fG (3 ne x ng: the triangles' own features' terms, as fDel). */
static void green_pass(const mk_reduced_handles *h, const double *U, double *z, double *fG)
{
	const meshik_reduced *r = h->r;
	const meshik_model *m = r->model;
	const size_t nh = h->nh, ng = h->ng, nv = m->nv, ne = m->ne;
	double AU[3][MK_PG_MAX_HANDLES];
	for (size_t j = 0; j < m->nt; j++) {
		const uint32_t *t = m->tri + 3 * j;
		const mk_tri_op *op = &m->op[j];
		const size_t g = r->ptri[j];
		double *hy = h->Hy + 3 * nh * g, A[3][3];
		for (int cc = 0; cc < 3; cc++) {
			A[cc][1] = op->g[2 * cc]; A[cc][2] = op->g[2 * cc + 1]; A[cc][0] = -(A[cc][1] + A[cc][2]);
			for (size_t i = 0; i < nh; i++) {
				const double *u = U + i * nv;
				AU[cc][i] = A[cc][0] * u[t[0]] + A[cc][1] * u[t[1]] + A[cc][2] * u[t[2]];
				hy[(size_t)cc * nh + i] += AU[cc][i];
			}
		}
		for (size_t i = 0; i < ng; i++)
			for (int a = 0; a < 3; a++) z[i * nv + t[a]] += A[0][a] * AU[0][i] + A[1][a] * AU[1][i] + A[2][a] * AU[2][i];
		if (!fG) continue;
		for (size_t e = 0; e < ne; e++) {
			double v[3], S[9], R[9], T[9], Tg[9];
			for (int q = 0; q < 3; q++) v[q] = m->rs[MK_RS(m, j, e, q)];
			for (int q = 0; q < 9; q++) S[q] = m->rs[MK_RS(m, j, e, 3 + q)];
			mk_rotation_exp_jacobian(v, R, NULL);
			mk_mat3_mul(R, S, T);
			proxy_example_feature(r, g, e, Tg);
			for (int c = 0; c < 3; c++) {
				const double x0 = T[3 * c] - Tg[3 * c], x1 = T[3 * c + 1] - Tg[3 * c + 1], x2 = T[3 * c + 2] - Tg[3 * c + 2];
				double *f = fG + (3 * e + (size_t)c) * ng;
				for (size_t i = 0; i < ng; i++) f[i] += AU[0][i] * x0 + AU[1][i] * x1 + AU[2][i] * x2;
			}
		}
	}
}

/* The handle set's Green's functions U (returned, nv x nh, or NULL without
 * the projected solve: more handles than a coordinate's unknowns or than
 * MK_PG_MAX_HANDLES) and the energy grown by them (h->nq, K, regb, fDel;
 * struct mk_reduced_handles). h->Hy is filled for the projected solve. */
static double *green_columns(mk_reduced_handles *h, int *fail)
{
	const meshik_reduced *r = h->r;
	const meshik_model *m = r->model;
	const size_t nh = h->nh, nv = m->nv, ne = m->ne, nqe = r->nqe;
	h->ng = 0;
	h->nq = nqe;
	*fail = 0;
	if (nh > r->nq || nh > MK_PG_MAX_HANDLES || !r->fac) return NULL;
	double *U = green_functions(r, h->hv, nh);
	h->Hy = calloc(3 * nh * r->np, sizeof(double));
	if (!U || !h->Hy) { free(U); *fail = 1; return NULL; }
	const size_t ng = MK_GREEN_COLS ? nh : 0, nq = nqe + ng;
	double *z = ng ? calloc(nv * ng, sizeof(double)) : NULL, *fG = ng && r->fdet ? calloc(3 * ne * ng, sizeof(double)) : NULL;
	if (ng) {
		h->K = calloc(nq * nq, sizeof(double));
		h->regb = calloc(3 * nq, sizeof(double));
		h->fDel = r->fdet ? calloc(3 * ne * nq, sizeof(double)) : NULL;
	}
	size_t *cols = malloc((16 + 12 * MK_DETAIL_MAX_EXAMPLES) * sizeof(size_t));
	double *vals = malloc((16 + 12 * MK_DETAIL_MAX_EXAMPLES) * sizeof(double));
	if ((ng && (!z || !h->K || !h->regb || (r->fdet && (!h->fDel || !fG)))) || !cols || !vals) {
		free(U); free(z); free(fG); free(cols); free(vals);
		*fail = 1;
		return NULL;
	}
	h->ng = ng;
	h->nq = nq;
	green_pass(h, U, z, fG);
	if (ng) {
		double *K = h->K, maxd = 0;
		for (size_t a = 0; a < nqe; a++) {
			memcpy(K + a * nq, r->K + a * nqe, nqe * sizeof(double));
			maxd = fmax(maxd, r->K[a * nqe + a]);
		}
		for (size_t v = 0; v < nv; v++) { /* Phi^T z: the border */
			const size_t n = energy_row(r, v, cols, vals);
			for (size_t i = 0; i < ng; i++) {
				const double zi = z[i * nv + v];
				if (zi == 0) continue;
				double *row = K + (nqe + i) * nq;
				for (size_t a = 0; a < n; a++) row[cols[a]] += zi * vals[a];
			}
		}
		for (size_t i = 0; i < ng; i++) {
			for (size_t a = 0; a < nqe; a++) K[a * nq + nqe + i] = K[(nqe + i) * nq + a];
			for (size_t k = 0; k <= i; k++) { /* U^T z */
				double x = 0;
				for (size_t v = 0; v < nv; v++) x += U[k * nv + v] * z[i * nv + v];
				K[(nqe + i) * nq + nqe + k] = K[(nqe + k) * nq + nqe + i] = x;
			}
		}
		for (size_t i = 0; i < ng; i++) { /* as regularise (skinning.c), pulled to 0 */
			double *d = K + (nqe + i) * nq + nqe + i;
			*d += MK_REG_GREEN * (*d + 1e-6 * maxd) + 1e-300;
		}
		for (int c = 0; c < 3; c++) memcpy(h->regb + (size_t)c * nq, r->regb + (size_t)c * nqe, nqe * sizeof(double));
		for (size_t k = 0; h->fDel && k < 3 * ne; k++) {
			memcpy(h->fDel + k * nq, r->fDel + k * nqe, nqe * sizeof(double));
			memcpy(h->fDel + k * nq + nqe, fG + k * ng, ng * sizeof(double));
		}
	}
	free(z); free(fG); free(cols); free(vals);
	return U;
}

static int same_handles(const mk_reduced_handles *h, const meshik_reduced *r, const uint32_t *hv, size_t nh)
{
	return h && h->r == r && h->nh == nh && memcmp(h->hv, hv, nh * sizeof *hv) == 0;
}

/* qh (3 nq) for the handle positions: q0 = pinv x_h, qh = q0 + S (regb - K q0).
 * tmp: 3 nh + 6 nq. */
static void handle_offsets(const mk_reduced_handles *h, const double *hp, double *qh, double *tmp)
{
	const meshik_reduced *r = h->r;
	const size_t nq = h->nq, nh = h->nh;
	const double *K = h->K ? h->K : r->K;
	double *xh = tmp, *q0 = xh + 3 * nh, *t = q0 + 3 * nq;
	for (size_t k = 0; k < nh; k++)
		for (int c = 0; c < 3; c++) xh[(size_t)c * nh + k] = hp[3 * k + c];
	gemm_skinny(nq, 3, nh, 1, h->pinv, xh, 0, q0);
	memcpy(t, h->regb ? h->regb : r->regb, 3 * nq * sizeof(double));
	gemm_skinny(nq, 3, nq, -1, K, q0, 1, t);
	memcpy(qh, q0, 3 * nq * sizeof(double));
	gemm_skinny(nq, 3, nq, 1, h->S, t, 1, qh);
}

/* What one evaluation at w gives. */
typedef struct red_eval {
	double E;
	double *q;    /* 3 nq */
	double *g;    /* ne: dE/dw */
	double *N;    /* ne x ne */
	int full;     /* 0: only E and q were evaluated */
	double Ec;    /* the energy's part that does not depend on q */
	double *b;    /* 3 nq: b_r */
	double *Y;    /* nq x 3 (ne + 1): S [b_r, beta_i,r]; column 3 + 3 i + r is dq_r/dw_i */
} red_eval;

typedef struct red_run {
	const meshik_reduced *r;
	const mk_reduced_handles *h;
	const double *qh;
	size_t ne, nq, cols;
	double *RbC;  /* nq x cols, column-major: [b_r, beta_i,r] */
	double *part; /* eval_chunks x eval_part: the chunks' partial sums (eval_job) */
	double *gq, *NQ;
	double c0;    /* regc + qh^T K qh - 2 qh^T regb (evaluate's energy) */
} red_run;

static inline __attribute__((always_inline)) void skew(const double u[3], double K[9])
{
	K[0] = 0; K[1] = -u[2]; K[2] = u[1];
	K[3] = u[2]; K[4] = 0; K[5] = -u[0];
	K[6] = -u[1]; K[7] = u[0]; K[8] = 0;
}

/* mk_mul3, forced inline: left out of line, its calls were a fifth of an
 * elephant frame. */
static inline __attribute__((always_inline)) void mul3(const double *restrict a, const double *restrict b,
                                                       double *restrict out)
{
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			out[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
}

/* Proxy g's feature F (9) and, unless J is NULL, its derivatives J (9 ne),
 * as mk_nl_tri. */
static inline __attribute__((always_inline)) void proxy_feature(const meshik_reduced *r, const double *base, size_t g,
                                                               const double *w, double F[9], double *J)
{
	const size_t ne = r->model->ne;
	const double *rs = base + g * 12 * ne;
	double v[3] = {0, 0, 0}, S[9] = {0}, R[9], Jr[9];
	for (size_t i = 0; i < ne; i++) {
		for (int d = 0; d < 3; d++) v[d] += w[i] * rs[12 * i + d];
		for (int d = 0; d < 9; d++) S[d] += w[i] * rs[12 * i + 3 + d];
	}
	mk_rotation_exp_jacobian(v, R, Jr);
	mul3(R, S, F);
	for (size_t i = 0; J && i < ne; i++) {
		const double *rec = rs + 12 * i;
		/* J_i = R ([Jr r_i]x S + S_i) */
		double u[3], K[9], M[9];
		for (int d = 0; d < 3; d++) u[d] = Jr[3 * d] * rec[0] + Jr[3 * d + 1] * rec[1] + Jr[3 * d + 2] * rec[2];
		skew(u, K);
		mul3(K, S, M);
		for (int d = 0; d < 9; d++) M[d] += rec[3 + d];
		mul3(R, M, J + 9 * i);
	}
}

/* col[4 slot + k] += C_g block . f (f: 3 values of a feature row). */
static inline void add_C(const double *C, size_t ns, const uint32_t *bones, const double *f, double *col)
{
	for (size_t s = 0; s < ns; s++) {
		const double *c = C + 12 * s;
		double *o = col + 4 * (size_t)bones[s];
		for (int k = 0; k < 4; k++) o[k] += c[3 * k] * f[0] + c[3 * k + 1] * f[1] + c[3 * k + 2] * f[2];
	}
}

static inline __attribute__((always_inline)) double dot3(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

static inline __attribute__((always_inline)) void mul_sym3(const double *Q, const double *a, double *out)
{
	for (int i = 0; i < 3; i++) out[i] = Q[3 * i] * a[0] + Q[3 * i + 1] * a[1] + Q[3 * i + 2] * a[2];
}

/* Proxy g's share of the triangles' own features (reduced.h, fdet) in
 * the constant energy, gq and NQ: with u = sum_k w_k U_gk, 2 F . u, then
 * F . U_gi + J_i . u and J_i . U_gk + U_gi . J_k. */
static inline __attribute__((always_inline)) void feature_detail_sums(const meshik_reduced *r, size_t g,
                                                                      const double *w, const double F[9],
                                                                      const double *J, size_t ne, double *Ec,
                                                                      double *gq, double *NQ)
{
	const size_t NE = r->model->ne;
	const double *U = r->fU + g * 9 * NE;
	double u[9] = {0};
	for (size_t k = 0; k < NE; k++)
		for (int d = 0; d < 9; d++) u[d] += w[k] * U[9 * k + d];
	double e = 0;
	for (int d = 0; d < 9; d++) e += F[d] * u[d];
	*Ec += 2 * e;
	for (size_t i = 0; i < ne; i++) {
		const double *Ji = J + 9 * i, *Ui = U + 9 * i;
		double x = 0;
		for (int d = 0; d < 9; d++) x += F[d] * Ui[d] + Ji[d] * u[d];
		gq[i] += x;
		for (size_t k = 0; k <= i; k++) {
			const double *Jk = J + 9 * k, *Uk = U + 9 * k;
			double y = 0;
			for (int d = 0; d < 9; d++) y += Ji[d] * Uk[d] + Ui[d] * Jk[d];
			NQ[i * ne + k] += y;
		}
	}
}

/* The proxies' sums of an evaluation, in chunks of proxies: chunk c sums
 * proxies g0 .. g1-1 into its own partial (eval_part doubles: Rb, gq, NQ,
 * the constant energy, then its scratch), and the partials are added in
 * chunk order, so that the sums do not depend on which thread ran what. */
typedef struct eval_job {
	const meshik_reduced *r;
	const mk_reduced_handles *h;
	const double *w;
	size_t ne, nq, cols, ncol, nchunk, stride;
	double *part;
} eval_job;

static size_t eval_chunks(size_t np) { return np < 512 ? 1 : np / 256 < MK_EVAL_CHUNKS ? np / 256 : MK_EVAL_CHUNKS; }

/* doubles a chunk's partial takes, for ne examples (the trial's ne is 0) */
static size_t eval_part(size_t nq, size_t ne) { const size_t cols = 3 * (ne + 1); return nq * cols + ne + ne * ne + 1 + 9 * ne + 3 * cols + 3 * ne; }

MK_RED_CLONES static void eval_chunk(void *arg, size_t chunk)
{
	const eval_job *Jb = arg;
	const meshik_reduced *r = Jb->r;
	const double *w = Jb->w;
	const size_t ne = Jb->ne, nq = Jb->nq, cols = Jb->cols, ncol = Jb->ncol;
	const size_t g0 = chunk * r->np / Jb->nchunk, g1 = (chunk + 1) * r->np / Jb->nchunk;
	double *Rb = Jb->part + chunk * Jb->stride, *gq = Rb + nq * cols, *NQ = gq + ne, *Ec = NQ + ne * ne;
	double *J = Ec + 1, *Mg = J + 9 * ne, *QJ = Mg + 3 * cols;
	double Econst = 0;
	for (size_t i = 0; i < nq; i++) memset(Rb + i * cols, 0, ncol * sizeof(double)); /* (the first ncol are summed) */
	memset(gq, 0, (ne + ne * ne) * sizeof(double));
	if (!ne) J = NULL;
	for (size_t g = g0; g < g1; g++) {
		double F[9];
		proxy_feature(r, r->prs, g, w, F, J);
		const size_t s0 = r->poff[g], ns = r->poff[g + 1] - s0;
		const double *C = r->pC + 12 * s0, *Q = r->pQ + 9 * g;
		const uint32_t *bones = r->pbone + s0;
		/* Mg (3 x cols, row-major): column c is F's row c, column 3 + 3 i + c is J_i's */
		for (int c = 0; c < 3; c++) {
			const double *Fc = F + 3 * c;
			double QF[3];
			mul_sym3(Q, Fc, QF);
			Econst += dot3(Fc, QF);
			for (int d = 0; d < 3; d++) Mg[(size_t)d * cols + (size_t)c] = Fc[d];
			for (size_t i = 0; i < ne; i++) {
				const double *Ji = J + 9 * i + 3 * c;
				for (int d = 0; d < 3; d++) Mg[(size_t)d * cols + 3 + 3 * i + (size_t)c] = Ji[d];
				mul_sym3(Q, Ji, QJ + 3 * i);
				gq[i] += dot3(QF, Ji);
				for (size_t k = 0; k <= i; k++) NQ[i * ne + k] += dot3(Ji, QJ + 3 * k);
			}
		}
		/* RbT rows 4 b + k (cols contiguous) += C block row k . Mg */
		for (size_t sl = 0; sl < ns; sl++) {
			const double *cb = C + 12 * sl;
			for (int k = 0; k < 4; k++) {
				double *row = Rb + (4 * (size_t)bones[sl] + (size_t)k) * cols;
				const double c0 = cb[3 * k], c1 = cb[3 * k + 1], c2 = cb[3 * k + 2];
				const double *m0 = Mg, *m1 = Mg + cols, *m2 = Mg + 2 * cols;
				for (size_t col = 0; col < ncol; col++) row[col] += c0 * m0[col] + c1 * m1[col] + c2 * m2[col];
			}
		}
		if (r->fdet) feature_detail_sums(r, g, w, F, J, ne, &Econst, gq, NQ);
		/* the detail columns' rows, by the proxy's parts */
		const size_t de = 3 * r->model->ne;
		for (size_t q = r->pdoff ? r->pdoff[g] : 0; r->nd && q < r->pdoff[g + 1]; q++) {
			const double *cd = r->pCd + 3 * de * q;
			double *rows = Rb + (r->nq + de * r->pdpart[q]) * cols;
			const double *m0 = Mg, *m1 = Mg + cols, *m2 = Mg + 2 * cols;
			for (size_t k = 0; k < de; k++) {
				double *row = rows + k * cols;
				const double c0 = cd[3 * k], c1 = cd[3 * k + 1], c2 = cd[3 * k + 2];
				for (size_t col = 0; col < ncol; col++) row[col] += c0 * m0[col] + c1 * m1[col] + c2 * m2[col];
			}
		}
		/* the Green's columns' rows (C_g's rows there: Hy) */
		const size_t ng = Jb->h->ng;
		const double *hy = Jb->h->Hy ? Jb->h->Hy + 3 * ng * g : NULL;
		for (size_t i = 0; i < ng; i++) {
			double *row = Rb + (r->nqe + i) * cols;
			const double c0 = hy[i], c1 = hy[ng + i], c2 = hy[2 * ng + i];
			const double *m0 = Mg, *m1 = Mg + cols, *m2 = Mg + 2 * cols;
			for (size_t col = 0; col < ncol; col++) row[col] += c0 * m0[col] + c1 * m1[col] + c2 * m2[col];
		}
	}
	*Ec = Econst;
}

/* Y's columns c0 .. c0+2 (eval's second step, in chunks of 3 columns). */
typedef struct ycol_job { const double *S, *RbC; double *Y; size_t nq; } ycol_job;

static void ycol_chunk(void *arg, size_t c)
{
	const ycol_job *J = arg;
	gemm_skinny(J->nq, 3, J->nq, 1, J->S, J->RbC + 3 * c * J->nq, 0, J->Y + 3 * c * J->nq);
}

/* The triangles' own features' terms that do not go by proxy (reduced.h,
 * fdet): sum_k w_k Delta_k into b, Delta_i into beta_i, w^T W w into the
 * constant energy, W w into gq and W into NQ. */
static void feature_detail_terms(red_run *R, const double *w, size_t ne, size_t ncol, double *Econst)
{
	const meshik_reduced *r = R->r;
	const size_t NE = r->model->ne, nq = R->nq;
	const double *fDel = R->h->fDel ? R->h->fDel : r->fDel;
	for (int c = 0; c < 3; c++) {
		double *b = R->RbC + (size_t)c * nq;
		for (size_t k = 0; k < NE; k++) {
			const double *del = fDel + (3 * k + (size_t)c) * nq;
			for (size_t u = 0; u < nq; u++) b[u] += w[k] * del[u];
		}
	}
	for (size_t col = 3; col < ncol; col++) {
		const double *del = fDel + (col - 3) * nq;
		double *b = R->RbC + col * nq;
		for (size_t u = 0; u < nq; u++) b[u] += del[u];
	}
	for (size_t k = 0; k < NE; k++) {
		double x = 0;
		for (size_t l = 0; l < NE; l++) x += r->fW[k * NE + l] * w[l];
		*Econst += w[k] * x;
		if (k < ne) R->gq[k] += x;
	}
	for (size_t i = 0; i < ne; i++)
		for (size_t k = 0; k <= i; k++) R->NQ[i * ne + k] += r->fW[i * NE + k];
}

/* The energy and q at w; with full, also the gradient g, the Gauss-Newton
 * matrix N and Y's derivative columns. A trial step needs only the energy:
 * without full, the proxies' derivatives and all but 3 of the columns are
 * skipped (3 of 3 (ne + 1)). The sums over the proxies and the products
 * with S run in chunks, on the helper too when it is idle. */
static void evaluate(red_run *R, const double *w, red_eval *out, int full)
{
	const meshik_reduced *r = R->r;
	const size_t ne = full ? R->ne : 0, nq = R->nq, cols = R->cols, ncol = full ? cols : 3;
	out->full = full;
	eval_job Jb = {r, R->h, w, ne, nq, cols, ncol, eval_chunks(r->np), eval_part(nq, R->ne), R->part};
	mk_redpool_run(r->pool, Jb.nchunk, eval_chunk, &Jb);
	/* the partials summed, Rb made column-major (nq x cols) for the products below */
	double Econst = 0;
	memset(R->gq, 0, (ne + ne * ne) * sizeof(double));
	for (size_t c = 0; c < Jb.nchunk; c++) {
		const double *Rb = R->part + c * Jb.stride, *gq = Rb + nq * cols, *NQ = gq + ne;
		for (size_t i = 0; i < nq; i++)
			for (size_t col = 0; col < ncol; col++) {
				double *o = R->RbC + col * nq + i;
				*o = (c ? *o : 0) + Rb[i * cols + col];
			}
		for (size_t i = 0; i < ne + ne * ne; i++) R->gq[i] += gq[i];
		Econst += NQ[ne * ne];
	}
	if (r->fdet) feature_detail_terms(R, w, ne, ncol, &Econst);
	ycol_job Jy = {R->h->S, R->RbC, out->Y, nq};
	mk_redpool_run(full ? r->pool : NULL, ncol / 3, ycol_chunk, &Jy);
	/* E = Econst + regc + q^T K q - 2 q^T (b + regb) at q = qh + S b is
	 * Econst + c0 - b^T (qh + q): S K S = S, and S (K qh - regb) = 0 (qh
	 * is the optimum for b = 0), so no product with K per evaluation */
	out->Ec = Econst;
	memcpy(out->b, R->RbC, 3 * nq * sizeof(double));
	double E = Econst + R->c0;
	for (size_t i = 0; i < 3 * nq; i++) {
		out->q[i] = R->qh[i] + out->Y[i];
		E -= R->RbC[i] * (R->qh[i] + out->q[i]);
	}
	out->E = E;
	for (size_t i = 0; i < ne; i++) {
		double s = 0;
		for (int c = 0; c < 3; c++) {
			const double *q = out->q + (size_t)c * nq, *beta = R->RbC + (3 + 3 * i + (size_t)c) * nq;
			for (size_t k = 0; k < nq; k++) s += q[k] * beta[k];
		}
		out->g[i] = -2 * (s - R->gq[i]);
	}
	for (size_t i = 0; i < ne; i++)
		for (size_t k = 0; k <= i; k++) {
			double s = 0;
			for (int c = 0; c < 3; c++) {
				const double *bi = R->RbC + (3 + 3 * i + (size_t)c) * nq, *zk = out->Y + (3 + 3 * k + (size_t)c) * nq;
				for (size_t u = 0; u < nq; u++) s += bi[u] * zk[u];
			}
			out->N[i * ne + k] = out->N[k * ne + i] = R->NQ[i * ne + k] - s;
		}
}

/* The gradient alone at w, given q there (a trial evaluation's): g_i =
 * -2 (q . beta_i - gq_i) with q . beta_i summed per proxy as (C_g^T q_r) .
 * J_gi,r, a gather of q into each proxy's 3 gradient rows instead of the
 * full evaluation's scatter of 3 (ne + 1) columns and the products with S.
 * For the quasi-Newton step after a full one (mk_reduced_solve). Chunks as
 * eval_job's, summed in chunk order. */
typedef struct grad_job {
	const meshik_reduced *r;
	const mk_reduced_handles *h;
	const double *w, *q;
	size_t ne, nq, nchunk;
	double *part; /* per chunk: s (ne), gq (ne), then scratch (ne^2 + 1 + 9 ne) */
} grad_job;

static size_t grad_part(size_t ne) { return 2 * ne + ne * ne + 1 + 9 * ne; }

MK_RED_CLONES static void grad_chunk(void *arg, size_t chunk)
{
	const grad_job *Jb = arg;
	const meshik_reduced *r = Jb->r;
	const size_t ne = Jb->ne, nq = Jb->nq, ng = Jb->h->ng, de = 3 * r->model->ne;
	const size_t g0 = chunk * r->np / Jb->nchunk, g1 = (chunk + 1) * r->np / Jb->nchunk;
	double *sq = Jb->part + chunk * grad_part(ne), *gq = sq + ne, *NQ = gq + ne, *Ec = NQ + ne * ne, *J = Ec + 1;
	memset(sq, 0, (2 * ne + ne * ne + 1) * sizeof(double));
	for (size_t g = g0; g < g1; g++) {
		double F[9];
		proxy_feature(r, r->prs, g, Jb->w, F, J);
		const size_t s0 = r->poff[g], ns = r->poff[g + 1] - s0;
		const double *C = r->pC + 12 * s0, *Q = r->pQ + 9 * g;
		const uint32_t *bones = r->pbone + s0;
		const double *hy = ng ? Jb->h->Hy + 3 * ng * g : NULL;
		for (int c = 0; c < 3; c++) {
			const double *qc = Jb->q + (size_t)c * nq;
			double u[3] = {0, 0, 0}, QF[3];
			for (size_t sl = 0; sl < ns; sl++) {
				const double *cb = C + 12 * sl, *x = qc + 4 * (size_t)bones[sl];
				for (int k = 0; k < 4; k++)
					for (int d = 0; d < 3; d++) u[d] += cb[3 * k + d] * x[k];
			}
			for (size_t pq = r->pdoff ? r->pdoff[g] : 0; r->nd && pq < r->pdoff[g + 1]; pq++) {
				const double *cd = r->pCd + 3 * de * pq, *x = qc + r->nq + de * r->pdpart[pq];
				for (size_t k = 0; k < de; k++)
					for (int d = 0; d < 3; d++) u[d] += cd[3 * k + d] * x[k];
			}
			for (size_t i = 0; i < ng; i++)
				for (int d = 0; d < 3; d++) u[d] += hy[(size_t)d * ng + i] * qc[r->nqe + i];
			mul_sym3(Q, F + 3 * c, QF);
			for (size_t i = 0; i < ne; i++) {
				const double *Ji = J + 9 * i + 3 * c;
				sq[i] += dot3(u, Ji);
				gq[i] += dot3(QF, Ji);
			}
		}
		if (r->fdet) feature_detail_sums(r, g, Jb->w, F, J, ne, Ec, gq, NQ);
	}
}

static void gradient_only(red_run *R, const double *w, const double *q, double *g)
{
	const meshik_reduced *r = R->r;
	const size_t ne = R->ne, nq = R->nq;
	grad_job Jb = {r, R->h, w, q, ne, nq, eval_chunks(r->np), R->part};
	mk_redpool_run(r->pool, Jb.nchunk, grad_chunk, &Jb);
	for (size_t i = 0; i < ne; i++) {
		double s = 0, gqi = 0;
		for (size_t c = 0; c < Jb.nchunk; c++) {
			s += Jb.part[c * grad_part(ne) + i];
			gqi += Jb.part[c * grad_part(ne) + ne + i];
		}
		if (r->fdet) { /* feature_detail_terms' share: fDel in beta_i, W w in gq */
			const double *fDel = R->h->fDel ? R->h->fDel : r->fDel;
			for (int c = 0; c < 3; c++) {
				const double *del = fDel + (3 * i + (size_t)c) * nq, *qc = q + (size_t)c * nq;
				for (size_t u = 0; u < nq; u++) s += qc[u] * del[u];
			}
			for (size_t l = 0; l < ne; l++) gqi += r->fW[i * ne + l] * w[l];
		}
		g[i] = -2 * (s - gqi);
	}
}

/* d = -(N + ridge)^-1 g / 2; the model's predicted decrease is -(g.d + d^T N d). */
static int gn_step(const red_eval *ev, size_t ne, double *d, double *pred)
{
	double *A = malloc(ne * ne * sizeof(double));
	if (!A) return -1;
	double tr = 0;
	for (size_t i = 0; i < ne; i++) tr += ev->N[i * ne + i];
	memcpy(A, ev->N, ne * ne * sizeof(double));
	for (size_t i = 0; i < ne; i++) { A[i * ne + i] += 1e-12 * tr / (double)ne + 1e-300; d[i] = -0.5 * ev->g[i]; }
	int rc = mk_dense_spd_solve(A, ne, d, 1);
	free(A);
	if (rc != 0) return -1;
	double gd = 0, dNd = 0;
	for (size_t i = 0; i < ne; i++) {
		gd += ev->g[i] * d[i];
		for (size_t k = 0; k < ne; k++) dNd += d[i] * ev->N[i * ne + k] * d[k];
	}
	*pred = -(gd + dNd);
	return 0;
}

/* An upper bound on how far the step d moves a vertex, to first order: with
 * dq = Z d, bone b moves a vertex p by dA (p - c_b) + (dA c_b + dt), so by
 * at most |dA|_F rad_b + |dA c_b + dt|, and a blend of bones by the largest. */
static double step_move(const red_run *R, const red_eval *ev, const double *d)
{
	const size_t nq = R->nq, ne = R->ne;
	double worst = 0;
	for (size_t b = 0; b < R->r->nb; b++) {
		const double *c = R->r->bcen + 3 * b;
		double a2 = 0, t2 = 0;
		for (int r = 0; r < 3; r++) {
			double dq[4];
			for (int k = 0; k < 4; k++) {
				double x = 0;
				for (size_t i = 0; i < ne; i++) x += ev->Y[(3 + 3 * i + (size_t)r) * nq + 4 * b + (size_t)k] * d[i];
				dq[k] = x;
			}
			a2 += dq[0] * dq[0] + dq[1] * dq[1] + dq[2] * dq[2];
			double t = dq[0] * c[0] + dq[1] * c[1] + dq[2] * c[2] + dq[3];
			t2 += t * t;
		}
		worst = fmax(worst, sqrt(a2) * R->r->brad[b] + sqrt(t2));
	}
	return worst;
}

/* The pose's q (3 nq) from the energy's (3 h->nq, eq): the projection of
 * the energy's pose Phi_e eq, its bones' part plus P D (detail) and P U =
 * Th (the Green's columns), then the least change in positions that meets
 * the handles (GA). With the Green's columns the energy's
 * pose is near the exact one, and this costs O(nq (nd + nh)), not a pass
 * over the proxies. tmp: 3 nh doubles. */
static void energy_pose_q(const mk_reduced_handles *h, const double *hp, const double *eq, double *q, double *tmp)
{
	const meshik_reduced *r = h->r;
	const size_t nq = r->nq, nh = h->nh, nqh = h->nq;
	double *res = tmp;
	for (int c = 0; c < 3; c++) memcpy(q + (size_t)c * nq, eq + (size_t)c * nqh, nq * sizeof(double));
	if (r->nd) gemm_skinny_ld(nq, 3, r->nd, 1, h->PD, eq + nq, nqh, 1, q);
	if (h->ng) gemm_skinny_ld(nq, 3, h->ng, 1, h->Th, eq + r->nqe, nqh, 1, q);
	for (int rr = 0; rr < 3; rr++) {
		const double *qr = q + (size_t)rr * nq;
		for (size_t i = 0; i < nh; i++) {
			double x = 0;
			for (size_t k = 0; k < nq; k++) x += h->A[i + nh * k] * qr[k];
			res[(size_t)rr * nh + i] = hp[3 * i + (size_t)rr] - x;
		}
	}
	gemm_skinny(nq, 3, nh, 1, h->GA, res, 1, q);
}

/* x = M q in chunks of vertices, on the helper too when it is idle. */
typedef struct pose_job {
	const meshik_reduced *r;
	const double *q;
	double *pos, *pos2;
} pose_job;

static void pose_chunk(void *arg, size_t c)
{
	const pose_job *J = arg;
	const size_t nv = J->r->model->nv, v1 = (c + 1) * MK_POSE_CHUNK;
	mk_reduced_pose_range(J->r, J->q, c * MK_POSE_CHUNK, v1 < nv ? v1 : nv, J->pos, J->pos2);
}

static void frame_pose(const meshik_reduced *r, const double *q, double *pos, double *pos2)
{
	pose_job J = {r, q, pos, pos2};
	const size_t nv = r->model->nv;
	mk_redpool_run(nv >= 4 * MK_POSE_CHUNK ? r->pool : NULL, (nv + MK_POSE_CHUNK - 1) / MK_POSE_CHUNK, pose_chunk, &J);
}

static int ensure_handles(const meshik_reduced *r, mk_reduced_handles **hs, const uint32_t *hv, size_t nh,
                          meshik_solve_stats *st, meshik_error *err)
{
	if (same_handles(*hs, r, hv, nh)) { st->factor_action = MESHIK_ACTION_REUSED; return MESHIK_OK; }
	double t0 = mk_now_ms();
	mk_reduced_handles *h = calloc(1, sizeof *h);
	if (!h || !(h->hv = malloc(nh * sizeof *hv))) { free(h); return meshik_fail(err, MESHIK_ENOMEM, "out of memory"); }
	h->r = r;
	h->nh = nh;
	memcpy(h->hv, hv, nh * sizeof *hv);
	int fail = 0, rc = MESHIK_OK;
	double *U = green_columns(h, &fail);
	if (fail) rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory");
	if (rc == MESHIK_OK) rc = build_handles(h, U, err);
	if (rc == MESHIK_OK) rc = build_projected(h, U, err);
	free(U);
	if (rc != MESHIK_OK) { mk_reduced_handles_free(h); return rc; }
	mk_reduced_handles_free(*hs);
	*hs = h;
	st->factor_action = MESHIK_ACTION_FULL;
	st->factor_ms += mk_now_ms() - t0;
	return MESHIK_OK;
}

/* How far along the last frame's move of w this frame starts: the
 * handles' move now projected on their last move, over its length (0 to
 * MK_AHEAD_MAX; 0 without a last move, or a move elsewhere). A drag's w
 * follows its handles smoothly, so the frame's first step is then the
 * curvature's share only (elephant, drag.py's drag: most frames one step
 * instead of two). */
static double drag_ahead(const mk_reduced_handles *h, const double *hp, size_t ne)
{
	if (!h->pr_ok) return 0;
	double dd = 0, dn = 0, wm = 0;
	for (size_t i = 0; i < 3 * h->nh; i++) {
		const double last = h->fc_h[i] - h->pr_h[i];
		dd += last * last;
		dn += (hp[i] - h->fc_h[i]) * last;
	}
	for (size_t i = 0; i < ne; i++) wm = fmax(wm, fabs(h->fc_w[i] - h->pr_w[i]));
	if (!(dd > 0) || !(wm > 0) || !(dn > 0)) return 0;
	return fmin(dn / dd, MK_AHEAD_MAX);
}

/* A full evaluation's N and Y, kept for the quasi-Newton steps. */
static void keep_shape(mk_reduced_handles *h, const red_eval *ev, size_t ne, size_t ny)
{
	if (!h->fc) return;
	memcpy(h->sh_N, ev->N, ne * ne * sizeof(double));
	memcpy(h->sh_Y, ev->Y, ny * sizeof(double));
	h->sh_ok = 1;
	h->sh_age = 0;
}

static double max_abs(const double *v, size_t n)
{
	double m = 0;
	for (size_t i = 0; i < n; i++) m = fmax(m, fabs(v[i]));
	return m;
}

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return x < y ? -1 : x > y;
}

int mk_reduced_solve(const meshik_reduced *r, mk_reduced_handles **hs, const uint32_t *hv, const double *hp,
                     size_t nh, const meshik_solver_options *opt, double *w, double *pos, double *pos2,
                     meshik_solve_stats *st, meshik_error *err)
{
	int rc = ensure_handles(r, hs, hv, nh, st, err);
	if (rc != MESHIK_OK) return rc;
	/* a new handle set converges further, so that a cold answer does not
	 * depend on where the solve started */
	const double strict = st->factor_action != MESHIK_ACTION_REUSED ? 1e-3 : 1.0;
	const size_t ne = r->model->ne, nq = (*hs)->nq, cols = 3 * (ne + 1), cap = (size_t)opt->max_iterations;
	const double diag = r->model->diag > 0 ? r->model->diag : 1;
	size_t per_eval = 6 * nq + ne + ne * ne + nq * cols;
	const size_t npart = eval_chunks(r->np) * eval_part(nq, ne);
	double *buf = malloc((3 * nq + 3 * nh + 6 * nq + nq * cols + npart + ne + ne * ne + 3 * nq + 3 * ne + 2 * per_eval + cap) *
	                     sizeof(double));
	if (!buf) return meshik_fail(err, MESHIK_ENOMEM, "out of memory");
	double *qh = buf, *tmp = qh + 3 * nq, *p = tmp + 3 * nh + 6 * nq;
	red_run R = {.r = r, .h = *hs, .qh = qh, .ne = ne, .nq = nq, .cols = cols};
	R.RbC = p; p += nq * cols;
	R.part = p; p += npart;
	R.gq = p; p += ne;
	R.NQ = p; p += ne * ne; /* (right after gq: the two are summed as one) */
	double *Kq = p; p += 3 * nq;
	double *d = p, *w_try = p + ne, *dw = p + 2 * ne; p += 3 * ne;
	red_eval ev[2];
	for (int k = 0; k < 2; k++) {
		ev[k].q = p; ev[k].g = p + 3 * nq; ev[k].N = ev[k].g + ne; ev[k].Y = ev[k].N + ne * ne; ev[k].b = ev[k].Y + nq * cols;
		p += per_eval;
	}
	double *iter_ms = p;
	(void)dw;
	handle_offsets(*hs, hp, qh, tmp);
	{
		const double *regb = (*hs)->regb ? (*hs)->regb : r->regb;
		gemm_skinny(nq, 3, nq, 1, (*hs)->K ? (*hs)->K : r->K, qh, 0, Kq);
		R.c0 = r->regc;
		for (size_t i = 0; i < 3 * nq; i++) R.c0 += qh[i] * (Kq[i] - 2 * regb[i]);
	}
	red_eval *cur = &ev[0], *nxt = &ev[1];
	mk_reduced_handles *h = *hs;
	if (!h->fc && MK_QUASI_NEWTON && (h->fc = malloc((2 * ne + 6 * nq + ne * ne + nq * cols + 6 * nh) * sizeof(double)))) {
		h->fc_w = h->fc; h->fc_y = h->fc_w + ne; h->fc_b = h->fc_y + 3 * nq; h->sh_N = h->fc_b + 3 * nq;
		h->sh_Y = h->sh_N + ne * ne; h->fc_h = h->sh_Y + nq * cols; h->pr_w = h->fc_h + 3 * nh; h->pr_h = h->pr_w + ne;
	}
	red_eval shape_ev = {.Y = h->sh_Y};
	double t_it = mk_now_ms();
	/* a drag frame starts where the last one ended: q and E there from
	 * what it kept, and a quasi-Newton step (below) */
	int it = 0, evals = 1, converged = 0, qn_ready = 0, qn_run = 0;
	h->sh_ok = h->sh_ok && ++h->sh_age < MK_QN_FRAMES;
	const int carried = h->fc_ok && h->sh_ok && st->factor_action == MESHIK_ACTION_REUSED &&
	                    memcmp(w, h->fc_w, ne * sizeof(double)) == 0;
	const double ahead = carried ? drag_ahead(h, hp, ne) : 0;
	h->carried += carried;
	h->ahead += ahead > 0;
	if (ahead > 0) { /* w moved on as the handles move on (drag_ahead) */
		for (size_t i = 0; i < ne; i++) w[i] += ahead * (h->fc_w[i] - h->pr_w[i]);
		evaluate(&R, w, cur, 0);
		qn_ready = 1;
	} else if (carried) {
		double E = h->fc_Ec + R.c0;
		for (size_t i = 0; i < 3 * nq; i++) {
			cur->Y[i] = h->fc_y[i];
			cur->b[i] = h->fc_b[i];
			cur->q[i] = qh[i] + h->fc_y[i];
			E -= h->fc_b[i] * (qh[i] + cur->q[i]);
		}
		cur->E = E;
		cur->Ec = h->fc_Ec;
		cur->full = 0;
		qn_ready = 1;
		evals = 0;
	} else {
		evaluate(&R, w, cur, 1);
		keep_shape(h, cur, ne, nq * cols);
	}
	while ((size_t)it < cap) {
		double pred;
		/* quasi-Newton steps: the gradient at w with the last full
		 * evaluation's N and dq/dw (they change with w, by the step), for a
		 * fraction of a full evaluation; a drag frame's second step is a
		 * few % of its first. At most MK_QN_RUN in a row, none after a
		 * step that had to be halved, and N at most MK_QN_FRAMES frames
		 * old */
		const red_eval *shape = cur;
		if (!cur->full && qn_ready && h->sh_ok) {
			gradient_only(&R, w, cur->q, cur->g);
			memcpy(cur->N, h->sh_N, ne * ne * sizeof(double));
			shape = &shape_ev;
			qn_run++;
			evals++;
		} else if (!cur->full) {
			evaluate(&R, w, cur, 1);
			keep_shape(h, cur, ne, nq * cols);
			qn_run = 0;
			evals++;
		}
		qn_ready = 0;
		if (gn_step(cur, ne, d, &pred) != 0) { rc = meshik_fail(err, MESHIK_ENUMERIC, "the reduced step failed"); break; }
		double move = step_move(&R, shape, d);
		/* (1 % of the tolerance before any step, 10 % after one, as solver.c) */
		if (move < (it ? 0.1 : 0.01) * strict * opt->position_tolerance * diag ||
		    max_abs(d, ne) < strict * opt->step_tolerance * fmax(1, max_abs(w, ne)) ||
		    pred <= strict * opt->energy_tolerance * fmax(cur->E, 0) * 0.01) {
			converged = 1; /* the next step would change nothing visible */
			break;
		}
		/* the step, halved while it increases the energy */
		int accepted = 0, halved = 0;
		for (int half = 0; half < 12; half++, halved = 1) {
			for (size_t i = 0; i < ne; i++) w_try[i] = w[i] + d[i];
			evaluate(&R, w_try, nxt, 0);
			evals++;
			if (nxt->E <= cur->E + 1e-12 * fabs(cur->E)) { accepted = 1; break; }
			for (size_t i = 0; i < ne; i++) d[i] *= 0.5;
			pred *= 0.5;
			move *= 0.5;
		}
		iter_ms[it++] = mk_now_ms() - t_it;
		t_it = mk_now_ms();
		if (!accepted) { converged = 1; break; } /* at the bottom, to rounding */
		memcpy(w, w_try, ne * sizeof(double));
		/* a full step: the energy fell by what the quadratic model predicted
		 * up to a fraction m of it. Near the minimum (the model's error
		 * cubic in the step, its gradient quadratic) the next step is about
		 * m times this one: that is a drag frame, where the step takes a
		 * small part of an energy that stays. Where it takes most of the
		 * energy (a zero-residual problem far from the solution), m says
		 * less: sqrt(m) there (m itself stopped the rigid bar's solves 6e-4
		 * of its size short) */
		double miss = INFINITY;
		if (!halved) {
			miss = fabs((cur->E - nxt->E) - pred) / fmax(pred, 1e-300);
			if (pred > 0.5 * cur->E) miss = sqrt(miss);
		}
		qn_ready = !halved && qn_run < MK_QN_RUN;
		red_eval *sw = cur; cur = nxt; nxt = sw;
		if (move < strict * opt->position_tolerance * diag ||
		    miss * move < strict * opt->position_tolerance * diag ||
		    max_abs(d, ne) < strict * opt->step_tolerance * fmax(1, max_abs(w, ne)) ||
		    pred < strict * opt->energy_tolerance * fmax(cur->E, 0)) {
			converged = 1;
			break;
		}
	}
	if (h->fc) { /* where this solve ended, for the next frame */
		memcpy(h->pr_w, h->fc_w, ne * sizeof(double));
		memcpy(h->pr_h, h->fc_h, 3 * nh * sizeof(double));
		h->pr_ok = h->fc_ok && st->factor_action == MESHIK_ACTION_REUSED;
		memcpy(h->fc_h, hp, 3 * nh * sizeof(double));
		memcpy(h->fc_w, w, ne * sizeof(double));
		memcpy(h->fc_y, cur->Y, 3 * nq * sizeof(double));
		memcpy(h->fc_b, cur->b, 3 * nq * sizeof(double));
		h->fc_Ec = cur->Ec;
		h->fc_ok = rc == MESHIK_OK;
	}
	if (rc == MESHIK_OK && (*hs)->pg) {
		double *qp = malloc((3 * r->nq + 3 * nh) * sizeof(double));
		if (!qp) { free(buf); return meshik_fail(err, MESHIK_ENOMEM, "out of memory"); }
		energy_pose_q(*hs, hp, cur->q, qp, qp + 3 * r->nq);
		frame_pose(r, qp, pos, pos2);
		free(qp);
	} else if (rc == MESHIK_OK) {
		/* the energy's q, its bones' part (the detail is the energy's only) */
		for (int c = 1; c < 3 && nq != r->nq; c++) memmove(cur->q + (size_t)c * r->nq, cur->q + (size_t)c * nq, r->nq * sizeof(double));
		frame_pose(r, cur->q, pos, pos2);
	}
	if (rc == MESHIK_OK) {
		if (it == 0) iter_ms[it++] = mk_now_ms() - t_it;
		qsort(iter_ms, (size_t)it, sizeof(double), cmp_double);
		st->iterations = it;
		st->full_iterations = evals;
		st->converged = converged;
		st->energy = cur->E > 0 ? cur->E : 0;
		st->residual = sqrt(st->energy);
		st->iteration_ms = it % 2 ? iter_ms[it / 2] : 0.5 * (iter_ms[it / 2 - 1] + iter_ms[it / 2]);
	}
	free(buf);
	return rc;
}
