/*
 * reduced.h - private layout of a reduced model (skinning.c builds it,
 * reduced.c solves in it). Not part of the API.
 *
 * Unknowns: q, the B affine transforms, one coordinate at a time as for the
 * full system: for coordinate r, q_r holds row r of every bone's 3x4
 * transform, nq = 4 B numbers, bone b at 4b .. 4b+3 (three linear terms and
 * the translation). Vertex v's coordinate r is x_vr = phi_v . q_r with
 * phi_v[4b + k] = w_vb p~_vk (p~ = (reference position, 1)), so one matrix
 * serves x, y and z.
 *
 * The energy, summed over the proxies g (groups of triangles), is
 *   E(q, w) = sum_r q_r^T K q_r - 2 q_r^T sum_g C_g F_g,r(w) + sum_g F_g,r^T Q_g F_g,r
 * with K = sum_j H_j^T H_j, C_g = sum_{j in g} H_j^T, Q_g = sum_{j in g} P_j,
 * H_j = Gh_j E_j Phi (the condensed gradient rows of triangle j in q) and
 * F_g,r row r of the proxy's nonlinear feature: exactly MeshIK's energy
 * when every triangle of a proxy has the proxy's feature.
 */
#ifndef MESHIK_REDUCED_H
#define MESHIK_REDUCED_H

#include "core.h"

/* redpool.c: a helper thread that takes chunks of a job when it has a
 * core (see there). mk_redpool_run runs fn(arg, c) for c = 0 .. n-1, each
 * once, on the caller's thread or the helper's, and returns when all are
 * done; with p NULL, or the helper busy with another job, all on the
 * caller's. Chunks must not depend on each other. */
typedef struct mk_redpool mk_redpool;
typedef void (*mk_redpool_fn)(void *arg, size_t chunk);
mk_redpool *mk_redpool_create(void);
void mk_redpool_destroy(mk_redpool *p);
void mk_redpool_run(mk_redpool *p, size_t n, mk_redpool_fn fn, void *arg);

struct meshik_reduced {
	atomic_int refcount;
	meshik_model *model;
	size_t nb, nq;          /* bones, 4 nb: the pose's unknowns a coordinate */
	/* The energy's unknowns a coordinate are nqe = nq + nd: the bones' and,
	 * for the energy only, nd = 3 ne nparts detail columns. Column
	 * 3 ne p + 3 e + s is coordinate s of example e's detail x_e - M q_e
	 * times the weights of the vertex's bones in part p: the energy's
	 * subspace then holds each example exactly, and the energy measures
	 * the examples' features as the exact one does. The pose stays in the
	 * bones' subspace (nd 0: no detail, more examples than
	 * MK_DETAIL_MAX_EXAMPLES). */
	size_t nd, nqe, nparts;
	uint32_t *bpart;        /* nb: the part of each bone */
	double *ddet;           /* 3 ne per vertex: the examples' detail */
	size_t *pdoff;          /* np + 1: proxy g's parts are pdpart[pdoff[g] .. pdoff[g+1]-1] */
	uint32_t *pdpart;
	double *pCd;            /* 9 ne per proxy part ([3 ne][c]): C_g's rows of that part's detail columns */
	/* The triangles' own features within a proxy: F_j(w) = F_g(w) +
	 * sum_k w_k dlt_jk with dlt_jk = F_jk - F_g(e_k) (F_jk: example k's own
	 * feature of triangle j), so that w = e_k gives each triangle its own
	 * feature. Its sums (0 when unused): */
	int fdet;
	double *fDel;           /* 3 nqe per example ([k][c][nqe]): sum_j H_j^T dlt_jk row c */
	double *fU;             /* 9 ne per proxy ([k][c][3]): sum_{j in g} P_j dlt_jk row c */
	double *fW;             /* ne x ne: sum_j sum_c dlt_jk,c . P_j dlt_jl,c */
	uint32_t *ib;           /* 4 nv: bone of each influence (UINT32_MAX: none) */
	double *iw;             /* 4 nv: its weight */
	double *K;              /* nqe x nqe (symmetric), regularised: K + eps D */
	double *regb;           /* 3 nqe: eps D q_id,r (the regulariser's pull to identity, detail to 0) */
	double regc;            /* sum_r eps q_id,r^T D q_id,r */
	/* proxies */
	size_t np;
	size_t *poff;           /* np + 1: slots of proxy g are poff[g] .. poff[g+1]-1 */
	uint32_t *pbone;        /* per slot: the bone */
	double *pC;             /* 12 per slot: C_g's 4 x 3 block of that bone, row-major [k][c] */
	double *pQ;             /* 9 per proxy */
	double *prs;            /* 12 ne per proxy: (log R, S) of each example, averaged */
	double *qfit;           /* ne x 3 x nq: the examples' fitted transforms */
	/* the projected pose (skinning.c step 5, reduced.c): with L the full
	 * system anchored at one vertex per component and P = (M^T M)^-1 M^T */
	double *MtM;            /* nq x nq: Cholesky factor (dpotrf "L") of Phi^T Phi + ridge */
	double *prs_raw;        /* 12 ne per proxy: the examples' own (log R, S), averaged */
	size_t ncomp;
	uint32_t *ptri;         /* nt: the proxy of each triangle */
	meshik_factor *fac;     /* L anchored (a handle set's Green's functions L^-1 e_h) */
	double *bcen;           /* 3 nb: centre of each bone's vertices */
	double *brad;           /* nb: their largest distance to it (with bcen,
	                           bounds how far a change of q moves a vertex) */
	mk_redpool *pool;       /* the frame's helper thread (redpool.c), or NULL */
	meshik_reduced_info info;
};

/* Proxies at most (skinning.c, split_proxies); a frame's sums over them
 * grow with their number. With the Green's columns and the energy's pose
 * (reduced.c) they matter little: elephant, 4 examples, drag.py's drag
 * (library), 292 (one per influence set) / 384 / 512 / 768 / 1024 gave
 * 0.0029 / 0.0028 / 0.0028 / 0.0028 / 0.0027 of the diagonal; horse 384:
 * 0.0028, 1024: 0.0030; elephant 10 examples 384 and 1024: 0.0015. (Before
 * them, elephant 10 examples 768 / 1024 / 1536: 0.0055 / 0.0045 / 0.0038.) */
#ifndef MK_PROXY_BUDGET
#define MK_PROXY_BUDGET 384
#endif

/* The detail columns (above): parts of the bones at most, and the
 * examples at most that get them. A triangle's gradient rows have at most
 * 12 bones and 12 parts: MK_TRI_COLS columns. */
#ifndef MK_DETAIL_PARTS
#define MK_DETAIL_PARTS 20
#endif
#define MK_DETAIL_MAX_EXAMPLES 16
/* detail columns at most (fewer parts with more examples): a frame's
 * products with S grow with nqe^2. Elephant, 4 examples, library, drag.py's
 * drag (25 frames, load 2): 12 / 48 / 96 / 240 columns (1 / 4 / 8 / 20
 * parts) gave 0.0069 / 0.0064 / 0.0063 / 0.0057 of the diagonal (none:
 * 0.0098), frames about 1.3 / 2.0 / 2.9 / 4.9-6.6 ms wall (none: 2.2-2.7).
 * 10 examples, 600 columns: 11 ms a frame. With the Green's columns, the
 * energy's pose and 384 proxies (reduced.c): 12 / 24 / 48 columns gave
 * 0.0031 / 0.0029 / 0.0028 (horse 0.0029 / - / 0.0028), and 12 a frame
 * about a tenth shorter than 48 (nqe 264 against 300); none (measured
 * with the older projected pose): 0.0154 (the
 * energy's features are then the subspace's, not the examples' own). */
#ifndef MK_DETAIL_COLS
#define MK_DETAIL_COLS 12
#endif
#define MK_TRI_COLS (48 + 12 * 3 * MK_DETAIL_MAX_EXAMPLES)

/* The per-solver state of one handle set (reduced.c). */
typedef struct mk_reduced_handles mk_reduced_handles;

/* One reduced solve (see meshik_solver_solve): handles hv/hp (nh), w in
 * (warm start) and out, pos out (3 nv) and, unless NULL, its copy pos2;
 * on failure pos and pos2 are untouched (w may not be). *hs is the solver's handle-set
 * state, rebuilt when the handle list changed. */
int mk_reduced_solve(const meshik_reduced *r, mk_reduced_handles **hs, const uint32_t *hv, const double *hp,
                     size_t nh, const meshik_solver_options *opt, double *w, double *pos, double *pos2,
                     meshik_solve_stats *st, meshik_error *err);
void mk_reduced_handles_free(mk_reduced_handles *h);
/* Solves of this handle set that started from the last one's kept state,
 * and of them those whose w was moved on along the drag (for tests). */
void mk_reduced_handles_counts(const mk_reduced_handles *h, size_t *carried, size_t *ahead);
size_t mk_reduced_handles_bytes(const mk_reduced_handles *h);
/* pos (3 nv) = Phi q (q: 3 nq). */
void mk_reduced_pose(const meshik_reduced *r, const double *q, double *pos);
/* The same for vertices v0 .. v1-1 only, written to pos and, unless NULL,
 * to pos2 in the one pass: the solver's pose and the caller's copy without
 * reading either back. */
void mk_reduced_pose_range(const meshik_reduced *r, const double *q, size_t v0, size_t v1, double *pos, double *pos2);
/* 0 or -1: dense SPD solve A X = B in place (A n x n, destroyed; B n x nrhs, column-major). */
int mk_dense_spd_solve(double *A, size_t n, double *B, size_t nrhs);

/* LAPACK/BLAS (OpenBLAS carries both) */
void dpotrf_(const char *uplo, const int *n, double *a, const int *lda, int *info);
void dpotrs_(const char *uplo, const int *n, const int *nrhs, const double *a, const int *lda, double *b,
             const int *ldb, int *info);
void dgesvd_(const char *jobu, const char *jobvt, const int *m, const int *n, double *a, const int *lda, double *s,
             double *u, const int *ldu, double *vt, const int *ldvt, double *work, const int *lwork, int *info);
void dgemm_(const char *ta, const char *tb, const int *m, const int *n, const int *k, const double *alpha,
            const double *a, const int *lda, const double *b, const int *ldb, const double *beta, double *c,
            const int *ldc);

#endif
