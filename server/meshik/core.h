/*
 * core.h - private layout of the solver objects, shared by the files of
 * libmeshik. Not part of the API.
 *
 * Unknowns: the mesh vertices only, one coordinate at a time (one matrix
 * serves x, y and z). The fourth vertex of each triangle's tetrahedron is
 * eliminated exactly (features.c): it appears only in its own triangle's
 * three gradient rows, so minimising over it projects that triangle's
 * residual onto the plane orthogonal to one direction d_j. What remains
 * per triangle is a 3x3 operator Gh_j = P_j B_j on the triangle's edge
 * vectors (P_j = I - d_j d_j^T) and the projected feature P_j f_j; the
 * energy, the pose and the weights are those of the 4-vertex system to
 * rounding. M = sum_j Gh_j^T Gh_j (V x V) is stored for CHOLMOD.
 */
#ifndef MESHIK_CORE_H
#define MESHIK_CORE_H

#include <pthread.h>
#include <stdatomic.h>
#include <cholmod.h>

#include "internal.h"

/* Per-triangle condensed operator (features.c): the residual of coordinate
 * r is res_c = g[2c] e1 + g[2c+1] e2 - (P f_r)_c, with e1 = x1 - x0,
 * e2 = x2 - x0 and P f = f - d (d . f). */
typedef struct mk_tri_op {
	double g[6]; /* Gh_j: row c = feature column, (edge 1, edge 2) */
	double d[3]; /* unit direction eliminated with the fourth vertex */
} mk_tri_op;

struct meshik_model {
	atomic_int refcount;
	size_t nv, nt, ne;      /* vertices, triangles, examples */
	size_t ncomp;           /* connected components (of referenced vertices) */
	double *ref;            /* 3 nv */
	uint32_t *tri;          /* 3 nt */
	uint32_t *comp;         /* nv: component id, UINT32_MAX if unreferenced */
	double *vinv;           /* 9 nt: V_j^{-1}, row-major (gradients of a pose) */
	mk_tri_op *op;          /* nt: the condensed operator */
	cholmod_sparse *M;      /* sum Gh^T Gh, nv x nv, upper triangle stored (stype 1) */
	cholmod_sparse *Mfull;  /* the same, both triangles (column extraction) */
	cholmod_factor *Lsym;   /* M's symbolic analysis (ordering, column counts):
	                           every handle set's, factor.c says why */
	/* linear space: mean (9 nt) and dfeat (ne columns of 9 nt: f_i - mean) */
	double *mean, *dfeat;
	double lin_scale;       /* mean of |f_i - mean|^2: the penalty's unit */
	/* nonlinear space: for each triangle j and example i, log R_ij (3) then
	 * S_ij (9), in blocks of MK_LANES triangles, lane-interleaved (value q
	 * of example i of block b at ((b ne + i) 12 + q) MK_LANES + lane; see
	 * MK_RS), so that four triangles load as one vector (featblock.h).
	 * The last block is padded with copies of the last triangle. */
	double *rs;
	/* the condensed operator in the same blocks: g (6) then d (3) */
	double *opb;
	size_t nblocks;
	double bounds[6];
	double diag;            /* bounding-box diagonal */
	size_t *collapsed;      /* 2 ne: per example, triangles collapsed to zero area and the first (SIZE_MAX: none) */
	double preprocess_ms;
	size_t memory;
};

#define MK_LANES 4
/* Index of value q of example i of triangle j in m->rs. */
#define MK_RS(m, j, i, q) ((((j) / MK_LANES * (m)->ne + (i)) * 12 + (q)) * MK_LANES + (j) % MK_LANES)

struct meshik_factor {
	atomic_int refcount;
	meshik_model *model;
	uint32_t *handles;      /* sorted */
	size_t nh;
	double soft_weight;
	cholmod_factor *L;      /* simplicial LDL' once returned */
	int *pinv;              /* inverse of L->Perm */
	meshik_factor_info info;
};

/*
 * A solve's work space (workspace.c): everything a solve needs for its
 * duration and nothing a session keeps. Buffers grow to the largest model
 * served and are reused. `use` of the `threads` threads (the caller plus
 * helpers started on first need) share the sweeps.
 */
typedef struct mk_thread_job {
	void (*fn)(void *ctx, int tid, int nthreads);
	void *ctx;
} mk_thread_job;

struct meshik_workspace {
	cholmod_common c;
	int threads, use;
	/* helper threads (threads - 1 of them once started) */
	pthread_t *helpers;
	int helpers_started;
	pthread_mutex_t lock;
	pthread_cond_t go, done;
	atomic_ulong claim;        /* the job's generation << 32 | its part count << 16 |
	                              the next unclaimed part (workspace.c) */
	atomic_int pending;        /* parts of the job not yet finished */
	atomic_int sleepers;       /* helpers blocked on `go` */
	int stopping;
	atomic_int descheduled;    /* a helper lost its core during this job */
	int late, solo;            /* jobs in a row with one; jobs left to run on
	                              the calling thread alone (workspace.c) */
	mk_thread_job job;
	/* buffers: see mk_ws_reserve */
	size_t cap_nv, cap_nt, cap_ne, cap_k;
	double *acc;            /* threads x (nv * k): per-thread right-hand sides, row-major */
	double *rows;           /* nv * k: the solution, row-major */
	double *pos[2];         /* 3 nv each: exact poses (current, previous) */
	double *bfix;           /* 3 nv: the handles' constant part of the right-hand side */
	double *cval;           /* 3 nv: the values of fixed unknowns */
	unsigned char *fixed;   /* nv */
	double *tri_buf;        /* threads x per-thread triangle scratch (Jacobian, chunks) */
	size_t tri_buf_each;
	double *partial;        /* threads x (2 + ne + ne * ne): per-thread sums */
	/* The weights' side of the last right-hand-side sweep, for the sweeps
	 * that follow at the same weights (the next frame's first solve needs
	 * no sweep): Gh^T f (3 nv, interleaved), and for the gradient sweep
	 * f itself (9 per triangle) in the linear space, v, the exp
	 * coefficients and S (16 per triangle, in blocks; regions: 7, no S) in
	 * the nonlinear one. Valid for (cache_model,
	 * cache_mode, cache_w); the model is retained. */
	meshik_model *cache_model;
	int cache_mode;
	double *cache_w;
	double *tri_cache;
	double *bres;
	/* the 3-column solve: columns split between up to 3 threads, each with
	 * its own CHOLMOD common (a common is not shared between threads); B3
	 * has room for a fourth, a drag frame's pose response (solver.c) */
	cholmod_dense *B3;
	cholmod_common tc[3];
	int tc_started;
	cholmod_dense *X3[3], *Y3[3], *E3[3];
	cholmod_dense *Bk;                 /* the full iteration's 3 (ne + 1) columns, */
	cholmod_dense *Xk[3], *Yk[3], *Ek[3]; /* split between threads as B3's */
	const double **kcol;               /* 3 (ne + 1): column c of its solution */
	size_t bytes;
};

/* Makes every buffer big enough for model m (k = 3 (ne + 1) columns).
 * 0 or -1 (out of memory; the workspace stays usable). */
int mk_ws_reserve(meshik_workspace *ws, const meshik_model *m);
/* 1 if the weights cache holds (m, mode, w). */
int mk_ws_cache_holds(const meshik_workspace *ws, const meshik_model *m, int mode, const double *w);
/* Runs fn(ctx, tid, n) on n = ws->use threads (tid 0 is the caller) and
 * waits for all of them. */
void mk_ws_parallel(meshik_workspace *ws, void (*fn)(void *, int, int), void *ctx);
/* [*lo, *hi): thread tid's share of `count` items. */
void mk_split(size_t count, int tid, int n, size_t *lo, size_t *hi);

/* sweep.c: the passes of an iteration over triangles and vertices, on the
 * work space's threads. Every one reads ws->fixed, ws->bfix and ws->cval
 * (set by the solver for the current handles). */
/* ws->B3 = Gh^T f(w) + bfix, fixed rows 0 (3 columns x, y, z); fills the
 * weights cache (or uses it when it holds w). */
void mk_sweep_rhs(meshik_workspace *ws, const meshik_model *m, meshik_mode mode, const double *w);
/* pos (3 nv, interleaved) from the solution's columns X[r] (nv each) and
 * the fixed values; returns the largest vertex distance to prev (NULL: 0). */
double mk_sweep_pose(meshik_workspace *ws, const meshik_model *m, const double *const X[3], double *pos,
                     const double *prev);
/* The triangles' part of the energy at (pos, w), and grad (ne) = the half
 * gradient -sum <df/dw_i, residual> (the optimal pose makes it exact). */
double mk_sweep_residual(meshik_workspace *ws, const meshik_model *m, meshik_mode mode, const double *w,
                         const double *pos, double *grad);
/* The same in the nonlinear space, and in the same pass dgrad (ne) = the
 * change of grad at fixed w when the pose moves by dx (nv, one value a
 * vertex) times dq[r] in coordinate r: -sum <df/dw_i, Gh (dx dq^T)>. */
double mk_sweep_residual_dir(meshik_workspace *ws, const meshik_model *m, const double *w, const double *pos,
                             const double *dx, const double dq[3], double *grad, double *dgrad);
/* The full iteration's right-hand sides in ws->Bk: columns r = 0..2 as
 * mk_sweep_rhs, column 3 + r ne + i = Gh^T (df/dw_i)_r. */
void mk_sweep_full_rhs(meshik_workspace *ws, const meshik_model *m, meshik_mode mode, const double *w);
/* From the full solution's columns X[c] (nv each): ws->rows (row-major, fixed
 * rows = values / 0), pos (3 nv), and the reduced system of the step:
 * N (ne x ne, row-major, full) = sum D^T D, grad = sum D^T a, return
 * value sum |a|^2, with a the residual and D = Gh Z - P J. */
double mk_sweep_full_reduce(meshik_workspace *ws, const meshik_model *m, meshik_mode mode, const double *w,
                            const double *const *X, double *pos, double *N, double *grad);
/* The nonlinear space's full iteration the Schur way (hard handles):
 * mk_sweep_full_rhs_gram is mk_sweep_full_rhs, and it also sums the Gram
 * matrix of P J per thread; after the solve, mk_sweep_full_schur makes
 * ws->rows and pos as mk_sweep_full_reduce, the energy and the exact
 * gradient at pos as mk_sweep_residual, and N = sum_r (P J_r)^T (P J_r) -
 * Z_r^T C_r (C = Gh^T J: K Z = C and Gh^T P = Gh^T make it sum D^T D;
 * sweep.c says why). Neither fills the weights cache. */
void mk_sweep_full_rhs_gram(meshik_workspace *ws, const meshik_model *m, const double *w);
double mk_sweep_full_schur(meshik_workspace *ws, const meshik_model *m, const double *w, const double *const *X,
                           double *pos, double *N, double *grad);

/* out = a b for row-major 3x3 (out must not alias a or b): the sweeps'
 * inner product, inlined. */
static inline void mk_mul3(const double *restrict a, const double *restrict b, double *restrict out)
{
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			out[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
}

/* 3x3 helpers (rotation.c), row-major. */
void mk_mat3_mul(const double a[9], const double b[9], double out[9]);
double mk_mat3_det(const double a[9]);
int mk_mat3_inverse(const double a[9], double out[9]);
/* exp(v) and its right Jacobian J (exp(v + d) ~= exp(v) exp(J d) for
 * small d), with one sin/cos; J may be NULL (meshik_rotation_exp). */
void mk_rotation_exp_jacobian(const double v[3], double R[9], double J[9]);

/* features.c */
/* Edge matrix [p1-p0, p2-p0, p3-p0] (columns) of triangle j's tetrahedron
 * for positions pos (3 nv); the fourth vertex is computed from the normal.
 * Returns -1 if the triangle is degenerate. */
int mk_tet_edges(const double *pos, const uint32_t *t, double E[9]);
/* The edge matrix of triangle t where it collapsed in pose pos (mk_tet_edges
 * refused it): its two edges as they are, the fourth vertex along `around`
 * (a surface normal there, any length, may be zero) made perpendicular to
 * the collapsed line, else along the reference normal, at the reference
 * height; Eref is the reference's edge matrix. Always finite. */
void mk_tet_edges_collapsed(const double *pos, const uint32_t *t, const double Eref[9], const double around[3],
                            double E[9]);
/* The sum of (p1-p0) x (p2-p0) over the triangles at t's three vertices in
 * pose pos; vt_start (nv + 1) / vt list each vertex's triangles. */
void mk_surface_normal_around(const double *pos, const uint32_t *tri, const size_t *vt_start, const uint32_t *vt,
                              const uint32_t *t, double out[3]);
/* The condensed operator of a triangle from its V^{-1}. */
void mk_tri_op_from_vinv(const double vinv[9], mk_tri_op *op);
/* Builds M = sum Gh^T Gh (upper), nv x nv. NULL on allocation failure. */
cholmod_sparse *mk_build_M(const meshik_model *m, cholmod_common *c);

/* featspace.c: nonlinear/linear preprocessing from the examples' gradients
 * (feat: ne blocks of 9 nt). 0 or MESHIK_ENOMEM. */
int mk_featspace_init(meshik_model *m, const double *feat, meshik_error *err);

/* The nonlinear feature of triangle j at w, with what its Jacobian needs:
 * R = exp(sum w_i log R_ij), S = sum w_i S_ij, Jr = the right Jacobian of
 * exp there (NULL: not computed); f = R S (may be NULL). */
void mk_nl_tri(const meshik_model *m, size_t j, const double *w, double R[9], double S[9], double Jr[9],
               double f[9]);
/* The Jacobian of triangle j's nonlinear feature: jac + 9 i = df_j / dw_i,
 * from mk_nl_tri's R, S, Jr. */
void mk_nl_tri_jacobian(const meshik_model *m, size_t j, const double R[9], const double S[9],
                        const double Jr[9], double *jac);

double mk_now_ms(void);
void mk_cholmod_start(cholmod_common *c);
/* A buffer of bytes, on 2 MiB transparent huge pages when it is large
 * (memory.c says when and why); freed with free(). NULL: out of memory. */
void *mk_big_alloc(size_t bytes);
/* The same, zeroed (calloc's contract). */
void *mk_big_calloc(size_t count, size_t size);

/* factor.c: validates a handle set and returns a sorted copy in *sorted
 * (malloc'd). MESHIK_EHANDLES names the offending handle. */
int mk_check_handles(const meshik_model *m, const uint32_t *v, size_t count, uint32_t **sorted,
                     meshik_error *err);

/* Modifies f itself when the caller holds its only reference (no copy of
 * L). On failure f is unusable and must be released. */
int mk_factor_modify_in_place(meshik_factor *f, const uint32_t *vertices, size_t count, meshik_error *err);

#endif
